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

    @cached_property
    def _buffers(self) -> tuple[np.ndarray, np.ndarray]:
        # Reused gather buffers: fresh (nnz, 4) arrays per iteration cost more in page faults than the arithmetic.
        return (np.empty((self.indices.size, 2), np.complex64), np.empty((self.indices.size, 2), np.complex64))

    def _apply(self, weights: np.ndarray, X: np.ndarray) -> np.ndarray:
        W = self._matrix
        W.data[:] = weights
        return (W @ X.astype(np.float32)).astype(np.float64)

    def _range_weights(self, S: np.ndarray, sigma_r: float) -> np.ndarray:
        # exp(-|s_i - s_j|^2 / 2 sigma_r^2) for every neighbourhood entry. The
        # filters are gather-bound: pad to 4 float32 and gather 16-byte items
        # through a complex128 view, several times faster than fancy-indexing
        # an (m, 3) float64 array.
        S4 = np.zeros((S.shape[0], 4), np.float32)
        S4[:, :3] = S
        flat = S4.view(np.complex128).ravel()
        bi, bj = self._buffers
        fi, fj = bi.view(np.complex128).ravel(), bj.view(np.complex128).ravel()
        np.take(flat, self.rows, out=fi, mode="clip")  # clip: no buffered bounds check
        np.take(flat, self.indices, out=fj, mode="clip")
        di, dj = bi.view(np.float32), bj.view(np.float32)
        np.subtract(di, dj, out=di)
        np.multiply(di, di, out=di)
        d2 = di @ np.ones(4, np.float32)
        return np.exp(d2 * _neg_half_inv_sq(sigma_r), out=d2)

    def smooth(self, N: np.ndarray, sigma_s: float) -> np.ndarray:
        """One pass of Eq 5: spatially weighted mean normal (the guidance), shape (m, 3)."""
        return normalize_rows(self._apply(self.spatial(sigma_s), N))[0]

    def bilateral(self, N: np.ndarray, *, sigma_s: float, sigma_r: float, iterations: int) -> np.ndarray:
        """Iterate Eq 3 starting from normals ``N`` (m, 3); returns new unit normals."""
        ws = self.spatial(sigma_s)
        for _ in range(iterations):
            wr = self._range_weights(N, sigma_r)
            N = normalize_rows(self._apply(ws * wr, N))[0]
        return N

    def guided(self, N: np.ndarray, *, sigma_s: float, sigma_r: float, iterations: int) -> np.ndarray:
        """Iterate Eq 4 with the guidance of Eq 5 recomputed from the current normals."""
        ws = self.spatial(sigma_s)
        for _ in range(iterations):
            G = normalize_rows(self._apply(ws, N))[0]
            wr = self._range_weights(G, sigma_r)
            N = normalize_rows(self._apply(ws * wr, N))[0]
        return N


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
