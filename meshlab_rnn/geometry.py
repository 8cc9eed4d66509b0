"""Geometric core: per-face and per-vertex quantities and cached mesh topology.

All functions work on ``V (n, 3) float64`` and ``F (m, 3) int64`` arrays,
never modify their inputs, and are vectorised (no Python loop over faces).

Degenerate-face policy: a face whose area is (numerically) zero gets a zero
normal and ``valid = False``; it never produces NaN. Such faces have zero
weight in every area-weighted sum of this package.
"""

from __future__ import annotations

import weakref
from functools import cached_property

import numpy as np
import scipy.sparse as sp

from .validation import MeshValidationError, check_faces, check_int, check_mesh, check_positive, check_vertices

__all__ = [
    "MeshContext",
    "face_normals",
    "unit_face_normals",
    "raw_face_normals",
    "triangle_areas",
    "area_weighted_vertex_normals",
    "face_areas",
    "face_centroids",
    "face_subset",
    "vertex_normals",
    "mean_edge_length",
    "mean_centroid_distance",
    "normalize_rows",
]

# Relative tolerance under which a face counts as degenerate: |cross| <= tol * (longest edge)^2.
_DEGENERATE_RTOL = 1e-12


def normalize_rows(X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Normalise the rows of ``X`` to unit length, keeping zero rows at zero.

    Parameters
    ----------
    X : numpy.ndarray, shape (k, d)

    Returns
    -------
    unit : numpy.ndarray, shape (k, d)
        A new array; rows of (near) zero length stay exactly zero, never NaN.
    valid : numpy.ndarray of bool, shape (k,)
        True where the row could be normalised.
    """
    norm = np.linalg.norm(X, axis=1)
    valid = norm > 1e-300
    out = np.zeros_like(X, dtype=np.float64)
    np.divide(X, norm[:, None], out=out, where=valid[:, None])
    return out, valid


def raw_face_normals(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Un-normalised face normals ``(v1 - v0) x (v2 - v0)`` of trusted arrays, shape (m, 3).

    Their length is twice the triangle's area. ``V`` (n, 3) float64 and ``F`` (m, 3) int64 are
    taken as they are (a :class:`MeshContext`'s ``F``, a vertex array it trusts): no checks;
    :func:`face_normals` is the checked entry.
    """
    v0, v1, v2 = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    return np.cross(v1 - v0, v2 - v0)


def unit_face_normals(V: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit face normals of trusted arrays and the mask of non-degenerate faces: ``(N (m, 3), valid (m,))``.

    A face whose cross product is below ``1e-12`` of its longest squared edge is degenerate: a zero
    row and ``valid`` False. No checks (see :func:`raw_face_normals`); :func:`face_normals` is the
    checked entry.
    """
    v0, v1, v2 = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    a, b = v1 - v0, v2 - v0
    cross = np.cross(a, b)
    # The longest squared edge, from (m, 3) arrays (no (m, 3, 3) stack): the same values.
    longest2 = np.maximum(np.maximum(np.einsum("ij,ij->i", a, a), np.einsum("ij,ij->i", b, b)),
                          np.einsum("ij,ij->i", v2 - v1, v2 - v1))
    cross_norm = np.linalg.norm(cross, axis=1)
    valid = cross_norm > _DEGENERATE_RTOL * np.maximum(longest2, 1e-300)
    N = np.zeros_like(cross)
    np.divide(cross, cross_norm[:, None], out=N, where=valid[:, None])
    return N, valid


def face_normals(V, F, *, return_valid: bool = False):
    """Unit face normals (right-hand rule on the vertex order).

    Parameters
    ----------
    V : array_like, shape (n, 3)
    F : array_like, shape (m, 3)
    return_valid : bool
        Also return the mask of non-degenerate faces.

    Returns
    -------
    N : numpy.ndarray, shape (m, 3), float64
        Unit normals; a degenerate face has a zero row.
    valid : numpy.ndarray of bool, shape (m,)
        Only when ``return_valid`` is True.

    Raises
    ------
    MeshValidationError
        If ``V`` or ``F`` is invalid (see :func:`meshlab_rnn.validation.check_mesh`).
    """
    V, F = check_mesh(V, F)
    N, valid = unit_face_normals(V, F)
    return (N, valid) if return_valid else N


def face_areas(V, F) -> np.ndarray:
    """Triangle areas.

    Parameters
    ----------
    V : array_like, shape (n, 3)
    F : array_like, shape (m, 3)

    Returns
    -------
    numpy.ndarray, shape (m,), float64

    Raises
    ------
    MeshValidationError
        If ``V`` or ``F`` is invalid.
    """
    V, F = check_mesh(V, F)
    return triangle_areas(V, F)


def triangle_areas(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Triangle areas of trusted arrays, shape (m,); no checks (:func:`face_areas` is the checked entry)."""
    return 0.5 * np.linalg.norm(raw_face_normals(V, F), axis=1)


def face_subset(F: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The faces ``faces`` (m,) bool of a trusted ``F`` (m, 3) as their own mesh: ``(F_sub (k, 3), vertices (u,))``.

    ``vertices`` are the used vertex indices in ascending order, and ``F_sub`` indexes them: the
    sub-mesh's vertices are ``V[vertices]``.
    """
    F_sub = F[faces]
    vertices = np.unique(F_sub)
    remap = np.full(int(F.max()) + 1 if F.size else 0, -1, dtype=np.int64)
    remap[vertices] = np.arange(vertices.size)
    return remap[F_sub], vertices


def face_centroids(V, F) -> np.ndarray:
    """Triangle centroids.

    Parameters
    ----------
    V : array_like, shape (n, 3)
    F : array_like, shape (m, 3)

    Returns
    -------
    numpy.ndarray, shape (m, 3), float64

    Raises
    ------
    MeshValidationError
        If ``V`` or ``F`` is invalid.
    """
    V, F = check_mesh(V, F)
    return V[F].mean(axis=1)


def area_weighted_vertex_normals(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Area-weighted unit vertex normals of trusted arrays, shape (n, 3); no checks (:func:`vertex_normals` checks).

    A vertex with no face (or whose faces cancel out) gets a zero row.
    """
    # The raw cross product has length 2*area, so summing it is area weighting.
    cross = raw_face_normals(V, F)
    acc = np.zeros((V.shape[0], 3))
    for k in range(3):
        for d in range(3):
            acc[:, d] += np.bincount(F[:, k], weights=cross[:, d], minlength=V.shape[0])
    return normalize_rows(acc)[0]


def vertex_normals(V, F) -> np.ndarray:
    """Area-weighted unit vertex normals.

    Parameters
    ----------
    V : array_like, shape (n, 3)
    F : array_like, shape (m, 3)

    Returns
    -------
    numpy.ndarray, shape (n, 3), float64
        Unit length; an isolated vertex (or one whose faces cancel out) gets a zero row.

    Raises
    ------
    MeshValidationError
        If ``V`` or ``F`` is invalid.
    """
    V, F = check_mesh(V, F)
    return area_weighted_vertex_normals(V, F)


def _argsort_keys(a: np.ndarray) -> np.ndarray:
    """Stable argsort of non-negative int64 keys.

    When key and position fit together in 63 bits, they are packed into one
    int64 and sorted as values: numpy's value sort is vectorised and ~8x faster
    than its argsort on large meshes. Otherwise a plain stable argsort.
    """
    if a.size == 0:
        return np.zeros(0, dtype=np.intp)
    shift = max(int(a.size - 1).bit_length(), 1)
    if int(a.max()).bit_length() + shift <= 63 and int(a.min()) >= 0:
        packed = (a.astype(np.int64) << shift) | np.arange(a.size, dtype=np.int64)
        packed.sort()
        return (packed & ((1 << shift) - 1)).astype(np.intp)
    return np.argsort(a, kind="stable")


def _first_of_runs(s: np.ndarray) -> np.ndarray:
    """True where a sorted 1-d array starts a run of equal values."""
    first = np.empty(s.size, dtype=bool)
    first[:1] = True
    np.not_equal(s[1:], s[:-1], out=first[1:])
    return first


def _sort_groups(a: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(order, unique values, group of each sorted entry)`` of non-negative int64 keys, by one sort."""
    order = _argsort_keys(a)
    s = a[order]
    first = _first_of_runs(s)
    return order, s[first], np.cumsum(first) - 1


def _sorted_unique(a: np.ndarray, *, return_inverse: bool = False):
    """``np.unique`` of a 1-d integer array by one sort (numpy's hash-based unique is slower on large meshes)."""
    if not return_inverse:
        s = np.sort(a)
        return s[_first_of_runs(s)]
    order, uniq, group = _sort_groups(a)
    inverse = np.empty(a.size, dtype=np.intp)
    inverse[order] = group
    return uniq, inverse


def _unique_edges(F: np.ndarray) -> np.ndarray:
    e = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    e.sort(axis=1)
    if e.size == 0:
        return e.reshape(0, 2)
    # One int64 key per edge: np.unique over rows (axis=0) is several times slower; same lexicographic order.
    n = np.int64(e.max()) + 1
    key = _sorted_unique(e[:, 0] * n + e[:, 1])
    return np.stack(np.divmod(key, n), axis=1)


def mean_edge_length(V, F) -> float:
    """Mean length of the mesh's unique edges.

    Parameters
    ----------
    V : array_like, shape (n, 3)
    F : array_like, shape (m, 3)

    Returns
    -------
    float

    Raises
    ------
    MeshValidationError
        If ``V`` or ``F`` is invalid.
    """
    V, F = check_mesh(V, F)
    E = _unique_edges(F)
    return float(np.linalg.norm(V[E[:, 0]] - V[E[:, 1]], axis=1).mean())


def mean_centroid_distance(V, F, *, context: "MeshContext | None" = None) -> float:
    """Mean distance between the centroids of edge-adjacent faces.

    This is the usual mesh scale for the spatial sigma of normal filters.

    Parameters
    ----------
    V : array_like, shape (n, 3)
    F : array_like, shape (m, 3)
    context : MeshContext, optional
        Cached topology of ``F``.

    Returns
    -------
    float
        Falls back to :func:`mean_edge_length` for a mesh without adjacent faces.

    Raises
    ------
    MeshValidationError
        If ``V`` or ``F`` is invalid.
    """
    ctx = MeshContext.ensure(V, F, context)
    V = ctx.check_vertices(V)
    pairs = ctx.edge_adjacent_pairs
    if len(pairs) == 0:
        return mean_edge_length(V, ctx.F)
    C = V[ctx.F].mean(axis=1)
    return float(np.linalg.norm(C[pairs[:, 0]] - C[pairs[:, 1]], axis=1).mean())


class MeshContext:
    """Topology of one triangle mesh, computed once and cached.

    Filters, descriptors, the cascade and the vertex update all take an
    optional ``context=``; passing one context lets many filter iterations and
    cascade stages reuse the same adjacency and neighbourhoods. A context
    depends only on the connectivity, so it stays valid while vertices move.

    Parameters
    ----------
    F : array_like, shape (m, 3)
        Triangle indices.
    n_vertices : int
        Number of vertices.

    Raises
    ------
    MeshValidationError
        If ``F`` is invalid for ``n_vertices`` vertices.
    """

    def __init__(self, F, n_vertices: int):
        n_vertices = check_int(n_vertices, "n_vertices", minimum=1)
        # A private read-only copy: the caller's array is never aliased or modified.
        self.F = np.array(check_faces(F, n_vertices), dtype=np.int64, copy=True)
        self.F.setflags(write=False)
        self.n_vertices = n_vertices
        self.n_faces = self.F.shape[0]
        self._rings: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self._rings32: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self._ring_pairs: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray] | None] = {}
        #: Derived data cached by the modules that use it: operators of the topology,
        #: and the normal filters' last filter bank (checked against its vertices).
        self.cache: dict = {}
        # Vertex arrays validated once by :meth:`trust` (read-only views), by identity.
        self._trusted: weakref.WeakValueDictionary = weakref.WeakValueDictionary()

    @classmethod
    def from_mesh(cls, V, F) -> "MeshContext":
        """Build the context of the mesh ``(V, F)``."""
        V, F = check_mesh(V, F)
        return cls(F, V.shape[0])

    @classmethod
    def entry(cls, V, F, context: "MeshContext | None" = None) -> tuple["MeshContext", np.ndarray]:
        """A public entry's one validation of ``V`` and ``F``: ``(context, trusted V)``.

        The same checks, in the same order, as :meth:`ensure` followed by :meth:`trust`,
        each array validated once: the returned context and read-only ``V`` are handed
        down the pipeline, whose functions accept them as they are.

        Raises
        ------
        MeshValidationError
            As :meth:`ensure`.
        """
        if context is None:
            V = check_vertices(V)
            ctx = cls(F, V.shape[0])  # validates F against V's vertex count, as check_mesh would
        else:
            ctx = cls._for_faces(F, context)
            V = ctx.check_vertices(V)  # as is when trusted
        return ctx, ctx._trusted_view(V)

    @classmethod
    def ensure(cls, V, F, context: "MeshContext | None") -> "MeshContext":
        """Return ``context`` after checking it matches ``(V, F)``, or build a new one."""
        if context is None:
            return cls.from_mesh(V, F)
        context = cls._for_faces(F, context)
        context.check_vertices(V)
        return context

    @staticmethod
    def _for_faces(F, context) -> "MeshContext":
        # ``context`` after checking that it is one and was built for the faces F
        if not isinstance(context, MeshContext):
            raise MeshValidationError(f"context must be a MeshContext, got {type(context).__name__}")
        if F is context.F:  # the context's own (read-only, validated) faces: nothing to compare
            return context
        Fa = np.asarray(F)
        if Fa.shape != context.F.shape or not np.array_equal(Fa, context.F):
            raise MeshValidationError(
                f"context was built for faces of shape {context.F.shape}, which differ from F of shape {Fa.shape}"
            )
        return context

    def check_vertices(self, V, *, name: str = "V") -> np.ndarray:
        """Validate ``V`` against this context's vertex count and return it as float64.

        An array returned by :meth:`trust` passes as is: the pipeline validates its
        vertices once, at its entry, however many stages read them.
        """
        if type(V) is np.ndarray and self._trusted.get(id(V)) is V:
            return V
        V = check_vertices(V, name=name)
        if V.shape[0] != self.n_vertices:
            raise MeshValidationError(
                f"{name} has {V.shape[0]} vertices but the mesh context expects {self.n_vertices}"
            )
        return V

    def trust(self, V, *, name: str = "V") -> np.ndarray:
        """Validate ``V`` (n, 3) once; return a read-only float64 view that this context's checks accept as is.

        Raises
        ------
        MeshValidationError
            As :meth:`check_vertices`.
        """
        return self._trusted_view(self.check_vertices(V, name=name))

    def _trusted_view(self, V: np.ndarray) -> np.ndarray:
        # V already validated: itself if trusted, else a read-only view that this context trusts
        if self._trusted.get(id(V)) is V:
            return V
        view = V.view()
        view.setflags(write=False)  # read-only: code that trusts it cannot change it either
        self._trusted[id(view)] = view
        return view

    # --- cached topology -------------------------------------------------

    @cached_property
    def face_vertex(self) -> sp.csr_matrix:
        """Incidence matrix, shape (m, n): 1 where face i uses vertex j."""
        rows = np.repeat(np.arange(self.n_faces), 3)
        return sp.csr_matrix(
            (np.ones(rows.size), (rows, self.F.ravel())), shape=(self.n_faces, self.n_vertices)
        )

    @cached_property
    def vertex_face_count(self) -> np.ndarray:
        """Number of faces incident to each vertex, shape (n,)."""
        return np.bincount(self.F.ravel(), minlength=self.n_vertices)

    @cached_property
    def vertex_blocks(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, sp.csr_matrix]:
        """Block pattern of vertex-by-vertex systems over the faces (for example the vertex update's).

        Returns
        -------
        indptr : numpy.ndarray, shape (n + 1,)
        indices : numpy.ndarray, shape (b,)
            CSR/BSR layout of the vertex pairs that share a face, each vertex with itself included.
        diag : numpy.ndarray, shape (n,)
            Slot of each vertex's diagonal entry.
        assembly : scipy.sparse.csr_matrix, shape (b, m)
            Adds per-face values into the slots with the pattern of an edge Laplacian:
            ``assembly @ w`` puts ``2 w_k`` into the diagonal slot of each corner of
            face ``k`` and ``-w_k`` into the slot of each ordered pair of its corners.
        """
        n = np.int64(self.n_vertices)
        p, q = np.divmod(np.arange(9), 3)
        key = (self.F[:, p] * n + self.F[:, q]).ravel()
        # Every vertex gets a diagonal slot, also one without faces (kept by a fidelity term).
        key_all = np.concatenate([key, np.arange(n) * (n + 1)])
        order, uniq, slot_sorted = _sort_groups(key_all)  # one sort gives the pattern and the assembly
        rows, cols = np.divmod(uniq, n)
        indptr = np.searchsorted(rows, np.arange(n + 1))
        diag = np.empty(self.n_vertices, dtype=np.intp)
        extra = order >= key.size
        diag[order[extra] - key.size] = slot_sorted[extra]
        corner = order[~extra]  # corner pairs in slot order
        face, pair = np.divmod(corner, 9)
        itype = np.int32 if max(corner.size, self.n_faces) < 2**31 else np.int64  # what scipy would pick
        a_indptr = np.zeros(uniq.size + 1, dtype=itype)
        np.cumsum(np.bincount(slot_sorted[~extra], minlength=uniq.size), out=a_indptr[1:])
        assembly = sp.csr_matrix((np.where(pair // 3 == pair % 3, 2.0, -1.0), face.astype(itype), a_indptr),
                                 shape=(uniq.size, self.n_faces))
        return indptr, cols, diag, assembly

    @cached_property
    def vertex_block_corners(self) -> sp.csr_matrix:
        """Per-corner-pair assembly into the slots of :attr:`vertex_blocks`, shape (b, 9 m).

        Column ``9 k + 3 p + q`` (face ``k``, corners ``p`` and ``q``, ``p == q``
        included) holds a 1 in the slot of the vertex pair ``(F[k, p], F[k, q])``,
        so ``vertex_block_corners @ c`` adds per-corner-pair values ``c`` (shape
        (9 m,)) where :attr:`vertex_blocks`' assembly adds one value per face.
        The edge-weighted vertex update builds its system with it.
        """
        indptr, cols, _, _ = self.vertex_blocks
        n = np.int64(self.n_vertices)
        p, q = np.divmod(np.arange(9), 3)
        key = (self.F[:, p] * n + self.F[:, q]).ravel()
        rows = np.repeat(np.arange(self.n_vertices, dtype=np.int64), np.diff(indptr))
        slot = np.searchsorted(rows * n + cols, key)  # the slots' keys are sorted (vertex-major CSR)
        return sp.csr_matrix((np.ones(key.size), (slot, np.arange(key.size))), shape=(cols.size, key.size))

    @cached_property
    def edges(self) -> np.ndarray:
        """Unique undirected edges, shape (e, 2), each row sorted."""
        return _unique_edges(self.F)

    @cached_property
    def edge_adjacent_pairs(self) -> np.ndarray:
        """Pairs of faces that share an edge, shape (p, 2), i < j."""
        e = np.concatenate([self.F[:, [0, 1]], self.F[:, [1, 2]], self.F[:, [2, 0]]])
        e.sort(axis=1)
        face = np.tile(np.arange(self.n_faces), 3)
        key = e[:, 0] * np.int64(self.n_vertices) + e[:, 1]
        order = np.argsort(key, kind="stable")
        k, f = key[order], face[order]
        same = k[1:] == k[:-1]
        pairs = np.stack([f[:-1][same], f[1:][same]], axis=1)
        # Non-manifold edges (3+ faces) need every pair of their faces, not just consecutive ones.
        starts = np.flatnonzero(np.r_[True, ~same])
        sizes = np.diff(np.r_[starts, k.size])
        extra = [
            (f[s + a], f[s + b])
            for s, n in zip(starts[sizes > 2], sizes[sizes > 2])
            for a in range(n)
            for b in range(a + 2, n)
        ]
        pairs.sort(axis=1)
        if extra:
            pairs = np.concatenate([pairs, np.sort(np.array(extra, dtype=np.int64), axis=1)])
            key = np.unique(pairs[:, 0] * np.int64(self.n_faces) + pairs[:, 1])
            pairs = np.stack([key // self.n_faces, key % self.n_faces], axis=1)
        # A face with a repeated index lists one edge twice: it is not adjacent to itself.
        return pairs[pairs[:, 0] != pairs[:, 1]]

    def face_ring(self, k: int = 1) -> tuple[np.ndarray, np.ndarray]:
        """Faces within ``k`` vertex rings of each face, itself included.

        Ring 1 is every face that shares at least one vertex with the face;
        ring k+1 adds the faces that share a vertex with ring k.

        Parameters
        ----------
        k : int
            Ring radius, >= 1.

        Returns
        -------
        indptr : numpy.ndarray, shape (m + 1,), int64
        indices : numpy.ndarray, shape (nnz,), int64
            CSR layout: the neighbours of face i are ``indices[indptr[i]:indptr[i+1]]``.

        Raises
        ------
        MeshValidationError
            If ``k`` is not an integer >= 1.
        """
        k = check_int(k, "k", minimum=1)
        if k not in self._rings:
            indptr, indices = self._rings32.get(k) or self._ring_csr(k)
            self._rings[k] = (indptr.astype(np.int64), indices.astype(np.int64))
        return self._rings[k]

    def _ring_csr(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        # The k-ring's CSR arrays as scipy builds them (int32 while they fit).
        A = self.face_vertex
        ring1 = (A @ A.T).tocsr()
        R = ring1
        for _ in range(k - 1):
            R = (R @ ring1).tocsr()
        R.sum_duplicates()
        R.sort_indices()
        return R.indptr, R.indices

    def face_ring32(self, k: int = 1) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`face_ring` with int32 arrays (int64 only where the entries overflow int32), cached apart.

        What the filters and scipy's CSR matrices read: a filter bank that takes
        these does not keep an int64 copy of the ring beside its int32 one (0.13 GB
        at 1M faces). The same neighbours in the same order as :meth:`face_ring`.

        Raises
        ------
        MeshValidationError
            If ``k`` is not an integer >= 1.
        """
        k = check_int(k, "k", minimum=1)
        if k not in self._rings32:
            indptr, indices = self._rings[k] if k in self._rings else self._ring_csr(k)
            small = indices.size < np.iinfo(np.int32).max and self.n_faces < np.iinfo(np.int32).max
            dtype = np.int32 if small else np.int64
            self._rings32[k] = (indptr.astype(dtype, copy=False), indices.astype(dtype, copy=False))
        return self._rings32[k]

    def ring_pairs(self, k: int = 1) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """The unordered pairs of :meth:`face_ring`, for weights that are symmetric in (i, j).

        Parameters
        ----------
        k : int
            Ring radius, >= 1.

        Returns
        -------
        i, j : numpy.ndarray, shape (p,), intp
            The pairs ``i < j`` of the ring, in CSR order (sorted by ``i``, then ``j``).
        pos : numpy.ndarray, shape (nnz,), intp
            For every CSR entry of :meth:`face_ring`, the index of its pair in
            ``i, j``, or ``p`` for a diagonal entry: a symmetric per-pair value
            ``h`` (with one extra last slot for the diagonal) spreads to the
            CSR entries as ``h[pos]``.
        None
            If the neighbourhood is not symmetric (it always is for vertex rings).

        Raises
        ------
        MeshValidationError
            If ``k`` is not an integer >= 1.
        """
        k = check_int(k, "k", minimum=1)
        if k not in self._ring_pairs:
            indptr, indices = self.face_ring(k)
            rows = self.rows_of(indptr)
            upper, lower = rows < indices, rows > indices
            n_half = int(upper.sum())
            result = None
            if int(lower.sum()) == n_half:
                pos = np.full(indices.size, n_half, dtype=np.intp)
                pos[upper] = np.arange(n_half)
                low = np.flatnonzero(lower)
                # Lower entries (i, j) sorted by (j, i) line up with the upper entries (j, i) in CSR order.
                pos[low[np.lexsort((rows[low], indices[low]))]] = np.arange(n_half)
                i_half, j_half = rows[upper].astype(np.intp), indices[upper].astype(np.intp)
                if np.array_equal(i_half[pos[low]], indices[low]) and np.array_equal(j_half[pos[low]], rows[low]):
                    result = (i_half, j_half, pos)
            self._ring_pairs[k] = result
        return self._ring_pairs[k]

    def radius_neighbourhood(self, V, radius: float) -> tuple[np.ndarray, np.ndarray]:
        """Faces whose centroid lies within ``radius`` of each face's centroid (itself included).

        Parameters
        ----------
        V : array_like, shape (n, 3)
            Current vertex positions (geometric neighbourhoods depend on them,
            so they are not cached).
        radius : float
            Euclidean radius, > 0.

        Returns
        -------
        indptr, indices : numpy.ndarray
            CSR layout, as :meth:`face_ring`.

        Raises
        ------
        MeshValidationError
            If ``V`` does not match the context or ``radius`` is not positive.
        """
        V = self.check_vertices(V)
        radius = check_positive(radius, "radius")
        from scipy.spatial import cKDTree  # here: scipy.spatial costs every import ~0.3 s

        C = V[self.F].mean(axis=1)
        tree = cKDTree(C)
        pairs = tree.query_pairs(radius, output_type="ndarray")
        # Build the pattern from the pairs with explicit ones: a distance matrix would store
        # coincident centroids (distance 0) as zeros, which sparse arithmetic drops.
        diag = np.arange(self.n_faces)
        rows = np.concatenate([pairs[:, 0], pairs[:, 1], diag])
        cols = np.concatenate([pairs[:, 1], pairs[:, 0], diag])
        D = sp.csr_matrix((np.ones(rows.size), (rows, cols)), shape=(self.n_faces,) * 2)
        D.sum_duplicates()
        D.sort_indices()
        return D.indptr.astype(np.int64), D.indices.astype(np.int64)

    @staticmethod
    def rows_of(indptr: np.ndarray) -> np.ndarray:
        """Row index of every CSR entry, shape (nnz,)."""
        return np.repeat(np.arange(indptr.size - 1), np.diff(indptr))


def local_order(F, n_vertices: int) -> tuple[np.ndarray, np.ndarray]:
    """Vertex and face orders that keep neighbours close in memory.

    The filters gather every face's neighbours; in a mesh whose faces are
    scattered through the arrays (midpoint subdivision appends the new faces,
    some exporters shuffle them) each gather misses the cache. The vertices are
    ordered by reverse Cuthill-McKee on the edge graph (scipy), which keeps
    adjacent vertices close, and the faces by their first vertex in that order.

    Parameters
    ----------
    F : array_like, shape (m, 3)
        Validated triangle indices.
    n_vertices : int

    Returns
    -------
    vertex_order : numpy.ndarray, shape (n,), intp
        New vertex ``k`` is old vertex ``vertex_order[k]``.
    face_order : numpy.ndarray, shape (m,), intp
        New face ``k`` is old face ``face_order[k]``.
    """
    from scipy.sparse.csgraph import reverse_cuthill_mckee

    F = np.asarray(F)
    i = F.ravel()
    j = F[:, [1, 2, 0]].ravel()
    A = sp.csr_matrix((np.ones(i.size, np.int8), (i, j)), shape=(n_vertices, n_vertices))
    vertex_order = reverse_cuthill_mckee((A + A.T).tocsr(), symmetric_mode=True).astype(np.intp)
    rank = np.empty(n_vertices, np.intp)
    rank[vertex_order] = np.arange(n_vertices)
    face_order = np.argsort(rank[F].min(axis=1), kind="stable")
    return vertex_order, face_order
