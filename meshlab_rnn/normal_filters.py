"""Face-normal filters: the bilateral (paper Eq 3) and guided (Eq 4-5) normal filters.

Both are iterated joint bilateral filters over a face neighbourhood ``N_f``::

    n_i' = norm( sum_j A_j exp(-|c_i - c_j|^2 / 2 sigma_s^2) exp(-|s_i - s_j|^2 / 2 sigma_r^2) n_j )

where the range signal ``s`` is the normal itself (bilateral, Eq 3) or the
guidance normal ``g`` of Eq 5 (guided, Eq 4). Centroids and areas stay fixed
over the iterations; only the normals are refined.

``sigma_s`` is given relative to the mesh scale (the mean distance between
centroids of edge-adjacent faces), so results do not depend on the units of
the mesh. The same functions build the learned cascade's descriptors.
"""

from __future__ import annotations

from functools import cached_property

import numpy as np
import scipy.sparse as sp

from .geometry import MeshContext, _unit_face_normals, mean_centroid_distance, normalize_rows
from .validation import check_face_vectors, check_int, check_positive

__all__ = ["bilateral_normals", "guided_normals", "FilterBank"]


def _neg_half_inv_sq(sigma: float) -> np.float32:
    """``-1 / (2 sigma^2)`` as float32, clamped so that tiny or huge sigmas neither overflow nor divide by 0.

    With the clamp, ``0 * coef`` stays 0 (weight 1 for identical values) and any
    representable nonzero squared difference still gets weight ~0 for tiny sigmas.
    """
    return np.float32(max(-0.5 / sigma / sigma, -1e30))


class FilterBank:
    """Spatial weights of one mesh geometry over one neighbourhood, shared by many filters.

    Building this once per geometry lets every ``(sigma_s, sigma_r)`` pair of a
    multi-scale descriptor, and every iteration, reuse the gathered
    centroid distances and areas.

    Parameters
    ----------
    V : array_like, shape (n, 3)
        Vertex positions.
    context : MeshContext
        Topology of the mesh.
    ring : int
        Neighbourhood: faces within ``ring`` vertex rings.
    scale : float, optional
        Mesh scale that relative sigmas multiply; default
        :func:`~meshlab_rnn.geometry.mean_centroid_distance`.

    Raises
    ------
    MeshValidationError
        If ``V`` does not match ``context`` or ``ring``/``scale`` are invalid.
    """

    def __init__(self, V, context: MeshContext, *, ring: int = 1, scale: float | None = None):
        V = context.check_vertices(V)
        self.context = context
        self.ring = check_int(ring, "ring", minimum=1)
        self.indptr, self.indices = context.face_ring(self.ring)
        self.rows = MeshContext.rows_of(self.indptr)
        F = context.F
        self.normals, self.valid = _unit_face_normals(V, F)
        cross = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
        self.areas = 0.5 * np.linalg.norm(cross, axis=1)
        C = V[F].mean(axis=1)
        self.scale = (
            mean_centroid_distance(V, F, context=context) if scale is None else check_positive(scale, "scale")
        )
        d = np.take(C, self.rows, axis=0)
        d -= np.take(C, self.indices, axis=0)
        # Squared centroid distance in units of the mesh scale, float32: the
        # filters are gather-bound, and single precision halves the traffic.
        self.dist2 = (np.einsum("ij,ij->i", d, d) / self.scale**2).astype(np.float32)
        self.area_j = np.take((self.areas / max(self.areas.mean(), 1e-300)).astype(np.float32), self.indices)
        self._spatial: dict[float, np.ndarray] = {}
        self._spatial_matrices: dict[float, sp.csr_matrix] = {}

    def spatial(self, sigma_s: float) -> np.ndarray:
        """Per-entry weight ``A_j exp(-|c_i-c_j|^2 / 2 sigma_s^2)``, sigma_s relative to the scale."""
        sigma_s = check_positive(sigma_s, "sigma_s")
        if sigma_s not in self._spatial:
            self._spatial[sigma_s] = self.area_j * np.exp(self.dist2 * _neg_half_inv_sq(sigma_s))
        return self._spatial[sigma_s]

    @cached_property
    def _matrix(self) -> sp.csr_matrix:
        # One CSR matrix whose data is overwritten per call: building a new one costs a validation pass.
        return sp.csr_matrix(
            (np.ones(self.indices.size, np.float32), self.indices, self.indptr), shape=(self.context.n_faces,) * 2
        )

    def _spatial_matrix(self, sigma_s: float) -> sp.csr_matrix:
        if sigma_s not in self._spatial_matrices:
            W = self._matrix.copy()
            W.data[:] = self.spatial(sigma_s)
            self._spatial_matrices[sigma_s] = W
        return self._spatial_matrices[sigma_s]

    def _filter32(self, X: np.ndarray, sigma_s: float, S: np.ndarray | None = None, sigma_r: float = 0.0) -> np.ndarray:
        # One unnormalised filter pass in float32 (the filters are memory-bound): spatial
        # weights only, or times the range weights on the signal S.
        if S is None:
            return self._spatial_matrix(sigma_s) @ X
        W = self._matrix
        self._weights(self.spatial(sigma_s), S, sigma_r, out=W.data)
        return W @ X

    def _weights(self, ws: np.ndarray, S: np.ndarray, sigma_r: float, *, out: np.ndarray) -> np.ndarray:
        """Per-entry weight ``ws * exp(-|s_i - s_j|^2 / 2 sigma_r^2)`` into ``out`` (nnz,) float32."""
        sym = self.context.ring_pairs(self.ring)
        if sym is None:
            return np.multiply(ws, self._range_weights(S, sigma_r), out=out)
        i_half, j_half, pos = sym
        # Gather 16-byte items (3 float32 padded to 4, viewed as complex128): several
        # times faster than fancy-indexing an (m, 3) array.
        S4 = np.zeros((S.shape[0], 4), np.float32)
        S4[:, :3] = S
        flat = S4.view(np.complex128).ravel()
        di = np.take(flat, i_half).view(np.float32).reshape(-1, 4)
        dj = np.take(flat, j_half).view(np.float32).reshape(-1, 4)
        r = np.empty(i_half.size + 1, np.float32)
        _sq_dist(di, dj, out=r[:-1])
        np.multiply(r[:-1], _neg_half_inv_sq(sigma_r), out=r[:-1])
        np.exp(r[:-1], out=r[:-1])
        r[-1] = 1.0  # the diagonal: identical values
        np.take(r, pos, out=out)
        return np.multiply(out, ws, out=out)

    def _range_weights(self, S: np.ndarray, sigma_r: float) -> np.ndarray:
        # exp(-|s_i - s_j|^2 / 2 sigma_r^2) for every neighbourhood entry (general pattern).
        S4 = np.zeros((S.shape[0], 4), np.float32)
        S4[:, :3] = S
        flat = S4.view(np.complex128).ravel()
        di = np.take(flat, self.rows).view(np.float32).reshape(-1, 4)
        dj = np.take(flat, self.indices).view(np.float32).reshape(-1, 4)
        d2 = _sq_dist(di, dj, out=np.empty(di.shape[0], np.float32))
        np.multiply(d2, _neg_half_inv_sq(sigma_r), out=d2)
        return np.exp(d2, out=d2)

    def smooth(self, N: np.ndarray, sigma_s: float) -> np.ndarray:
        """One pass of Eq 5: spatially weighted mean normal (the guidance), shape (m, 3)."""
        return self.smooth_steps(N, sigma_s=sigma_s, iterations=1)

    def smooth_steps(self, N: np.ndarray, *, sigma_s: float, iterations: int) -> np.ndarray:
        """``iterations`` passes of :meth:`smooth` (the Gaussian filter, ``sigma_r = inf``)."""
        sigma_s = check_positive(sigma_s, "sigma_s")
        X = np.asarray(N, dtype=np.float32)
        for _ in range(iterations):
            X = _normalize32(self._filter32(X, sigma_s))
        return normalize_rows(X.astype(np.float64))[0]

    def bilateral(self, N: np.ndarray, *, sigma_s: float, sigma_r: float, iterations: int) -> np.ndarray:
        """Iterate Eq 3 starting from normals ``N`` (m, 3); returns new unit normals."""
        sigma_s = check_positive(sigma_s, "sigma_s")
        if iterations == 0:
            return N
        X = np.asarray(N, dtype=np.float32)
        for _ in range(iterations):
            X = _normalize32(self._filter32(X, sigma_s, X, sigma_r))
        return normalize_rows(X.astype(np.float64))[0]

    def guided(self, N: np.ndarray, *, sigma_s: float, sigma_r: float, iterations: int) -> np.ndarray:
        """Iterate Eq 4 with the guidance of Eq 5 recomputed from the current normals."""
        sigma_s = check_positive(sigma_s, "sigma_s")
        if iterations == 0:
            return N
        X = np.asarray(N, dtype=np.float32)
        for _ in range(iterations):
            G = _normalize32(self._filter32(X, sigma_s))
            X = _normalize32(self._filter32(X, sigma_s, G, sigma_r))
        return normalize_rows(X.astype(np.float64))[0]


def _sq_dist(di: np.ndarray, dj: np.ndarray, *, out: np.ndarray) -> np.ndarray:
    """Row-wise squared distance of two (k, 4) float32 arrays (4th column zero); ``di`` is overwritten."""
    np.subtract(di, dj, out=di)
    np.multiply(di, di, out=di)
    # Column adds: a reduction over a length-4 axis (sum, matmul, einsum) is several times slower.
    np.add(di[:, 0], di[:, 1], out=out)
    np.add(out, di[:, 2], out=out)
    return out


def _normalize32(X: np.ndarray) -> np.ndarray:
    """Unit rows of a float32 (k, 3) array in place; zero rows stay zero (as :func:`normalize_rows`)."""
    sq = X * X
    n2 = sq[:, 0] + sq[:, 1]
    n2 += sq[:, 2]
    ok = n2 > 0
    inv = np.zeros_like(n2)
    np.sqrt(n2, out=inv, where=ok)
    np.divide(1.0, inv, out=inv, where=ok)
    X *= inv[:, None]
    return X


def _prepare(V, F, normals, context, ring, scale):
    ctx = MeshContext.ensure(V, F, context)
    bank = FilterBank(V, ctx, ring=ring, scale=scale)
    N = bank.normals if normals is None else check_face_vectors(normals, ctx.n_faces, name="normals")
    return bank, normalize_rows(N)[0]


def bilateral_normals(
    V,
    F,
    *,
    normals=None,
    sigma_s: float = 1.0,
    sigma_r: float = 0.35,
    iterations: int = 20,
    ring: int = 1,
    scale: float | None = None,
    context: MeshContext | None = None,
) -> np.ndarray:
    """Bilateral normal filter (paper Eq 3), iterated.

    Parameters
    ----------
    V : array_like, shape (n, 3)
        Vertex positions.
    F : array_like, shape (m, 3)
        Triangle indices.
    normals : array_like, shape (m, 3), optional
        Starting face normals; default the face normals of ``(V, F)``.
    sigma_s : float
        Spatial sigma in units of the mesh scale (default 1.0: one mean
        adjacent-centroid distance).
    sigma_r : float
        Range sigma on normal differences.
    iterations : int
        Number of filter iterations (0 returns the starting normals).
    ring : int
        Neighbourhood: faces within ``ring`` vertex rings of each face.
    scale : float, optional
        Absolute mesh scale that ``sigma_s`` multiplies; default the mean
        adjacent-centroid distance of ``(V, F)``.
    context : MeshContext, optional
        Cached topology of ``F``.

    Returns
    -------
    numpy.ndarray, shape (m, 3), float64
        New unit normals; degenerate faces with no valid neighbour stay zero.

    Raises
    ------
    MeshValidationError
        On invalid arrays or parameters.
    """
    sigma_r = check_positive(sigma_r, "sigma_r")
    iterations = check_int(iterations, "iterations")
    bank, N = _prepare(V, F, normals, context, ring, scale)
    return bank.bilateral(N, sigma_s=sigma_s, sigma_r=sigma_r, iterations=iterations)


def guided_normals(
    V,
    F,
    *,
    normals=None,
    sigma_s: float = 1.0,
    sigma_r: float = 0.35,
    iterations: int = 20,
    ring: int = 1,
    scale: float | None = None,
    context: MeshContext | None = None,
) -> np.ndarray:
    """Guided normal filter (paper Eq 4) with the guidance of Eq 5, iterated.

    Each iteration first computes the guidance ``g`` as the spatially weighted
    mean normal (Eq 5), then filters the normals with range weights on
    guidance differences (Eq 4).

    Parameters
    ----------
    V, F, normals, sigma_s, sigma_r, iterations, ring, scale, context
        As for :func:`bilateral_normals`.

    Returns
    -------
    numpy.ndarray, shape (m, 3), float64
        New unit normals.

    Raises
    ------
    MeshValidationError
        On invalid arrays or parameters.
    """
    sigma_r = check_positive(sigma_r, "sigma_r")
    iterations = check_int(iterations, "iterations")
    bank, N = _prepare(V, F, normals, context, ring, scale)
    return bank.guided(N, sigma_s=sigma_s, sigma_r=sigma_r, iterations=iterations)
