"""The frame a model runs in: a large mesh in a local order, and the split before the final vertex update.

:func:`in_local_order` renumbers a large mesh so that the filters' gathers stay in cache, and puts
the results back in the caller's order. :class:`UpdateInputs` is what a model's final vertex update
starts from (the stages' mesh and normals, the fidelity override and whose settings apply);
:func:`apply_final_update` runs that update in the same order as ``denoise`` runs it, so that a
model's ``update_inputs`` then :func:`apply_final_update` is its ``denoise``, to the bit: the
MeshSet stage filters chain through them (:mod:`meshlab_rnn.stage_filters`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .geometry import MeshContext
from .validation import MeshValidationError, check_int

__all__ = ["LOCAL_ORDER_MIN_FACES", "in_local_order", "UpdateInputs", "apply_final_update"]


#: Meshes of at least this many faces are denoised in a local order (:func:`in_local_order`).
LOCAL_ORDER_MIN_FACES = 250_000
_LOCAL_KEY = "in_local_order"


def in_local_order(V, F, context, run, *, vertex_arrays=(), face_arrays=()):
    """``run(V, ctx)`` on a large mesh renumbered for locality; ``(V_new, N)`` in the caller's order.

    From :data:`LOCAL_ORDER_MIN_FACES` faces on, the mesh is renumbered by
    :func:`~meshlab_rnn.geometry.local_order` first, so that the filters'
    gathers stay in cache, and the results are put back in the input's order.
    The values are those of the input order to float rounding (sums run in
    another order). Smaller meshes, and a mesh already renumbered, run as they
    are.

    Parameters
    ----------
    V : array_like, shape (n, 3)
    F : array_like, shape (m, 3)
    context : MeshContext or None
    run : callable
        ``run(V, ctx, *vertex_arrays, *face_arrays) -> (V_new (n, 3), N (m, 3))`` on a trusted mesh.
    vertex_arrays, face_arrays : sequence of numpy.ndarray
        Per-vertex (n, ...) and per-face (m, ...) arrays renumbered with the mesh and passed to
        ``run`` after ``ctx`` (for example a final update's anchor and normals).

    Returns
    -------
    V_new : numpy.ndarray, shape (n, 3)
    N : numpy.ndarray, shape (m, 3)

    Raises
    ------
    MeshValidationError
        On invalid arrays (and whatever ``run`` raises).
    """
    from .geometry import local_order

    ctx = MeshContext.ensure(V, F, context)
    V = ctx.trust(V)
    if ctx.n_faces < LOCAL_ORDER_MIN_FACES or ctx.cache.get(_LOCAL_KEY):
        return run(V, ctx, *vertex_arrays, *face_arrays)
    vertex_order, face_order = local_order(ctx.F, ctx.n_vertices)
    rank = np.empty_like(vertex_order)
    rank[vertex_order] = np.arange(vertex_order.size)
    local = MeshContext(rank[ctx.F[face_order]], ctx.n_vertices)
    local.cache[_LOCAL_KEY] = True
    extra = [np.ascontiguousarray(a[vertex_order]) for a in vertex_arrays]
    extra += [np.ascontiguousarray(a[face_order]) for a in face_arrays]
    V_new, N = run(local.trust(V[vertex_order]), local, *extra)
    out = np.empty_like(V_new)
    out[vertex_order] = V_new
    N_out = np.empty_like(N)
    N_out[face_order] = N
    return out, N_out


@dataclass(frozen=True)
class UpdateInputs:
    """What a model's final vertex update starts from, in the caller's vertex and face order.

    ``denoise`` is :func:`apply_final_update` of these: the stages (or a mixture's blend of two
    cascades' stages) give them, and the final update fits ``anchor`` to ``normals``.

    Attributes
    ----------
    anchor : numpy.ndarray, shape (n, 3)
        The last stage's input mesh (a mixture's blend of its specialists' meshes).
    normals : numpy.ndarray, shape (m, 3)
        The model's unit face normals.
    fidelity : float or None
        The final update's fidelity override (the light-noise stop's, a mixture's blend), or None.
    cascade : CascadeDenoiser
        The :class:`~meshlab_rnn.cascade.CascadeDenoiser` whose final-update settings apply (a mixture's
        leading specialist).
    """

    anchor: np.ndarray
    normals: np.ndarray
    fidelity: float | None
    cascade: object  # a CascadeDenoiser (its final_update)


def apply_final_update(inputs: UpdateInputs, V, F, *, context: MeshContext | None = None,
                       vertex_iterations=None) -> np.ndarray:
    """The final vertex update of ``inputs`` for the user's mesh ``(V, F)``: new positions, shape (n, 3).

    Run in the same (local) order as ``denoise`` runs it, so that ``update_inputs`` then this is
    ``denoise``, to the bit. ``V`` is the user's mesh: the self-check compares with it and every
    fallback returns it.

    Parameters
    ----------
    inputs : UpdateInputs
    V : array_like, shape (n, 3)
    F : array_like, shape (m, 3)
    context : MeshContext, optional
    vertex_iterations : int, optional
        As for :meth:`CascadeDenoiser.denoise`: Eq 13 steps, or the cap on the solve's iterations; 0 skips it.

    Returns
    -------
    numpy.ndarray, shape (n, 3)
        A new array.

    Raises
    ------
    MeshValidationError
        On invalid arrays, or ``inputs`` of another mesh's size.
    """
    ctx, V = MeshContext.entry(V, F, context)
    if inputs.anchor.shape != V.shape or inputs.normals.shape != ctx.F.shape:
        raise MeshValidationError(f"the update inputs are for {inputs.anchor.shape[0]} vertices and "
                                  f"{inputs.normals.shape[0]} faces, the mesh has {V.shape[0]} and {ctx.n_faces}")
    cap = None if vertex_iterations is None else check_int(vertex_iterations, "vertex_iterations")

    def run(V2, ctx2, anchor, normals):
        out = inputs.cascade.final_update(ctx2.trust(anchor), normals, ctx2, fidelity=inputs.fidelity, cap=cap,
                                          original=V2)
        return out, normals

    out, _ = in_local_order(V, ctx.F, ctx, run, vertex_arrays=(inputs.anchor,), face_arrays=(inputs.normals,))
    return np.array(out, copy=True) if out is V or out is inputs.anchor or not out.flags.writeable else out
