"""The one input validator of the array core.

Every public function that takes a mesh as arrays calls :func:`check_mesh`
(or one of the small helpers below) first, so that bad input fails early with
a :class:`MeshValidationError` that names the argument and its shape, instead
of a NaN mesh or an ``IndexError`` deep inside numpy.
"""

from __future__ import annotations

import numbers
import os

import numpy as np

__all__ = [
    "MeshValidationError",
    "MeshTooLargeError",
    "available_memory",
    "check_memory",
    "check_mesh",
    "check_vertices",
    "check_faces",
    "check_face_vectors",
    "check_features",
    "check_positive",
    "check_nonnegative",
    "check_int",
]


class MeshValidationError(ValueError):
    """Raised when an array argument is not a valid mesh (or per-face field)."""


class MeshTooLargeError(MeshValidationError):
    """Raised, before any work, when a mesh would need more memory than is available."""


def available_memory() -> int | None:
    """Bytes of memory this process can still use, or None when unknown.

    The smaller of the system's available memory (``MemAvailable``) and the
    room left under the cgroup memory limit (containers, batch schedulers).
    """
    found = []
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    found.append(int(line.split()[1]) * 1024)
                    break
    except (OSError, ValueError):
        try:
            found.append(os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
        except (AttributeError, OSError, ValueError):
            pass
    try:
        with open("/sys/fs/cgroup/memory.max") as fh:
            limit = fh.read().strip()
        with open("/sys/fs/cgroup/memory.current") as fh:
            used = int(fh.read().strip())
        if limit != "max":
            found.append(max(int(limit) - used, 0))
    except (OSError, ValueError):
        pass
    return min(found) if found else None


def _gib(n: float) -> str:
    return f"{n / 2**30:.1f} GiB"


def check_memory(n_faces: int, *, bytes_per_face: int, what: str = "the mesh") -> int:
    """Refuse, up front, a mesh whose processing would not fit in the available memory.

    Parameters
    ----------
    n_faces : int
        Face count (declared by the file, or of the arrays).
    bytes_per_face : int
        Peak memory of the work per face.
    what : str
        Names the mesh in the message (e.g. ``"mesh scan.ply"``).

    Returns
    -------
    int
        The estimate in bytes.

    Raises
    ------
    MeshTooLargeError
        If the estimate exceeds :func:`available_memory`.
    """
    need = int(n_faces) * int(bytes_per_face)
    have = available_memory()
    if have is not None and need > have:
        raise MeshTooLargeError(
            f"{what} has {int(n_faces)} faces and needs about {_gib(need)} of memory, but only {_gib(have)} "
            "is available; simplify it first (e.g. PyMeshLab's meshing_decimation_quadric_edge_collapse) or split it"
        )
    return need


def _describe(a: np.ndarray) -> str:
    return f"shape {tuple(a.shape)} and dtype {a.dtype}"


def check_vertices(V, *, name: str = "V") -> np.ndarray:
    """Validate vertex positions and return them as float64.

    Parameters
    ----------
    V : array_like, shape (n, 3)
        Vertex positions, any real numeric dtype.
    name : str
        Argument name used in error messages.

    Returns
    -------
    numpy.ndarray, shape (n, 3), float64, C-contiguous
        ``V`` itself when it already is C-ordered float64, otherwise a converted
        copy. The input is never modified.

    Raises
    ------
    MeshValidationError
        If ``V`` is not a non-empty (n, 3) array of finite real numbers.
    """
    a = np.asarray(V)
    if a.ndim != 2 or a.shape[1] != 3:
        raise MeshValidationError(f"{name} must have shape (n, 3), got {_describe(a)}")
    if a.shape[0] == 0:
        raise MeshValidationError(f"{name} is empty: {_describe(a)}")
    if a.dtype == bool or not (np.issubdtype(a.dtype, np.floating) or np.issubdtype(a.dtype, np.integer)):
        raise MeshValidationError(f"{name} must be real numbers, got {_describe(a)}")
    # C order: results must not depend on the caller's memory layout (PyMeshLab hands out
    # Fortran-ordered matrices, and BLAS sums in another order for them).
    a = np.ascontiguousarray(a, dtype=np.float64)
    if not np.isfinite(a).all():
        bad = int((~np.isfinite(a)).any(axis=1).sum())
        raise MeshValidationError(f"{name} has {bad} row(s) with NaN or inf values ({_describe(a)})")
    return a


def check_faces(F, n_vertices: int, *, name: str = "F") -> np.ndarray:
    """Validate triangle indices and return them as int64.

    Parameters
    ----------
    F : array_like, shape (m, 3)
        Triangle vertex indices, any integer dtype.
    n_vertices : int
        Number of vertices the indices refer to.
    name : str
        Argument name used in error messages.

    Returns
    -------
    numpy.ndarray, shape (m, 3), int64

    Raises
    ------
    MeshValidationError
        If ``F`` is not a non-empty (m, 3) integer array with indices in
        ``[0, n_vertices)``.
    """
    a = np.asarray(F)
    if a.ndim != 2 or a.shape[1] != 3:
        raise MeshValidationError(f"{name} must have shape (m, 3), got {_describe(a)}")
    if a.shape[0] == 0:
        raise MeshValidationError(f"{name} is empty: {_describe(a)}")
    if a.dtype == bool or not np.issubdtype(a.dtype, np.integer):
        raise MeshValidationError(f"{name} must hold integer indices, got {_describe(a)}")
    a = np.ascontiguousarray(a, dtype=np.int64)
    lo, hi = int(a.min()), int(a.max())
    if lo < 0:
        raise MeshValidationError(f"{name} has a negative index ({lo}); {_describe(a)}")
    if hi >= n_vertices:
        raise MeshValidationError(
            f"{name} refers to vertex {hi} but V has only {n_vertices} vertices; {name} has {_describe(a)}"
        )
    return a


def check_mesh(V, F, *, v_name: str = "V", f_name: str = "F") -> tuple[np.ndarray, np.ndarray]:
    """Validate a triangle mesh given as arrays.

    Parameters
    ----------
    V : array_like, shape (n, 3)
        Vertex positions.
    F : array_like, shape (m, 3)
        Triangle indices into ``V``.

    Returns
    -------
    V : numpy.ndarray, shape (n, 3), float64
    F : numpy.ndarray, shape (m, 3), int64

    Raises
    ------
    MeshValidationError
        On a wrong shape or dtype, non-finite values, an empty array or an
        index out of range.
    """
    V = check_vertices(V, name=v_name)
    F = check_faces(F, V.shape[0], name=f_name)
    return V, F


def check_face_vectors(N, n_faces: int, *, name: str = "normals") -> np.ndarray:
    """Validate a per-face 3-vector field (for example face normals).

    Parameters
    ----------
    N : array_like, shape (m, 3)
    n_faces : int
        The number of faces ``m`` the field must have.

    Returns
    -------
    numpy.ndarray, shape (m, 3), float64

    Raises
    ------
    MeshValidationError
        If the shape does not match ``(n_faces, 3)`` or values are not finite.
    """
    a = np.asarray(N)
    if a.ndim != 2 or a.shape != (n_faces, 3):
        raise MeshValidationError(f"{name} must have shape ({n_faces}, 3), got {_describe(a)}")
    if a.dtype == bool or not (np.issubdtype(a.dtype, np.floating) or np.issubdtype(a.dtype, np.integer)):
        raise MeshValidationError(f"{name} must be real numbers, got {_describe(a)}")
    a = np.ascontiguousarray(a, dtype=np.float64)
    if not np.isfinite(a).all():
        raise MeshValidationError(f"{name} has NaN or inf values ({_describe(a)})")
    return a


def check_features(X, *, name: str = "X", n_features: int | None = None, multiple_of: int = 1) -> np.ndarray:
    """Validate a sample-by-feature matrix (descriptors) and return it as C-ordered float64.

    Parameters
    ----------
    X : array_like, shape (N, d)
    name : str
        Argument name used in error messages.
    n_features : int, optional
        Required ``d``.
    multiple_of : int
        ``d`` must be a positive multiple of this (3 for stacked normals).

    Returns
    -------
    numpy.ndarray, shape (N, d), float64

    Raises
    ------
    MeshValidationError
        On a wrong shape or dtype, an empty matrix, or NaN/inf values.
    """
    a = np.asarray(X)
    if a.ndim != 2 or a.shape[0] == 0 or a.shape[1] == 0 or a.shape[1] % multiple_of:
        what = f"a positive multiple of {multiple_of}" if multiple_of > 1 else "> 0"
        raise MeshValidationError(f"{name} must have shape (N, d) with N > 0 and d {what}, got {_describe(a)}")
    if a.dtype == bool or not (np.issubdtype(a.dtype, np.floating) or np.issubdtype(a.dtype, np.integer)):
        raise MeshValidationError(f"{name} must be real numbers, got {_describe(a)}")
    if n_features is not None and a.shape[1] != n_features:
        raise MeshValidationError(f"{name} has {a.shape[1]} features, expected {n_features}; {_describe(a)}")
    a = np.ascontiguousarray(a, dtype=np.float64)
    if not np.isfinite(a).all():
        raise MeshValidationError(f"{name} has NaN or inf values ({_describe(a)})")
    return a


def _check_real(value, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise MeshValidationError(f"{name} must be a real number, got {value!r}")
    value = float(value)
    if not np.isfinite(value):
        raise MeshValidationError(f"{name} must be finite, got {value!r}")
    return value


def check_positive(value, name: str) -> float:
    """Return ``value`` as float, raising :class:`MeshValidationError` unless it is finite and > 0."""
    value = _check_real(value, name)
    if value <= 0:
        raise MeshValidationError(f"{name} must be > 0, got {value!r}")
    return value


def check_nonnegative(value, name: str) -> float:
    """Return ``value`` as float, raising :class:`MeshValidationError` unless it is finite and >= 0."""
    value = _check_real(value, name)
    if value < 0:
        raise MeshValidationError(f"{name} must be >= 0, got {value!r}")
    return value


def check_unit_interval(value, name: str) -> float:
    """Return ``value`` as float, raising :class:`MeshValidationError` unless it is finite and in [0, 1]."""
    value = _check_real(value, name)
    if not 0.0 <= value <= 1.0:
        raise MeshValidationError(f"{name} must be in [0, 1], got {value!r}")
    return value


def check_int(value, name: str, *, minimum: int = 0) -> int:
    """Return ``value`` as int, raising :class:`MeshValidationError` unless it is an integer >= ``minimum``."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise MeshValidationError(f"{name} must be an integer, got {value!r}")
    value = int(value)
    if value < minimum:
        raise MeshValidationError(f"{name} must be >= {minimum}, got {value}")
    return value
