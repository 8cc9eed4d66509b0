"""PyMeshLab-style filters over a ``pymeshlab.MeshSet``: the edge of the toolkit.

Every callable here takes the ``MeshSet`` first, acts on its **current mesh**
(as PyMeshLab's own filters do), takes lowercase keyword options and returns
a ``dict`` of results, like ``MeshSet.apply_filter``. The algorithms are the
array functions of the core modules; this module only moves arrays in and out
of the MeshSet.

Writing in place
----------------
PyMeshLab has no vertex setter for a mesh that lives inside a MeshSet. New
vertex positions are written with a temporary mesh and PyMeshLab's
``compute_coord_linear_morphing`` at 100% (exact), face normals and face
quality through per-face custom attributes and
``compute_normal_by_function_per_face`` / ``compute_scalar_by_function_per_face``.
That keeps the mesh in its layer: same id, label, position in the set,
connectivity, colours, texture coordinates, selection and other attributes;
positions are copied exactly (double precision). Side effects to know about:

- each vertex write uses up one mesh id (PyMeshLab never reuses ids), so a
  mesh loaded afterwards does not get the next consecutive id: use
  ``ms.current_mesh_id()`` after loading instead of counting;
- helper per-face custom attributes named ``mrnn_*`` stay on the mesh (PyMeshLab
  cannot delete custom attributes; they are not written to files);
- the helper filter calls are recorded in the MeshSet's filter script.

By-name calls
-------------
:func:`register` makes ``ms.apply_filter("apply_coord_rnn_denoising", ...)``
and ``ms.apply_coord_rnn_denoising(...)`` work on every MeshSet; PyMeshLab's
own filters are untouched. :func:`unregister` restores PyMeshLab.
"""

from __future__ import annotations

import logging
import threading
import time

import numpy as np

from . import io as _io
from ._meshset import (
    apply_moves,
    bbox_diagonal,
    check_mesh_id,
    check_meshset,
    mesh_arrays,
    mesh_length,
    pymeshlab_module,
    selection_mask,
    write_face_colors,
    write_face_quality,
)
from .geometry import mean_centroid_distance, mean_edge_length
from . import stage_filters as _stage_filters
from .model_cache import resolve_model
from .stage_filters import (apply_coord_vertex_update_per_face_normals, compute_descriptor_rnn_per_face,
                            compute_normal_rnn_per_face)
from .validation import MeshValidationError, check_int, check_memory, check_nonnegative

__all__ = [
    "FILTERS",
    "apply_coord_rnn_denoising",
    "compute_normal_rnn_per_face",
    "compute_descriptor_rnn_per_face",
    "apply_coord_vertex_update_per_face_normals",
    "apply_coord_gaussian_noise",
    "apply_coord_impulsive_noise",
    "apply_coord_scan_noise",
    "apply_coord_bilateral_normal_denoising",
    "apply_coord_guided_normal_denoising",
    "get_mean_angular_error",
    "get_symmetric_hausdorff_distance",
    "compute_scalar_angular_error_per_face",
    "resolve_model",
    "load_meshset",
    "load_arrays",
    "keep_cwd",
    "register",
    "unregister",
    "is_registered",
]

log = logging.getLogger(__name__)

DENOISE_BYTES_PER_FACE = _stage_filters.DENOISE_BYTES_PER_FACE
"""Peak memory of the learned cascade per face, MeshSet included (measured about 3 KB)."""

CLASSICAL_BYTES_PER_FACE = 2048
"""Peak memory of BNF / GNF per face, MeshSet included (measured about 1.3 KB)."""


# --------------------------------------------------------------------------------------
# MeshSet access (reading and writing the current mesh: _meshset.py)
# --------------------------------------------------------------------------------------


# PyMeshLab loading lives in the I/O module; re-exported here for scripts.
keep_cwd = _io.keep_cwd
load_meshset = _io.load_meshset


def load_arrays(path) -> tuple[np.ndarray, np.ndarray]:
    """:func:`meshlab_rnn.io.load_mesh` (kept as a name scripts already use)."""
    return _io.load_mesh(path)


# --------------------------------------------------------------------------------------
# Filters
# --------------------------------------------------------------------------------------


def apply_coord_rnn_denoising(ms, model=None, *, vertex_iterations=None, vertex_update=None, fidelity=None,
                              selected: bool = False, specialist: str | None = None) -> dict:
    """Denoise the current mesh with the learned cascade, in place (same layer, label and id).

    Parameters
    ----------
    ms : pymeshlab.MeshSet
    model : None, str, os.PathLike or model
        None: the shipped default model; a model name (``"scan"``); a path to a saved
        model; or a loaded model (anything with ``denoise``/``predict_normals``).
    vertex_iterations : int, optional
        Iterations of the final vertex update; None uses the model's own
        setting. Eq 13 steps, or with the solve the cap on its conjugate-gradient
        iterations (see :meth:`meshlab_rnn.cascade.CascadeDenoiser.denoise`); 0 skips it.
    vertex_update : {"eq13", "solve"}, optional
        The final vertex update: the paper's Eq 13 iterations, or the converged
        least-squares fit (:func:`meshlab_rnn.vertex_update.solve_vertices`);
        None uses the model's own (validated) choice.
    fidelity : float, optional
        Fidelity weight of the ``"solve"`` update; None uses the model's own.
        Refused when the final update is Eq 13 (it would have no effect).
    selected : bool
        Only move the vertices of the selected faces.
    specialist : str, optional
        With a model of specialists (the shipped ones): use this one for the whole mesh
        (``"organic"`` or ``"cad"``) instead of the model's own per-face mixture or route.

    Returns
    -------
    dict
        ``moved_vertices``, ``max_displacement``, ``mean_displacement``, ``seconds``,
        ``vertex_solve``: None when the final update was not the solve, else
        its report (``converged``, ``iterations``, ``relative_residual``,
        ``fallback``, ``self_check``...; see :func:`meshlab_rnn.vertex_update.solve_vertices`);
        ``fallback``: None, or the solve's fallback ("input": the model's self-check predicted
        harm, or the solve failed, and the mesh keeps its positions; "smooth": the self-check
        predicted harm and the mesh is the input gently smoothed, a model with
        ``fallback="smooth"``; both also logged as a warning);
        with a model of specialists also ``route``: ``mode`` (mixture, routed or forced),
        ``expert`` (the larger share) and ``share`` (fraction of the surface per specialist).

    Raises
    ------
    ValueError
        Empty MeshSet, a mesh without triangles, an unknown model (``ModelError``),
        an option the model's configuration would ignore,
        a mesh too large for the available memory (``MeshTooLargeError``, before any work).
    """
    t0 = time.perf_counter()
    mesh = check_meshset(ms)
    V, F = mesh_arrays(mesh)
    check_memory(F.shape[0], bytes_per_face=DENOISE_BYTES_PER_FACE, what=f"mesh {mesh.label()!r}")
    if vertex_iterations is not None:
        vertex_iterations = check_int(vertex_iterations, "vertex_iterations")
    mask = selection_mask(mesh, F, selected)
    from .routing import with_inference_params

    from .vertex_update import solve_reports

    mdl = with_inference_params(resolve_model(model), vertex_update=vertex_update, fidelity=fidelity)
    kw = {}
    if specialist is not None:
        if not hasattr(mdl, "experts"):
            raise ValueError(f"specialist={specialist!r} needs a model of specialists; this model is a single cascade")
        kw["specialist"] = specialist
    from .mixture import route_reports

    with solve_reports() as solves, route_reports() as routes:  # this call's own, whatever other threads do
        V_new = np.asarray(mdl.denoise(V, F, vertex_iterations=vertex_iterations, **kw), dtype=np.float64)
    out = apply_moves(ms, V, V_new, mask, t0)
    out["vertex_solve"] = solves[-1] if solves else None
    out["fallback"] = out["vertex_solve"]["fallback"] if solves else None
    route = routes[-1] if routes else None
    if route is not None:
        out["route"] = {"mode": route["mode"], "expert": route["expert"],
                        "share": {k: round(float(v), 4) for k, v in route["share"].items()}}
    return out


def _noise_common(ms, fn, *, level, selected, **kw) -> dict:
    """Read the current mesh, resolve ``level`` against it (see :func:`mesh_length`), add ``fn``'s noise."""
    t0 = time.perf_counter()
    mesh = check_meshset(ms)
    V, F = mesh_arrays(mesh)
    lvl = mesh_length(level, scale=mean_edge_length(V, F), diag=bbox_diagonal(V), name="level")
    mask = selection_mask(mesh, F, selected)
    V_new = np.asarray(fn(V, F, level=lvl, **kw), dtype=np.float64)
    return apply_moves(ms, V, V_new, mask, t0)


def apply_coord_gaussian_noise(
    ms, *, level=0.2, seed=None, direction: str = "normal", selected: bool = False, correlation_length: float = 0.0
) -> dict:
    """Add zero-mean Gaussian noise to the current mesh (see :func:`meshlab_rnn.noise.gaussian_noise`).

    Parameters
    ----------
    ms : pymeshlab.MeshSet
    level : float, pymeshlab.PureValue or pymeshlab.PercentageValue
        Standard deviation: a float is a multiple of the mean edge length (the benchmark
        convention), a PureValue an absolute length, a PercentageValue a percentage of
        the bounding-box diagonal.
    seed : int, optional
        Random seed; None draws fresh noise.
    direction : {"normal", "random"}
        Along the vertex normals, or in random directions.
    selected : bool
        Only displace the vertices of the selected faces.
    correlation_length : float
        Spatial correlation length of the noise in mean edge lengths (0: white noise, the
        default); a real depth camera's error is correlated over several edges.

    Returns
    -------
    dict
        ``moved_vertices``, ``max_displacement``, ``mean_displacement``, ``seconds``.

    Raises
    ------
    ValueError
        On an empty MeshSet or invalid parameters.
    """
    from .noise import gaussian_noise

    return _noise_common(ms, gaussian_noise, level=level, selected=selected, direction=direction, seed=seed,
                         correlation_length=correlation_length)


def apply_coord_impulsive_noise(
    ms, *, level=0.5, fraction: float = 0.1, seed=None, direction: str = "normal", selected: bool = False
) -> dict:
    """Displace a random fraction of the vertices (see :func:`meshlab_rnn.noise.impulsive_noise`).

    Parameters
    ----------
    ms : pymeshlab.MeshSet
    level : float, pymeshlab.PureValue or pymeshlab.PercentageValue
        Impulse standard deviation (as for :func:`apply_coord_gaussian_noise`).
    fraction : float
        Fraction of the vertices displaced, in [0, 1].
    seed : int, optional
    direction : {"normal", "random"}
    selected : bool
        Only displace the vertices of the selected faces.

    Returns
    -------
    dict
        As for :func:`apply_coord_gaussian_noise`.

    Raises
    ------
    ValueError
        On an empty MeshSet or invalid parameters.
    """
    from .noise import impulsive_noise

    return _noise_common(
        ms, impulsive_noise, level=level, selected=selected, fraction=fraction, direction=direction, seed=seed
    )


def apply_coord_scan_noise(ms, *, level=0.3, view_direction=None, seed=None, selected: bool = False) -> dict:
    """Add scanner-like noise (see ``meshlab_rnn.noise.scan_noise``, when available).

    Parameters
    ----------
    ms : pymeshlab.MeshSet
    level : float, pymeshlab.PureValue or pymeshlab.PercentageValue
        Noise magnitude (as for :func:`apply_coord_gaussian_noise`).
    view_direction : array_like of 3 floats, optional
        The scanner's viewing direction; None lets the noise model choose.
    seed : int, optional
    selected : bool

    Returns
    -------
    dict
        As for :func:`apply_coord_gaussian_noise`.

    Raises
    ------
    ValueError
        If this installation has no scan noise model, or on invalid parameters.
    """
    try:
        from .noise import scan_noise
    except ImportError:
        raise ValueError("scan noise is not available in this version of meshlab-rnn") from None
    return _noise_common(ms, scan_noise, level=level, selected=selected, view_direction=view_direction, seed=seed)


def _classical(ms, fn, sigma_s, sigma_r, normal_iterations, vertex_iterations, selected) -> dict:
    t0 = time.perf_counter()
    mesh = check_meshset(ms)
    V, F = mesh_arrays(mesh)
    check_memory(F.shape[0], bytes_per_face=CLASSICAL_BYTES_PER_FACE, what=f"mesh {mesh.label()!r}")
    mask = selection_mask(mesh, F, selected)
    s = mesh_length(sigma_s, scale=mean_centroid_distance(V, F), diag=bbox_diagonal(V), name="sigma_s")
    V_new = fn(
        V,
        F,
        sigma_s=s,
        sigma_r=sigma_r,
        normal_iterations=normal_iterations,
        vertex_iterations=vertex_iterations,
    )
    return apply_moves(ms, V, V_new, mask, t0)


def apply_coord_bilateral_normal_denoising(
    ms,
    *,
    sigma_s=1.0,
    sigma_r: float = 0.35,
    normal_iterations: int = 20,
    vertex_iterations: int = 10,
    selected: bool = False,
) -> dict:
    """Bilateral normal filtering (BNF) and vertex update, in place on the current mesh.

    Parameters
    ----------
    ms : pymeshlab.MeshSet
    sigma_s : float, pymeshlab.PureValue or pymeshlab.PercentageValue
        Spatial sigma: a float is a multiple of the mean adjacent-centroid distance, a
        PureValue an absolute length, a PercentageValue a percentage of the bbox diagonal.
    sigma_r : float
        Range sigma on normal differences.
    normal_iterations, vertex_iterations : int
        Iterations of the normal filter and of the vertex update.
    selected : bool
        Only move the vertices of the selected faces.

    Returns
    -------
    dict
        ``moved_vertices``, ``max_displacement``, ``mean_displacement``, ``seconds``.

    Raises
    ------
    ValueError
        On an empty MeshSet or invalid parameters.
    """
    from .classical import denoise_bnf

    return _classical(ms, denoise_bnf, sigma_s, sigma_r, normal_iterations, vertex_iterations, selected)


def apply_coord_guided_normal_denoising(
    ms,
    *,
    sigma_s=1.0,
    sigma_r: float = 0.35,
    normal_iterations: int = 20,
    vertex_iterations: int = 10,
    selected: bool = False,
) -> dict:
    """Guided mesh normal filtering (GNF, Zhang et al. 2015) and vertex update, in place on the current mesh.

    Each normal-filter pass is followed by ``vertex_iterations`` of the vertex
    update (:func:`meshlab_rnn.classical.denoise_gnf`). Parameters and returned
    dict as for :func:`apply_coord_bilateral_normal_denoising`; ``sigma_r`` is
    on guidance-normal differences.

    Raises
    ------
    ValueError
        On an empty MeshSet or invalid parameters.
    """
    from .classical import denoise_gnf

    return _classical(ms, denoise_gnf, sigma_s, sigma_r, normal_iterations, vertex_iterations, selected)


def _angular_errors_vs(ms, reference_mesh, *, write: bool = False) -> np.ndarray:
    from .metrics import angular_errors

    mesh = check_meshset(ms)
    ref_id = check_mesh_id(ms, reference_mesh)
    V, F = mesh_arrays(mesh, read_only=not write)
    Vr, Fr = mesh_arrays(ms.mesh(ref_id), "reference mesh", read_only=True)
    if Vr.shape != V.shape or Fr.shape != F.shape or not np.array_equal(Fr, F):
        raise MeshValidationError(
            f"the angular error needs the same connectivity: current mesh has {V.shape[0]} vertices and "
            f"{F.shape[0]} faces, reference mesh {ref_id} has {Vr.shape[0]} vertices and {Fr.shape[0]} faces"
            + ("" if Fr.shape != F.shape else " (or a different face order)")
        )
    return angular_errors(V, F, Vr, Fr)


def get_mean_angular_error(ms, *, reference_mesh: int) -> dict:
    """Angular error (paper Eq 14) of the current mesh's face normals against a reference mesh.

    Parameters
    ----------
    ms : pymeshlab.MeshSet
    reference_mesh : int
        Id of the ground-truth mesh in ``ms``; it must have the current mesh's connectivity.

    Returns
    -------
    dict
        ``mean``, ``median``, ``max`` (degrees), ``faces`` (faces scored) and
        ``degenerate_faces`` (faces left out: zero area in the reference, so no
        ground-truth normal; see :func:`meshlab_rnn.metrics.angular_errors`).

    Raises
    ------
    ValueError
        On an unknown mesh id or different connectivity.
    """
    from .metrics import angular_summary

    return angular_summary(_angular_errors_vs(ms, reference_mesh))


def get_symmetric_hausdorff_distance(ms, *, reference_mesh: int, sampled: bool = True, samples=None) -> dict:
    """Symmetric Hausdorff distances (paper Eq 15-16) of the current mesh to a reference mesh.

    Parameters
    ----------
    ms : pymeshlab.MeshSet
    reference_mesh : int
        Id of the reference mesh in ``ms`` (any connectivity).
    sampled : bool
        Also compute the surface-sampled distance (PyMeshLab sampling; slower).
    samples : int, optional
        Surface samples per direction (see :func:`meshlab_rnn.metrics.surface_hausdorff`).

    Returns
    -------
    dict
        ``vertex_hausdorff``, ``surface_hausdorff`` (only when ``sampled``) and
        ``diag_mesh`` (the reference's bounding-box diagonal, to make them relative).

    Raises
    ------
    ValueError
        On an unknown mesh id or a mesh without triangles.
    """
    from .metrics import surface_hausdorff, vertex_hausdorff

    mesh = check_meshset(ms)
    ref_id = check_mesh_id(ms, reference_mesh)
    V, F = mesh_arrays(mesh, read_only=True)
    Vr, Fr = mesh_arrays(ms.mesh(ref_id), "reference mesh", read_only=True)
    out = {"vertex_hausdorff": vertex_hausdorff(V, Vr)}
    if sampled:
        out["surface_hausdorff"] = surface_hausdorff(V, F, Vr, Fr, samples=samples)
    out["diag_mesh"] = bbox_diagonal(Vr)
    return out


def compute_scalar_angular_error_per_face(
    ms, *, reference_mesh: int, colorize: bool = True, max_angle=None, colormap: str = "inferno"
) -> dict:
    """Store the per-face angular error (degrees) against a reference as face quality.

    For viewing in MeshLab: the error becomes the face quality (scalar) of the
    current mesh, and with ``colorize`` the face colour, on the package's one
    error scale (:data:`meshlab_rnn.render.ERROR_CMAP`, inferno: dark = small,
    bright yellow = large), the scale of the benchmark pictures; or on one of
    PyMeshLab's own ramps (``compute_color_from_scalar_per_face``).

    Parameters
    ----------
    ms : pymeshlab.MeshSet
    reference_mesh : int
        Id of the ground-truth mesh; it must have the current mesh's connectivity.
    colorize : bool
        Also set face colours from the error.
    max_angle : float, optional
        Angle (degrees) at the top of the colour ramp; None: the largest error.
    colormap : str
        ``"inferno"`` (default, the package's scale), or any colormap of PyMeshLab's
        ``compute_color_from_scalar_per_face`` (e.g. ``"RGB"``: red small, blue large; ``"Viridis"``).

    Returns
    -------
    dict
        ``mean``, ``median``, ``max`` (degrees), ``faces``, ``degenerate_faces`` (as for
        :func:`get_mean_angular_error`; their quality is 0), and ``max_angle`` used for colours.

    Raises
    ------
    ValueError
        On an unknown mesh id or different connectivity.
    """
    from .metrics import angular_summary

    e = _angular_errors_vs(ms, reference_mesh, write=True)
    out = angular_summary(e)
    e0 = np.nan_to_num(e, nan=0.0)  # a face without a reference normal: quality 0
    write_face_quality(ms, e0)
    top = out["max"] if max_angle is None else check_nonnegative(max_angle, "max_angle")
    if colorize and colormap == "inferno":
        from .render import error_colors  # at the call: render is not needed by the other filters

        write_face_colors(ms, error_colors(e0, vmax=max(top, 1e-9)))
    elif colorize:
        ms.compute_color_from_scalar_per_face(minval=0.0, maxval=max(top, 1e-9), colormap=colormap)
    return {**out, "max_angle": top}


FILTERS = {
    f.__name__: f
    for f in (
        apply_coord_rnn_denoising,
        compute_normal_rnn_per_face,
        compute_descriptor_rnn_per_face,
        apply_coord_vertex_update_per_face_normals,
        apply_coord_gaussian_noise,
        apply_coord_impulsive_noise,
        apply_coord_scan_noise,
        apply_coord_bilateral_normal_denoising,
        apply_coord_guided_normal_denoising,
        get_mean_angular_error,
        get_symmetric_hausdorff_distance,
        compute_scalar_angular_error_per_face,
    )
}
"""Our filters by name, for :func:`register` and the CLI."""


# --------------------------------------------------------------------------------------
# By-name registration on pymeshlab.MeshSet
# --------------------------------------------------------------------------------------

_state: dict = {"original": None, "methods": []}
_reg_lock = threading.Lock()


def _method(fn):
    def method(self, *args, **kwargs):
        return fn(self, *args, **kwargs)

    method.__name__ = fn.__name__
    method.__qualname__ = f"MeshSet.{fn.__name__}"
    method.__doc__ = fn.__doc__
    method._meshlab_rnn = True
    return method


def is_registered() -> bool:
    """Whether :func:`register` is in effect."""
    return _state["original"] is not None


def register() -> list[str]:
    """Make our filters callable by name on every ``pymeshlab.MeshSet``.

    After it, ``ms.apply_filter("apply_coord_rnn_denoising", model="scan")`` and
    ``ms.apply_coord_rnn_denoising(model="scan")`` work. ``MeshSet.apply_filter``
    is wrapped: names of ours go to our callables, every other name (all of
    PyMeshLab's own filters) to PyMeshLab unchanged. A name PyMeshLab itself
    defines is never shadowed. Calling it again does nothing.

    Returns
    -------
    list of str
        The names registered.
    """
    pymeshlab = pymeshlab_module()
    MeshSet = pymeshlab.MeshSet
    with _reg_lock:
        if _state["original"] is not None:
            return sorted(_state["methods"])
        native = set(pymeshlab.filter_list())
        ours = {name: fn for name, fn in FILTERS.items() if name not in native}
        for name in set(FILTERS) - set(ours):
            log.warning("PyMeshLab defines a filter %r itself; keeping PyMeshLab's", name)
        original = MeshSet.apply_filter

        def apply_filter(self, filter_name, **kwargs):
            fn = ours.get(filter_name)
            if fn is None:
                return original(self, filter_name, **kwargs)
            return fn(self, **kwargs)

        apply_filter.__doc__ = original.__doc__
        apply_filter.__name__ = "apply_filter"
        apply_filter._meshlab_rnn = True
        MeshSet.apply_filter = apply_filter
        added = []
        for name, fn in ours.items():
            if name in MeshSet.__dict__ and not getattr(MeshSet.__dict__[name], "_meshlab_rnn", False):
                log.warning("pymeshlab.MeshSet already has an attribute %r; not replacing it", name)
                continue
            setattr(MeshSet, name, _method(fn))
            added.append(name)
        _state["original"] = original
        _state["methods"] = added
        log.debug("registered %d meshlab-rnn filters on pymeshlab.MeshSet", len(added))
        return sorted(added)


def unregister() -> None:
    """Undo :func:`register`: PyMeshLab's ``apply_filter`` is restored and our methods removed."""
    pymeshlab = pymeshlab_module()
    MeshSet = pymeshlab.MeshSet
    with _reg_lock:
        if _state["original"] is None:
            return
        MeshSet.apply_filter = _state["original"]
        for name in _state["methods"]:
            if getattr(MeshSet.__dict__.get(name), "_meshlab_rnn", False):
                delattr(MeshSet, name)
        _state["original"] = None
        _state["methods"] = []
