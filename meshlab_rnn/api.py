"""One call for array users: :func:`denoise` on numpy arrays, a ``trimesh.Trimesh`` or an Open3D mesh.

The same denoising as the MeshSet filter ``apply_coord_rnn_denoising`` (the same model cache,
settings and positions), without a MeshSet. A mesh object is recognised by its attributes, and
neither trimesh nor Open3D is imported unless such a mesh is given.
"""

from __future__ import annotations

import copy

import numpy as np

from .model_cache import resolve_model
from .stage_filters import DENOISE_BYTES_PER_FACE
from .validation import MeshValidationError, check_memory

__all__ = ["denoise"]

#: Options that go to the model's ``denoise`` call; every other option is an inference setting.
CALL_OPTIONS = ("vertex_iterations", "specialist")


def _is_trimesh(mesh) -> bool:
    return all(hasattr(mesh, a) for a in ("vertices", "faces", "copy"))  # trimesh has ``triangles`` too: (m, 3, 3)


def _is_open3d(mesh) -> bool:
    return all(hasattr(mesh, a) for a in ("vertices", "triangles")) and not hasattr(mesh, "faces")


def denoise(V, F=None, *, model=None, **options):
    """Denoise a mesh with the learned cascade: new positions, or a new mesh object of the same type.

    Parameters
    ----------
    V : array_like, shape (n, 3), or trimesh.Trimesh or open3d.geometry.TriangleMesh
        Vertex positions (then ``F`` is needed), or a mesh object (then ``F`` must be None).
    F : array_like, shape (m, 3), optional
        Triangle indices.
    model : None, str, os.PathLike or model
        None: the shipped default model; a shipped model's name (``"scan"``); a model file; or a
        loaded model.
    **options
        ``vertex_iterations`` and ``specialist`` as for
        :meth:`meshlab_rnn.routing.RoutedDenoiser.denoise`; any inference setting of
        :func:`meshlab_rnn.routing.with_inference_params` (:data:`meshlab_rnn.routing.INFERENCE_PARAMS`,
        e.g. ``vertex_update="eq13"``, ``fidelity=0.05``; the MeshSet filter takes these two of them).

    Returns
    -------
    numpy.ndarray, shape (n, 3), or a mesh object
        For arrays, the new positions (``V`` is not modified). For a mesh object, a new object of
        its type with the new positions and the same faces (the input is not modified).

    Raises
    ------
    MeshValidationError
        On invalid arrays, a mesh object with ``F``, an unknown option or one the model ignores, a mesh
        too large for the available memory (``MeshTooLargeError``, before any work).
    ValueError
        On an unknown model (``ModelError``).
    TypeError
        On a ``model`` that is no name, path or model.
    """
    if _is_trimesh(V) or _is_open3d(V):
        if F is not None:
            raise MeshValidationError("F must be None when V is a mesh object (its faces are used)")
        mesh = V
        faces = mesh.faces if _is_trimesh(mesh) else mesh.triangles
        V_new = denoise(np.asarray(mesh.vertices, dtype=np.float64), np.asarray(faces, dtype=np.int64), model=model,
                        **options)
        if _is_trimesh(mesh):
            out = mesh.copy()
            out.vertices = V_new
        else:  # Open3D: its vector type built from numpy, without importing open3d here
            out = copy.deepcopy(mesh)
            out.vertices = type(mesh.vertices)(V_new)
            # normals the input carried are the noisy mesh's: recompute them for the new positions
            for has, compute in (("has_vertex_normals", "compute_vertex_normals"),
                                 ("has_triangle_normals", "compute_triangle_normals")):
                if getattr(out, has, lambda: False)():
                    getattr(out, compute)()
        return out
    if F is None:
        raise MeshValidationError("F is needed with vertex arrays V (or pass a trimesh or Open3D mesh as V)")
    from .routing import with_inference_params

    call = {k: options.pop(k) for k in CALL_OPTIONS if k in options}
    n_faces = int(np.shape(F)[0]) if np.ndim(F) == 2 else 0
    check_memory(n_faces, bytes_per_face=DENOISE_BYTES_PER_FACE, what="the mesh")
    mdl = resolve_model(model)
    if call.get("specialist") is not None and not hasattr(mdl, "experts"):
        raise MeshValidationError(f"specialist={call['specialist']!r} needs a model of specialists; "
                                  "this model is a single cascade")
    if call.get("specialist") is None:
        call.pop("specialist", None)
    mdl = with_inference_params(mdl, **options)
    return np.asarray(mdl.denoise(V, F, **call), dtype=np.float64)
