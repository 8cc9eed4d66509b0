"""numba kernels of one normal-filter pass; imported only through :mod:`meshlab_rnn._jit`.

Each kernel computes, per face ``i`` of a CSR neighbourhood, the float32 sum
``sum_j w_ij x_j`` in entry order and normalises it, exactly the expression
and order of the numpy path in :mod:`meshlab_rnn.normal_filters`.
"""

import numpy as np
from numba import njit, prange

# numba's threading layer is left to the process (NUMBA_THREADING_LAYER, or numba's own choice):
# meshlab_rnn._jit serialises the calls when numba picked the one layer that is not thread-safe.

_OPTS = dict(parallel=True, cache=True, nogil=True, fastmath=False, error_model="numpy")


@njit(inline="always", cache=True, nogil=True)
def _store(out, i, a0, a1, a2):  # pragma: no cover - compiled
    n2 = (a0 * a0 + a1 * a1) + a2 * a2
    if n2 > 0:
        inv = np.float32(1.0) / np.sqrt(n2)
        out[i, 0] = a0 * inv
        out[i, 1] = a1 * inv
        out[i, 2] = a2 * inv
    else:  # no weight at all (an isolated degenerate face): zero, as the numpy path
        out[i, 0] = 0.0
        out[i, 1] = 0.0
        out[i, 2] = 0.0


@njit(inline="always", cache=True, nogil=True)
def _range_weight(s0, s1, s2, S, j, coef, wse):  # pragma: no cover - compiled
    """``wse exp(coef |s - S_j|^2)``, in the numpy path's order (float32)."""
    d0 = s0 - S[j, 0]
    d1 = s1 - S[j, 1]
    d2 = s2 - S[j, 2]
    return np.exp(((d0 * d0 + d1 * d1) + d2 * d2) * coef) * wse


@njit(**_OPTS)
def range_pass(indptr, indices, ws, X, S, coef, out):  # pragma: no cover - compiled
    """``out_i = norm(sum_j ws_ij exp(coef |S_i - S_j|^2) X_j)``; float32 arrays, ``coef`` float32."""
    for i in prange(indptr.size - 1):
        s0, s1, s2 = S[i, 0], S[i, 1], S[i, 2]
        a0 = a1 = a2 = np.float32(0.0)
        for e in range(indptr[i], indptr[i + 1]):
            j = indices[e]
            w = _range_weight(s0, s1, s2, S, j, coef, ws[e])
            a0 += w * X[j, 0]
            a1 += w * X[j, 1]
            a2 += w * X[j, 2]
        _store(out, i, a0, a1, a2)


@njit(**_OPTS)
def spatial_pass(indptr, indices, ws, X, out):  # pragma: no cover - compiled
    """``out_i = norm(sum_j ws_ij X_j)``; float32 arrays."""
    for i in prange(indptr.size - 1):
        a0 = a1 = a2 = np.float32(0.0)
        for e in range(indptr[i], indptr[i + 1]):
            j = indices[e]
            w = ws[e]
            a0 += w * X[j, 0]
            a1 += w * X[j, 1]
            a2 += w * X[j, 2]
        _store(out, i, a0, a1, a2)


#: ``modes`` of :func:`multi_pass`: spatial weights only, times the range weights, or left alone.
SPATIAL, RANGE, SKIP = 0, 1, 2


@njit(**_OPTS)
def multi_pass(indptr, indices, ws, X, S, coefs, modes, out):  # pragma: no cover - compiled
    """:func:`spatial_pass` or :func:`range_pass` of K states side by side, one read of each neighbourhood.

    ``X``, ``S`` and ``out`` are (m, K, 3) float32: state ``k`` is ``X[:, k]`` with
    the range signal ``S[:, k]`` and coefficient ``coefs[k]``; ``modes[k]`` is
    ``SPATIAL``, ``RANGE`` or ``SKIP`` (``out[:, k]`` left as garbage-free zeros
    is not promised: the caller overwrites it). Each neighbourhood entry, its
    weight and the K states of the neighbour (contiguous) are read once for all
    states; every state's sum is the single-state kernel's expression in the
    same order, so the results are the same bits.
    """
    K = X.shape[1]
    for i in prange(indptr.size - 1):
        # The partial sums live in out[i] (one cache line or two), entry by entry for every state:
        # float32 adds in memory round as in registers, so each state's sum is the single-state one.
        for k in range(K):
            out[i, k, 0] = 0.0
            out[i, k, 1] = 0.0
            out[i, k, 2] = 0.0
        for e in range(indptr[i], indptr[i + 1]):
            j = indices[e]
            wse = ws[e]
            for k in range(K):
                mode = modes[k]
                if mode == 2:
                    continue
                if mode == 0:
                    w = wse
                else:
                    d0 = S[i, k, 0] - S[j, k, 0]
                    d1 = S[i, k, 1] - S[j, k, 1]
                    d2 = S[i, k, 2] - S[j, k, 2]
                    w = np.exp(((d0 * d0 + d1 * d1) + d2 * d2) * coefs[k]) * wse
                out[i, k, 0] += w * X[j, k, 0]
                out[i, k, 1] += w * X[j, k, 1]
                out[i, k, 2] += w * X[j, k, 2]
        for k in range(K):
            if modes[k] == 2:
                continue
            a0 = out[i, k, 0]
            a1 = out[i, k, 1]
            a2 = out[i, k, 2]
            n2 = (a0 * a0 + a1 * a1) + a2 * a2
            if n2 > 0:
                inv = np.float32(1.0) / np.sqrt(n2)
                out[i, k, 0] = a0 * inv
                out[i, k, 1] = a1 * inv
                out[i, k, 2] = a2 * inv
            else:  # no weight at all: zero, as the single-state kernels
                out[i, k, 0] = 0.0
                out[i, k, 1] = 0.0
                out[i, k, 2] = 0.0


@njit(**_OPTS)
def centroid_dist2(indptr, indices, C, scale2, out):  # pragma: no cover - compiled
    """``out_e = float32(|C_i - C_j|^2 / scale2)`` for every CSR entry ``e = (i, j)``; ``C`` float64.

    The same float64 sum, coordinate by coordinate, as the numpy path's per-pair distances.
    """
    for i in prange(indptr.size - 1):
        for e in range(indptr[i], indptr[i + 1]):
            j = indices[e]
            d = 0.0
            for k in range(3):
                t = C[i, k] - C[j, k]
                d += t * t
            out[e] = d / scale2



@njit(**_OPTS)
def range_mean(indptr, indices, ws, X, S, coef, out):  # pragma: no cover - compiled
    """``out_i = sum_j w_ij X_j / sum_j w_ij``, ``w_ij = ws_ij exp(coef |S_i - S_j|^2)`` (0 without weight).

    A weighted mean, not a normalised sum: the coarse levels' corrections are spread with it.
    float32 arrays, ``coef`` float32 (0: the spatial weights alone).
    """
    for i in prange(indptr.size - 1):
        s0, s1, s2 = S[i, 0], S[i, 1], S[i, 2]
        a0 = a1 = a2 = t = np.float32(0.0)
        for e in range(indptr[i], indptr[i + 1]):
            j = indices[e]
            w = _range_weight(s0, s1, s2, S, j, coef, ws[e])
            t += w
            a0 += w * X[j, 0]
            a1 += w * X[j, 1]
            a2 += w * X[j, 2]
        if t > 0:
            out[i, 0] = a0 / t
            out[i, 1] = a1 / t
            out[i, 2] = a2 / t
        else:
            out[i, 0] = 0.0
            out[i, 1] = 0.0
            out[i, 2] = 0.0
