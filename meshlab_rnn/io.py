"""Mesh I/O through PyMeshLab: the edge between files and the array core.

Any format PyMeshLab reads or writes works (ply, obj, off, stl, ...). Writes
are atomic: the mesh goes to a temporary folder beside the target, under its
final name (so side files such as an OBJ's ``.mtl`` and textures get their
final names too), and is renamed into place only once complete, so an
interrupted run never leaves a half-written mesh, and an existing file is
only replaced when asked. Temporary names carry the writer's process id
(``.NAME.mrnn-tmp-PID-XXXX``), so :func:`remove_stale_temporaries` can clear
what a killed process left behind.

Reading checks what PyMeshLab's loader would otherwise change silently: a
vertex with NaN or Inf coordinates is dropped by PyMeshLab together with its
faces, which renumbers every later vertex, so the vertex (STL: face) count
the file declares is read independently and a mismatch is refused. A mesh
too large for the available memory is refused from its declared face count
before loading.
"""

from __future__ import annotations

import contextlib
import logging
import os
import re
import shutil
import struct
import tempfile
from pathlib import Path

import numpy as np

from .validation import MeshValidationError, check_memory, check_mesh

__all__ = [
    "MeshIOError",
    "LOAD_BYTES_PER_FACE",
    "atomic_path",
    "coordinate_precision",
    "declared_counts",
    "keep_cwd",
    "load_meshset",
    "load_mesh",
    "save_mesh",
    "save_meshset_current",
    "meshset_from_arrays",
    "mesh_from_arrays",
    "remove_stale_temporaries",
]

log = logging.getLogger(__name__)

LOAD_BYTES_PER_FACE = 512
"""Memory a loaded mesh takes per face (PyMeshLab's mesh and our arrays), generously."""

TEMP_MARK = ".mrnn-tmp-"
_TEMP_RE = re.compile(r"^\..*" + re.escape(TEMP_MARK) + r"(\d+)-")


class MeshIOError(OSError):
    """A mesh file could not be read or written."""


def _one_line(exc: BaseException) -> str:
    # PyMeshLab's messages span several lines; a MeshIOError carries one clear line.
    return " ".join(str(exc).split()) or type(exc).__name__


def _read_reason(exc: BaseException) -> str:
    """Why a read failed, once: without the paths an ``OSError`` and PyMeshLab's loader repeat.

    PyMeshLab says ``Unable to open file: PATH / Error encountered while loading file: "NAME" /
    Error details: REASON``; an ``OSError`` ``[Errno 13] Permission denied: 'PATH'``. The caller
    names the file once; this gives ``REASON`` / ``Permission denied``.
    """
    if isinstance(exc, OSError) and exc.strerror:
        return exc.strerror
    text = str(exc)
    m = re.search(r"Error details:\s*(.*)", text, re.S)
    reason = m.group(1) if m else re.sub(r'Unable to open file:[^\n]*|Error encountered while loading file:\s*"[^"]*"',
                                         "", text)
    return " ".join(reason.split()) or _one_line(exc)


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


# PLY properties PyMeshLab's importer keeps; any other is dropped on load.
_PLY_KEPT = {
    "vertex": {"x", "y", "z", "nx", "ny", "nz", "red", "green", "blue", "alpha", "r", "g", "b", "a",
               "diffuse_red", "diffuse_green", "diffuse_blue", "diffuse_alpha", "quality", "scalar",
               "confidence", "radius", "texture_u", "texture_v", "u", "v", "s", "t", "flags"},
    "face": {"vertex_indices", "vertex_index", "red", "green", "blue", "alpha", "r", "g", "b", "a",
             "quality", "texcoord", "texnumber", "flags", "nx", "ny", "nz"},
    # triangle strips: PyMeshLab reads them as faces (only their indices)
    "tristrips": {"vertex_indices", "vertex_index"},
}


def _ply_header(path: Path) -> tuple[dict, dict] | None:
    """Element counts and property names of a PLY header, or None when it is not one."""
    counts: dict[str, int] = {}
    props: dict[str, list[str]] = {}
    current = None
    with open(path, "rb") as fh:
        if fh.readline().strip() != b"ply":
            return None
        for _ in range(10000):
            line = fh.readline()
            if not line:
                return None
            words = line.decode("latin-1").split()
            if not words:
                continue
            if words[0] == "end_header":
                return counts, props
            if words[0] == "element" and len(words) >= 3:
                current = words[1]
                try:
                    counts[current] = int(words[2])
                except ValueError:
                    return None
                props[current] = []
            elif words[0] == "property" and current is not None:
                props[current].append(words[-1])
    return None


def _count_lines(path: Path, prefixes: tuple[bytes, ...]) -> int:
    n = 0
    with open(path, "rb") as fh:
        for line in fh:
            if line.lstrip().startswith(prefixes):
                n += 1
    return n


#: An OBJ face corner: ``v``, ``v/vt``, ``v//vn`` or ``v/vt/vn``.
_OBJ_CORNER = re.compile(rb"-?\d+(?:/(?:-?\d+)?/-?\d+|/-?\d+)?")


def _scan_obj(path: Path) -> tuple[int, int, int, bool]:
    """OBJ vertex count, triangle count (a k-gon makes k - 2), malformed v/f lines, and whether it is cut.

    A file cut off inside a line leaves that line unfinished: a face of fewer than three
    corners, a corner such as ``5800//``, or a last corner of another form than the
    others of its face (``17//17 1``) counts as malformed; the last value says the
    file ends inside a ``v`` or ``f`` line (no newline after it), which
    :func:`_check_unused_vertices` refuses where vertices are then left in no face.
    """
    nv = nf = bad = 0
    last = b""
    with open(path, "rb") as fh:
        for line in fh:
            t = line.lstrip()[:2]
            if t in (b"v ", b"v\t"):
                nv += 1
                bad += len(line.split()) < 4
            elif t in (b"f ", b"f\t"):
                k = len(line.split()) - 1
                nf += max(k - 2, 1)  # a face of fewer than 3 corners counts, to be seen missing
                bad += k < 3
            if line.strip():
                last = line
    t = last.lstrip()[:2]
    if t in (b"f ", b"f\t") and len(last.split()) >= 4:
        # where a file is cut, its last line is: the only corner that can be unfinished is there, and
        # all corners of a face have one form (v, v/vt, v//vn, v/vt/vn)
        corners = last.split()[1:]
        forms = {(c.count(b"/"), b"//" in c) for c in corners}
        bad += len(forms) > 1 or not all(_OBJ_CORNER.fullmatch(c) for c in corners)
    cut = t in (b"v ", b"v\t", b"f ", b"f\t") and not last.endswith(b"\n")
    return nv, nf, bad, cut


def _stl_nonfinite(path: Path) -> int:
    """Facets of an STL file with a NaN or Inf coordinate."""
    size = path.stat().st_size
    with open(path, "rb") as fh:
        head = fh.read(84)
        if len(head) == 84 and size == 84 + 50 * struct.unpack("<I", head[80:84])[0]:
            rec = np.dtype([("n", "<f4", 3), ("v", "<f4", (3, 3)), ("attr", "<u2")])
            facets = np.fromfile(fh, dtype=rec)
            return int((~np.isfinite(facets["v"].reshape(len(facets), -1))).any(axis=1).sum())
    bad, in_facet = 0, False
    with open(path, "rb") as fh:
        for line in fh:
            w = line.split()
            if not w:
                continue
            if w[0] == b"facet":
                in_facet = False
            elif w[0] == b"vertex" and not in_facet:
                try:
                    if not np.isfinite([float(x) for x in w[1:4]]).all():
                        bad, in_facet = bad + 1, True
                except ValueError:
                    bad, in_facet = bad + 1, True
    return bad


def declared_counts(path) -> tuple[int | None, int | None]:
    """The vertex and face counts a mesh file declares, read without PyMeshLab.

    PLY and OFF headers, OBJ ``v``/``f`` lines, the STL facet count; other
    formats give ``(None, None)``. A PLY or OFF polygon counts as one face,
    an OBJ polygon as the triangles it makes.

    Parameters
    ----------
    path : str or os.PathLike

    Returns
    -------
    n_vertices, n_faces : int or None
        None where the format does not say (STL has no shared vertices).

    Raises
    ------
    OSError
        If the file cannot be read.
    """
    path = Path(path)
    ext = path.suffix.lower()
    if ext == ".ply":
        head = _ply_header(path)
        if head is None:
            return None, None
        counts = head[0]
        return counts.get("vertex"), counts.get("face")
    if ext == ".obj":
        return tuple(_scan_obj(path)[:2])
    if ext == ".off":
        words: list[str] = []
        with open(path, "rb") as fh:
            for _ in range(1000):
                line = fh.readline()
                if not line:
                    break
                line = line.split(b"#")[0].decode("latin-1")
                words += line.split()
                if len(words) >= 3 and not words[0][:1].isdigit():
                    words = words[1:] if words[0].upper().endswith("OFF") else words
                if len(words) >= 2 and words[0].isdigit() and words[1].isdigit():
                    return int(words[0]), int(words[1])
        return None, None
    if ext == ".stl":
        size = path.stat().st_size
        with open(path, "rb") as fh:
            head = fh.read(84)
        if len(head) == 84:
            (n,) = struct.unpack("<I", head[80:84])
            if size == 84 + 50 * n:
                return None, n
        return None, _count_lines(path, (b"facet",))
    return None, None


def _check_counts(path: Path, mesh, declared: tuple[int | None, int | None], malformed: int = 0) -> None:
    """Refuse a load that lost vertices; report one that lost faces (vertex order intact)."""
    nv, nf = declared
    got_v, got_f = mesh.vertex_number(), mesh.face_number()
    if nv is not None and got_v < nv:
        raise MeshIOError(
            f"mesh {path}: {nv - got_v} of its {nv} vertices have NaN or Inf coordinates (or cannot be read); "
            "refusing it, as loading would drop them and their faces and renumber the other vertices"
        )
    if malformed:
        raise MeshIOError(f"mesh {path}: {malformed} malformed v or f lines (a truncated file?)")
    if path.suffix.lower() == ".stl":
        bad = _stl_nonfinite(path)
        if bad:
            raise MeshIOError(f"mesh {path}: {bad} of its {nf} triangles have NaN or Inf coordinates; "
                              "refusing it, as loading would drop them")
    if nf is not None and got_f < nf:
        # PyMeshLab drops a face that repeats a vertex or names one that does not exist;
        # no vertex is renumbered, so per-vertex data stays aligned.
        log.warning("%s: %d of its %d faces were dropped on load (a face that repeats a vertex, or names one "
                    "that does not exist); vertex count and order are kept", path, nf - got_f, nf)


# Formats that say what they are in their first bytes: a file of one named as another
# would be parsed by the other's reader (a binary PLY named .xyz reads as a few "points").
_MAGIC = {b"ply": ".ply", b"OFF": ".off", b"COFF": ".off", b"NOFF": ".off"}


def _check_kind(path: Path) -> None:
    """Refuse a PLY or OFF file under another extension (PyMeshLab picks its reader by the name)."""
    try:
        with open(path, "rb") as fh:
            first = fh.readline(16).strip()
    except OSError as exc:
        raise MeshIOError(f"cannot read mesh {path}: {_read_reason(exc)}") from None
    ext = _MAGIC.get(first)
    if ext is not None and path.suffix.lower() != ext:
        raise MeshIOError(f"mesh {path} is a {ext[1:].upper()} file named {path.suffix or 'without an extension'}; "
                          f"rename it to {path.with_suffix(ext).name}")


def _check_unused_vertices(path: Path, mesh, cut: bool = False) -> None:
    """Warn about OBJ vertices that no face uses; refuse them in a file that ends inside a line.

    An OBJ file declares no counts, so a copy truncated between two lines loads
    as a valid mesh with fewer faces; its vertices, written first, are all there.
    A file that also ends without a newline, inside a ``v`` or ``f`` line, was
    cut off there: it is refused rather than denoised without its last faces.

    Raises
    ------
    MeshIOError
        If ``cut`` and some vertices are in no face.
    """
    n = mesh.vertex_number()
    used = np.unique(np.asarray(mesh.face_matrix()).ravel()).size
    if used < n and cut:
        raise MeshIOError(f"mesh {path} is cut off (a truncated file?): it ends inside a line, without a newline, "
                          f"and {n - used} of its {n} vertices are in no face")
    if used < n:
        log.warning("%s: %d of its %d vertices are in no face; the file may be truncated (an OBJ file declares "
                    "no counts to check), or it holds loose points", path, n - used, n)


def _warn_dropped_properties(path: Path) -> None:
    head = _ply_header(path) if path.suffix.lower() == ".ply" else None
    if head is None:
        return
    dropped = [f"{el} {p!r}" for el, names in head[1].items() if el in _PLY_KEPT
               for p in names if p not in _PLY_KEPT[el]]
    dropped += [f"element {el!r}" for el in head[1] if el not in _PLY_KEPT and el not in ("edge", "material")]
    if dropped:
        log.warning("%s: PyMeshLab does not read %s; they are not in the output", path, ", ".join(dropped))


def load_meshset(path, *, bytes_per_face: int = LOAD_BYTES_PER_FACE):
    """A new ``pymeshlab.MeshSet`` holding the triangle mesh of ``path``.

    Parameters
    ----------
    path : str or os.PathLike
        Any format PyMeshLab reads.
    bytes_per_face : int
        Memory needed per face for what follows the load (the default covers
        the load itself; a denoiser passes its own, larger figure), checked
        against the available memory from the declared face count before
        PyMeshLab reads the file.

    Returns
    -------
    pymeshlab.MeshSet
        Polygons are triangulated by PyMeshLab; vertex count and order are the file's.

    Raises
    ------
    MeshIOError
        If the file is missing, unreadable, holds no triangles, has vertices
        with NaN or Inf coordinates (which PyMeshLab would drop), or is an OBJ
        file cut off inside its face list (a malformed last face, or no newline
        at its end and vertices left in no face).
    meshlab_rnn.validation.MeshTooLargeError
        If the mesh would need more memory than is available.
    """
    path = Path(path)
    if not path.is_file():
        raise MeshIOError(f"no such mesh file: {path}")
    _check_kind(path)
    try:
        if path.suffix.lower() == ".obj":  # one pass over the file for counts and malformed lines
            nv, nf, malformed, cut = _scan_obj(path)
            declared = (nv, nf)
        else:
            declared, malformed, cut = declared_counts(path), 0, False
    except OSError as exc:
        raise MeshIOError(f"cannot read mesh {path}: {_read_reason(exc)}") from None
    if declared[1]:
        check_memory(declared[1], bytes_per_face=bytes_per_face, what=f"mesh {path}")
    ms = _pymeshlab().MeshSet()
    with keep_cwd():
        try:
            ms.load_new_mesh(str(path.resolve()))
        except Exception as exc:  # PyMeshLab raises its own PyMeshLabException
            raise MeshIOError(f"cannot read mesh {path}: {_read_reason(exc)}") from None
    m = ms.current_mesh()
    if m.face_number() == 0:
        if m.vertex_number() == 0 and not declared[0]:
            raise MeshIOError(f"mesh {path} is empty (no vertices, no triangles)")
        raise MeshIOError(f"mesh {path} has no triangles: a point cloud of {m.vertex_number()} vertices")
    _check_counts(path, m, declared, malformed)
    if path.suffix.lower() == ".obj":
        _check_unused_vertices(path, m, cut)
    if not np.isfinite(m.vertex_matrix()).all():
        bad = int((~np.isfinite(m.vertex_matrix())).any(axis=1).sum())
        raise MeshIOError(f"mesh {path}: {bad} of its {m.vertex_number()} vertices have NaN or Inf coordinates")
    _warn_dropped_properties(path)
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
        If the file is missing, unreadable, holds no triangles, or has vertices
        with NaN or Inf coordinates (see :func:`load_meshset`).
    meshlab_rnn.validation.MeshTooLargeError
        If the mesh would not fit in the available memory.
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


def _temp_prefix(path: Path) -> str:
    return f".{path.name}{TEMP_MARK}{os.getpid()}-"


@contextlib.contextmanager
def atomic_path(path):
    """Yield a temporary path beside ``path`` that replaces ``path`` on success.

    The temporary file has the same extension (writers that pick a format by
    extension keep working) and lives in the same folder, so the final
    ``os.replace`` is atomic. On success it gets the permissions a new file
    would have (``mkstemp`` creates 0600); on any error it is removed and
    ``path`` is left as it was. Its name carries this process's id, for
    :func:`remove_stale_temporaries`.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=_temp_prefix(path), suffix=path.suffix, dir=path.parent)
    os.close(fd)
    try:
        yield tmp
        os.chmod(tmp, _default_mode())
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def _pid_alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's process: alive unless a zombie (below)
        pass
    # A killed writer stays a zombie until its parent (or, orphaned, init) reaps it,
    # which can take a while after a process group was killed: it writes nothing more.
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except FileNotFoundError:  # gone meanwhile, or no /proc (macOS, Windows)
        return not os.path.isdir("/proc/self")
    except (OSError, IndexError):
        return True
    return state not in ("Z", "X")


def remove_stale_temporaries(folder, *, recursive: bool = True) -> list[Path]:
    """Delete the temporary files and folders a killed writer left in ``folder``.

    Only names of this module's pattern (``.NAME.mrnn-tmp-PID-...``) whose
    process ``PID`` no longer runs are removed; a live writer's are kept.

    Parameters
    ----------
    folder : str or os.PathLike
    recursive : bool
        Also look in sub-folders.

    Returns
    -------
    list of pathlib.Path
        What was removed.
    """
    folder = Path(folder)
    if not folder.is_dir():
        return []
    removed = []
    it = folder.rglob(".*") if recursive else folder.glob(".*")
    for p in sorted(it):
        m = _TEMP_RE.match(p.name)
        if not m or _pid_alive(int(m.group(1))) or not (p.is_file() or p.is_dir()):
            continue
        try:
            shutil.rmtree(p) if p.is_dir() and not p.is_symlink() else p.unlink()
        except FileNotFoundError:
            continue
        removed.append(p)
        log.info("removed %s, left by a killed writer", p)
    return removed


def _same_bytes(a: Path, b: Path) -> bool:
    if a.stat().st_size != b.stat().st_size:
        return False
    with open(a, "rb") as fa, open(b, "rb") as fb:
        while True:
            x, y = fa.read(1 << 20), fb.read(1 << 20)
            if x != y:
                return False
            if not x:
                return True


def coordinate_precision(path) -> str:
    """The precision of a mesh file's vertex coordinates: ``"float64"`` or ``"float32"``.

    ``"float64"`` only for a PLY file whose ``x`` is a ``double``; other formats
    (OBJ/OFF text, STL) count as ``"float32"``. Unreadable files too.
    """
    path = Path(path)
    if path.suffix.lower() != ".ply":
        return "float32"
    try:
        types = _ply_vertex_types(path)
    except OSError:
        return "float32"
    return "float64" if types.get("x") in ("double", "float64") else "float32"


def _ply_vertex_types(path: Path) -> dict:
    with open(path, "rb") as fh:
        if fh.readline().strip() != b"ply":
            return {}
        types, current = {}, None
        for _ in range(10000):
            words = fh.readline().decode("latin-1").split()
            if not words:
                continue
            if words[0] == "end_header":
                break
            if words[0] == "element":
                current = words[1] if len(words) > 1 else None
            elif words[0] == "property" and current == "vertex" and len(words) >= 3 and words[1] != "list":
                types[words[-1]] = words[1]
        return types


_PLY_DTYPES = {"char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2", "int16": "i2",
               "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
               "float": "f4", "float32": "f4", "double": "f8", "float64": "f8"}
_FLOAT32_PROPERTIES = ("x", "y", "z", "nx", "ny", "nz")


def _ply_coordinates_to_float32(path: Path) -> None:
    """Rewrite a binary PLY's double vertex coordinates and normals as float (PyMeshLab writes doubles).

    Everything else (other vertex properties, faces, comments) is copied as it is;
    a PLY this cannot read (ASCII, a list property on the vertices) is left unchanged.
    """
    data = path.read_bytes()
    end = data.find(b"end_header")
    if end < 0:
        return
    body = data.index(b"\n", end) + 1
    lines = data[:body].decode("latin-1").splitlines()
    fmt = next((ln.split()[1] for ln in lines if ln.startswith("format ")), "")
    order = {"binary_little_endian": "<", "binary_big_endian": ">"}.get(fmt)
    if order is None:
        return
    out_lines, fields, n_vertex, current, seen_vertex = [], [], None, None, False
    for ln in lines:
        w = ln.split()
        if w and w[0] == "element":
            current = w[1]
            if current == "vertex":
                if seen_vertex or fields:
                    return
                n_vertex, seen_vertex = int(w[2]), True
            elif not seen_vertex:
                return  # another element first: not the layout PyMeshLab writes
        elif w and w[0] == "property" and current == "vertex":
            if w[1] == "list" or w[1] not in _PLY_DTYPES:
                return
            name, kind = w[-1], _PLY_DTYPES[w[1]]
            if name in _FLOAT32_PROPERTIES and kind == "f8":
                ln, kind = f"property float {name}", "f4"
                fields.append((name, order + "f8", order + "f4"))
            else:
                fields.append((name, order + kind, order + kind))
        out_lines.append(ln)
    if not n_vertex or all(a == b for _, a, b in fields):
        return
    src = np.frombuffer(data, dtype=np.dtype([(n, a) for n, a, _ in fields]), count=n_vertex, offset=body)
    dst = np.empty(n_vertex, dtype=np.dtype([(n, b) for n, _, b in fields]))
    for name, _, _ in fields:
        dst[name] = src[name]
    with open(path, "wb") as fh:
        fh.write(("\n".join(out_lines) + "\n").encode("latin-1"))
        fh.write(dst.tobytes())
        fh.write(data[body + src.nbytes:])


def _bad_obj_polygons(path: Path) -> int:
    """OBJ faces that repeat a vertex (what PyMeshLab writes for polygons it cannot walk)."""
    bad = 0
    with open(path, "rb") as fh:
        for line in fh:
            if line.startswith(b"f ") and line.count(b" ") > 3:
                idx = [t.split(b"/")[0] for t in line.split()[1:]]
                bad += len(set(idx)) < len(idx)
    return bad


def _write(ms, tmp: Path, path: Path) -> None:
    """PyMeshLab's save of the current mesh to ``tmp``; polygons that cannot be written become triangles.

    OBJ and OFF outputs keep an input's polygons (PyMeshLab rebuilds them from the
    triangulation it made on load). For some meshes (Blender's Suzanne) that
    fails at the end of the work (``std::bad_alloc``) or writes polygons that
    repeat vertices; then the triangles the denoiser worked on are written
    instead, with a warning, rather than failing.
    """
    polygonal = tmp.suffix.lower() in (".obj", ".off")
    try:
        with keep_cwd():
            ms.save_current_mesh(str(tmp))
        bad = _bad_obj_polygons(tmp) if polygonal and tmp.suffix.lower() == ".obj" and tmp.is_file() else 0
        if bad:
            raise MeshIOError(f"PyMeshLab wrote {bad} polygon(s) that repeat a vertex")
    except Exception as exc:
        if not polygonal:
            raise MeshIOError(f"cannot write mesh {path}: {_one_line(exc)}") from None
        log.warning("%s: PyMeshLab cannot write this mesh's polygons back (%s); writing its triangles instead",
                    path, _one_line(exc))
        try:
            with keep_cwd():
                ms.save_current_mesh(str(tmp), save_polygonal=False)
        except Exception as exc2:
            raise MeshIOError(f"cannot write mesh {path}: {_one_line(exc2)}") from None
    if not tmp.is_file():
        raise MeshIOError(f"cannot write mesh {path}: PyMeshLab wrote no file")


def save_meshset_current(ms, path, *, overwrite: bool = False, precision: str | None = None) -> Path:
    """Atomically save the current mesh of a MeshSet, with its side files (see :func:`save_mesh`).

    PyMeshLab writes the mesh into a hidden temporary folder beside ``path``,
    under ``path``'s own name, so that side files (an OBJ's ``NAME.mtl``, the
    textures) are named and referenced as they will finally be. Side files
    move into place first, the mesh itself last. A side file that already
    exists with other contents is only replaced with ``overwrite`` (an
    identical one, such as the input's own texture, is left as it is).

    ``precision="float32"`` writes a PLY's vertex coordinates and normals as
    float (as the input had them: :func:`coordinate_precision`), ``None`` or
    ``"float64"`` as PyMeshLab does, as double. Other formats ignore it.
    An OBJ/OFF mesh whose polygons PyMeshLab cannot write back is written as
    its triangles, with a warning.

    Raises
    ------
    MeshIOError
        If the output (or one of its side files) exists and ``overwrite`` is
        False, ``path`` has no extension, or writing fails.
    ValueError
        If ``precision`` is not None, "float32" or "float64".
    """
    if precision not in (None, "float32", "float64"):
        raise ValueError(f"precision must be 'float32' or 'float64', got {precision!r}")
    path = Path(path)
    if path.exists() and not overwrite:
        raise MeshIOError(f"{path} exists; pass --overwrite (overwrite=True in Python) to replace it")
    if path.exists() and path.is_dir():
        raise MeshIOError(f"{path} is a folder")
    if not path.suffix:
        raise MeshIOError(f"{path} has no extension to choose a mesh format from")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmpdir = Path(tempfile.mkdtemp(prefix=_temp_prefix(path), dir=path.parent))
    except OSError as exc:
        raise MeshIOError(f"cannot write mesh {path}: {_one_line(exc)}") from None
    try:
        tmp = tmpdir / path.name
        _write(ms, tmp, path)
        if precision == "float32" and tmp.suffix.lower() == ".ply":
            _ply_coordinates_to_float32(tmp)
        _check_written(ms, tmp, path)
        side = sorted(p for p in tmpdir.rglob("*") if p.is_file() and p != tmp)
        moves = []
        for p in side:
            dst = path.parent / p.relative_to(tmpdir)
            if dst.exists():
                if dst.is_file() and _same_bytes(p, dst):
                    continue
                if not overwrite:
                    raise MeshIOError(
                        f"{dst} (a side file of {path.name}) exists; pass --overwrite (overwrite=True in Python) to replace it"
                    )
            moves.append((p, dst))
        mode = _default_mode()
        for src, dst in [*moves, (tmp, path)]:
            dst.parent.mkdir(parents=True, exist_ok=True)
            os.chmod(src, mode)
            os.replace(src, dst)
    except OSError as exc:
        if isinstance(exc, MeshIOError):
            raise MeshIOError(f"{_one_line(exc)}{_disk_full_note(path)}") from None
        raise MeshIOError(f"cannot write mesh {path}: {_one_line(exc)}{_disk_full_note(path)}") from None
    finally:
        shutil.rmtree(tmpdir, ignore_errors=True)
    return path


#: Free bytes below which a failed write names the disk as full (PyMeshLab's writers say only
#: "Output Stream Error").
DISK_FULL_BYTES = 1 << 20


def _disk_full_note(path: Path) -> str:
    """`` (No space left on device: N bytes free in DIR)`` when the output's disk is (nearly) full, else ``""``."""
    try:
        st = os.statvfs(path.parent)
    except (OSError, AttributeError):  # no statvfs on Windows
        return ""
    free = st.f_bavail * st.f_frsize
    return f" (No space left on device: {free} bytes free in {path.parent})" if free < DISK_FULL_BYTES else ""


def _check_written(ms, tmp: Path, path: Path) -> None:
    """Read the written PLY / OFF / OBJ back: PyMeshLab's writers do not check their writes.

    On a full disk (or a write limit) PyMeshLab may report success for a file cut short; the
    atomic rename would then put a truncated output in place. Its vertex and face counts must be
    the MeshSet's (PyMeshLab reads back the polygons it writes as the same triangles).

    Raises
    ------
    MeshIOError
        If the file does not read back with the same counts.
    """
    if tmp.suffix.lower() not in (".ply", ".off", ".obj"):
        return  # STL duplicates its vertices; the write-only formats cannot be read
    import pymeshlab

    m = ms.current_mesh()
    want = (m.vertex_number(), m.face_number())
    back = pymeshlab.MeshSet()
    try:
        with keep_cwd():
            back.load_new_mesh(str(tmp))
        got = (back.current_mesh().vertex_number(), back.current_mesh().face_number())
    except pymeshlab.PyMeshLabException as exc:
        raise MeshIOError(f"cannot write mesh {path}: the written file does not read back ({_one_line(exc)})") from None
    if got != want:
        raise MeshIOError(f"cannot write mesh {path}: the written file reads back with {got[0]} vertices and "
                          f"{got[1]} faces, not {want[0]} and {want[1]} (cut short?)")
