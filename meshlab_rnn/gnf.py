"""Guided mesh normal filtering (Zhang et al. 2015, "Guided mesh normal filtering", CGF 34(7)).

The classical GNF baseline. Each face's guidance normal is the mean normal of
the most *consistent* patch that contains it; a joint bilateral filter then
smooths the normals with range weights on guidance differences, so a face next
to a crease is guided by a patch that lies on its own side of it.

Candidate patches: ``P_j`` = the faces sharing a vertex with face ``j`` (``j``
included). Face ``i`` lies in ``P_j`` for every ``j`` of its own vertex 1-ring,
so those are its candidates. Consistency of a patch (lower is better)::

    H(P) = D(P) * R(P)
    D(P) = max_{a, b in P} |n_a - n_b|                         (largest normal difference)
    R(P) = max_{e in E(P)} |n_a - n_b| / (eps + sum_{e in E(P)} |n_a - n_b|)

with ``E(P)`` the edges shared by two faces of ``P`` (relative edge saliency).
The guidance ``g_i`` is the area-weighted mean normal of the candidate with the
smallest ``H``. The filtered normal is::

    n_i' = norm( sum_{j in N_i} A_j exp(-|c_i - c_j|^2 / 2 sigma_s^2) exp(-|g_i - g_j|^2 / 2 sigma_r^2) n_j )

Defaults are those of the authors' GuidedDenoising program (local scheme):
neighbourhood ``N_i`` = faces whose centroid lies within 2 x the mean
adjacent-centroid distance, the face itself included; sigma_s = 1 x the mean
adjacent-centroid distance of the current mesh; sigma_r = 0.35; 20 normal
iterations, each followed by 10 vertex iterations (Eq 13) and a recomputation
of normals, guidance, centroids and areas from the moved mesh.

One difference from that program: its radius neighbourhood grows through
vertex-adjacent faces and so stays on one connected sheet, here it is the
Euclidean ball. The two differ only where two sheets come closer than the
radius, and there the opposite guidance normals give the other sheet a range
weight of about ``exp(-4 / (2 * 0.35^2)) ~ 1e-7``.
"""

from __future__ import annotations

import weakref

import numpy as np
import scipy.sparse as sp

from .geometry import MeshContext, unit_face_normals, mean_centroid_distance, normalize_rows
from .validation import MeshValidationError, check_face_vectors, check_int, check_nonnegative, check_positive
from .vertex_update import update_vertices

__all__ = ["patch_guidance_normals", "guided_mesh_normals", "denoise_guided_mesh"]

# Max entries of one block of pairwise patch differences: bounds memory to ~ 8 * this bytes.
_BLOCK = 1 << 21

_topologies: "weakref.WeakKeyDictionary[MeshContext, _PatchTopology]" = weakref.WeakKeyDictionary()


class _PatchTopology:
    """The candidate patches of one connectivity and the inner edges of each, built once per context."""

    def __init__(self, ctx: MeshContext):
        m = ctx.n_faces
        self.indptr, self.indices = ctx.face_ring(1)
        self.rows = MeshContext.rows_of(self.indptr)
        # Patches grouped by size so each group is a dense (faces, size) index block, no padding.
        sizes = np.diff(self.indptr)
        self.groups = []
        for s in np.unique(sizes):
            faces = np.flatnonzero(sizes == s)
            step = max(1, _BLOCK // int(s * s))
            for k in range(0, faces.size, step):
                f = faces[k : k + step]
                self.groups.append((f, self.indices[self.indptr[f][:, None] + np.arange(s)]))
        # Inner edges: an edge-adjacent pair (a, b) is inside P_j iff j is in both 1-rings.
        self.pairs = ctx.edge_adjacent_pairs
        if len(self.pairs):
            P = sp.csr_matrix((np.ones(self.indices.size, bool), self.indices, self.indptr), shape=(m, m))
            inside = P[self.pairs[:, 0]].multiply(P[self.pairs[:, 1]]).T.tocsr()  # (m, pairs)
            inside.sum_duplicates()
            self.edge_indptr, self.edge_indices = inside.indptr, inside.indices
            self.edge_sum = sp.csr_matrix(
                (np.ones(self.edge_indices.size), self.edge_indices, self.edge_indptr), shape=(m, len(self.pairs))
            )
        else:
            self.edge_indptr = np.zeros(m + 1, np.int64)
            self.edge_indices = np.zeros(0, np.int64)
            self.edge_sum = None

    @classmethod
    def of(cls, ctx: MeshContext) -> "_PatchTopology":
        topo = _topologies.get(ctx)
        if topo is None:
            topo = _topologies[ctx] = cls(ctx)
        return topo

    def largest_difference(self, N: np.ndarray, valid: np.ndarray) -> np.ndarray:
        """``D(P_j)`` for every patch, shape (m,); degenerate faces (zero normals) are left out."""
        D2 = np.zeros(N.shape[0])
        all_valid = bool(valid.all())
        for faces, members in self.groups:
            X = N[members]  # (k, s, 3)
            G = np.matmul(X, X.transpose(0, 2, 1))  # pairwise dots; |a - b|^2 = 2 - 2 a.b for unit a, b
            if not all_valid:
                ok = valid[members]
                G[~(ok[:, :, None] & ok[:, None, :])] = 1.0
            D2[faces] = 2.0 - 2.0 * G.min(axis=(1, 2))
        return np.sqrt(np.maximum(D2, 0.0))

    def edge_saliency(self, N: np.ndarray, valid: np.ndarray, eps: float) -> np.ndarray:
        """``R(P_j)`` for every patch, shape (m,); 0 for a patch without inner edges."""
        R = np.zeros(N.shape[0])
        if self.edge_sum is None:
            return R
        a, b = self.pairs[:, 0], self.pairs[:, 1]
        tv = np.linalg.norm(N[a] - N[b], axis=1) * (valid[a] & valid[b])
        total = self.edge_sum @ tv
        has = np.diff(self.edge_indptr) > 0
        peak = np.zeros(N.shape[0])
        if self.edge_indices.size:
            peak[has] = np.maximum.reduceat(tv[self.edge_indices], self.edge_indptr[:-1][has])
        # eps = 0 is allowed: a patch without variation then has R = 0, not 0 / 0.
        np.divide(peak, total + eps, out=R, where=(total + eps) > 0)
        return R

    def guidance(self, N: np.ndarray, valid: np.ndarray, areas: np.ndarray, eps: float):
        """Guidance normals (m, 3) and the consistency ``H`` (m,) of every patch."""
        H = self.largest_difference(N, valid) * self.edge_saliency(N, valid, eps)
        # Row j is patch P_j weighted by area; a new matrix per call keeps a shared context thread-safe.
        W = sp.csr_matrix((areas[self.indices], self.indices, self.indptr), shape=(N.shape[0],) * 2)
        mean = normalize_rows(W @ N)[0]
        # Per face, the first candidate (in face order) of least H.
        h = H[self.indices]
        best = np.minimum.reduceat(h, self.indptr[:-1])
        pos = np.flatnonzero(h <= best[self.rows])
        first = pos[np.r_[True, self.rows[pos[1:]] != self.rows[pos[:-1]]]]
        return mean[self.indices[first]], H


def _check_eps(eps) -> float:
    return check_nonnegative(eps, "eps")


def patch_guidance_normals(
    V,
    F,
    normals=None,
    *,
    eps: float = 1e-9,
    return_consistency: bool = False,
    context: MeshContext | None = None,
):
    """Patch-consistent guidance normals of Zhang et al. 2015 (one pass, no filtering).

    Parameters
    ----------
    V : array_like, shape (n, 3)
        Vertex positions (they give the face areas that weight the patch means).
    F : array_like, shape (m, 3)
        Triangle indices.
    normals : array_like, shape (m, 3), optional
        Face normals to build the guidance from (normalised first; zero rows
        count as absent); default the face normals of ``(V, F)``.
    eps : float
        The ``eps`` of the relative edge saliency ``R(P)``, >= 0.
    return_consistency : bool
        Also return ``H(P_j)`` of every patch.
    context : MeshContext, optional
        Cached topology of ``F``; the patches and their inner edges are cached
        with it, so repeated calls on one mesh are cheaper.

    Returns
    -------
    guidance : numpy.ndarray, shape (m, 3), float64
        Unit guidance normals: for face ``i``, the area-weighted mean normal of
        the most consistent vertex-1-ring patch containing ``i``; a zero row
        where that patch has no valid face.
    consistency : numpy.ndarray, shape (m,), float64
        ``H(P_j)`` of the patch centred on face ``j``; only with
        ``return_consistency``.

    Raises
    ------
    MeshValidationError
        On invalid arrays, a ``normals`` array of the wrong shape, or a negative ``eps``.
    """
    ctx = MeshContext.ensure(V, F, context)
    V = ctx.check_vertices(V)
    eps = _check_eps(eps)
    N0, valid = unit_face_normals(V, ctx.F)
    if normals is not None:
        N0, valid = normalize_rows(check_face_vectors(normals, ctx.n_faces, name="normals"))
    areas = 0.5 * np.linalg.norm(np.cross(V[ctx.F[:, 1]] - V[ctx.F[:, 0]], V[ctx.F[:, 2]] - V[ctx.F[:, 0]]), axis=1)
    G, H = _PatchTopology.of(ctx).guidance(N0, valid, areas, eps)
    return (G, H) if return_consistency else G


def _neighbourhood(V, ctx: MeshContext, radius: float | None, ring: int | None):
    if ring is not None:
        return ctx.face_ring(check_int(ring, "ring", minimum=1))
    scale = mean_centroid_distance(V, ctx.F, context=ctx)
    return ctx.radius_neighbourhood(V, radius * scale)


def _check_options(sigma_s, sigma_r, iterations, radius, ring, eps):
    if ring is None and radius is None:
        raise MeshValidationError("the filter neighbourhood needs a radius or a ring; both are None")
    ring = None if ring is None else check_int(ring, "ring", minimum=1)
    return (
        check_positive(sigma_s, "sigma_s"),
        check_positive(sigma_r, "sigma_r"),
        check_int(iterations, "iterations"),
        None if ring is not None else check_positive(radius, "radius"),
        ring,
        _check_eps(eps),
    )


class _Filter:
    """One GNF pass on fixed geometry: guidance from ``N``, then the joint bilateral filter of ``N``."""

    def __init__(self, ctx: MeshContext, indptr: np.ndarray, indices: np.ndarray):
        self.ctx = ctx
        self.topo = _PatchTopology.of(ctx)
        self.indices = indices
        self.rows = MeshContext.rows_of(indptr)
        self.W = sp.csr_matrix((np.ones(indices.size), indices, indptr), shape=(ctx.n_faces,) * 2)

    def set_geometry(self, X: np.ndarray, sigma_s: float) -> None:
        F = self.ctx.F
        self.areas = 0.5 * np.linalg.norm(np.cross(X[F[:, 1]] - X[F[:, 0]], X[F[:, 2]] - X[F[:, 0]]), axis=1)
        C = X[F].mean(axis=1)
        s = sigma_s * mean_centroid_distance(X, F, context=self.ctx)
        d = C[self.rows] - C[self.indices]
        self.spatial = self.areas[self.indices] * np.exp(np.einsum("ij,ij->i", d, d) * (-0.5 / s / s))

    def __call__(self, N: np.ndarray, valid: np.ndarray, sigma_r: float, eps: float) -> np.ndarray:
        G, _ = self.topo.guidance(N, valid, self.areas, eps)
        dg = G[self.rows] - G[self.indices]
        self.W.data[:] = self.spatial * np.exp(np.einsum("ij,ij->i", dg, dg) * (-0.5 / sigma_r / sigma_r))
        return normalize_rows(self.W @ N)[0]


def guided_mesh_normals(
    V,
    F,
    *,
    normals=None,
    sigma_s: float = 1.0,
    sigma_r: float = 0.35,
    iterations: int = 20,
    radius: float | None = 2.0,
    ring: int | None = None,
    eps: float = 1e-9,
    context: MeshContext | None = None,
) -> np.ndarray:
    """Guided mesh normal filter (Zhang et al. 2015) on fixed geometry, iterated.

    Every iteration recomputes the patch-consistent guidance from the current
    normals, then applies the joint bilateral filter. Centroids and areas stay
    those of ``(V, F)``; :func:`denoise_guided_mesh` is the full denoiser that
    moves the vertices between iterations.

    Parameters
    ----------
    V : array_like, shape (n, 3)
        Vertex positions.
    F : array_like, shape (m, 3)
        Triangle indices.
    normals : array_like, shape (m, 3), optional
        Starting face normals; default the face normals of ``(V, F)``.
    sigma_s : float
        Spatial sigma in units of the mean adjacent-centroid distance.
    sigma_r : float
        Range sigma on guidance-normal differences.
    iterations : int
        Filter iterations (0 returns the normalised starting normals).
    radius : float or None
        Filter neighbourhood: faces whose centroids lie within ``radius`` x the
        mean adjacent-centroid distance (the face itself included).
    ring : int or None
        If given, the filter neighbourhood is instead the faces within
        ``ring`` vertex rings (``radius`` is then ignored).
    eps : float
        The ``eps`` of the relative edge saliency.
    context : MeshContext, optional
        Cached topology of ``F``.

    Returns
    -------
    numpy.ndarray, shape (m, 3), float64
        Filtered unit normals; a face whose neighbourhood has no valid face gets a zero row.

    Raises
    ------
    MeshValidationError
        On invalid arrays or parameters (``radius`` and ``ring`` both None).
    """
    sigma_s, sigma_r, iterations, radius, ring, eps = _check_options(sigma_s, sigma_r, iterations, radius, ring, eps)
    ctx = MeshContext.ensure(V, F, context)
    V = ctx.check_vertices(V)
    N, valid = unit_face_normals(V, ctx.F)
    if normals is not None:
        N, valid = normalize_rows(check_face_vectors(normals, ctx.n_faces, name="normals"))
    if iterations == 0:
        return N
    filt = _Filter(ctx, *_neighbourhood(V, ctx, radius, ring))
    filt.set_geometry(V, sigma_s)
    for _ in range(iterations):
        N = filt(N, valid, sigma_r, eps)
        valid = np.any(N != 0.0, axis=1)
    return N


def denoise_guided_mesh(
    V,
    F,
    *,
    sigma_s: float = 1.0,
    sigma_r: float = 0.35,
    normal_iterations: int = 20,
    vertex_iterations: int = 10,
    radius: float | None = 2.0,
    ring: int | None = None,
    interleave: bool = True,
    eps: float = 1e-9,
    context: MeshContext | None = None,
) -> np.ndarray:
    """Guided mesh normal filtering denoiser (Zhang et al. 2015, local scheme).

    With ``interleave`` (the authors' program), each of the ``normal_iterations``
    filter passes is followed by ``vertex_iterations`` of Eq 13, and the next
    pass starts from the moved mesh's normals, centroids and areas. Without it,
    the normals are filtered ``normal_iterations`` times on the input geometry
    and the vertices are updated once at the end.

    Parameters
    ----------
    V : array_like, shape (n, 3)
        Noisy vertex positions.
    F : array_like, shape (m, 3)
        Triangle indices.
    sigma_s, sigma_r, radius, ring, eps
        As for :func:`guided_mesh_normals`.
    normal_iterations : int
        Filter passes; 0 returns a copy of ``V`` with ``interleave``, and
        without it runs only the vertex update on the input normals.
    vertex_iterations : int
        Eq 13 iterations after each pass (``interleave``) or once at the end.
    interleave : bool
        Move the vertices after every filter pass.
    context : MeshContext, optional
        Cached topology of ``F``.

    Returns
    -------
    numpy.ndarray, shape (n, 3), float64
        Denoised vertex positions; ``V`` is not modified.

    Raises
    ------
    MeshValidationError
        On invalid arrays or parameters.
    """
    sigma_s, sigma_r, normal_iterations, radius, ring, eps = _check_options(
        sigma_s, sigma_r, normal_iterations, radius, ring, eps
    )
    vertex_iterations = check_int(vertex_iterations, "vertex_iterations")
    ctx = MeshContext.ensure(V, F, context)
    X = np.array(ctx.check_vertices(V), dtype=np.float64, copy=True)
    if not interleave:
        N = guided_mesh_normals(X, ctx.F, sigma_s=sigma_s, sigma_r=sigma_r, iterations=normal_iterations,
                                radius=radius, ring=ring, eps=eps, context=ctx)
        return update_vertices(X, ctx.F, N, iterations=vertex_iterations, context=ctx)
    if normal_iterations == 0:
        return X
    # The neighbourhood is fixed from the input mesh, as in the authors' program.
    filt = _Filter(ctx, *_neighbourhood(X, ctx, radius, ring))
    for _ in range(normal_iterations):
        N, valid = unit_face_normals(X, ctx.F)
        filt.set_geometry(X, sigma_s)
        X = update_vertices(X, ctx.F, filt(N, valid, sigma_r, eps), iterations=vertex_iterations, context=ctx)
    return X
