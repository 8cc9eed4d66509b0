"""Coarse levels of the face graph: long reach for a few cheap filter passes (issue 30 item 1).

The descriptors' one-ring filters diffuse about ``sqrt(k)`` rings in ``k`` passes, so the 8-32
edges over which real scanner error is correlated would cost hundreds of passes. Here the faces
are grouped into aggregates, level by level (each aggregate is a node and its strong
neighbours on the level below), with algebraic multigrid's standard aggregation (pyamg): on
the edge-adjacency graph of a triangle mesh level 1 has about 6 faces an aggregate, level 2
about 50. A filter pass over level 1's graph moves about as far as four passes over the faces,
on a graph six times smaller. A fine member ``n`` (already filtered on the faces) is corrected
by what the coarse filter changes::

    restrict:  r_a = normalize(sum_{i in a} A_i n_i)                              (area weighted)
    filter:    x_a <- normalize(sum_b w_ab exp(-|x_a - x_b|^2 / 2 sigma_r^2) x_b)   (K passes, from r)
    correct:   z_i = normalize(n_i + sum_j s_ij (x - r)_{a(j)} / sum_j s_ij)

with ``w_ab`` the aggregates' areas times a Gaussian of their centroid distance (in units of
the level's mean adjacent-centroid distance), and ``s_ij`` the filter bank's one-ring spatial
weights times a range term on ``n``. Carrying back the change, not the coarse normal, keeps what
the fine filter saw within an aggregate (curvature, detail): only error correlated over many
aggregates goes (``benchmarks/reach.py`` measures how far: level 1 with 64 passes removes about
as much as 256 passes on the faces).

Aggregates never cross a sharp edge: two faces join only where their guide normals are within
``max_angle`` of each other (the strength of connection).
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from . import _jit
from .geometry import normalize_rows
from .normal_filters import FilterBank, filter_threads, neg_half_inv_sq, normalize32
from .validation import MeshValidationError, check_face_vectors, check_int, check_positive

__all__ = ["CoarseLevel", "coarse_levels", "coarse_filter", "coarse_chain", "MAX_ANGLE"]

#: Two faces (or aggregates) join an aggregate only where their guide normals differ by less (degrees).
MAX_ANGLE = 35.0
_CHUNK = 1 << 20  # neighbourhood entries per chunk of the upsampling's range weights


@dataclass(frozen=True)
class CoarseLevel:
    """One level of aggregates.

    Attributes
    ----------
    of_face : numpy.ndarray, shape (m,), int64
        The aggregate of every fine face.
    areas : numpy.ndarray, shape (k,)
        The aggregates' areas.
    weights : scipy.sparse.csr_matrix, shape (k, k)
        Spatial weights of the level's filter: areas (relative to their mean) times a Gaussian of
        the centroid distance, over adjacent aggregates and each aggregate itself.
    """

    of_face: np.ndarray
    areas: np.ndarray
    weights: sp.csr_matrix

    @property
    def n_aggregates(self) -> int:
        """k, the number of aggregates."""
        return int(self.areas.size)


def _aggregate(pairs: np.ndarray, guide: np.ndarray, n: int, cos_min: float) -> np.ndarray:
    """The aggregate of each of ``n`` nodes, from their adjacency ``pairs`` (p, 2) and unit ``guide`` normals."""
    from pyamg.aggregation import standard_aggregation

    strong = pairs[np.einsum("ij,ij->i", guide[pairs[:, 0]], guide[pairs[:, 1]]) >= cos_min]
    # a csr_matrix, not a csr_array: pyamg before 5.3 accepts only the former
    C = sp.csr_matrix((np.ones(2 * len(strong)), (np.r_[strong[:, 0], strong[:, 1]], np.r_[strong[:, 1], strong[:, 0]])),
                      shape=(n, n))
    C.sum_duplicates()
    agg, roots = standard_aggregation(C)
    agg = agg.tocsr()
    of = np.full(n, -1, np.int64)
    rows = np.repeat(np.arange(n), np.diff(agg.indptr))
    of[rows] = agg.indices
    alone = of < 0  # no strong neighbour: an aggregate of its own
    # numbered after pyamg's aggregates (one per root: with none, its operator still has one empty column)
    of[alone] = len(roots) + np.arange(int(alone.sum()))
    return of


def _sums(of: np.ndarray, k: int, X: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Per aggregate, ``sum w_i X_i`` over its members: shape (k, 3)."""
    return np.stack([np.bincount(of, weights=w * X[:, c], minlength=k) for c in range(X.shape[1])], axis=1)


def coarse_levels(bank: FilterBank, V, guide, *, levels: int, sigma_s: float = 1.0,
                  max_angle: float = MAX_ANGLE) -> list[CoarseLevel]:
    """Aggregate a mesh's faces ``levels`` times.

    Parameters
    ----------
    bank : FilterBank
        The mesh's filter bank (its topology and face areas).
    V : array_like, shape (n, 3)
        Vertex positions (the aggregates' centroids).
    guide : array_like, shape (m, 3)
        Feature-preserving face normals: faces (and aggregates) join only where these agree
        within ``max_angle``.
    levels : int
        How many levels (>= 1).
    sigma_s : float
        Spatial sigma of each level's filter, relative to its mean adjacent-centroid distance.
    max_angle : float
        The largest guide-normal angle (degrees) across which two nodes join.

    Returns
    -------
    list of CoarseLevel
        Level 1 (aggregates of faces) to ``levels``.

    Raises
    ------
    MeshValidationError
        If ``guide`` is not an (m, 3) finite array, ``V`` does not match the bank's mesh, or
        ``levels``, ``sigma_s`` or ``max_angle`` are out of range.
    """
    ctx = bank.context
    levels = check_int(levels, "levels", minimum=1)
    sigma_s = check_positive(sigma_s, "sigma_s")
    if isinstance(max_angle, (bool, np.bool_)) or not isinstance(max_angle, numbers.Real) or not 0 < max_angle <= 180:
        raise MeshValidationError(f"max_angle must be in (0, 180] degrees, got {max_angle!r}")
    g = normalize_rows(check_face_vectors(guide, ctx.n_faces, name="guide"))[0]
    V = ctx.check_vertices(V)
    cos_min = -2.0 if max_angle >= 180 else math.cos(math.radians(max_angle))
    areas = np.maximum(bank.areas, 1e-300)
    centroids = V[ctx.F].mean(axis=1)
    pairs = ctx.edge_adjacent_pairs
    of_face = np.arange(ctx.n_faces)
    out = []
    n = ctx.n_faces
    for _ in range(levels):
        of = _aggregate(pairs, g, n, cos_min)
        k = int(of.max()) + 1 if n else 0
        a = np.bincount(of, weights=areas, minlength=k)
        centroids = _sums(of, k, centroids, areas) / a[:, None]
        g = normalize_rows(_sums(of, k, g, areas))[0]
        areas = a
        of_face = of[of_face]
        p = of[pairs]
        p = p[p[:, 0] != p[:, 1]]
        p.sort(axis=1)
        key = np.unique(p[:, 0] * np.int64(k) + p[:, 1])  # the distinct adjacent pairs, in row order
        p = np.stack([key // k, key % k], axis=1)
        pairs, n = p, k
        d2 = np.einsum("ij,ij->i", centroids[p[:, 0]] - centroids[p[:, 1]], centroids[p[:, 0]] - centroids[p[:, 1]])
        h2 = np.mean(np.sqrt(d2)) ** 2 if d2.size else 1.0
        w = np.exp(d2 * (-0.5 / (sigma_s**2 * max(h2, 1e-300))))
        rows = np.r_[p[:, 0], p[:, 1], np.arange(k)]
        cols = np.r_[p[:, 1], p[:, 0], np.arange(k)]
        # areas relative to their mean (float32 keeps them), each aggregate's own weight above zero: no
        # pass can leave a normal without weight (a zero-area aggregate keeps its own)
        rel = a / max(a.mean(), 1e-300)
        W = sp.csr_matrix((np.r_[w * rel[p[:, 1]], w * rel[p[:, 0]], np.maximum(rel, 1e-12)], (rows, cols)),
                          shape=(k, k))
        out.append(CoarseLevel(of_face=of_face.copy(), areas=a, weights=W))
    return out


def _level_chain(W: sp.csr_matrix, X: np.ndarray, sigma_r: float, checkpoints) -> list[np.ndarray]:
    """Bilateral (or, for ``sigma_r = inf``, Gaussian) passes over one level's graph, read off at ``checkpoints``.

    float32, as the fine filters: the compiled kernels where numba is there, else numpy, which
    agree to float32 rounding.
    """
    indptr, indices = W.indptr.astype(np.int32), W.indices.astype(np.int32)
    ws = W.data.astype(np.float32)
    X = np.ascontiguousarray(X, dtype=np.float32)
    coef = neg_half_inv_sq(sigma_r)  # clamped as the fine filters' (-0.0 for inf: no range term)
    jit = _jit.kernels()
    threads = filter_threads()
    if jit is None:
        rows = np.repeat(np.arange(W.shape[0]), np.diff(indptr))
        M = sp.csr_matrix((ws.copy(), indices, indptr), shape=W.shape)
    out, done = [], 0
    for target in checkpoints:
        for _ in range(target - done):
            Y = np.empty_like(X)
            # the kernels normalise (a row without weight, an isolated aggregate of degenerate faces, gives zero)
            if jit is not None and coef:
                X = jit.range_pass(indptr, indices, ws, X, X, coef, Y, threads=threads)
            elif jit is not None:
                X = jit.spatial_pass(indptr, indices, ws, X, Y, threads=threads)
            else:
                if coef:
                    d = X[rows] - X[indices]
                    M.data = np.exp(np.einsum("ij,ij->i", d, d) * coef) * ws
                X = normalize32(np.asarray(M @ X, dtype=np.float32))  # zero rows stay zero, as the kernels give
        done = target
        out.append(X)
    return out


def _spread(bank: FilterBank, delta: np.ndarray, N: np.ndarray, sigma_r: float, sigma_s: float) -> np.ndarray:
    """Per face, the mean of ``delta`` over its one-ring: the bank's spatial weights times a range term on ``N``."""
    ws = bank.spatial(sigma_s)
    coef = neg_half_inv_sq(sigma_r)  # clamped as the fine filters' (-0.0 for inf: no range term)
    delta = np.ascontiguousarray(delta, dtype=np.float32)
    N = np.ascontiguousarray(N, dtype=np.float32)
    out = np.empty_like(delta)
    jit = _jit.kernels()
    if jit is not None:
        return jit.range_mean(bank.indptr, bank.indices, ws, delta, N, coef, out, threads=filter_threads())
    m = bank.context.n_faces
    w = ws.copy()
    if coef:
        rows, cols = bank.rows, bank.indices
        for a in range(0, w.size, _CHUNK):  # by entry chunks: two (nnz, 3) gathers are 0.3 GB at 1M faces
            d = N[rows[a : a + _CHUNK]] - N[cols[a : a + _CHUNK]]
            w[a : a + _CHUNK] *= np.exp(np.einsum("ij,ij->i", d, d) * coef)
    Wf = sp.csr_matrix((w, bank.indices, bank.indptr), shape=(m, m))
    total = np.asarray(Wf.sum(axis=1), dtype=np.float32).ravel()
    np.divide(np.asarray(Wf @ delta, dtype=np.float32), total[:, None], out=out, where=total[:, None] > 0)
    out[~(total > 0)] = 0.0
    return out


def coarse_filter(bank: FilterBank, N, level: CoarseLevel, *, sigma_r: float, passes: int,
                  sigma_s: float = 1.0) -> np.ndarray:
    """Fine face normals corrected by what ``passes`` filter passes on a coarse level change.

    ``N`` (a fine member, already filtered on the faces) is restricted to the level's
    aggregates, filtered there, and the change (filtered minus restricted) is carried back to
    the faces: spread over each face's one-ring (the bank's spatial weights, times a range term
    on ``N`` itself, so that no correction crosses a sharp edge) and added to ``N``. A face keeps
    what the fine filter saw within its aggregate (curvature, detail) and loses the error that
    is correlated over many aggregates.

    Parameters
    ----------
    bank : FilterBank
        The mesh's filter bank (the fine one-ring and its spatial weights).
    N : array_like, shape (m, 3)
        The fine normals to correct.
    level : CoarseLevel
        From :func:`coarse_levels` on the same mesh.
    sigma_r : float
        Range sigma of the level's filter and of the spreading; ``math.inf`` for none.
    passes : int
        Filter passes on the level (>= 0).
    sigma_s : float
        The spreading's spatial sigma, relative to the fine mesh scale.

    Returns
    -------
    numpy.ndarray, shape (m, 3), float64
        Unit normals; a face whose result vanishes keeps ``N``.

    Raises
    ------
    MeshValidationError
        If ``N`` is not an (m, 3) finite array, ``level`` is not a level of this mesh, or ``sigma_r``
        or ``passes`` are out of range.
    """
    passes = check_int(passes, "passes", minimum=0)
    return coarse_chain(bank, N, level, sigma_r=sigma_r, checkpoints=(passes,), sigma_s=sigma_s)[0]


def coarse_chain(bank: FilterBank, N, level: CoarseLevel, *, sigma_r: float, checkpoints,
                 sigma_s: float = 1.0) -> list[np.ndarray]:
    """:func:`coarse_filter` at several pass counts, for the price of the largest.

    Parameters
    ----------
    bank, N, level, sigma_r, sigma_s
        As :func:`coarse_filter`.
    checkpoints : tuple, list or range of int
        Increasing pass counts (>= 0) at which the level's filter is read off.

    Returns
    -------
    list of numpy.ndarray, shape (m, 3), float64
        One corrected set of unit normals per checkpoint, each what :func:`coarse_filter` gives.

    Raises
    ------
    MeshValidationError
        If ``N`` is not an (m, 3) finite array, ``level`` is not a level of this mesh,
        ``sigma_r`` is not positive or ``checkpoints`` are not increasing integers >= 0.
    """
    m = bank.context.n_faces
    N = normalize_rows(check_face_vectors(N, m, name="N"))[0]
    cps = list(checkpoints) if isinstance(checkpoints, (tuple, list, range)) else None
    if not cps or any(isinstance(c, bool) or not isinstance(c, (int, np.integer)) or c < 0 for c in cps) \
            or cps != sorted(set(cps)):
        raise MeshValidationError(f"checkpoints must be increasing integers >= 0, got {checkpoints!r}")
    if isinstance(sigma_r, (bool, np.bool_)) or not isinstance(sigma_r, numbers.Real) or not sigma_r > 0:
        raise MeshValidationError(f"sigma_r must be > 0 (math.inf for no range term), got {sigma_r!r}")
    sigma_r = float(sigma_r)
    if not (isinstance(level, CoarseLevel) and level.of_face.shape == (m,) and level.n_aggregates > 0
            and int(level.of_face.max(initial=0)) < level.n_aggregates
            and level.weights.shape == (level.n_aggregates,) * 2):
        raise MeshValidationError(f"level must be a CoarseLevel of this mesh ({m} faces), from coarse_levels")
    # float32, as the level's filter: with no pass the change is exactly zero
    R = normalize_rows(_sums(level.of_face, level.n_aggregates, N, np.maximum(bank.areas, 1e-300)))[0].astype(np.float32)
    out = []
    for X in _level_chain(level.weights, R, sigma_r, [int(c) for c in cps]):
        Z, ok = normalize_rows(N + _spread(bank, (X - R)[level.of_face], N, sigma_r, sigma_s))
        Z[~ok] = N[~ok]
        out.append(Z)
    return out
