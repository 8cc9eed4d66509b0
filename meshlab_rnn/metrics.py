"""Error metrics: mean angular error (paper Eq 14) and Hausdorff distances (Eq 15-16)."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from .geometry import _unit_face_normals
from .validation import MeshValidationError, check_face_vectors, check_mesh, check_vertices

__all__ = [
    "angular_errors",
    "normal_angular_errors",
    "mean_angular_error",
    "vertex_hausdorff",
    "surface_hausdorff",
]


def normal_angular_errors(N, N_ref) -> np.ndarray:
    """Angle in degrees between corresponding unit vectors.

    Parameters
    ----------
    N, N_ref : array_like, shape (m, 3)
        Normals; rows are normalised here, a zero row counts as 90 degrees off.

    Returns
    -------
    numpy.ndarray, shape (m,), float64

    Raises
    ------
    MeshValidationError
        If the shapes differ or values are not finite.
    """
    N_ref = np.asarray(N_ref)
    if N_ref.ndim != 2:
        raise MeshValidationError(f"N_ref must have shape (m, 3), got shape {N_ref.shape}")
    N_ref = check_face_vectors(N_ref, N_ref.shape[0], name="N_ref")
    N = check_face_vectors(N, N_ref.shape[0], name="N")
    na, nb = np.linalg.norm(N, axis=1, keepdims=True), np.linalg.norm(N_ref, axis=1, keepdims=True)
    a = N / np.maximum(na, 1e-300)
    b = N_ref / np.maximum(nb, 1e-300)
    # atan2(|a x b|, a.b) rather than arccos(a.b): exact 0 for equal normals, accurate near 0 and 180
    e = np.degrees(np.arctan2(np.linalg.norm(np.cross(a, b), axis=1), np.einsum("ij,ij->i", a, b)))
    e[(na[:, 0] == 0) | (nb[:, 0] == 0)] = 90.0
    return e


def angular_errors(V, F, V_ref, F_ref=None) -> np.ndarray:
    """Per-face angle in degrees between face normals of two meshes with the same connectivity.

    Parameters
    ----------
    V : array_like, shape (n, 3)
        Vertices of the mesh to score.
    F : array_like, shape (m, 3)
    V_ref : array_like, shape (n, 3)
        Vertices of the reference (ground-truth) mesh.
    F_ref : array_like, shape (m, 3), optional
        Reference faces; must equal ``F`` when given.

    Returns
    -------
    numpy.ndarray, shape (m,), float64

    Raises
    ------
    MeshValidationError
        If the meshes are invalid or their connectivity differs.
    """
    V, F = check_mesh(V, F)
    V_ref = check_vertices(V_ref, name="V_ref")
    if V_ref.shape != V.shape:
        raise MeshValidationError(f"V_ref has shape {V_ref.shape} but V has shape {V.shape}")
    if F_ref is not None:
        F_ref = np.asarray(F_ref)
        if F_ref.shape != F.shape or not np.array_equal(F_ref, F):
            raise MeshValidationError(f"F_ref (shape {F_ref.shape}) differs from F (shape {F.shape})")
    return normal_angular_errors(_unit_face_normals(V, F)[0], _unit_face_normals(V_ref, F)[0])


def mean_angular_error(V, F, V_ref, F_ref=None) -> float:
    """Mean angular error in degrees (Eq 14); see :func:`angular_errors` for the arguments.

    Raises
    ------
    MeshValidationError
        If the meshes are invalid or their connectivity differs.
    """
    return float(angular_errors(V, F, V_ref, F_ref).mean())


def vertex_hausdorff(V, V_ref) -> float:
    """Symmetric vertex-to-vertex Hausdorff distance (Eq 15-16).

    Parameters
    ----------
    V : array_like, shape (n, 3)
    V_ref : array_like, shape (k, 3)

    Returns
    -------
    float

    Raises
    ------
    MeshValidationError
        If either point set is invalid.
    """
    V = check_vertices(V, name="V")
    V_ref = check_vertices(V_ref, name="V_ref")
    d1 = cKDTree(V_ref).query(V)[0].max()
    d2 = cKDTree(V).query(V_ref)[0].max()
    return float(max(d1, d2))


def _referenced(V: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The mesh without its unreferenced vertices (new arrays; faces renumbered)."""
    used, F_new = np.unique(F, return_inverse=True)
    if used.size == V.shape[0]:
        return V, F
    return V[used], F_new.reshape(F.shape).astype(np.int64)


def surface_hausdorff(V, F, V_ref, F_ref, *, samples: int | None = None) -> float:
    """Symmetric surface-sampled Hausdorff distance with PyMeshLab's ``get_hausdorff_distance``.

    Each mesh is sampled (vertices and faces) and the distance to the other
    surface measured, in both directions; the larger maximum is returned.
    Unreferenced vertices are not part of a surface and are left out (PyMeshLab
    would sample them as points, so a scan with stray points against itself
    would not give 0). A distance under the single-precision rounding of
    PyMeshLab's samples (``4 x float32 eps``, 4.8e-7, times the largest
    coordinate magnitude) is returned as 0.

    Parameters
    ----------
    V, F : array_like
        The mesh to score.
    V_ref, F_ref : array_like
        The reference mesh.
    samples : int, optional
        Surface samples per direction; default ``max(10 * n_vertices, 10000)``.

    Returns
    -------
    float

    Raises
    ------
    MeshValidationError
        If either mesh is invalid.
    """
    import pymeshlab

    from .io import meshset_from_arrays

    V, F = _referenced(*check_mesh(V, F))
    V_ref, F_ref = _referenced(*check_mesh(V_ref, F_ref, v_name="V_ref", f_name="F_ref"))
    ms = meshset_from_arrays((V, F), (V_ref, F_ref))
    diag = float(np.linalg.norm(np.ptp(np.vstack([V, V_ref]), axis=0)))
    # maxdist defaults to 50% of the bbox diagonal and silently drops farther samples.
    maxdist = pymeshlab.PureValue(2.0 * diag + 1e-12)
    out = []
    for a, b, n in ((0, 1, V.shape[0]), (1, 0, V_ref.shape[0])):
        k = samples if samples is not None else max(10 * n, 10000)
        r = ms.get_hausdorff_distance(
            sampledmesh=a, targetmesh=b, samplevert=True, sampleface=True, samplenum=int(k), maxdist=maxdist
        )
        out.append(r["max"])
    h = float(max(out))
    # PyMeshLab's samples carry single-precision rounding (about 1e-7 x the coordinates'
    # magnitude, seen up to 0.5 of that): below 4 of it there is no distance, a mesh against itself is 0.
    scale = float(np.abs(np.vstack([V, V_ref])).max())
    return 0.0 if h <= max(1e-12 * diag, 4.0 * np.finfo(np.float32).eps * scale) else h
