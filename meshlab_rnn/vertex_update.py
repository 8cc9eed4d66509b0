"""Vertex update: move vertices to match target face normals (paper Eq 13, Sun et al. 2007).

Eq 13 reads, for vertex ``i`` with incident faces ``F_i``::

    v_i <- v_i + 1 / (3 |F_i|) * sum_{k in F_i} sum_{(i,j) in edges of f_k} n_k (n_k . (v_j - v_i))

For the two edges of face ``k`` at vertex ``i``, ``v_j1 + v_j2 - 2 v_i = 3 (c_k - v_i)``
with ``c_k`` the centroid, so the update is the mean over incident faces of
``n_k (n_k . (c_k - v_i))``: each vertex moves towards the planes through the
face centroids with the target normals. That is what is computed here, with
``bincount`` instead of a loop over faces.

Eq 13 is gradient descent on the energy ``sum_k sum_{(i,j) in f_k} (n_k . (v_i - v_j))^2``
with a fixed step, stopped early; it regularises by stopping, and it never
converges in a few dozen iterations (low-frequency error decays slowly).
:func:`solve_vertices` minimises the same energy plus a fidelity term
``fidelity * sum_i w_i |v_i - v0_i|^2`` (``w_i`` the vertex's number of incident
faces, so the weight is relative to the local stiffness and the result is
scale-invariant) as one sparse symmetric positive definite system, by
block-Jacobi preconditioned conjugate gradients started at the input. With ``robust`` it reweights
each face's term by how well the face can match its target normal (iteratively
reweighted least squares), so that a wrong target normal pulls less.
"""

from __future__ import annotations

import contextlib
import logging
import threading

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import LinearOperator, cg

from ._blas import single_thread_blas
from .geometry import MeshContext, face_normals
from .validation import MeshValidationError, check_face_vectors, check_int, check_mesh, check_positive, check_unit_interval

__all__ = ["update_vertices", "solve_vertices", "solve_reports", "edge_weights", "misfit_ratio", "sliver_share",
           "sliver_faces", "residual_detail",
           "cotangent_smooth", "VERTEX_UPDATES", "FALLBACKS"]

log = logging.getLogger(__name__)

#: Vertex-update methods a model or filter can name.
VERTEX_UPDATES = ("eq13", "solve")

#: What :func:`solve_vertices` returns when its self-check predicts harm: the input, or (where it
#: passes its own check) the input smoothed by :func:`cotangent_smooth`, else the input.
FALLBACKS = ("input", "smooth")

_reports = threading.local()


@contextlib.contextmanager
def solve_reports():
    """Collect the report of every :func:`solve_vertices` call made in this thread inside the block.

    The filters and the batch use it to pass on what the solver said (converged
    or not, a fallback) without changing what the models return.

    Yields
    ------
    list of dict
        Filled as the solves run; each entry as ``solve_vertices(..., return_info=True)`` returns.
    """
    outer = getattr(_reports, "stack", None)
    _reports.stack = collected = []
    try:
        yield collected
    finally:
        _reports.stack = outer
        if outer is not None:
            outer.extend(collected)


def _report(info: dict) -> None:
    stack = getattr(_reports, "stack", None)
    if stack is not None:
        stack.append(info)


def update_vertices(V, F, normals, *, iterations: int = 10, context: MeshContext | None = None) -> np.ndarray:
    """Iterate Eq 13 to fit the mesh to the given face normals.

    Parameters
    ----------
    V : array_like, shape (n, 3)
        Starting vertex positions.
    F : array_like, shape (m, 3)
        Triangle indices.
    normals : array_like, shape (m, 3)
        Target unit face normals (rows of zeros leave their face without effect).
    iterations : int
        Number of iterations; 0 returns a copy of ``V``.
    context : MeshContext, optional
        Cached topology of ``F``.

    Returns
    -------
    numpy.ndarray, shape (n, 3), float64
        New vertex positions; ``V`` is not modified. Vertices without faces stay put.

    Raises
    ------
    MeshValidationError
        On invalid arrays or a negative ``iterations``.
    """
    ctx = MeshContext.ensure(V, F, context)
    X = np.array(ctx.check_vertices(V), dtype=np.float64, copy=True)
    Nt = check_face_vectors(normals, ctx.n_faces, name="normals")
    iterations = check_int(iterations, "iterations")
    if iterations == 0:
        return X
    # With fixed normals, sum_k n_k (n_k . (c_k - v_i)) = b_i - M_i v_i, where
    # M_i = sum_k n_k n_k^T is fixed and b_i = sum_k n_k (n_k . c_k) is one
    # sparse product per iteration (k runs over the faces of vertex i).
    A = ctx.face_vertex.T.tocsr()  # (n, m) vertex-face incidence
    count = np.maximum(ctx.vertex_face_count, 1).astype(np.float64)[:, None]
    outer = (Nt[:, :, None] * Nt[:, None, :]).reshape(-1, 9)
    M = np.asarray(A @ outer).reshape(-1, 3, 3)
    F = ctx.F
    for _ in range(iterations):
        C = (X[F[:, 0]] + X[F[:, 1]] + X[F[:, 2]]) / 3.0
        b = A @ (Nt * np.einsum("ij,ij->i", Nt, C)[:, None])
        X += (b - np.einsum("nij,nj->ni", M, X)) / count
    return X


def _assemble(ctx: MeshContext, Nt: np.ndarray, face_weight: np.ndarray, fid: np.ndarray):
    """The system of ``sum_k w_k sum_{(i,j) in f_k} (n_k . (v_i - v_j))^2 + sum_i fid_i |v_i|^2``.

    Returns the (3n, 3n) matrix in 3x3 vertex blocks (vertex-major, BSR) and
    its diagonal blocks (n, 3, 3). Face ``k`` adds ``2 W_k`` to the diagonal
    block of each of its corners and ``-W_k`` to the block of each ordered
    corner pair, ``W_k = w_k n_k n_k^T``; the block pattern is cached topology.
    """
    indptr, indices, diag, assembly = ctx.vertex_blocks
    W = (Nt * np.sqrt(face_weight)[:, None]).astype(np.float64)
    a, b = np.triu_indices(3)
    # One sparse product for the 6 unique entries of the symmetric 3x3 blocks.
    six = np.asarray(assembly @ (W[:, a] * W[:, b]))
    data = np.empty((indices.size, 3, 3))
    data[:, a, b] = six
    data[:, b, a] = six
    d = np.arange(3)
    data[diag[:, None], d, d] += fid[:, None]
    H = sp.bsr_matrix((data, indices, indptr), shape=(3 * ctx.n_vertices,) * 2)
    return H, data[diag]


#: The shortest edge length :func:`edge_weights` weighs as itself, relative to the median edge: a
#: shorter (positive) edge weighs as one this long, so that no term outweighs a median one by more
#: than ``MIN_EDGE_RATIO^(-2 power)`` (1e6 at power 1). A mesh with no edge this short is unaffected.
MIN_EDGE_RATIO = 1e-3


def edge_weights(V, ctx: MeshContext, power: float) -> np.ndarray:
    """Per-corner-pair edge weights ``(|e| / l)^(-2 power)`` of the scale-free vertex update, shape (m, 3).

    Column ``p`` is the weight of face ``k``'s edge from corner ``p`` to corner
    ``p + 1`` (mod 3), ``|e|`` its length in ``V`` and ``l`` the median positive
    edge length (which only sets the units). An edge shorter than
    :data:`MIN_EDGE_RATIO` ``* l`` weighs as one of that length, so one near-zero
    edge cannot swamp the system. A degenerate face (a zero-length edge, or three
    collinear corners: no normal in ``V``) has no shape to free from its scale and
    no direction to match: its three edges weigh 1, the unweighted energy's weight.

    Parameters
    ----------
    V : numpy.ndarray, shape (n, 3)
        The positions whose edge lengths count (the anchor mesh).
    ctx : MeshContext
    power : float or numpy.ndarray, shape (m,)
        0 weighs every edge 1 (today's energy); 1 makes every edge term scale-free;
        an array gives each face its own exponent.

    Returns
    -------
    numpy.ndarray, shape (m, 3), float64
        Each weight in ``[(max |e| / l)^(-2 power), MIN_EDGE_RATIO^(-2 power)]``, or 1.
    """
    F = ctx.F
    L2 = np.einsum("mej,mej->me", V[F[:, [1, 2, 0]]] - V[F], V[F[:, [1, 2, 0]]] - V[F])  # (m, 3)
    pos = L2[L2 > 0]
    if pos.size == 0:
        return np.ones_like(L2)
    # the clamp is relative to the median, so it is the same at any scale and a no-op without tiny edges
    L2 = np.maximum(L2 / np.median(pos), MIN_EDGE_RATIO ** 2)
    power = np.asarray(power, dtype=np.float64)
    W = L2 ** (-(power[:, None] if power.ndim else power))
    _, valid = face_normals(V, F, return_valid=True)  # a zero-length edge leaves its face without a normal
    W[~valid] = 1.0
    return W


def _assemble_edges(ctx: MeshContext, Nt: np.ndarray, face_weight: np.ndarray, fid: np.ndarray, ew: np.ndarray):
    """:func:`_assemble` with one weight per edge term: ``sum_k w_k sum_e ew_ke (n_k . (v_i - v_j))^2 + ...``.

    ``ew`` (m, 3) weighs face ``k``'s edge from corner ``p`` to ``p + 1``. Corner
    ``p``'s diagonal block gets the weights of its two edges, the pair ``(p, q)``
    minus the weight of their edge; with ``ew`` all 1 it is :func:`_assemble`'s system.
    """
    indptr, indices, diag, _ = ctx.vertex_blocks
    m = ctx.n_faces
    c = np.empty((m, 3, 3))
    d = np.arange(3)
    c[:, d, d] = ew + ew[:, [2, 0, 1]]  # corner p: edges p->p+1 and p-1->p
    c[:, d, (d + 1) % 3] = -ew  # pair (p, p+1): edge p
    c[:, (d + 1) % 3, d] = -ew
    W = (Nt * np.sqrt(face_weight)[:, None]).astype(np.float64)
    a, b = np.triu_indices(3)
    outer = W[:, a] * W[:, b]  # (m, 6)
    six = np.asarray(ctx.vertex_block_corners @ (c.reshape(m, 9, 1) * outer[:, None, :]).reshape(9 * m, 6))
    data = np.empty((indices.size, 3, 3))
    data[:, a, b] = six
    data[:, b, a] = six
    data[diag[:, None], d, d] += fid[:, None]
    H = sp.bsr_matrix((data, indices, indptr), shape=(3 * ctx.n_vertices,) * 2)
    return H, data[diag]


#: A face whose quality ``4 sqrt(3) area / sum of squared edge lengths`` (1 equilateral, 0 degenerate) is below this is a sliver.
SLIVER_QUALITY = 0.2


def sliver_faces(V, F, *, quality: float = SLIVER_QUALITY) -> np.ndarray:
    """Which faces are slivers: quality ``4 sqrt(3) area / sum of squared edge lengths`` below ``quality``.

    The one sliver test of the package: :func:`sliver_share` and
    :func:`meshlab_rnn.synth.lowpoly.sliver_fraction` are its mean.

    Parameters
    ----------
    V : array_like, shape (n, 3)
    F : array_like, shape (m, 3)
        Triangle indices into ``V`` (not checked).
    quality : float
        The threshold; default :data:`SLIVER_QUALITY`.

    Returns
    -------
    numpy.ndarray, shape (m,), bool
    """
    P = np.asarray(V, dtype=np.float64)[np.asarray(F)]  # (m, 3 corners, 3)
    E = P[:, [1, 2, 0]] - P
    area2 = np.linalg.norm(np.cross(E[:, 0], -E[:, 2]), axis=1)  # twice the area
    q = 2.0 * np.sqrt(3.0) * area2 / np.maximum(np.einsum("mej,mej->m", E, E), 1e-300)
    return q < quality


def sliver_share(V, ctx: MeshContext) -> float:
    """Fraction of the faces that are slivers (quality below :data:`SLIVER_QUALITY`, :func:`sliver_faces`).

    Parameters
    ----------
    V : numpy.ndarray, shape (n, 3)
    ctx : MeshContext

    Returns
    -------
    float
        In [0, 1]; 0 without faces.
    """
    if ctx.n_faces == 0:
        return 0.0
    return float(np.mean(sliver_faces(V, ctx.F)))


def _check_edge_weight(edge_weight, n_faces: int):
    """``edge_weight`` as a float or a float array of shape (m,), each in [0, 1]."""
    if np.ndim(edge_weight) == 0:
        return check_unit_interval(edge_weight, "edge_weight")
    w = np.asarray(edge_weight, dtype=np.float64)
    if w.shape != (n_faces,):
        raise MeshValidationError(f"edge_weight must be a number or have shape ({n_faces},), got shape {w.shape}")
    if not (np.isfinite(w).all() and (w >= 0).all() and (w <= 1).all()):
        raise MeshValidationError("edge_weight values must be finite and in [0, 1]")
    return w


def solve_vertices(V, F, normals, *, fidelity: float = 0.05, robust: int = 0, edge_weight=0.0,
                   self_check: float | None = None, original=None, fallback: str = "input", detail_check: bool = False,
                   smooth_steps: int = 5, smooth_step: float = 0.5, tol: float = 1e-7, max_iterations: int = 500,
                   start=None, context: MeshContext | None = None, return_info: bool = False):
    """Vertex positions that best match the target face normals (a converged Eq 13).

    Minimises ``sum_k r_k sum_{(i,j) in edges of f_k} (n_k . (v_i - v_j))^2
    + fidelity * sum_i |F_i| |v_i - V_i|^2`` over the vertices ``v``, where
    ``|F_i|`` is the number of faces of vertex ``i`` and ``r_k`` is 1 (or the
    robust weight).

    Parameters
    ----------
    V : array_like, shape (n, 3)
        Starting positions; also the positions the fidelity term holds on to.
    F : array_like, shape (m, 3)
        Triangle indices.
    normals : array_like, shape (m, 3)
        Target unit face normals (rows of zeros leave their face without effect).
    fidelity : float
        Weight of the fidelity term, relative to the normal-matching term (> 0; smaller follows the normals more
        closely).
    robust : int
        Rounds of reweighting: each face's weight becomes ``1 / (1 + (e_k / e_med)^2)`` with ``e_k`` its
        residual edge misfit after the previous solve and ``e_med`` the median; 0 solves once.
    edge_weight : float or array_like, shape (m,)
        In [0, 1], one value for all faces or one per face: each edge term is weighted by
        ``(|e| / l)^(-2 edge_weight)``, ``|e|`` the edge's length in ``V`` and ``l`` the median
        (:func:`edge_weights`), and each vertex's fidelity weight is ``fidelity`` times half the sum of its edge
        terms' weights over its faces instead of ``|F_i|`` (the two are equal when every weight is 1). 0
        (default) is the energy above, to the bit; 1 makes every edge term scale-free, so that slivers' long
        edges, where predicted normals are least reliable, no longer outweigh everything else.
    self_check : float, optional
        The self-check, which needs no ground truth: the result's *misfit ratio* (:func:`misfit_ratio`: the mean
        angle between its face normals and the targets, over the same for ``original``). A ratio near 1 means
        the targets cannot be met by any surface near the input (inconsistent normals, typically on slivers),
        and on validation such results were worse than the noisy input. Above ``self_check``, ``original`` is
        returned, with a warning in the log and ``fallback="input"`` in the report. (A gentler solve, a larger
        fidelity, is no way out: it keeps more of the input's misfit, so its ratio is higher still.) None
        (default) checks nothing.
    original : array_like, shape (n, 3), optional
        What the self-check compares with and what every fallback (the self-check's and a non-finite result's)
        returns: the mesh the caller's user gave (``V`` may already be a smoothed anchor); default ``V``.
    fallback : {"input", "smooth"}
        What a self-check that fires returns. "input" (default): ``original``. "smooth": ``original`` after
        ``smooth_steps`` steps of cotangent Laplacian smoothing (:func:`cotangent_smooth`), kept only where it
        passes a check that needs no truth either: its misfit ratio to the same target normals must be below the
        rejected solve's (and below 1), i.e. it meets the predicted normals better than both the solve and the
        input; otherwise ``original``. The report then says ``fallback="smooth"`` (or "input") and
        ``smooth_check`` (the smoothed mesh's misfit ratio).
    detail_check : bool
        The second self-check, for low-poly models (issue 31 item 5), which needs no truth either: on a mesh of
        at most :data:`DETAIL_FACES` faces whose result the first check kept, the residual ``original - X`` is
        read by :func:`residual_detail`. A denoiser that removed noise leaves a white residual; one that took
        real detail one or two faces wide for noise (a decimated or hand-modelled low-poly model) leaves a
        residual that neighbours share, and on validation such results were worse than their noisy input. Where
        the residual moved more than :data:`DETAIL_RMS` mean edges and its edge correlation ``rho`` exceeds
        :data:`DETAIL_RHO`, the result goes back towards ``original``: ``original + a (X - original)`` with
        ``a = max(DETAIL_FLOOR, 1 - DETAIL_SLOPE (rho - DETAIL_RHO))``, logged, and reported as ``detail_blend``
        (``a``; None when not applied). False (default) checks nothing.
    smooth_steps, smooth_step : int, float
        The smoothing of ``fallback="smooth"``: steps (at least 1) and step size in [0, 1].
    tol : float
        Relative residual at which conjugate gradients stop. With edge weights it must hold for the unweighted
        residual too (each vertex's rows divided by its mean edge-term weight), which the few heaviest rows
        cannot dominate.
    max_iterations : int
        Cap on the conjugate-gradient iterations of each solve (each robust round is one solve). Reaching it
        before ``tol`` is reported: a warning in the log and ``converged=False`` in the info.
    start : array_like, shape (n, 3), optional
        Initial guess of the solver (for example a few Eq 13 steps from ``V``); default ``V``. It changes the
        speed, not the minimiser.
    context : MeshContext, optional
        Cached topology of ``F``.
    return_info : bool
        Also return the solver's report.

    Returns
    -------
    X : numpy.ndarray, shape (n, 3), float64
        New vertex positions; ``V`` is not modified. Vertices without faces stay put. If the solve gives
        non-finite positions (it cannot for this positive definite system, barring overflow), ``X`` is a copy of
        ``original`` (default ``V``): that fallback is logged as a warning and reported as ``fallback="input"``.
    info : dict
        Only with ``return_info``: ``method`` ("solve"), ``converged`` (every solve reached ``tol``),
        ``iterations`` (CG iterations, all rounds and solves), ``max_iterations``, ``relative_residual`` (of the
        last solve; with edge weights the larger of the weighted and the unweighted one), ``tol``, ``fallback``
        (None, "input" when ``original`` was returned, or "smooth"), ``fallback_reason`` (None, "self-check" or
        "non-finite"), ``self_check`` (the result's misfit ratio, None when not checked, ``inf`` when no face
        could be compared), ``self_check_threshold`` and ``smooth_check`` (the smoothed fallback's misfit ratio;
        None unless ``fallback="smooth"`` was tried), ``detail_blend`` (``detail_check``'s share ``a`` of the
        result that was kept; None when it did not act) and ``residual_rho`` (the residual's edge correlation;
        None unless ``detail_check`` read it). The same record goes to an enclosing :func:`solve_reports` block.

    Raises
    ------
    MeshValidationError
        On invalid arrays or parameters.
    """
    ctx = MeshContext.ensure(V, F, context)
    X0 = np.array(ctx.check_vertices(V), dtype=np.float64, copy=True)
    Nt = check_face_vectors(normals, ctx.n_faces, name="normals")
    fidelity, edge_weight, robust, tol, max_iterations, self_check, smooth_steps, smooth_step = _check_solve_options(
        ctx.n_faces, fidelity=fidelity, edge_weight=edge_weight, robust=robust, tol=tol, max_iterations=max_iterations,
        self_check=self_check, fallback=fallback, smooth_steps=smooth_steps, smooth_step=smooth_step)
    Xorig = X0 if original is None else np.array(ctx.check_vertices(original, name="original"), dtype=np.float64)
    info = _new_info(max_iterations=max_iterations, tol=tol, self_check=self_check)
    if ctx.n_faces == 0 or ctx.n_vertices == 0:
        _report(info)
        return (X0, info) if return_info else X0
    X = _solve_once(fidelity, ctx, X0, Nt, edge_weight, robust, tol, max_iterations, start, info)
    if self_check is not None and np.isfinite(X).all():
        X = _self_check(X, Xorig, Nt, ctx, info, self_check, fallback=fallback, smooth_steps=smooth_steps,
                        smooth_step=smooth_step)
    if detail_check and info["fallback"] is None and ctx.n_faces <= DETAIL_FACES and np.isfinite(X).all():
        X = _detail_check(X, Xorig, ctx, info)
    X = _final_guard(X, Xorig, info)
    _report(info)
    return (X, info) if return_info else X


def _check_solve_options(n_faces: int, *, fidelity, edge_weight, robust, tol, max_iterations, self_check, fallback,
                         smooth_steps, smooth_step) -> tuple:
    """:func:`solve_vertices`' scalar options checked, in its order; ``fallback`` is only checked.

    Returns
    -------
    tuple
        ``(fidelity, edge_weight, robust, tol, max_iterations, self_check, smooth_steps, smooth_step)``;
        ``edge_weight`` a float or a float array of shape (m,).

    Raises
    ------
    MeshValidationError
        On a bad value.
    """
    fidelity = check_positive(fidelity, "fidelity")
    edge_weight = _check_edge_weight(edge_weight, n_faces)
    robust = check_int(robust, "robust")
    tol = check_positive(tol, "tol")
    max_iterations = check_int(max_iterations, "max_iterations", minimum=1)
    if self_check is not None:
        self_check = check_positive(self_check, "self_check")
    if fallback not in FALLBACKS:
        raise MeshValidationError(f"fallback must be one of {FALLBACKS}, got {fallback!r}")
    smooth_steps = check_int(smooth_steps, "smooth_steps", minimum=1)
    smooth_step = check_unit_interval(smooth_step, "smooth_step")
    return fidelity, edge_weight, robust, tol, max_iterations, self_check, smooth_steps, smooth_step


def _new_info(*, max_iterations: int, tol: float, self_check: float | None) -> dict:
    """:func:`solve_vertices`' report before it solves: converged, nothing checked, no fallback."""
    return {"method": "solve", "converged": True, "iterations": 0, "max_iterations": max_iterations,
            "relative_residual": 0.0, "tol": tol, "fallback": None, "fallback_reason": None,
            "self_check": None, "self_check_threshold": self_check, "smooth_check": None,
            "detail_blend": None, "residual_rho": None}


def _self_check(X, Xorig, Nt, ctx: MeshContext, info: dict, threshold: float, *, fallback: str, smooth_steps: int,
                smooth_step: float) -> np.ndarray:
    """``self_check`` of :func:`solve_vertices` on a finite result ``X``: ``X``, or the fallback; fills ``info``.

    Above ``threshold``, the misfit ratio (:func:`misfit_ratio`) sends back ``Xorig``, or with
    ``fallback="smooth"`` its :func:`cotangent_smooth` where that meets the targets better than both.
    """
    info["self_check"] = ratio = misfit_ratio(X, Xorig, Nt, ctx)
    if ratio > threshold:
        # an unfinished solve says nothing of the normals: blame what failed
        why = ("the predicted normals fit no nearby surface" if info["converged"] else
               "the solve stopped before it converged (relative residual %.2g), so this says nothing of the "
               "predicted normals" % info["relative_residual"])
        kept = ("keeps %.0f%% of the input's misfit to the target normals" % (100 * ratio) if np.isfinite(ratio)
                else "is no closer to the target normals than an input that meets them, or has no face to compare")
        log.warning("vertex solve: the result %s (self-check above %.0f%%): %s; returning the input positions "
                    "unchanged", kept, 100 * threshold, why)
        X, info["fallback"], info["fallback_reason"] = Xorig.copy(), "input", "self-check"
        if fallback == "smooth":
            S = cotangent_smooth(Xorig, ctx, steps=smooth_steps, step=smooth_step)
            if np.isfinite(S).all():
                info["smooth_check"] = smooth = misfit_ratio(S, Xorig, Nt, ctx)
                if smooth < min(ratio, 1.0):
                    log.warning("vertex solve: the smoothed input meets the target normals better (misfit ratio "
                                "%.2f): returning it instead", smooth)
                    X, info["fallback"] = S, "smooth"
    return X


def _final_guard(X, Xorig, info: dict) -> np.ndarray:
    """The last of :func:`solve_vertices`: warn of a solve that did not converge; never hand out non-finite ``X``."""
    if not info["converged"]:
        log.warning(
            "vertex solve did not converge in %d conjugate-gradient iterations (relative residual %.2g, tol %.2g); "
            "the result is the last iterate", info["max_iterations"], info["relative_residual"], info["tol"],
        )
    if not np.isfinite(X).all():  # should not happen for an SPD system; never hand out NaN, and say so
        # the user's input (``original``), as the report says, not the anchor ``V`` the solve started from
        log.warning("vertex solve gave non-finite positions; returning the input positions unchanged")
        X, info["fallback"], info["fallback_reason"], info["converged"] = Xorig.copy(), "input", "non-finite", False
    return X


def cotangent_smooth(V, ctx: MeshContext, *, steps: int = 3, step: float = 0.5) -> np.ndarray:
    """``steps`` explicit steps of cotangent-weighted Laplacian smoothing: the gentle fallback of :func:`solve_vertices`.

    Each step moves every vertex ``step`` of the way to the weighted mean of its
    neighbours, ``v_i += step (sum_j w_ij v_j / sum_j w_ij - v_i)``, with
    ``w_ij = (max(0, cot a_ij) + max(0, cot b_ij)) / 2`` (the angles opposite edge ``ij``
    in the current mesh, recomputed every step; a negative cotangent, an obtuse
    angle, counts 0, so the mean stays a convex combination). A vertex without
    positive weights (or faces) stays put; a degenerate face adds nothing. Every
    vertex moves, boundary ones included.

    Parameters
    ----------
    V : numpy.ndarray, shape (n, 3)
    ctx : MeshContext
    steps : int
        At least 1.
    step : float
        In [0, 1]; 1 moves to the neighbours' mean (0 changes nothing).

    Returns
    -------
    numpy.ndarray, shape (n, 3), float64
        New positions; ``V`` is not modified.
    """
    X = np.array(V, dtype=np.float64, copy=True)
    F = ctx.F
    n = X.shape[0]
    if F.shape[0] == 0:
        return X
    rows, cols = np.concatenate([F[:, 1], F[:, 2], F[:, 0]]), np.concatenate([F[:, 2], F[:, 0], F[:, 1]])
    rows, cols = np.r_[rows, cols], np.r_[cols, rows]
    for _ in range(steps):
        w = []
        for c in range(3):  # the angle at corner c, opposite the edge (c+1, c+2)
            a = X[F[:, (c + 1) % 3]] - X[F[:, c]]
            b = X[F[:, (c + 2) % 3]] - X[F[:, c]]
            area2 = np.linalg.norm(np.cross(a, b), axis=1)
            dot = np.einsum("ij,ij->i", a, b)
            ok = area2 > 1e-12 * np.sqrt(np.einsum("ij,ij->i", a, a) * np.einsum("ij,ij->i", b, b))
            w.append(np.where(ok, 0.5 * dot / np.where(ok, area2, 1.0), 0.0))
        w = np.maximum(np.concatenate(w), 0.0)
        W = sp.csr_matrix((np.r_[w, w], (rows, cols)), shape=(n, n))
        d = np.asarray(W.sum(axis=1)).ravel()
        move = d > 0
        mean = (W @ X)[move] / d[move, None]
        X[move] += step * (mean - X[move])
    return X


def misfit_ratio(X, X_ref, normals, ctx: MeshContext) -> float:
    """The self-check of :func:`solve_vertices`: how much of the reference's misfit to the targets is left.

    ``sum_k a_k(X) / sum_k a_k(X_ref)``, ``a_k(P)`` the angle between face ``k``'s
    normal in ``P`` and its target, over the faces with a target and a normal in
    the reference (every face counts the same, as the mean angular error does).
    A face that is degenerate in ``X`` but not in the reference (one the result
    collapsed) has no normal to meet its target with: it counts the worst misfit,
    pi. Near 0 the result meets its targets; near 1 or above it is no closer to
    them than the input, which happens when the targets belong to no surface
    near the input.

    Parameters
    ----------
    X, X_ref : numpy.ndarray, shape (n, 3)
        The result and the reference (the input) positions.
    normals : numpy.ndarray, shape (m, 3)
        Target unit face normals (zero rows are left out).
    ctx : MeshContext

    Returns
    -------
    float
        0 when the reference and the result both meet the targets exactly;
        ``inf`` (which fails every check) when no face counts (no face with a
        target has a normal in the reference), or when the reference meets the
        targets and the result does not.

    Raises
    ------
    MeshValidationError
        If ``X`` or ``X_ref`` is not a finite (n, 3) array.
    """
    Nx, okx = face_normals(X, ctx.F, return_valid=True)
    Nr, okr = face_normals(X_ref, ctx.F, return_valid=True)
    ok = okr & (np.einsum("ij,ij->i", normals, normals) > 0)
    if not ok.any():
        return float("inf")
    collapsed = ok & ~okx  # degenerate in the result only: the worst misfit
    ok &= okx
    ax = np.arccos(np.clip(np.einsum("ij,ij->i", Nx[ok], normals[ok]), -1.0, 1.0)).sum()
    if collapsed.any():
        ax = ax + np.pi * collapsed.sum()
    ar = np.arccos(np.clip(np.einsum("ij,ij->i", Nr[ok | collapsed], normals[ok | collapsed]), -1.0, 1.0)).sum()
    if ar > 0:
        return float(ax / ar)
    return 0.0 if ax == 0 else float("inf")


def _solve_once(fidelity, ctx, X0, Nt, edge_weight, robust, tol, max_iterations, start, info):
    """One minimisation of :func:`solve_vertices`' energy (its robust rounds included); adds to ``info``."""
    n = ctx.n_vertices
    # Solve in coordinates relative to the centroid and the mesh size, so that
    # the CG tolerance means the same at any scale and position.
    centre = X0.mean(axis=0)
    size = float(np.abs(X0 - centre).max()) or 1.0
    Y0 = (X0 - centre) / size  # (n, 3), flattened vertex-major like the system's 3x3 blocks
    Ystart = Y0 if start is None else (ctx.check_vertices(start, name="start") - centre) / size
    count = ctx.vertex_face_count.astype(np.float64)
    if np.any(edge_weight > 0):
        ew = edge_weights(Y0, ctx, edge_weight)  # (m, 3): edge p -> p+1 of each face
        # each corner's stiffness: the weights of its face's two edges at it, halved (|F_i| when all are 1)
        corner = 0.5 * (ew + ew[:, [2, 0, 1]])
        stiff = np.bincount(ctx.F.ravel(), weights=corner.ravel(), minlength=n)
        fid = fidelity * np.where(count > 0, stiff, 1.0)
        # each vertex's mean edge-term weight: its rows over this are the unweighted system's (1 when all weights are 1)
        row_scale = np.where(count > 0, stiff / np.maximum(count, 1.0), 1.0)
    else:
        ew = row_scale = None
        fid = fidelity * np.maximum(count, 1.0)
    rhs = (fid[:, None] * Y0).ravel()
    weight = np.ones(ctx.n_faces)
    Y = np.array(Ystart, dtype=np.float64).ravel()
    with single_thread_blas():  # CG's inner products: the same bits for any BLAS thread count
        Y = _solve_rounds(ctx, Nt, weight, fid, rhs, Y, robust, tol, max_iterations, info, ew, row_scale)
    X = Y.reshape(n, 3) * size + centre
    X[count == 0] = X0[count == 0]
    return X


def _unweighted_residual(H, Y, rhs, row_scale) -> float:
    """The relative residual of ``H Y = rhs`` with each vertex's three rows divided by ``row_scale`` (n,)."""
    s = np.repeat(row_scale, 3)
    b = rhs / s
    return float(np.linalg.norm((H @ Y - rhs) / s) / (np.linalg.norm(b) or 1.0))


def _solve_rounds(ctx, Nt, weight, fid, rhs, Y, robust, tol, max_iterations, info, ew=None, row_scale=None):
    """The (robust + 1) preconditioned CG solves of :func:`solve_vertices`; fills ``info``.

    With edge weights, ``row_scale`` (n,) is each vertex's mean edge-term weight. CG's own test is on the
    weighted residual, which the heaviest rows dominate (one near-zero edge made it pass at iteration 0
    with every other vertex unsolved): a solve is converged only when the unweighted residual
    (:func:`_unweighted_residual`) is below ``tol`` too, and CG goes on until it is or the cap is reached.
    """
    n = ctx.n_vertices
    for _ in range(robust + 1):
        H, blocks = _assemble(ctx, Nt, weight, fid) if ew is None else _assemble_edges(ctx, Nt, weight, fid, ew)
        # Block-Jacobi preconditioner: each vertex's 3x3 block couples its coordinates
        # (the normals mix them), so inverting the block converges several times faster than the diagonal.
        inv = np.linalg.inv(blocks)
        M = LinearOperator(H.shape, matvec=lambda r: np.matmul(inv, r.reshape(-1, 3, 1)).ravel(), dtype=np.float64)
        its = [0]

        def count(_xk, its=its):
            its[0] += 1

        Y, flag = cg(H, rhs, x0=Y, rtol=tol, atol=0.0, maxiter=max_iterations, M=M, callback=count)
        residual = float(np.linalg.norm(H @ Y - rhs) / (np.linalg.norm(rhs) or 1.0))
        if row_scale is not None:
            unweighted = _unweighted_residual(H, Y, rhs, row_scale)
            while flag == 0 and unweighted > tol and its[0] < max_iterations:
                # go on to a weighted residual as much below this one as the unweighted one is above tol
                atol = 0.5 * residual * (np.linalg.norm(rhs) or 1.0) * tol / unweighted
                Y, flag = cg(H, rhs, x0=Y, rtol=0.0, atol=atol, maxiter=max_iterations - its[0], M=M, callback=count)
                residual = float(np.linalg.norm(H @ Y - rhs) / (np.linalg.norm(rhs) or 1.0))
                unweighted = _unweighted_residual(H, Y, rhs, row_scale)
            residual = max(residual, unweighted)
            if unweighted > tol:
                flag = flag or 1
        info["iterations"] += its[0]
        info["relative_residual"] = residual
        if flag != 0:  # flag > 0: the iteration cap was reached before tol (< 0 cannot happen for SPD input)
            info["converged"] = False
        if robust:
            P = Y.reshape(n, 3)
            E = P[ctx.F[:, [1, 2, 0]]] - P[ctx.F]  # (m, 3 edges, 3)
            misfit = np.abs(np.einsum("mej,mj->me", E, Nt)).sum(axis=1)
            scale = np.median(misfit[misfit > 0]) if np.any(misfit > 0) else 1.0
            weight = 1.0 / (1.0 + (misfit / scale) ** 2)
    return Y


#: :func:`solve_vertices`'s ``detail_check``: meshes of at most this many faces (above it, on
#: ``lowpoly2-tune``, blending back cost more than it saved; dense meshes' correlated residuals are
#: correlated scanner noise that the model rightly removed).
DETAIL_FACES = 2500
#: ... residuals of more than this RMS, in mean edge lengths (at noise 0.1 a result that removed only
#: noise moves about 0.1);
DETAIL_RMS = 0.12
#: ... and an edge correlation above this: the blend's ``a = max(DETAIL_FLOOR, 1 - DETAIL_SLOPE (rho - DETAIL_RHO))``.
#: All four chosen on ``synth.splits`` part ``lowpoly2-tune`` (``benchmarks/lowpoly_guard.py choose``), none
#: on the objects reported (``lowpoly2``, ``users``, validation v4).
DETAIL_RHO = 0.05
DETAIL_SLOPE = 5.0
DETAIL_FLOOR = 0.25


def _detail_check(X, Xorig, ctx: MeshContext, info: dict) -> np.ndarray:
    """``detail_check`` of :func:`solve_vertices` on a trusted mesh: ``X`` or its blend towards ``Xorig``."""
    stats = _residual_stats(Xorig, X, ctx)
    rho = info["residual_rho"] = stats["residual_rho"]
    if stats["residual_rms"] <= DETAIL_RMS or rho <= DETAIL_RHO:
        return X
    a = max(DETAIL_FLOOR, 1.0 - DETAIL_SLOPE * (rho - DETAIL_RHO))
    log.warning("vertex solve: what the result removed is shared by neighbouring vertices (edge correlation %.2f, "
                "RMS %.2f mean edges): detail taken for noise on a low-poly mesh; keeping %.0f%% of the change",
                rho, stats["residual_rms"], 100 * a)
    info["detail_blend"] = a
    return Xorig + a * (X - Xorig)


def residual_detail(V_input, V_result, F) -> dict:
    """How much of what a result removed from its input was *shape*: the spatially correlated part.

    The residual ``r_i = (x_i - y_i) . n_i`` (``n_i`` the input's unit vertex normal) of a denoiser
    that removed white noise is white: neighbouring vertices' residuals are uncorrelated. Detail that
    was taken for noise (a bump one or two faces wide on a low-poly model) leaves a residual that
    neighbours share. Needs no ground truth.

    Parameters
    ----------
    V_input, V_result : array_like, shape (n, 3)
        The mesh given to a denoiser and its result (same connectivity).
    F : array_like, shape (m, 3)

    Returns
    -------
    dict
        ``residual_rms`` (the residual's RMS over the vertices with a face, in mean edge lengths),
        ``residual_rho`` (the correlation of the residual across the mesh's edges, in [-1, 1]; 0 for
        a residual that does not vary) and ``residual_detail`` (``residual_rms * sqrt(max(rho, 0))``,
        the correlated part's RMS, in mean edge lengths).

    Raises
    ------
    MeshValidationError
        On invalid arrays, or ``V_result`` not of ``V_input``'s shape.
    """
    X, F = check_mesh(V_input, F)
    ctx = MeshContext(F, X.shape[0])
    return _residual_stats(X, ctx.check_vertices(V_result, name="V_result"), ctx)


def _residual_stats(X: np.ndarray, Y: np.ndarray, ctx: MeshContext) -> dict:
    """:func:`residual_detail` on trusted arrays."""
    P = X[ctx.F]
    cross = np.cross(P[:, 1] - P[:, 0], P[:, 2] - P[:, 0])  # length 2 area: summing it weighs by area
    nv = ctx.face_vertex.T @ cross
    nv /= np.maximum(np.linalg.norm(nv, axis=1, keepdims=True), 1e-300)
    used = ctx.vertex_face_count > 0
    r = np.einsum("ij,ij->i", X - Y, nv)
    E = ctx.edges
    h = float(np.linalg.norm(X[E[:, 0]] - X[E[:, 1]], axis=1).mean()) if len(E) else 0.0
    rms = float(np.sqrt(np.mean(r[used] ** 2))) / h if h > 0 and used.any() else 0.0
    c = np.where(used, r - r[used].mean() if used.any() else 0.0, 0.0)
    den = np.sqrt(np.sum(c[E[:, 0]] ** 2) * np.sum(c[E[:, 1]] ** 2))
    rho = float(np.sum(c[E[:, 0]] * c[E[:, 1]]) / den) if den > 0 else 0.0
    return {"residual_rms": rms, "residual_rho": rho, "residual_detail": rms * float(np.sqrt(max(rho, 0.0)))}
