"""Mesh I/O through PyMeshLab: the edge between files and the array core.

Any format PyMeshLab reads or writes works (ply, obj, off, stl, ...). Writes
are atomic: the mesh goes to a temporary file in the target folder that is
renamed into place only once complete, so an interrupted run never leaves a
half-written mesh, and an existing file is only replaced when asked.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path

import numpy as np

from .validation import MeshValidationError, check_mesh

__all__ = ["MeshIOError", "atomic_path", "keep_cwd", "load_meshset", "load_mesh", "save_mesh", "meshset_from_arrays", "mesh_from_arrays"]


class MeshIOError(OSError):
    """A mesh file could not be read or written."""


def _one_line(exc: BaseException) -> str:
    # PyMeshLab's messages span several lines; a MeshIOError carries one clear line.
    return " ".join(str(exc).split()) or type(exc).__name__


def _pymeshlab():
    import pymeshlab

    return pymeshlab


def mesh_from_arrays(V, F):
    """Build a ``pymeshlab.Mesh`` from validated arrays.

    Parameters
    ----------
    V : array_like, shape (n, 3)
    F : array_like, shape (m, 3)

    Returns
    -------
    pymeshlab.Mesh

    Raises
    ------
    MeshValidationError
        If the arrays are invalid.
    """
    V, F = check_mesh(V, F)
    return _pymeshlab().Mesh(vertex_matrix=np.ascontiguousarray(V), face_matrix=np.ascontiguousarray(F, dtype=np.int32))


def meshset_from_arrays(*meshes):
    """A new ``pymeshlab.MeshSet`` holding one mesh per ``(V, F)`` pair, ids 0, 1, ..."""
    ms = _pymeshlab().MeshSet()
    for V, F in meshes:
        ms.add_mesh(mesh_from_arrays(V, F))
    return ms


@contextlib.contextmanager
def keep_cwd():
    """Restore the working directory afterwards.

    PyMeshLab changes the process's working directory to a file's folder when
    loading it fails (seen with pymeshlab 2025.7), which breaks every relative
    path used afterwards; every PyMeshLab load and save here runs inside this.
    """
    cwd = os.getcwd()
    try:
        yield
    finally:
        if os.getcwd() != cwd:
            os.chdir(cwd)


def load_meshset(path):
    """A new ``pymeshlab.MeshSet`` holding the triangle mesh of ``path``.

    Parameters
    ----------
    path : str or os.PathLike
        Any format PyMeshLab reads.

    Returns
    -------
    pymeshlab.MeshSet

    Raises
    ------
    MeshIOError
        If the file is missing, unreadable, or holds no triangles.
    """
    path = Path(path)
    if not path.is_file():
        raise MeshIOError(f"no such mesh file: {path}")
    ms = _pymeshlab().MeshSet()
    with keep_cwd():
        try:
            ms.load_new_mesh(str(path.resolve()))
        except Exception as exc:  # PyMeshLab raises its own PyMeshLabException
            raise MeshIOError(f"cannot read mesh {path}: {_one_line(exc)}") from None
    m = ms.current_mesh()
    if m.face_number() == 0:
        raise MeshIOError(f"mesh {path} has no triangles ({m.vertex_number()} vertices)")
    return ms


def load_mesh(path) -> tuple[np.ndarray, np.ndarray]:
    """Read a triangle mesh.

    Parameters
    ----------
    path : str or os.PathLike
        Any format PyMeshLab reads.

    Returns
    -------
    V : numpy.ndarray, shape (n, 3), float64
    F : numpy.ndarray, shape (m, 3), int64
        Polygonal faces are triangulated by PyMeshLab on load.

    Raises
    ------
    MeshIOError
        If the file is missing, unreadable, or holds no triangles.
    """
    ms = load_meshset(path)  # keep the MeshSet alive: its meshes are references into it
    m = ms.current_mesh()
    V = np.array(m.vertex_matrix(), dtype=np.float64)
    F = np.array(m.face_matrix(), dtype=np.int64)
    try:
        return check_mesh(V, F)
    except MeshValidationError as exc:
        raise MeshIOError(f"mesh {path} is invalid: {exc}") from None


def save_mesh(path, V, F, *, overwrite: bool = False) -> Path:
    """Write a triangle mesh atomically.

    Parameters
    ----------
    path : str or os.PathLike
        Target file; its extension picks the format.
    V : array_like, shape (n, 3)
    F : array_like, shape (m, 3)
    overwrite : bool
        Replace an existing file. Without it an existing file is an error.

    Returns
    -------
    pathlib.Path
        The written path.

    Raises
    ------
    MeshIOError
        If the file exists and ``overwrite`` is False, or writing fails.
    MeshValidationError
        If the arrays are invalid.
    """
    path = Path(path)
    ms = meshset_from_arrays((V, F))
    return save_meshset_current(ms, path, overwrite=overwrite)


def _default_mode() -> int:
    umask = os.umask(0)
    os.umask(umask)
    return 0o666 & ~umask


@contextlib.contextmanager
def atomic_path(path):
    """Yield a temporary path beside ``path`` that replaces ``path`` on success.

    The temporary file has the same extension (writers that pick a format by
    extension keep working) and lives in the same folder, so the final
    ``os.replace`` is atomic. On success it gets the permissions a new file
    would have (``mkstemp`` creates 0600); on any error it is removed and
    ``path`` is left as it was.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=path.suffix, dir=path.parent)
    os.close(fd)
    try:
        yield tmp
        os.chmod(tmp, _default_mode())
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def save_meshset_current(ms, path, *, overwrite: bool = False) -> Path:
    """Atomically save the current mesh of a MeshSet (see :func:`save_mesh`)."""
    path = Path(path)
    if path.exists() and not overwrite:
        raise MeshIOError(f"{path} exists; pass overwrite to replace it")
    if not path.suffix:
        raise MeshIOError(f"{path} has no extension to choose a mesh format from")
    with atomic_path(path) as tmp:
        try:
            with keep_cwd():
                ms.save_current_mesh(tmp)
        except Exception as exc:
            raise MeshIOError(f"cannot write mesh {path}: {_one_line(exc)}") from None
    return path
