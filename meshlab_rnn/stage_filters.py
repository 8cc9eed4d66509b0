"""The paper's stages as MeshSet filters that chain: descriptor, normals, vertex update (issue 33).

``apply_coord_rnn_denoising`` runs the whole method; these three give its stages on their own,
in PyMeshLab's conventions (the MeshSet first, its current mesh, lowercase keyword options, a
``dict`` back), so that they chain with PyMeshLab's own filters:

* :func:`compute_descriptor_rnn_per_face`: what the model sees, the mesh unchanged;
* :func:`compute_normal_rnn_per_face`: the cascade's face normals (``stages=`` stops early);
* :func:`apply_coord_vertex_update_per_face_normals`: vertex positions that fit the mesh's
  current face normals, from anywhere, with the model's converged, self-checked update.

**Chaining is exact.** :func:`compute_normal_rnn_per_face` remembers, for the normals it set,
what the model's final update starts from (the last stage's mesh, a mixture's blended fidelity
and leading specialist; :meth:`meshlab_rnn.cascade.CascadeDenoiser.update_inputs`). When
:func:`apply_coord_vertex_update_per_face_normals` then finds exactly those normals on exactly
that mesh, it resumes from there, and the two filters give the mesh
``apply_coord_rnn_denoising`` gives, to the bit. Normals from anywhere else (PyMeshLab's
smoothing, a script, an edit) are fitted from the current mesh itself. The memory is a small
process-wide cache of the last meshes' update inputs, found by the content of the vertices,
faces and normals, never by the MeshSet: nothing is added to the mesh.
"""

from __future__ import annotations

import hashlib
import logging
import numbers
import threading
import time
from collections import OrderedDict

import numpy as np

from ._meshset import apply_moves, check_meshset, mesh_arrays, selection_mask, write_face_normals
from .model_cache import resolve_model
from .validation import MeshValidationError, check_int, check_memory

__all__ = ["compute_descriptor_rnn_per_face", "compute_normal_rnn_per_face",
           "apply_coord_vertex_update_per_face_normals", "UPDATE_METHODS"]

log = logging.getLogger("meshlab_rnn.meshset_filters")  # the filters log under one name

#: The vertex update's methods: the converged least-squares solve, or the paper's Eq 13 steps.
UPDATE_METHODS = ("solve", "eq13")
#: Tolerance on the length of a face normal read from the mesh.
UNIT_TOLERANCE = 1e-3
#: Peak memory of the learned cascade per face, MeshSet included (as ``meshset_filters``' filters).
DENOISE_BYTES_PER_FACE = 4096
#: Meshes whose update inputs are remembered for a following vertex update.
CHAIN_MEMORY = 2

_chain: OrderedDict = OrderedDict()
_chain_lock = threading.Lock()


def _digest(V: np.ndarray, F: np.ndarray, N: np.ndarray) -> str:
    h = hashlib.blake2b(digest_size=20)
    for a in (V, F, N):
        a = np.ascontiguousarray(a)
        h.update(str((a.dtype.str, a.shape)).encode())
        h.update(a.data)
    return h.hexdigest()


def _remember(V, F, N, inputs) -> None:
    key = _digest(V, F, N)
    with _chain_lock:
        _chain[key] = inputs
        _chain.move_to_end(key)
        while len(_chain) > CHAIN_MEMORY:
            _chain.popitem(last=False)


def _recall(V, F, N):
    """``(key, record or None)``: the record of these arrays, and its key for :func:`_forget`."""
    key = _digest(V, F, N)
    with _chain_lock:
        return key, _chain.get(key)


def _forget(key: str) -> None:
    # a record serves one vertex update (the vertices move, so it can never match again)
    with _chain_lock:
        _chain.pop(key, None)


def _current(ms):
    mesh = check_meshset(ms)
    V, F = mesh_arrays(mesh)
    check_memory(F.shape[0], bytes_per_face=DENOISE_BYTES_PER_FACE, what=f"mesh {mesh.label()!r}")
    return mesh, V, F


def _face_normals(mesh, m: int) -> np.ndarray:
    return np.array(mesh.face_normal_matrix(), dtype=np.float64).reshape(m, 3)


def compute_descriptor_rnn_per_face(ms, model=None, *, stage: int = 1, specialist: str | None = None) -> dict:
    """The descriptor of every face of the current mesh at a cascade stage, as the model computes it.

    The filtered normals of Eq 6-7 at every scale the model reads (and its extra members), in each
    face's local frame when the model uses one. The mesh is not changed. For example, cluster it
    as the paper's Eq 11 does::

        from sklearn.cluster import KMeans
        out = compute_descriptor_rnn_per_face(ms)
        labels = KMeans(n_clusters=4, n_init=4, random_state=0).fit_predict(out["descriptor"])

    Parameters
    ----------
    ms : pymeshlab.MeshSet
    model : None, str, os.PathLike or model
        As for :func:`meshlab_rnn.meshset_filters.apply_coord_rnn_denoising`.
    stage : int
        The cascade stage (1-based) whose input descriptor to give; the earlier stages run first.
    specialist : str, optional
        With a model of specialists: whose descriptor (``"organic"`` or ``"cad"``); default the
        one the model's router picks for this mesh, or, for specialists that share their stages,
        the one descriptor they both read (the earlier stages' blend's; ``specialist`` None). A
        specialist named gives its own cascade's descriptor, as it reads it run alone (from stage 2
        on, not what a model whose specialists share their stages computes).

    Returns
    -------
    dict
        ``descriptor`` (m, 3 L) float32: L normals, three columns each; ``members`` (L,): their
        names in order (:meth:`meshlab_rnn.descriptors.DescriptorConfig.member_names`);
        ``columns`` (3 L,): ``"<member> x|y|z"``; ``frames`` (m, 3, 3) float64: each face's frame,
        rows x, y, z in world coordinates; ``frame``: ``"local"`` (column triple k of face i is
        ``frames[i] @ n_k``, rotation invariant) or ``"world"`` (identity frames); ``stage``;
        ``kind`` (the stage's range filter, ``"guided"`` or ``"bilateral"``); ``specialist``
        (None for a single cascade); ``seconds``.

    Raises
    ------
    ValueError
        Empty MeshSet, a mesh without triangles, an unknown model or specialist, a ``stage`` outside
        the model's stages (``MeshValidationError``), a mesh too large for the memory.
    """
    from .geometry import MeshContext
    from .normal_filters import FilterBank

    t0 = time.perf_counter()
    _, V, F = _current(ms)
    mdl = resolve_model(model)
    ctx, V = MeshContext.entry(V, F, None)
    name = None
    shared = getattr(mdl, "stages", "separate") == "shared" and specialist is None
    if hasattr(mdl, "experts"):
        if specialist is not None and specialist not in mdl.experts:
            raise MeshValidationError(f"specialist must be one of {sorted(mdl.experts)}, got {specialist!r}")
        # specialists that share their stages read one descriptor, the blend's: no router's pick
        name = specialist if specialist is not None or shared else mdl.route(V, ctx.F, context=ctx)[0]
        cascade = mdl.experts[name or "cad"]
    elif specialist is not None:
        raise MeshValidationError(f"specialist={specialist!r} needs a model of specialists; this model is a single cascade")
    else:
        cascade = mdl
    if not hasattr(cascade, "stage_descriptors"):
        raise MeshValidationError(f"a {type(cascade).__name__} has no cascade stages to describe")
    stage = check_int(stage, "stage", minimum=1)
    try:
        if shared:
            d = mdl.stage_descriptors(V, ctx, stage)
        else:
            d = cascade.stage_descriptors(V, ctx, stage)
    finally:
        FilterBank.release(ctx)
    cfg = cascade.descriptor_config_
    kind = cascade.stages_[stage - 1]["kind"]
    members = cfg.member_names(kind)
    return {"descriptor": d.features, "members": members,
            "columns": [f"{m} {axis}" for m in members for axis in "xyz"], "frames": d.frames,
            "frame": "local" if cfg.local_frame else "world", "stage": stage, "kind": kind, "specialist": name,
            "seconds": time.perf_counter() - t0}


def compute_normal_rnn_per_face(ms, model=None, *, selected: bool = False, stages: int | None = None) -> dict:
    """Set the current mesh's face normals to the model's denoised normals; vertices stay put.

    The normals are those :func:`meshlab_rnn.meshset_filters.apply_coord_rnn_denoising` fits the
    vertices to, and :func:`apply_coord_vertex_update_per_face_normals` right after it (on the whole
    mesh) gives that filter's mesh, to the bit.

    Parameters
    ----------
    ms : pymeshlab.MeshSet
    model : None, str, os.PathLike or model
        As for :func:`meshlab_rnn.meshset_filters.apply_coord_rnn_denoising`.
    selected : bool
        Only set the normals of the selected faces; the others keep their normals.
    stages : int, optional
        Stop after this many cascade stages (each specialist's, for a model of specialists), to
        look at the cascade stage by stage; None: the model's own stages. More than the model
        has runs all of them.

    Returns
    -------
    dict
        ``changed_faces``, ``mean_change`` (degrees, vs the current normals), ``seconds``; the
        current mesh's face normals, shape (m, 3), are the model's unit normals.

    Raises
    ------
    ValueError
        As for :func:`meshlab_rnn.meshset_filters.apply_coord_rnn_denoising`; ``stages`` below 1.
    """
    from .metrics import normal_angular_errors

    t0 = time.perf_counter()
    mesh, V, F = _current(ms)
    mdl = source = resolve_model(model)
    if stages is not None:
        from .routing import with_inference_params

        mdl = with_inference_params(mdl, active_stages=check_int(stages, "stages", minimum=1))
    inputs = mdl.update_inputs(V, F) if hasattr(mdl, "update_inputs") else None
    N = np.asarray(mdl.predict_normals(V, F) if inputs is None else inputs.normals, dtype=np.float64)
    if N.shape != F.shape or not np.isfinite(N).all():
        raise MeshValidationError(f"the model returned normals of shape {N.shape} for {F.shape[0]} faces")
    old = _face_normals(mesh, F.shape[0])
    if selected:
        fsel = np.asarray(mesh.face_selection_array(), dtype=bool)
        N = np.where(fsel[:, None], N, old)
        changed = int(fsel.sum())
    else:
        changed = F.shape[0]
    delta = normal_angular_errors(N, old)
    write_face_normals(ms, N)
    if inputs is not None and not selected:
        _remember(V, F, _face_normals(ms.current_mesh(), F.shape[0]), (source, inputs))
    return {"changed_faces": changed, "mean_change": float(delta.mean()), "seconds": time.perf_counter() - t0}


def _checked_normals(N: np.ndarray, *, normalize: bool) -> np.ndarray:
    """The mesh's face normals ``N`` (m, 3), checked: finite, non-zero and (unless ``normalize``) unit."""
    norm = np.linalg.norm(N, axis=1)
    bad = ~np.isfinite(N).all(axis=1)
    if bad.any():
        raise MeshValidationError(f"face normals: {int(bad.sum())} of {N.shape[0]} are NaN or inf; "
                                  "set the face normals first (e.g. compute_normal_rnn_per_face)")
    zero = norm < 1e-12
    if zero.any():
        raise MeshValidationError(f"face normals: {int(zero.sum())} of {N.shape[0]} are zero")
    if normalize:
        return N / norm[:, None]
    off = np.abs(norm - 1.0) > UNIT_TOLERANCE
    if off.any():
        raise MeshValidationError(
            f"face normals: {int(off.sum())} of {N.shape[0]} are not unit (length {norm[off].min():.4g} to "
            f"{norm[off].max():.4g}); pass normalize=True to normalise them")
    return N


def apply_coord_vertex_update_per_face_normals(ms, model=None, *, method: str | None = None, iterations: int | None = None,
                                               fidelity: float | None = None, self_check: bool | float = True,
                                               normalize: bool = False, selected: bool = False) -> dict:
    """Move the vertices so that the faces fit the current mesh's face normals, in place.

    The model's own final update: the converged least-squares solve with its sliver weighting and
    its self-check (a result predicted to be worse than the input falls back, as the full filter
    does), or the paper's Eq 13 steps. The normals may come from anywhere (this package,
    PyMeshLab's ``apply_normal_smoothing_per_face``, a script). Right after
    :func:`compute_normal_rnn_per_face` on the same mesh, it resumes from the cascade's last stage
    and gives ``apply_coord_rnn_denoising``'s mesh, to the bit; otherwise it starts from the
    current mesh.

    Parameters
    ----------
    ms : pymeshlab.MeshSet
    model : None, str, os.PathLike or model
        Whose update settings apply (default: the shipped model's); for a model of specialists,
        the CAD specialist's (both share the solve), or after :func:`compute_normal_rnn_per_face`
        the leading one's.
    method : {"solve", "eq13"}, optional
        The converged solve or Eq 13 steps; None: the model's own (the shipped models': the solve).
    iterations : int, optional
        Eq 13 steps (default: the model's final steps), or with the solve the cap on its
        conjugate-gradient iterations (default: until converged).
    fidelity : float, optional
        The solve's pull towards the starting mesh; default the model's (or the cascade's blend).
        Refused with ``method="eq13"``.
    self_check : bool or float
        True: the model's own self-check; False: none; a number: its misfit-ratio threshold.
        Only for the solve.
    normalize : bool
        Normalise the face normals first (PyMeshLab's ``compute_normal_per_face`` leaves them of
        other lengths); False: a normal that is not unit is an error.
    selected : bool
        Only move the vertices of the selected faces.

    Returns
    -------
    dict
        The current mesh's vertices (n, 3) are moved to fit its face normals (m, 3).
        ``moved_vertices``, ``max_displacement``, ``mean_displacement``, ``seconds``; ``method``;
        ``resumed`` (whether it resumed the cascade of :func:`compute_normal_rnn_per_face`);
        ``iterations``, ``converged``, ``self_check`` (the misfit ratio, None when not checked) and
        ``fallback`` (None, ``"input"`` or ``"smooth"``) of the solve (None with Eq 13);
        ``vertex_solve``: the solve's whole report.

    Raises
    ------
    ValueError
        Empty MeshSet, a mesh without triangles, face normals that are NaN, zero or not unit
        (``MeshValidationError``; the mesh is not changed), an unknown method, an option the
        method ignores, an unknown model.
    """
    from .pipeline import UpdateInputs, apply_final_update
    from .routing import with_inference_params
    from .vertex_update import solve_reports

    t0 = time.perf_counter()
    mesh, V, F = _current(ms)
    if method is not None and method not in UPDATE_METHODS:
        raise MeshValidationError(f"method must be one of {UPDATE_METHODS} or None, got {method!r}")
    if not isinstance(self_check, bool) and (not isinstance(self_check, numbers.Real) or not self_check > 0):
        raise MeshValidationError(f"self_check must be True, False or a ratio > 0, got {self_check!r}")
    if iterations is not None:
        iterations = check_int(iterations, "iterations")
    raw = _face_normals(mesh, F.shape[0])
    N = _checked_normals(raw, normalize=normalize)
    mask = selection_mask(mesh, F, selected)
    mdl = resolve_model(model)
    key, record = _recall(V, F, raw)  # the normals as they were read, not normalised again
    resumed = record is not None and record[0] is mdl  # the cascade of this model set these normals on this mesh
    if resumed:
        inputs = record[1]
        N = raw  # the cascade's normals to the bit (normalising them again would round their last bits)
    else:
        cascade = mdl.update_settings(V, F) if hasattr(mdl, "update_settings") else mdl
        if not hasattr(cascade, "final_update"):
            raise MeshValidationError(f"a {type(mdl).__name__} has no vertex update settings; pass a cascade model")
        inputs = UpdateInputs(V, N, None, cascade)
    own = method is None
    method = inputs.cascade.vertex_update if own else method
    # the cascade's own fidelity override (the light-noise stop's, a mixture's blend), unless a fidelity or
    # Eq 13 is asked for: with it the model's own update is the solve, as denoise runs it
    fid = inputs.fidelity if fidelity is None and (own or method == "solve") else None
    if fid is not None:
        method = "solve"
    if method == "eq13" and (fidelity is not None or self_check is not True):
        raise MeshValidationError("fidelity and self_check have no effect with method='eq13' (they are the solve's)")
    cascade = with_inference_params(inputs.cascade, vertex_update=None if own else method, fidelity=fidelity,
                                    self_check=None if isinstance(self_check, bool) else float(self_check))
    if self_check is False:
        cascade = _without_self_check(cascade)
    with solve_reports() as solves:
        V_new = apply_final_update(UpdateInputs(inputs.anchor, N, fid, cascade), V, F, vertex_iterations=iterations)
    out = apply_moves(ms, V, np.asarray(V_new, dtype=np.float64), mask, t0)
    if resumed:
        _forget(key)
    solve = solves[-1] if solves else None
    out.update(method=method, resumed=bool(resumed), vertex_solve=solve,
               iterations=None if solve is None else solve["iterations"],
               converged=None if solve is None else solve["converged"],
               self_check=None if solve is None else solve["self_check"],
               fallback=None if solve is None else solve["fallback"])
    log.info("vertex update (%s%s): %d vertices moved", method, ", resumed from the cascade" if resumed else "",
             out["moved_vertices"])
    return out


def _without_self_check(cascade):
    """A copy of ``cascade`` whose solve checks nothing (no self-check, no fallback, no detail check)."""
    import copy

    out = copy.copy(cascade)
    out.set_params(self_check=None, fallback="input", detail_check=False)
    return out
