"""The MeshSet access helpers of :mod:`meshlab_rnn.meshset_filters` (package-internal).

Reading a MeshSet's current mesh as arrays (checked, compacted or copied), and writing
vertex positions, face normals, face quality and face colours back into it in place,
through PyMeshLab's own filters (see the module docstring of
:mod:`meshlab_rnn.meshset_filters`, "Writing in place"); mesh-relative lengths.
"""

from __future__ import annotations

import itertools
import logging
import numbers
import os
import threading
import time

import numpy as np

from .validation import MeshValidationError, check_nonnegative

# The edge's logger: these helpers log as the filters that call them always did.
log = logging.getLogger("meshlab_rnn.meshset_filters")


def pymeshlab_module():
    import pymeshlab

    return pymeshlab


def check_meshset(ms):
    """Return the current mesh of ``ms``, raising ``ValueError`` for anything unusable."""
    pymeshlab = pymeshlab_module()
    if not isinstance(ms, pymeshlab.MeshSet):
        raise TypeError(f"ms must be a pymeshlab.MeshSet, got {type(ms).__name__}")
    if ms.mesh_number() == 0:
        raise ValueError("the MeshSet is empty: load or add a mesh first")
    cid = ms.current_mesh_id()
    if not ms.mesh_id_exists(cid):  # PyMeshLab segfaults on a stale id; never touch it
        raise ValueError(f"the MeshSet has no valid current mesh (current id {cid}); call ms.set_current_mesh(id)")
    return ms.current_mesh()


def check_mesh_id(ms, mesh_id, name: str = "reference_mesh") -> int:
    """Validate a mesh id of ``ms`` (PyMeshLab segfaults on an id that does not exist)."""
    if isinstance(mesh_id, bool) or not isinstance(mesh_id, numbers.Integral):
        raise ValueError(f"{name} must be an integer mesh id, got {mesh_id!r}")
    mesh_id = int(mesh_id)
    if mesh_id < 0 or not ms.mesh_id_exists(mesh_id):
        ids = mesh_ids(ms)
        raise ValueError(f"{name}={mesh_id} is not a mesh of this MeshSet (mesh ids: {ids})")
    return mesh_id


def mesh_ids(ms) -> list[int]:
    ids, k = [], 0
    # ids are never reused and grow monotonically; scan until all meshes are found
    n = ms.mesh_number()
    while len(ids) < n and k < 100000:
        if ms.mesh_id_exists(k):
            ids.append(k)
        k += 1
    return ids


def ensure_compact(mesh) -> None:
    if not mesh.is_compact():
        log.info("compacting mesh %r (it holds deleted elements) before writing attributes", mesh.label())
        mesh.compact()


def mesh_arrays(mesh, what: str = "mesh", *, read_only: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """(V float64, F int64) of a pymeshlab.Mesh, raising ValueError for meshes without triangles.

    A mesh holding deleted elements must be compacted to be read, which renumbers
    its vertices: a filter that writes the mesh does that (documented); with
    ``read_only`` (the ``get_*`` filters, a reference mesh) a copy in a scratch
    MeshSet is compacted instead, and the caller's mesh and MeshSet stay as they were.
    """
    if mesh.face_number() == 0:
        kind = "a point cloud" if mesh.vertex_number() else "empty"
        raise MeshValidationError(f"{what} {mesh.label()!r} (id {mesh.id()}) has no triangles: it is {kind}")
    scratch = None
    if read_only:
        if not mesh.is_compact():
            scratch = pymeshlab_module().MeshSet()  # kept alive until the arrays are copied out
            scratch.add_mesh(mesh, "mrnn_readonly_copy")
            mesh = scratch.current_mesh()
            mesh.compact()
    else:
        ensure_compact(mesh)
    V = np.array(mesh.vertex_matrix(), dtype=np.float64)
    F = np.array(mesh.face_matrix(), dtype=np.int64)
    if not np.isfinite(V).all():
        bad = int((~np.isfinite(V)).any(axis=1).sum())
        raise MeshValidationError(f"{what} {mesh.label()!r} has {bad} vertices with NaN or inf coordinates")
    if not np.ptp(V[F.ravel()], axis=0).any():
        raise MeshValidationError(f"{what} {mesh.label()!r} has no extent: all its faces collapse to one point")
    return V, F


_counter = itertools.count()
_counter_lock = threading.Lock()


def scratch_names(prefix: str) -> tuple[str, str, str]:
    # Custom attribute names cannot be reused on a mesh (PyMeshLab refuses an existing
    # name and cannot delete one), so each write gets fresh names.
    with _counter_lock:
        k = next(_counter)
    tag = f"mrnn_{prefix}_{os.getpid()}_{k}"
    return f"{tag}_x", f"{tag}_y", f"{tag}_z"


def write_vertices(ms, V_new: np.ndarray) -> None:
    """Set the current mesh's vertex positions exactly, keeping the mesh in its layer.

    The new positions go into a temporary mesh of the set, and PyMeshLab's
    ``compute_coord_linear_morphing`` at 100% copies them (exactly) onto the
    current mesh; the temporary mesh is then deleted. Per-vertex custom
    attributes are deliberately not used as the carrier: PyMeshLab 2025.7
    segfaults in per-vertex function filters (``compute_coord_by_function``,
    ``compute_scalar_by_function_per_vertex``) on a copy (``ms.add_mesh``) of a
    mesh that has any, and they cannot be deleted. The cost: each call uses up
    one mesh id of the set.
    """
    pymeshlab = pymeshlab_module()
    mesh = ms.current_mesh()
    ensure_compact(mesh)
    V_new = np.asarray(V_new, dtype=np.float64)
    if V_new.shape != (mesh.vertex_number(), 3) or not np.isfinite(V_new).all():
        raise MeshValidationError(
            f"new vertices must be finite with shape ({mesh.vertex_number()}, 3), got shape {V_new.shape}"
        )
    cid = ms.current_mesh_id()
    F = np.ascontiguousarray(mesh.face_matrix(), dtype=np.int32)
    carrier = pymeshlab.Mesh(vertex_matrix=np.ascontiguousarray(V_new), face_matrix=F)
    ms.add_mesh(carrier, f"mrnn_tmp_{cid}", set_as_current=True)
    tid = ms.current_mesh_id()
    try:
        ms.set_current_mesh(cid)
        ms.compute_coord_linear_morphing(targetmesh=tid, percentmorph=100.0)
    finally:
        if ms.mesh_id_exists(tid):
            ms.set_current_mesh(tid)
            ms.delete_current_mesh()
        ms.set_current_mesh(cid)
    # the morph recomputes normals and the bounding box of the mesh


def write_face_normals(ms, N: np.ndarray) -> None:
    mesh = ms.current_mesh()
    ensure_compact(mesh)
    N = np.asarray(N, dtype=np.float64)
    names = scratch_names("fn")
    for k, name in enumerate(names):
        mesh.add_face_custom_scalar_attribute(np.ascontiguousarray(N[:, k]), name)
    ms.compute_normal_by_function_per_face(x=names[0], y=names[1], z=names[2], onselected=False)


def write_face_quality(ms, q: np.ndarray) -> None:
    mesh = ms.current_mesh()
    ensure_compact(mesh)
    name = scratch_names("fq")[0]
    mesh.add_face_custom_scalar_attribute(np.ascontiguousarray(q, dtype=np.float64), name)
    ms.compute_scalar_by_function_per_face(q=name, normalize=False, map=False, onselected=False)


def write_face_colors(ms, rgb: np.ndarray) -> None:
    """Set the current mesh's face colours (RGB in [0, 1]); PyMeshLab has no colour setter, but a colour function."""
    mesh = ms.current_mesh()
    names = scratch_names("fc")
    for k, name in enumerate(names):
        mesh.add_face_custom_scalar_attribute(np.ascontiguousarray(np.round(rgb[:, k] * 255.0), dtype=np.float64), name)
    ms.compute_color_by_function_per_face(r=names[0], g=names[1], b=names[2], a="255", onselected=False)


def selection_mask(mesh, F: np.ndarray, selected: bool) -> np.ndarray | None:
    """Vertices that may move: None (all) or a bool mask of the vertices of selected faces."""
    if not selected:
        return None
    fsel = np.asarray(mesh.face_selection_array(), dtype=bool)
    mask = np.zeros(mesh.vertex_number(), dtype=bool)
    mask[F[fsel].ravel()] = True
    if not mask.any():
        log.warning("selected=True but no face of mesh %r is selected: nothing moves", mesh.label())
    return mask


def apply_moves(ms, V: np.ndarray, V_new: np.ndarray, mask: np.ndarray | None, t0: float) -> dict:
    if mask is not None:
        V_new = np.where(mask[:, None], V_new, V)
    if not np.isfinite(V_new).all():
        raise MeshValidationError("the filter produced NaN or inf vertex positions; the mesh was not changed")
    d = np.linalg.norm(V_new - V, axis=1)
    moved = d > 0
    if moved.any():
        write_vertices(ms, V_new)
    return {
        "moved_vertices": int(moved.sum()),
        "max_displacement": float(d.max()),
        "mean_displacement": float(d.mean()),
        "seconds": time.perf_counter() - t0,
    }


def mesh_length(value, *, scale: float, diag: float, name: str) -> float:
    """A mesh-relative length: a float (times ``scale``), PureValue (absolute) or PercentageValue (% of diag).

    Returned relative to ``scale``.
    """
    pymeshlab = pymeshlab_module()
    if isinstance(value, pymeshlab.PureValue):
        return check_nonnegative(float(value.value()), name) / scale
    if isinstance(value, pymeshlab.PercentageValue):
        return check_nonnegative(float(value.value()), name) / 100.0 * diag / scale
    return check_nonnegative(value, name)


def bbox_diagonal(V: np.ndarray) -> float:
    return float(np.linalg.norm(np.ptp(V, axis=0)))
