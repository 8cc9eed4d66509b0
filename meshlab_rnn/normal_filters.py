"""Face-normal filters: the bilateral (paper Eq 3) and guided (Eq 4-5) normal filters.

Both are iterated joint bilateral filters over a face neighbourhood ``N_f``::

    n_i' = norm( sum_j A_j exp(-|c_i - c_j|^2 / 2 sigma_s^2) exp(-|s_i - s_j|^2 / 2 sigma_r^2) n_j )

where the range signal ``s`` is the normal itself (bilateral, Eq 3) or the
guidance normal ``g`` of Eq 5 (guided, Eq 4). Centroids and areas stay fixed
over the iterations; only the normals are refined.

``sigma_s`` is given relative to the mesh scale (the mean distance between
centroids of edge-adjacent faces), so results do not depend on the units of
the mesh. The same functions build the learned cascade's descriptors.

The guided filter here is the paper's (Eq 4-5: the guidance is a Gaussian-weighted
mean normal, :meth:`FilterBank.guided`); Zhang et al.'s guided mesh normal
filtering (GNF, patch-consistent guidance) is another method, in :mod:`meshlab_rnn.gnf`.

Package-internal kernel API (no underscore, not in ``__all__``; for the package's own
modules, not for users): :func:`filter_pool` (the shared filter threads),
:func:`filter_threads` / :func:`thread_share` (how many of them a call uses),
:func:`columnwise_product` (``W @ X`` column by column, to the bit), :func:`normalize32` (unit rows of
a float32 array, in place), :func:`neg_half_inv_sq` (a range or spatial sigma's float32 coefficient) and
:meth:`FilterBank.row_block` (a row block of a neighbourhood matrix, without a copy).
The descriptors' local frames, the coarse levels and the cascade's chunked prediction use them.
"""

from __future__ import annotations

import contextlib
import functools
import math
import os
import threading
from concurrent.futures import ThreadPoolExecutor
from functools import cached_property

import numpy as np
import scipy.sparse as sp

from . import _jit
from .geometry import MeshContext, unit_face_normals, mean_centroid_distance, normalize_rows
from .validation import MeshValidationError, check_face_vectors, check_int, check_positive

__all__ = ["bilateral_normals", "guided_normals", "FilterBank"]


#: Meshes with fewer neighbourhood entries than this are filtered in one thread (pool overhead).
_THREAD_MIN_NNZ = 400_000
#: The same for the compiled kernels, whose threads start much faster.
_JIT_THREAD_MIN_NNZ = 50_000
#: Meshes with fewer entries (about 22k faces) use the numpy path: there, loading numba and its
#: cached kernels (~0.4 s once per process) costs more than the kernels save in one denoise.
#: A threshold on the mesh alone keeps a mesh's result independent of what ran before it.
_JIT_MIN_NNZ = 300_000
#: Modes of a state in a fused pass (:meth:`FilterBank._multi_pass`; as ``meshlab_rnn._filter_kernels``).
_SPATIAL, _RANGE, _SKIP = 0, 1, 2
#: Where :meth:`FilterBank.for_mesh` keeps its bank in ``MeshContext.cache``.
_BANK_KEY = "filter_bank"
#: Where :meth:`FilterBank.pin` keeps the banks that stay until :meth:`FilterBank.release`.
_PINNED_KEY = "filter_banks_pinned"
_pool_lock = threading.Lock()
_pools: dict[int, ThreadPoolExecutor] = {}


#: Per-thread share of the filter threads (see :func:`thread_share`).
_share = threading.local()


def filter_threads() -> int:
    """Threads the filters split face blocks over: ``MESHLAB_RNN_THREADS``, else the usable cores (at most 4).

    numpy's gathers and ufuncs and scipy's sparse products release the GIL, so
    face blocks run in parallel. Batch workers set ``MESHLAB_RNN_THREADS=1``.
    Inside :func:`thread_share` the calling thread gets its share of them.
    """
    share = getattr(_share, "threads", None)
    if share is not None:
        return max(1, int(share() if callable(share) else share))
    return _configured_threads()


@contextlib.contextmanager
def thread_share(threads):
    """Let the filters of the calling thread use ``threads`` threads (for work that runs side by side).

    Two specialist cascades that run in two threads each get half of
    :func:`filter_threads`, so together they do not oversubscribe the cores.
    The results do not depend on it: every thread count computes the same values.

    Parameters
    ----------
    threads : int or callable
        The share, or a function giving it when asked (a share that grows when
        the other work is done).
    """
    old = getattr(_share, "threads", None)
    _share.threads = threads if callable(threads) else max(1, int(threads))
    try:
        yield
    finally:
        _share.threads = old


def _configured_threads() -> int:
    # MESHLAB_RNN_THREADS, else the usable cores (at most 4).
    env = os.environ.get("MESHLAB_RNN_THREADS", "").strip()
    if env.isdigit() and int(env) >= 1:
        return int(env)
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        cores = os.cpu_count() or 1
    return max(1, min(4, cores))


def filter_pool(n: int) -> ThreadPoolExecutor:
    """The package's shared pool of ``n`` filter threads (package-internal kernel API; see the module docstring)."""
    # One pool per size, kept: threads that filter side by side may ask for different sizes, and
    # replacing a pool that another thread is using would refuse that thread's work.
    with _pool_lock:
        if n not in _pools:
            _pools[n] = ThreadPoolExecutor(max_workers=n, thread_name_prefix="meshlab-rnn-filter")
        return _pools[n]


def neg_half_inv_sq(sigma: float) -> np.float32:
    """``-1 / (2 sigma^2)`` as float32, clamped so that tiny or huge sigmas neither overflow nor divide by 0.

    With the clamp, ``0 * coef`` stays 0 (weight 1 for identical values) and any
    representable nonzero squared difference still gets weight ~0 for tiny sigmas; ``sigma = inf``
    gives -0.0 (weight 1: no range term).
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
        self.indptr, self.indices = context.face_ring32(self.ring)  # int32: what the CSR matrices share
        F = context.F
        self.normals, self.valid = unit_face_normals(V, F)
        cross = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
        self.areas = 0.5 * np.linalg.norm(cross, axis=1)
        C = V[F].mean(axis=1)
        self.scale = (
            mean_centroid_distance(V, F, context=context) if scale is None else check_positive(scale, "scale")
        )
        # Squared centroid distance in units of the mesh scale, float32: the
        # filters are gather-bound, and single precision halves the traffic.
        jit = self._jit()
        if jit is not None:  # per entry, no pair table (its build costs more than the filters save)
            W = self._matrix
            self.dist2 = jit.centroid_dist2(W.indptr, W.indices, np.ascontiguousarray(C), self.scale**2,
                                            np.empty(self.indices.size, np.float32), threads=filter_threads())
        else:
            self.dist2 = (_sq_centroid_dist(C, self.indptr, self.indices, context.ring_pairs(self.ring))
                          / self.scale**2).astype(np.float32)
        self.area_j = np.take((self.areas / max(self.areas.mean(), 1e-300)).astype(np.float32), self.indices)
        self._spatial: dict[float, np.ndarray] = {}
        self._spatial_matrices: dict[float, sp.csr_matrix] = {}
        self._block_cache: dict = {}
        self._chains: dict[float, dict[int, np.ndarray]] = {}
        self._scratch_local = threading.local()
        #: Keep the range-filter chains that start from the mesh's own normals (:meth:`chain`), for
        #: cascades that read the same ones (the specialists' first stages); off: they are not stored.
        self.keep_chains = False
        self._range_chains: dict[tuple, list[np.ndarray]] = {}
        self._memo_lock = threading.Lock()

    def _jit(self):
        # The compiled kernels for meshes where they pay (decided by the mesh alone), else None.
        return _jit.kernels() if self.indices.size >= _JIT_MIN_NNZ else None

    @classmethod
    def for_mesh(cls, V, context: MeshContext, *, ring: int = 1, scale: float | None = None) -> "FilterBank":
        """The bank of this geometry: the context's cached one if it was built for the same ``V``.

        The router, the noise estimate and a cascade's first stage all filter the
        input mesh; sharing one bank builds its weights once and lets them share
        the Gaussian chain (:meth:`gaussian`). One bank per context is kept.

        Parameters
        ----------
        V, context, ring, scale
            As for :class:`FilterBank`.

        Returns
        -------
        FilterBank

        Raises
        ------
        MeshValidationError
            As :class:`FilterBank`.
        """
        V = context.check_vertices(V)
        for hit in (*context.cache.get(_PINNED_KEY, ()), context.cache.get(_BANK_KEY)):
            if hit is None:
                continue
            V_old, default_scale, bank = hit
            # A bank built for an explicit scale serves only that scale; the default one also
            # serves callers that name its (default) scale.
            same_scale = default_scale if scale is None else scale == bank.scale
            if bank.ring == ring and same_scale and np.array_equal(V_old, V):
                return bank
        bank = cls(V, context, ring=ring, scale=scale)
        context.cache[_BANK_KEY] = (np.array(V, copy=True), scale is None, bank)
        return bank

    @classmethod
    def pin(cls, V, context: MeshContext, *, ring: int = 1, scale: float | None = None) -> "FilterBank":
        """:meth:`for_mesh`, and keep the bank until :meth:`release` even when other geometries' banks follow.

        The specialists of a mixture filter the input mesh in their first stages
        while, side by side, later stages filter other meshes: the pinned bank
        (and the chains it keeps) serves all of them.

        Raises
        ------
        MeshValidationError
            As :class:`FilterBank`.
        """
        bank = cls.for_mesh(V, context, ring=ring, scale=scale)
        pinned = context.cache.setdefault(_PINNED_KEY, [])
        if not any(b is bank for _, _, b in pinned):
            pinned.append((np.array(context.check_vertices(V), copy=True), scale is None, bank))
        return bank

    @staticmethod
    def release(context: MeshContext) -> None:
        """Drop the context's cached and pinned banks (their weights are the largest arrays of a filter run)."""
        context.cache.pop(_BANK_KEY, None)
        context.cache.pop(_PINNED_KEY, None)

    @staticmethod
    def release_pinned(context: MeshContext, V) -> None:
        """Drop the pinned banks, and the cached one only if it is the bank of ``V`` (n, 3).

        A later stage's bank, cached beside the input mesh's pinned ones, stays: the mixture frees
        the input's banks when its last reader is done, not at the end of the run.
        """
        context.cache.pop(_PINNED_KEY, None)
        hit = context.cache.get(_BANK_KEY)
        if hit is not None and np.array_equal(hit[0], V):
            context.cache.pop(_BANK_KEY, None)

    @cached_property
    def unit_normals(self) -> np.ndarray:
        """The mesh's face normals as the filters read them (renormalised), shape (m, 3)."""
        N = normalize_rows(self.normals)[0]
        N.setflags(write=False)
        return N

    def gaussian(self, steps: int, *, sigma_s: float = 1.0) -> np.ndarray:
        """:attr:`unit_normals` after ``steps`` passes of the Gaussian filter, memoised.

        The passes run in float32 and are read off in float64 at every power of
        two, exactly as a descriptor with checkpoints 1, 2, 4, 8, ... reads its
        ``sigma_r = inf`` member; so the descriptor, the router and the noise
        estimate of one mesh share one chain.

        Returns
        -------
        numpy.ndarray, shape (m, 3), float64

        Raises
        ------
        MeshValidationError
            If ``steps`` is negative or ``sigma_s`` not positive.
        """
        steps = check_int(steps, "steps")
        sigma_s = check_positive(sigma_s, "sigma_s")
        chain = self._chains.setdefault(sigma_s, {0: self.unit_normals})
        if steps not in chain:
            base = 1 << (steps.bit_length() - 1)  # the largest power of two <= steps
            start = base // 2 if base == steps else base
            chain[steps] = self.smooth_steps(self.gaussian(start, sigma_s=sigma_s), sigma_s=sigma_s,
                                             iterations=steps - start)
            chain[steps].setflags(write=False)  # shared by every reader
        return chain[steps]

    @cached_property
    def rows(self) -> np.ndarray:
        """Row (face) index of every neighbourhood entry, shape (nnz,)."""
        return MeshContext.rows_of(self.indptr)

    def spatial(self, sigma_s: float) -> np.ndarray:
        """Per-entry weight ``A_j exp(-|c_i-c_j|^2 / 2 sigma_s^2)``, sigma_s relative to the scale."""
        sigma_s = check_positive(sigma_s, "sigma_s")
        if sigma_s not in self._spatial:
            self._spatial[sigma_s] = self.area_j * np.exp(self.dist2 * neg_half_inv_sq(sigma_s))
        return self._spatial[sigma_s]

    @cached_property
    def _matrix(self) -> sp.csr_matrix:
        # The neighbourhood as a CSR matrix; its (int32) index arrays are shared by every matrix of the bank.
        # Its data is never read (each matrix of the bank has its own): a read-only zero-stride 1, not
        # an array of nnz ones (55 MB at 1M faces).
        return sp.csr_matrix(
            (np.broadcast_to(np.float32(1.0), (self.indices.size,)), self.indices, self.indptr),
            shape=(self.context.n_faces,) * 2,
        )

    def _scratch(self) -> sp.csr_matrix:
        """This thread's CSR matrix of the neighbourhood, whose data the range passes overwrite.

        One per thread, so that threads can filter with one bank side by side;
        reusing it saves building (and validating) a new matrix per pass.
        """
        mats = self._scratch_local.__dict__
        if "W" not in mats:
            W = self._matrix
            mats["W"] = sp.csr_matrix((np.empty(self.indices.size, np.float32), W.indices, W.indptr), shape=W.shape)
        return mats["W"]

    def spatial_matrix(self, sigma_s: float) -> sp.csr_matrix:
        """The neighbourhood's spatial Gaussian weights for ``sigma_s`` as an (m, m) CSR matrix, cached per ``sigma_s``."""
        if sigma_s not in self._spatial_matrices:
            W = self._matrix  # shares its index arrays
            self._spatial_matrices[sigma_s] = sp.csr_matrix((self.spatial(sigma_s), W.indices, W.indptr), shape=W.shape)
        return self._spatial_matrices[sigma_s]

    def pair_blocks(self, n: int, *, pairs: bool = False) -> list[tuple[int, int, int, int, int, int]]:
        """``n`` row blocks of about equal entry counts: (row0, row1, entry0, entry1, pair0, pair1).

        The pair bounds only with ``pairs`` (else 0): they need the ring's pair
        table, which only the numpy range weights read (0.5 GB at 1M faces).
        """
        m, nnz = self.context.n_faces, self.indices.size
        cuts = np.searchsorted(self.indptr, np.linspace(0, nnz, n + 1)[1:-1])
        r = np.unique(np.r_[0, cuts, m])
        sym = self.context.ring_pairs(self.ring) if pairs else None
        h = np.searchsorted(sym[0], r) if sym is not None else np.zeros_like(r)
        return [(int(r[b]), int(r[b + 1]), int(self.indptr[r[b]]), int(self.indptr[r[b + 1]]), int(h[b]), int(h[b + 1]))
                for b in range(r.size - 1)]

    def row_block(self, W: sp.csr_matrix, block) -> sp.csr_matrix:
        """Rows ``row0:row1`` of ``W`` as a CSR matrix whose data is a view of ``W.data`` (no copy).

        ``block`` is ``(row0, row1, entry0, entry1, ...)``, as :meth:`pair_blocks` makes them.
        Package-internal kernel API (the local frames of :mod:`meshlab_rnn.descriptors` use it).
        """
        r0, r1, e0, e1 = block[:4]
        key = ("indptr", r0, r1)
        if key not in self._block_cache:
            self._block_cache[key] = (self.indptr[r0 : r1 + 1] - e0).astype(W.indptr.dtype)
        B = sp.csr_matrix((r1 - r0, W.shape[1]), dtype=W.dtype)
        B.data, B.indices, B.indptr = W.data[e0:e1], W.indices[e0:e1], self._block_cache[key]
        return B

    def _filter32(self, X: np.ndarray, sigma_s: float, S: np.ndarray | None = None, sigma_r: float = 0.0, *,
                  coef=None) -> np.ndarray:
        """One filter pass in float32 (the filters are memory-bound), normalised.

        Spatial weights only, or times the range weights on the signal ``S``. On
        large meshes the faces are split into row blocks filtered by threads; each
        entry and row is computed exactly as in one thread. ``coef``, when given,
        is the range coefficient ``-1 / (2 sigma_r^2)`` itself (``sigma_r`` is not read).
        """
        if S is not None:
            coef = neg_half_inv_sq(sigma_r) if coef is None else np.float32(coef)
        jit = self._jit()
        if jit is not None:
            return self._filter_jit(jit, X, sigma_s, S, coef)
        n = filter_threads() if self.indices.size >= _THREAD_MIN_NNZ else 1
        W = self.spatial_matrix(sigma_s) if S is None else self._scratch()
        if n == 1:
            if S is not None:
                self._weights(self.spatial(sigma_s), S, 0.0, out=W.data, coef=coef)
            return normalize32(columnwise_product(W, X))
        blocks = self.pair_blocks(n, pairs=S is not None)
        pool = filter_pool(n)
        if S is not None:
            ws = self.spatial(sigma_s)
            r = self._pair_weights(S, coef, blocks, pool)
            if r is None:
                list(pool.map(lambda b: np.multiply(ws[b[2]:b[3]], self._range_weights(S, None, b, coef=coef),
                                                    out=W.data[b[2]:b[3]]), blocks))
            else:
                pos = self.context.ring_pairs(self.ring)[2]

                def spread(b):
                    out = W.data[b[2] : b[3]]
                    np.take(r, pos[b[2] : b[3]], out=out)
                    np.multiply(out, ws[b[2] : b[3]], out=out)

                list(pool.map(spread, blocks))
        parts = list(pool.map(lambda b: normalize32(columnwise_product(self.row_block(W, b), X)), blocks))
        return np.concatenate(parts)

    def _filter_jit(self, jit, X, sigma_s, S, coef) -> np.ndarray:
        # The compiled pass: one read of every entry, weights never stored (see meshlab_rnn._jit).
        W = self._matrix  # its int32 index arrays
        X = np.ascontiguousarray(X, dtype=np.float32)
        out = np.empty((self.context.n_faces, 3), np.float32)
        threads = filter_threads() if self.indices.size >= _JIT_THREAD_MIN_NNZ else 1
        if S is None:
            return jit.spatial_pass(W.indptr, W.indices, self.spatial(sigma_s), X, out, threads=threads)
        S = np.ascontiguousarray(S, dtype=np.float32)
        return jit.range_pass(W.indptr, W.indices, self.spatial(sigma_s), X, S, np.float32(coef), out,
                              threads=threads)

    def _pair_weights(self, S: np.ndarray, coef, blocks, pool) -> np.ndarray | None:
        """Range weight once per unordered pair (last slot: the diagonal's 1), by blocks; None if not symmetric.

        ``coef`` is ``-1 / (2 sigma_r^2)`` (float32).
        """
        sym = self.context.ring_pairs(self.ring)
        if sym is None:
            return None
        i_half, j_half, _ = sym
        flat = _padded(S)
        r = np.empty(i_half.size + 1, np.float32)
        r[-1] = 1.0  # the diagonal: identical values
        c = np.float32(coef)

        def pairs(b):
            h0, h1 = b[4], b[5]
            di = np.take(flat, i_half[h0:h1]).view(np.float32).reshape(-1, 4)
            dj = np.take(flat, j_half[h0:h1]).view(np.float32).reshape(-1, 4)
            out = r[h0:h1]
            _sq_dist(di, dj, out=out)
            np.multiply(out, c, out=out)
            np.exp(out, out=out)

        if pool is None:
            pairs((0, 0, 0, 0, 0, i_half.size))
        else:
            list(pool.map(pairs, blocks))
        return r

    def _weights(self, ws: np.ndarray, S: np.ndarray, sigma_r: float, *, out: np.ndarray, coef=None) -> np.ndarray:
        """Per-entry weight ``ws * exp(-|s_i - s_j|^2 / 2 sigma_r^2)`` into ``out`` (nnz,) float32.

        ``coef``, when given, is ``-1 / (2 sigma_r^2)`` itself (then ``sigma_r`` is not read).
        """
        coef = neg_half_inv_sq(sigma_r) if coef is None else np.float32(coef)
        sym = self.context.ring_pairs(self.ring)
        if sym is None:
            return np.multiply(ws, self._range_weights(S, None, coef=coef), out=out)
        r = self._pair_weights(S, coef, None, None)
        np.take(r, sym[2], out=out)
        return np.multiply(out, ws, out=out)

    def _range_weights(self, S: np.ndarray, sigma_r: float | None, block=None, *, coef=None) -> np.ndarray:
        # exp(-|s_i - s_j|^2 / 2 sigma_r^2) for every neighbourhood entry (general pattern).
        flat = _padded(S)
        e0, e1 = (0, self.indices.size) if block is None else block[2:4]
        di = np.take(flat, self.rows[e0:e1]).view(np.float32).reshape(-1, 4)
        dj = np.take(flat, self.indices[e0:e1]).view(np.float32).reshape(-1, 4)
        d2 = _sq_dist(di, dj, out=np.empty(di.shape[0], np.float32))
        np.multiply(d2, neg_half_inv_sq(sigma_r) if coef is None else coef, out=d2)
        return np.exp(d2, out=d2)

    def smooth(self, N: np.ndarray, sigma_s: float) -> np.ndarray:
        """One pass of Eq 5: spatially weighted mean normal (the guidance), shape (m, 3)."""
        return self.smooth_steps(N, sigma_s=sigma_s, iterations=1)

    def smooth_steps(self, N: np.ndarray, *, sigma_s: float, iterations: int) -> np.ndarray:
        """``iterations`` passes of :meth:`smooth` (the Gaussian filter, ``sigma_r = inf``)."""
        sigma_s = check_positive(sigma_s, "sigma_s")
        X = np.asarray(N, dtype=np.float32)
        for _ in range(iterations):
            X = self._filter32(X, sigma_s)
        return normalize_rows(X.astype(np.float64))[0]

    def bilateral(self, N: np.ndarray, *, sigma_s: float, sigma_r: float, iterations: int) -> np.ndarray:
        """Iterate Eq 3 starting from normals ``N`` (m, 3); returns new unit normals.

        ``iterations=0`` returns a float64 copy of ``N`` (never the caller's array).
        """
        sigma_s = check_positive(sigma_s, "sigma_s")
        if iterations == 0:
            return np.array(N, dtype=np.float64, copy=True)
        X = np.asarray(N, dtype=np.float32)
        for _ in range(iterations):
            X = self._filter32(X, sigma_s, X, sigma_r)
        return normalize_rows(X.astype(np.float64))[0]

    def chain(self, kind: str, checkpoints, *, sigma_s: float, sigma_r: float) -> list[np.ndarray]:
        """:attr:`unit_normals` filtered by ``kind`` and read off after each checkpoint's total pass count.

        Exactly what a descriptor computes from the mesh's own normals: every
        checkpoint continues from the previous one's result (its float64 read-off,
        which the passes read in float32, and kept in float32). With
        :attr:`keep_chains` the chains are kept, so that several cascades reading
        the same mesh (the specialists' first stages) compute each one once.
        :meth:`chains` computes several range sigmas in one sweep.

        Parameters
        ----------
        kind : {"bilateral", "guided"}
        checkpoints : sequence of int
            Increasing positive pass counts.
        sigma_s, sigma_r : float

        Returns
        -------
        list of numpy.ndarray, each (m, 3) read-only
            One array per checkpoint, float32 (the float64 read-off rounded) but the
            last, float64 (see :meth:`chains`).

        Raises
        ------
        MeshValidationError
            On an unknown ``kind`` or invalid sigmas or checkpoints.
        """
        return self.chains(kind, checkpoints, sigma_s=sigma_s, sigma_rs=(sigma_r,))[0]

    def chains(self, kind: str, checkpoints, *, sigma_s: float, sigma_rs, normals=None,
               exact=()) -> list[list[np.ndarray]]:
        """The chains of several range sigmas, computed together: each pass reads a neighbourhood once for all.

        For every ``sigma_r`` of ``sigma_rs`` the same arrays as ``len(checkpoints)``
        runs of :meth:`bilateral` or :meth:`guided`, each continuing from the previous
        checkpoint (the same float32 passes in the same order: the same bits).
        ``math.inf`` is the Gaussian filter (:meth:`smooth_steps`): one spatial pass
        per iteration, for either kind. The states of all sigmas are kept side by
        side, (m, K, 3) float32, so that one sweep over the neighbourhood entries,
        their weights and a neighbour's K states serves every sigma (the compiled
        kernel :func:`meshlab_rnn._filter_kernels.multi_pass`; the numpy path shares
        the pair gathers of the range weights and runs the states in threads).

        Parameters
        ----------
        kind : {"bilateral", "guided"}
        checkpoints : sequence of int
            Increasing positive pass counts.
        sigma_s : float
        sigma_rs : sequence of float
            Range sigmas (``math.inf``: the Gaussian filter).
        normals : array_like, shape (m, 3), optional
            The start; default :attr:`unit_normals`, whose finite-sigma chains
            :attr:`keep_chains` keeps (as :meth:`chain`).
        exact : iterable of (sigma_r, checkpoint)
            Read-offs wanted in float64 (a local frame's axes and moments read them:
            rounding them would move the frames). From :attr:`unit_normals`, the last
            checkpoint of every finite sigma is always among them.

        Returns
        -------
        list of list of numpy.ndarray
            Per sigma, one (m, 3) read-only array per checkpoint: the float64 read-off
            rounded to float32 (exactly what the next pass continues from and what a
            descriptor stores; half the memory of float64 chains), or the float64
            read-off itself for the members named in ``exact``.

        Raises
        ------
        MeshValidationError
            On an unknown ``kind`` or invalid sigmas or checkpoints.
        """
        if kind not in ("bilateral", "guided"):
            raise MeshValidationError(f"kind must be 'bilateral' or 'guided', got {kind!r}")
        sigma_s = float(check_positive(sigma_s, "sigma_s"))
        sigma_rs = [math.inf if _is_inf(sr) else float(check_positive(sr, "sigma_r")) for sr in sigma_rs]
        cps = tuple(int(c) for c in checkpoints)
        if not cps or any(c <= p for c, p in zip(cps, (0,) + cps)):
            raise MeshValidationError(f"checkpoints must be increasing positive counts, got {cps}")
        own = normals is None
        exact = {(math.inf if _is_inf(sr) else float(sr), int(cp)) for sr, cp in exact}
        if own:  # a kept chain keeps its last read-off in float64 too: the default local frame's z axis
            exact |= {(sr, cps[-1]) for sr in sigma_rs if not math.isinf(sr)}
        keys = [(kind, sigma_s, sr, cps) for sr in sigma_rs]

        def usable(hit, sr):  # a kept chain serves a request whose float64 members it has
            return hit is not None and all(hit[cps.index(cp)].dtype == np.float64 for s, cp in exact if s == sr and cp in cps)

        out: list = [self._range_chains.get(key) if own and not math.isinf(key[2]) else None for key in keys]
        out = [hit if usable(hit, sr) else None for hit, sr in zip(out, sigma_rs)]
        todo = [i for i, hit in enumerate(out) if hit is None]
        if todo:
            N0 = self.unit_normals if own else check_face_vectors(normals, self.context.n_faces, name="normals")
            fresh = self._fused_chains(kind, cps, sigma_s, [sigma_rs[i] for i in todo], N0, exact)
            for i, chain in zip(todo, fresh):
                out[i] = chain
                if own and self.keep_chains and not math.isinf(sigma_rs[i]):
                    with self._memo_lock:
                        kept = self._range_chains.get(keys[i])
                        if not usable(kept, sigma_rs[i]):
                            self._range_chains[keys[i]] = chain
                        out[i] = self._range_chains[keys[i]]
        return out

    def _fused_chains(self, kind, cps, sigma_s, sigma_rs, N0, exact) -> list[list[np.ndarray]]:
        # Every state starts from float32(N0) and continues, after each checkpoint's float64 read-off,
        # from float32 of it: what bilateral / guided / smooth_steps do one sigma at a time. The
        # read-offs are kept in float32, those named in ``exact`` (sigma_r, checkpoint) in float64.
        def keep(N, sr, cp):
            Y = N if (sr, cp) in exact else N.astype(np.float32)
            Y.setflags(write=False)  # may be shared by every reader
            return Y

        if self._jit() is None:
            # numpy: sigma by sigma. Sharing the range weights' pair gathers between sigmas was measured
            # slower (numpy's take is specialised for one signal's 16-byte rows), and so were the
            # sigmas in threads (small arrays, the GIL); see docs/performance.md.
            out = []
            for sr in sigma_rs:
                step = (functools.partial(self.smooth_steps) if math.isinf(sr)
                        else functools.partial(self.bilateral if kind == "bilateral" else self.guided, sigma_r=sr))
                chain, N, done = [], N0, 0
                for cp in cps:
                    N = step(N, sigma_s=sigma_s, iterations=cp - done)
                    chain.append(keep(N, sr, cp))
                    done = cp
                out.append(chain)
            return out
        m, K = self.context.n_faces, len(sigma_rs)
        modes = np.array([_SPATIAL if math.isinf(sr) else _RANGE for sr in sigma_rs], np.int8)
        coefs = np.array([0.0 if math.isinf(sr) else neg_half_inv_sq(sr) for sr in sigma_rs], np.float32)
        X = np.empty((m, K, 3), np.float32)
        X[:] = np.asarray(N0, dtype=np.float32)[:, None, :]
        out: list[list[np.ndarray]] = [[] for _ in range(K)]
        done = 0
        for cp in cps:
            for _ in range(cp - done):
                X = self._multi_step(kind, X, sigma_s, modes, coefs)
            done = cp
            for k, sr in enumerate(sigma_rs):
                N = normalize_rows(X[:, k].astype(np.float64))[0]
                X[:, k] = N
                out[k].append(keep(N, sr, cp))
        return out

    def _multi_step(self, kind, X, sigma_s, modes, coefs) -> np.ndarray:
        """One iteration of every state: a bilateral pass, or the guidance's spatial pass and the guided pass."""
        if kind == "bilateral":
            return self._multi_pass(X, sigma_s, X, modes, coefs)
        G = self._multi_pass(X, sigma_s, X, np.zeros_like(modes), coefs)  # the guidance of every state (Eq 5)
        if not (modes == _RANGE).any():
            return G
        out = self._multi_pass(X, sigma_s, G, np.where(modes == _RANGE, _RANGE, _SKIP).astype(np.int8), coefs)
        gauss = modes == _SPATIAL
        out[:, gauss] = G[:, gauss]  # a Gaussian state's iteration is the spatial pass alone
        return out

    def _multi_pass(self, X, sigma_s, S, modes, coefs) -> np.ndarray:
        """One compiled float32 pass of K states (m, K, 3): ``modes[k]`` spatial, range (signal ``S[:, k]``) or skip.

        State ``k`` gets exactly :meth:`_filter32`'s result for it (the same bits).
        """
        jit = self._jit()
        threads = filter_threads() if self.indices.size >= _JIT_THREAD_MIN_NNZ else 1
        W = self._matrix
        return jit.multi_pass(W.indptr, W.indices, self.spatial(sigma_s), X, S, coefs, modes, np.empty_like(X),
                              threads=threads)

    def drop_chains(self) -> None:
        """Forget the kept chains and stop keeping new ones (they are the largest arrays a bank holds)."""
        with self._memo_lock:
            self.keep_chains = False
            self._range_chains = {}

    def prefetch_chains(self, requests, *, threads: int | None = None) -> None:
        """Compute and keep the chains of :meth:`chain` for ``requests``, one chain per thread.

        A chain is sequential, but different chains are independent: two threads
        compute two of them side by side (each with one filter thread). Sets
        :attr:`keep_chains`.

        Parameters
        ----------
        requests : iterable of (kind, checkpoints, sigma_s, sigma_r)
        threads : int, optional
            Default :func:`filter_threads`.

        Raises
        ------
        MeshValidationError
            As :meth:`chain`.
        """
        self.keep_chains = True
        todo = list(dict.fromkeys((k, tuple(c), float(s), float(r)) for k, c, s, r in requests))
        groups: dict[tuple, list[float]] = {}
        for k, c, s, r in todo:  # one fused sweep per (kind, checkpoints, sigma_s): all its sigmas at once
            groups.setdefault((k, c, s), []).append(r)
        n = max(1, min(filter_threads() if threads is None else int(threads), len(groups)))

        def one(group):
            (kind, cps, sigma_s), sigma_rs = group
            with thread_share(1 if n > 1 else filter_threads()):
                self.chains(kind, cps, sigma_s=sigma_s, sigma_rs=sigma_rs)

        if n == 1:
            for group in groups.items():
                one(group)
            return
        with ThreadPoolExecutor(max_workers=n, thread_name_prefix="meshlab-rnn-chain") as pool:
            list(pool.map(one, groups.items()))

    def guided(self, N: np.ndarray, *, sigma_s: float, sigma_r: float, iterations: int) -> np.ndarray:
        """Iterate Eq 4 with the guidance of Eq 5 recomputed from the current normals.

        ``iterations=0`` returns a float64 copy of ``N`` (never the caller's array).
        """
        sigma_s = check_positive(sigma_s, "sigma_s")
        if iterations == 0:
            return np.array(N, dtype=np.float64, copy=True)
        X = np.asarray(N, dtype=np.float32)
        for _ in range(iterations):
            G = self._filter32(X, sigma_s)
            X = self._filter32(X, sigma_s, G, sigma_r)
        return normalize_rows(X.astype(np.float64))[0]


def _sq_centroid_dist(C: np.ndarray, indptr: np.ndarray, indices: np.ndarray, pairs) -> np.ndarray:
    """``|c_i - c_j|^2`` (float64) for every CSR entry; once per unordered pair when ``pairs`` is given."""
    if pairs is None:
        rows = MeshContext.rows_of(indptr)
        i, j = rows, indices
    else:
        i, j, pos = pairs
    d2 = np.zeros(i.size + (pairs is not None))
    for k in range(3):  # per coordinate: (nnz,) temporaries instead of (nnz, 3)
        c = C[:, k]
        dk = np.take(c, i)
        dk -= np.take(c, j)
        dk *= dk
        d2[: i.size] += dk
    return d2 if pairs is None else np.take(d2, pos)  # the diagonal's slot stays 0


def _padded(S: np.ndarray) -> np.ndarray:
    """Rows of S (k, 3) as 16-byte items: 3 float32 padded to 4, viewed as complex128.

    Gathering those is several times faster than fancy-indexing an (k, 3) array.
    """
    S4 = np.zeros((S.shape[0], 4), np.float32)
    S4[:, :3] = S
    return S4.view(np.complex128).ravel()


def _is_inf(x) -> bool:
    return isinstance(x, (int, float, np.floating)) and not isinstance(x, bool) and math.isinf(x) and x > 0


def _sq_dist(di: np.ndarray, dj: np.ndarray, *, out: np.ndarray) -> np.ndarray:
    """Row-wise squared distance of two (k, 4) float32 arrays (4th column zero); ``di`` is overwritten."""
    np.subtract(di, dj, out=di)
    np.multiply(di, di, out=di)
    # Column adds: a reduction over a length-4 axis (sum, matmul, einsum) is several times slower.
    np.add(di[:, 0], di[:, 1], out=out)
    np.add(out, di[:, 2], out=out)
    return out


def columnwise_product(W: sp.csr_matrix, X: np.ndarray) -> np.ndarray:
    """``W @ X`` for an (m, k) ``X``, column by column.

    scipy's one-vector product is about 1.5x faster than its several-vector one,
    and it adds the same terms in the same order: the result is the same to the bit.
    ``X`` given as the transpose of a row-major (k, m) array is read without a copy.
    """
    Xt = np.ascontiguousarray(X.T)
    out = np.empty((W.shape[0], X.shape[1]), np.result_type(W.dtype, X.dtype))
    for k in range(X.shape[1]):
        out[:, k] = W @ Xt[k]
    return out


def normalize32(X: np.ndarray) -> np.ndarray:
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
