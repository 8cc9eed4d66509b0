"""Every input class of docs/robustness.md has a defined behaviour, through the Python
filters, ``meshlab-rnn apply`` and ``meshlab-rnn batch``.

Either the input is processed: finite output, the input's vertex count and order, and its
faces; or it is refused: a one-line error naming the file and the problem, a non-zero exit,
no traceback, no output file. The inputs are generated here (tiny meshes).
"""

from __future__ import annotations

import json
import os
import struct

import numpy as np
import pytest

from model_fixtures import tiny_cascade, tiny_model_path  # noqa: F401

from meshlab_rnn import meshset_filters as mf
from meshlab_rnn.cli import main
from meshlab_rnn.io import MeshIOError, declared_counts, load_mesh, load_meshset, meshset_from_arrays, save_mesh
from meshlab_rnn.noise import gaussian_noise
from meshlab_rnn.synth.shapes import icosphere


@pytest.fixture(scope="module")
def tiny_model(tiny_model_path):  # noqa: F811
    return str(tiny_model_path)


def _noisy_sphere(sub: int = 2, seed: int = 0):
    V, F = icosphere(sub)
    return gaussian_noise(V, F, level=0.2, seed=seed), F


def _ply_ascii(V, F, *, vertex_props="", vertex_extra=None) -> str:
    head = ["ply", "format ascii 1.0", f"element vertex {len(V)}", "property float x", "property float y",
            "property float z"]
    head += [f"property {p}" for p in vertex_props.split(",") if p]
    head += [f"element face {len(F)}", "property list uchar int vertex_indices", "end_header"]
    rows = []
    for i, v in enumerate(V):
        extra = "" if vertex_extra is None else " " + " ".join(map(str, vertex_extra[i]))
        rows.append(" ".join(repr(float(x)) for x in v) + extra)
    rows += [f"{len(f)} " + " ".join(map(str, f)) for f in F]
    return "\n".join(head + rows) + "\n"


def _ply_binary(V, F) -> bytes:
    head = (f"ply\nformat binary_little_endian 1.0\nelement vertex {len(V)}\nproperty float x\nproperty float y\n"
            f"property float z\nelement face {len(F)}\nproperty list uchar int vertex_indices\nend_header\n").encode()
    body = np.asarray(V, "<f4").tobytes()
    for f in F:
        body += struct.pack("<B3i", 3, *map(int, f))
    return head + body


# --------------------------------------------------------------------------------------
# The input classes: name -> writer(folder) -> path
# --------------------------------------------------------------------------------------


def _w(name, text_or_bytes):
    def write(d):
        p = d / name
        if isinstance(text_or_bytes, bytes):
            p.write_bytes(text_or_bytes)
        else:
            p.write_text(text_or_bytes)
        return p

    return write


def _mesh(name, make):
    def write(d):
        V, F = make()
        p = d / name
        p.write_text(_ply_ascii(V, F)) if name.endswith(".ply") else save_mesh(p, V, F)
        return p

    return write


def _raw(name, make):
    """Write with PyMeshLab directly (save_mesh refuses NaN, as it should)."""
    import pymeshlab

    def write(d):
        V, F = make()
        ms = pymeshlab.MeshSet()
        ms.add_mesh(pymeshlab.Mesh(vertex_matrix=V, face_matrix=np.asarray(F, np.int32)))
        ms.save_current_mesh(str(d / name))
        return d / name

    return write


def _nan_mesh(bad):
    V, F = _noisy_sphere()
    V = V.copy()
    V[[3, 40]] = bad
    return V, F


def _truncated():
    V, F = _noisy_sphere()
    b = _ply_binary(V, F)
    return b[: len(b) - 100]


def _truncated_obj_faces(d):
    V, F = _noisy_sphere()
    p = save_mesh(d / "trunc_faces.obj", V, F)
    lines = p.read_text().splitlines(keepends=True)
    p.write_text("".join(lines[:-40]) + "f 1 2")  # cut inside the face list, mid-line
    return p


def _obj_with_normals(V, F) -> str:
    """An OBJ as exporters write it with normals: ``f a//a b//b c//c`` lines."""
    from meshlab_rnn.geometry import vertex_normals

    N = vertex_normals(V, F)
    return ("".join(f"v {x:.6f} {y:.6f} {z:.6f}\n" for x, y, z in V)
            + "".join(f"vn {x:.6f} {y:.6f} {z:.6f}\n" for x, y, z in N)
            + "".join(f"f {a + 1}//{a + 1} {b + 1}//{b + 1} {c + 1}//{c + 1}\n" for a, b, c in F))


def _cut_obj(name: str, end, at: float = 0.9):
    """Issue 31 item 14: an OBJ cut off inside its face list (``head -c``), its last line ``f ... 5800//`` or
    ``f ... 17//17 1``, was denoised without its last faces and reported ok. ``at``: where in the face list."""

    def write(d):
        V, F = _noisy_sphere()
        text = _obj_with_normals(V, F)
        start = text.index("f ")
        lines = text[start:].splitlines(keepends=True)
        k = int(at * len(lines))
        line = lines[k].rstrip("\n")
        cut = line[: line.rindex(" ") + 1] + end(line.rsplit(" ", 1)[1])
        p = d / name
        p.write_text(text[:start] + "".join(lines[:k]) + cut)
        return p

    return write


def _no_final_newline_obj(d):
    V, F = _noisy_sphere()
    p = d / "no_final_newline.obj"
    p.write_text(_obj_with_normals(V, F).rstrip("\n"))  # complete, as some scripts write it
    return p


def _degenerate():
    V, F = _noisy_sphere()
    mid = (V[F[0, 0]] + V[F[0, 1]]) / 2
    V = np.vstack([V, mid])
    n = len(V) - 1
    F = np.vstack([F, [[F[0, 0], F[0, 1], n]], [[F[1, 0], F[1, 0], F[1, 1]]]])  # zero-area, repeated corner
    return V, F


def _duplicates():
    V, F = _noisy_sphere()
    V = np.vstack([V, V[:10]])  # duplicated vertices used by some faces
    F = F.copy()
    F[:5] = np.where(F[:5] < 10, F[:5] + len(V) - 10, F[:5])
    return V, np.vstack([F, F[20:25]])  # duplicated faces


def _unreferenced():
    V, F = _noisy_sphere()
    return np.vstack([V, [[3.0, 3.0, 3.0], [-2.0, 1.0, 0.5]]]), F


def _non_manifold():
    V, F = _noisy_sphere()
    n = len(V)
    fin = np.array([[1.5, 1.5, 1.5], [2.0, -1.0, 1.0]])  # a fin on an existing edge (3 faces on it)
    e = F[0, :2]
    fan = np.array([[2.5, 0.0, 0.0], [2.5, 0.5, 0.0]])  # a bow tie: two triangles touching at one vertex
    V = np.vstack([V, fin, fan])
    bow = int(np.argmax(V[:n, 0]))
    return V, np.vstack([F, [[e[0], e[1], n]], [[e[1], e[0], n + 1]], [[bow, n + 2, n + 3]]])


def _components():
    V, F = _noisy_sphere(1)
    return np.vstack([V + [3.0 * i, 0, 0] for i in range(6)]), np.vstack([F + len(V) * i for i in range(6)])


def _open():
    V, F = _noisy_sphere()
    return V, F[V[F].mean(axis=1)[:, 2] < 0.5]  # a cap removed: a boundary loop


def _inconsistent():
    V, F = _noisy_sphere()
    return V, np.where((np.arange(len(F)) % 3 == 0)[:, None], F[:, ::-1], F)


def _bad_index_obj(d):
    V, F = _noisy_sphere()
    p = save_mesh(d / "bad_index.obj", V, F)
    with open(p, "a") as fh:
        fh.write("f 1 2 999\n")  # names a vertex the file does not have
    return p


def _single():
    return np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.2]]), np.array([[0, 1, 2]])


def _quads_obj(d):
    p = d / "quads.obj"
    xs, ys = np.meshgrid(np.arange(5.0), np.arange(5.0), indexing="ij")
    rng = np.random.default_rng(0)
    V = np.stack([xs.ravel(), ys.ravel(), 0.05 * rng.standard_normal(25)], 1)
    idx = np.arange(25).reshape(5, 5) + 1
    quads = [(idx[i, j], idx[i + 1, j], idx[i + 1, j + 1], idx[i, j + 1]) for i in range(4) for j in range(4)]
    p.write_text("".join(f"v {float(x)!r} {float(y)!r} {float(z)!r}\n" for x, y, z in V) + "".join("f %d %d %d %d\n" % q for q in quads))
    return p


def _polygon_off(d):
    p = d / "polygon.off"
    t = np.linspace(0, 2 * np.pi, 7)[:-1]
    V = np.stack([np.cos(t), np.sin(t), 0.1 * np.cos(3 * t)], 1)
    # a hexagon (one polygon) closed by a fan of triangles to an apex below it
    p.write_text("OFF\n7 7 0\n0 0 -1\n" + "".join(f"{float(x)!r} {float(y)!r} {float(z)!r}\n" for x, y, z in V)
                 + "6 1 2 3 4 5 6\n" + "".join(f"3 0 {(i + 1) % 6 + 1} {i + 1}\n" for i in range(6)))
    return p


def _colours(d):
    V, F = _noisy_sphere()
    rgb = (np.abs(V) * 255 / np.abs(V).max()).astype(int)
    p = d / "colours.ply"
    p.write_text(_ply_ascii(V, F, vertex_props="uchar red,uchar green,uchar blue", vertex_extra=rgb))
    return p


def _custom_attribute(d):
    V, F = _noisy_sphere()
    p = d / "custom.ply"
    p.write_text(_ply_ascii(V, F, vertex_props="int segment", vertex_extra=np.arange(len(V))[:, None] % 4))
    return p


PROCESSED = {
    "single_triangle.ply": _mesh("single_triangle.ply", _single),
    "degenerate.ply": _mesh("degenerate.ply", _degenerate),
    "duplicates.ply": _mesh("duplicates.ply", _duplicates),
    "unreferenced.ply": _mesh("unreferenced.ply", _unreferenced),
    "non_manifold.ply": _mesh("non_manifold.ply", _non_manifold),
    "components.ply": _mesh("components.ply", _components),
    "open.obj": _mesh("open.obj", _open),
    "inconsistent.off": _mesh("inconsistent.off", _inconsistent),
    "binary.ply": lambda d: _w("binary.ply", _ply_binary(*_noisy_sphere()))(d),
    "mesh.stl": _mesh("mesh.stl", _noisy_sphere),
    "quads.obj": _quads_obj,
    "polygon.off": _polygon_off,
    "colours.ply": _colours,
    "custom.ply": _custom_attribute,
    "bad_index.obj": _bad_index_obj,
    "no_final_newline.obj": _no_final_newline_obj,
}

# name -> (writer, words the one-line error must contain)
REFUSED = {
    "truncated.ply": (lambda d: _w("truncated.ply", _truncated())(d), ["truncated.ply"]),
    "trunc_faces.obj": (_truncated_obj_faces, ["trunc_faces.obj", "truncated"]),
    # every vertex is still in a face at 90% of the faces: the unfinished last line tells
    "cut_corner.obj": (_cut_obj("cut_corner.obj", lambda c: c.split("/")[0] + "//"), ["cut_corner.obj", "truncated"]),
    "cut_digits.obj": (_cut_obj("cut_digits.obj", lambda c: c[0]), ["cut_digits.obj", "truncated"]),
    # a cut inside the normal's digits (17//1) reads as a finished face: no newline and 30 vertices in no face tell
    "cut_normal.obj": (_cut_obj("cut_normal.obj", lambda c: c[:-1], at=0.3),
                       ["cut_normal.obj", "truncated", "30 of its 162 vertices are in no face"]),
    "mislabelled.obj": (lambda d: _w("mislabelled.obj", _ply_binary(*_noisy_sphere()))(d), ["mislabelled.obj"]),
    "garbage.ply": (_w("garbage.ply", b"\x00\x01binary junk\xff" * 20), ["garbage.ply"]),
    "unsupported.xyzw": (_w("unsupported.xyzw", "0 0 0\n1 0 0\n0 1 0\n"), ["unsupported.xyzw"]),
    "empty.ply": (_w("empty.ply", _ply_ascii(np.zeros((0, 3)), [])), ["empty.ply", "empty"]),
    "zero_bytes.off": (_w("zero_bytes.off", b""), ["zero_bytes.off"]),
    "points.ply": (_w("points.ply", _ply_ascii(np.eye(3), [])), ["points.ply", "point cloud"]),
    "nan.ply": (_raw("nan.ply", lambda: _nan_mesh(np.nan)), ["nan.ply", "2 of its 162 vertices", "NaN"]),
    "inf.obj": (_raw("inf.obj", lambda: _nan_mesh(np.inf)), ["inf.obj", "2 of its 162 vertices", "Inf"]),
    "nan.off": (_raw("nan.off", lambda: _nan_mesh(np.nan)), ["nan.off", "2 of its 162 vertices"]),
    "nan.stl": (_raw("nan.stl", lambda: _nan_mesh(np.nan)), ["nan.stl", "NaN"]),
    "nan_binary.ply": (lambda d: _w("nan_binary.ply", _ply_binary(*_nan_mesh(np.nan)))(d), ["nan_binary.ply", "2 of"]),
}


def _write_all(d, table):
    d.mkdir(parents=True, exist_ok=True)
    return {name: (w if callable(w) else w[0])(d) for name, w in table.items()}


def _one_error_line(err: str) -> str:
    lines = [ln for ln in err.strip().splitlines() if ln.strip() and ": WARNING: " not in ln]
    assert len(lines) == 1, err
    assert lines[0].startswith("meshlab-rnn: error: "), err
    assert "Traceback" not in err
    return lines[0]


def _obj_polygons(path):
    return sorted(frozenset(int(t.split("/")[0]) for t in ln.split()[1:])
                  for ln in path.read_text().splitlines() if ln.startswith("f "))


def _check_processed(src, out, tol_frac=0.5):
    """Finite output with the input's vertex count and order and its faces."""
    V0, F0 = load_mesh(src)
    V1, F1 = load_mesh(out)
    assert V1.shape == V0.shape and np.isfinite(V1).all()
    if src.name == "quads.obj":  # the same quads (PyMeshLab may start each at another corner)
        assert _obj_polygons(out) == _obj_polygons(src)
    elif src.name == "polygon.off":  # OFF output: the polygon as PyMeshLab triangulated it on load
        assert F1.shape == F0.shape
    else:
        np.testing.assert_array_equal(F1, F0)
    diag = np.linalg.norm(np.ptp(V0, axis=0))
    # vertex order: every vertex stays near where it was (denoising moves it by a fraction of an edge)
    assert np.linalg.norm(V1 - V0, axis=1).max() < tol_frac * diag


# --------------------------------------------------------------------------------------
# Through the Python filters
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", sorted(PROCESSED))
def test_filters_process(name, tmp_path, tiny_cascade):  # noqa: F811
    path = PROCESSED[name](tmp_path)
    ms = load_meshset(path)
    m = ms.current_mesh()
    nv, nf = declared_counts(path)
    if nv is not None:
        assert m.vertex_number() == nv  # PyMeshLab kept every vertex of the file
    V0 = np.array(m.vertex_matrix())
    F0 = np.array(m.face_matrix())
    for fn in (lambda: mf.apply_coord_rnn_denoising(ms, tiny_cascade),
               lambda: mf.apply_coord_bilateral_normal_denoising(ms)):
        res = fn()
        V1 = ms.current_mesh().vertex_matrix()
        assert np.isfinite(V1).all() and V1.shape == V0.shape
        np.testing.assert_array_equal(ms.current_mesh().face_matrix(), F0)
        assert np.isfinite(res["max_displacement"])
    if name == "unreferenced.ply":  # stray points are not part of the surface: they stay put
        np.testing.assert_array_equal(ms.current_mesh().vertex_matrix()[-2:], V0[-2:])


@pytest.mark.parametrize("name", sorted(REFUSED))
def test_filters_refuse(name, tmp_path):
    writer, words = REFUSED[name]
    path = writer(tmp_path)
    with pytest.raises(MeshIOError) as exc:
        load_meshset(path)
    msg = str(exc.value)
    assert "\n" not in msg
    for w in words:
        assert w in msg, msg


def test_missing_and_unreadable_files(tmp_path, monkeypatch, capsys):
    with pytest.raises(MeshIOError, match="no such mesh file: .*missing.ply"):
        load_meshset(tmp_path / "missing.ply")
    (tmp_path / "folder.ply").mkdir()
    with pytest.raises(MeshIOError, match="folder.ply"):
        load_meshset(tmp_path / "folder.ply")
    V, F = _noisy_sphere()
    p = save_mesh(tmp_path / "locked.ply", V, F)

    def denied(*a, **k):
        raise PermissionError(13, "Permission denied", str(p))

    import meshlab_rnn.io as mio

    monkeypatch.setattr(mio, "open", denied, raising=False)  # root reads any file: simulate it
    with pytest.raises(MeshIOError, match="cannot read mesh .*locked.ply: .*Permission denied"):
        load_meshset(p)
    assert main(["apply", str(p), str(tmp_path / "o.ply"), "--method", "bnf"]) == 2
    assert "Permission denied" in _one_error_line(capsys.readouterr().err)
    assert not (tmp_path / "o.ply").exists()


@pytest.mark.skipif(hasattr(os, "geteuid") and os.geteuid() == 0, reason="root can read a mode-000 file")
def test_mode_000_file(tmp_path):
    V, F = _noisy_sphere()
    p = save_mesh(tmp_path / "locked.ply", V, F)
    p.chmod(0)
    try:
        with pytest.raises(MeshIOError, match="locked.ply"):
            load_meshset(p)
    finally:
        p.chmod(0o644)


def test_empty_meshset_and_point_cloud_in_filters():
    import pymeshlab

    with pytest.raises(ValueError, match="empty"):
        mf.apply_coord_bilateral_normal_denoising(pymeshlab.MeshSet())
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=np.eye(3)))
    with pytest.raises(ValueError, match="point cloud"):
        mf.apply_coord_bilateral_normal_denoising(ms)
    ms = meshset_from_arrays((np.zeros((3, 3)) + 1.0, np.array([[0, 1, 2]])))
    with pytest.raises(ValueError, match="no extent"):
        mf.apply_coord_bilateral_normal_denoising(ms)


def test_nan_in_a_meshset_is_refused_and_the_mesh_kept():
    import pymeshlab

    V, F = _noisy_sphere()
    W = V.copy()
    W[7] = np.nan
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=W, face_matrix=F.astype(np.int32)))
    with pytest.raises(ValueError, match="1 vertices with NaN"):
        mf.apply_coord_bilateral_normal_denoising(ms)
    assert ms.current_mesh().vertex_number() == len(V)


# --------------------------------------------------------------------------------------
# Through `meshlab-rnn apply`
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", sorted(PROCESSED))
def test_apply_processes(name, tmp_path, tiny_model, capsys):
    src = PROCESSED[name](tmp_path)
    out = tmp_path / "out" / ("result" + src.suffix)
    assert main(["apply", str(src), str(out), "--model", tiny_model]) == 0, capsys.readouterr().err
    _check_processed(src, out)
    assert sorted(p.name for p in out.parent.iterdir()) == [out.name] + ([out.name + ".mtl"] if src.suffix == ".obj"
                                                                         and (out.parent / (out.name + ".mtl")).exists() else [])
    err = capsys.readouterr().err
    if name == "custom.ply":  # dropped with a warning naming it
        assert "WARNING" in err and "'segment'" in err
    if name in ("degenerate.ply", "bad_index.obj"):  # PyMeshLab drops such faces on load: said, not silent
        assert "WARNING" in err and "1 of its" in err and "faces were dropped" in err
    if name == "colours.ply":
        text = out.read_bytes()
        assert b"property uchar red" in text
    if name == "quads.obj":  # PyMeshLab writes the quads back as quads
        faces = [ln for ln in out.read_text().splitlines() if ln.startswith("f ")]
        assert len(faces) == 16 and all(len(f.split()) == 5 for f in faces)


@pytest.mark.parametrize("name", sorted(REFUSED))
def test_apply_refuses(name, tmp_path, capsys):
    writer, words = REFUSED[name]
    src = writer(tmp_path)
    out = tmp_path / "out" / "result.ply"
    rc = main(["apply", str(src), str(out), "--method", "bnf"])
    assert rc == 2
    line = _one_error_line(capsys.readouterr().err)
    for w in words:
        assert w in line, line
    assert not out.exists() and not (tmp_path / "out").exists() or not list((tmp_path / "out").iterdir())


def test_apply_missing_input(tmp_path, capsys):
    assert main(["apply", str(tmp_path / "nope.ply"), str(tmp_path / "o.ply")]) == 2
    assert "nope.ply" in _one_error_line(capsys.readouterr().err)


def test_scaled_coordinates_give_the_same_result_up_to_scale(tmp_path, tiny_cascade):  # noqa: F811
    V, F = _noisy_sphere(2, seed=3)
    ref = np.asarray(tiny_cascade.denoise(V, F))
    for s in (1e-6, 1e6):
        ms = meshset_from_arrays((V * s, F))
        mf.apply_coord_rnn_denoising(ms, tiny_cascade)
        np.testing.assert_allclose(ms.current_mesh().vertex_matrix() / s, ref, atol=1e-9, rtol=0)
        ms = meshset_from_arrays((V * s, F))
        mf.apply_coord_guided_normal_denoising(ms)
        g = meshset_from_arrays((V, F))
        mf.apply_coord_guided_normal_denoising(g)
        np.testing.assert_allclose(ms.current_mesh().vertex_matrix() / s, g.current_mesh().vertex_matrix(), atol=1e-9)


def test_scaled_files_through_apply(tmp_path, tiny_model):
    V, F = _noisy_sphere(2, seed=4)
    results = {}
    for s in (1.0, 1e-6, 1e6):
        src = save_mesh(tmp_path / f"s{s:g}.ply", V * s, F)
        out = tmp_path / f"o{s:g}.ply"
        assert main(["apply", str(src), str(out), "--model", tiny_model, "-q"]) == 0
        results[s] = load_mesh(out)[0] / s
    for s in (1e-6, 1e6):  # PLY stores float32: equal to float32 precision
        np.testing.assert_allclose(results[s], results[1.0], atol=1e-5)


def test_textured_obj_keeps_its_side_files_under_final_names(tmp_path, capsys):
    """Finding 3: the .mtl is named after the output and the mtllib line names it; no temp files."""
    import pymeshlab

    src_dir = tmp_path / "in"
    src_dir.mkdir()
    V, F = _noisy_sphere()
    ms = meshset_from_arrays((V, F))
    ms.compute_texcoord_parametrization_triangle_trivial_per_wedge(textdim=256)
    ms.compute_texmap_from_color(textname="skin.png", textw=64, texth=64)
    ms.save_current_mesh(str(src_dir / "textured.obj"))
    assert (src_dir / "skin.png").is_file()
    out_dir = tmp_path / "out"
    out = out_dir / "result.obj"
    assert main(["apply", str(src_dir / "textured.obj"), str(out), "--method", "bnf", "-q"]) == 0
    assert sorted(p.name for p in out_dir.iterdir()) == ["result.obj", "result.obj.mtl", "skin.png"]
    assert "mtllib ./result.obj.mtl" in out.read_text()
    assert "map_Kd skin.png" in (out_dir / "result.obj.mtl").read_text()
    back = pymeshlab.MeshSet()
    back.load_new_mesh(str(out))
    assert back.current_mesh().has_wedge_tex_coord() and back.current_mesh().vertex_number() == len(V)
    # the same folder as the input: the texture there is the input's own and stays as it was
    before = (src_dir / "skin.png").read_bytes()
    assert main(["apply", str(src_dir / "textured.obj"), str(src_dir / "r.obj"), "--method", "bnf", "-q"]) == 0
    assert (src_dir / "skin.png").read_bytes() == before
    assert sorted(p.name for p in src_dir.iterdir()) == ["r.obj", "r.obj.mtl", "skin.png", "textured.obj",
                                                         "textured.obj.mtl"]
    # a side file of another origin is not replaced without --overwrite
    (out_dir / "result.obj").unlink()
    (out_dir / "result.obj.mtl").write_text("# the user's own\n")
    rc = main(["apply", str(src_dir / "textured.obj"), str(out), "--method", "bnf", "-q"])
    assert rc == 2 and "--overwrite" in _one_error_line(capsys.readouterr().err)
    assert (out_dir / "result.obj.mtl").read_text() == "# the user's own\n" and not out.exists()
    assert not [p for p in out_dir.iterdir() if p.name.startswith(".")]


def test_too_large_for_memory_is_refused_up_front(tmp_path, monkeypatch, capsys):
    import meshlab_rnn.validation as val

    V, F = _noisy_sphere()
    src = save_mesh(tmp_path / "big.ply", V, F)
    monkeypatch.setattr(val, "available_memory", lambda: 100_000)  # 100 kB: 320 faces need more
    out = tmp_path / "o.ply"
    assert main(["apply", str(src), str(out), "--method", "bnf"]) == 2
    line = _one_error_line(capsys.readouterr().err)
    assert "big.ply" in line and "320 faces" in line and "memory" in line and not out.exists()
    with pytest.raises(val.MeshTooLargeError):
        mf.apply_coord_bilateral_normal_denoising(meshset_from_arrays((V, F)))
    # a header that claims a billion faces is refused before PyMeshLab tries to allocate them
    monkeypatch.setattr(val, "available_memory", lambda: 8 * 2**30)
    p = tmp_path / "claims.ply"
    p.write_text("ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
                 "element face 1000000000\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n1 0 0\n0 1 0\n")
    with pytest.raises(val.MeshTooLargeError, match="1000000000 faces"):
        load_meshset(p)


def test_models_that_cannot_be_used(tmp_path, tiny_model, capsys):
    import zipfile

    V, F = _noisy_sphere()
    src = save_mesh(tmp_path / "m.ply", V, F)
    raw = open(tiny_model, "rb").read()
    bad = {
        "missing.npz": None,
        "corrupt.npz": b"PK\x03\x04 not really a zip" * 10,
        "truncated.npz": raw[: len(raw) // 2],
    }
    with np.load(tiny_model) as z:
        arrays = {k: z[k] for k in z.files}
    card = json.loads(bytes(arrays["metadata"].astype(np.uint8)).decode())
    wrong = dict(arrays, metadata=np.frombuffer(json.dumps(dict(card, format_version=999)).encode(), np.uint8))
    tampered = {k: v for k, v in arrays.items() if not k.endswith("_W")}  # weights removed
    nan_w = {k: (np.full_like(v, np.nan) if k.endswith("_W") else v) for k, v in arrays.items()}
    for name, content in (("wrong_version.npz", wrong), ("tampered.npz", tampered), ("nan_weights.npz", nan_w)):
        np.savez(tmp_path / name, **content)
    for name, content in bad.items():
        if content is not None:
            (tmp_path / name).write_bytes(content)
    assert zipfile.is_zipfile(tmp_path / "tampered.npz")
    for name in [*bad, "wrong_version.npz", "tampered.npz", "nan_weights.npz"]:
        out = tmp_path / f"out_{name}.ply"
        rc = main(["apply", str(src), str(out), "--model", str(tmp_path / name)])
        line = _one_error_line(capsys.readouterr().err)
        assert rc == 2 and not out.exists(), line
        assert name in line, line
        if name == "nan_weights.npz":  # the fault is named (it read "has shape (10, 10), expected (10, 10)")
            assert "corrupt or incompatible: weight W has 100 NaN or inf value(s) of 100" in line, line
        if name == "wrong_version.npz":
            assert "format version 999" in line


def test_outputs_unwritable_same_as_input_existing(tmp_path, capsys, monkeypatch):
    V, F = _noisy_sphere()
    src = save_mesh(tmp_path / "m.ply", V, F)
    before = src.read_bytes()
    (tmp_path / "a_file").write_text("x")
    # unwritable: the parent is a file (even root cannot write there)
    assert main(["apply", str(src), str(tmp_path / "a_file" / "o.ply"), "--method", "bnf"]) == 2
    assert "o.ply" in _one_error_line(capsys.readouterr().err)
    # the output is the input, also through another spelling of the path
    monkeypatch.chdir(tmp_path)
    assert main(["apply", str(src), "./m.ply", "--method", "bnf", "--overwrite"]) == 2
    assert "is the input" in _one_error_line(capsys.readouterr().err)
    assert src.read_bytes() == before
    # an existing output: refused before the work, naming --overwrite; replaced when asked
    out = tmp_path / "o.ply"
    out.write_text("mine")
    called = []
    monkeypatch.setattr(mf, "apply_coord_bilateral_normal_denoising", lambda *a, **k: called.append(1))
    assert main(["apply", str(src), str(out), "--method", "bnf"]) == 2
    assert "--overwrite" in _one_error_line(capsys.readouterr().err)
    assert out.read_text() == "mine" and not called
    monkeypatch.undo()
    assert main(["apply", str(src), str(out), "--method", "bnf", "--overwrite", "-q"]) == 0
    _check_processed(src, out)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a_file", "m.ply", "o.ply"]


@pytest.mark.skipif(hasattr(os, "geteuid") and os.geteuid() == 0, reason="root can write into a read-only folder")
def test_read_only_output_folder(tmp_path, capsys):
    V, F = _noisy_sphere()
    src = save_mesh(tmp_path / "m.ply", V, F)
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        assert main(["apply", str(src), str(ro / "o.ply"), "--method", "bnf"]) == 2
        assert "o.ply" in _one_error_line(capsys.readouterr().err)
        assert list(ro.iterdir()) == []
    finally:
        ro.chmod(0o755)


# --------------------------------------------------------------------------------------
# Through `meshlab-rnn batch`
# --------------------------------------------------------------------------------------


def test_batch_over_every_input_class(tmp_path, tiny_model, capsys):
    src = tmp_path / "in"
    good = _write_all(src, PROCESSED)
    bad = _write_all(src, REFUSED)
    out = tmp_path / "out"
    rc = main(["batch", str(src), str(out), "--model", tiny_model, "--jobs", "0", "-q",
               "--pattern", "*.*"])
    assert rc == 1
    report = json.loads((out / "meshlab-rnn-report.json").read_text())
    by = {os.path.basename(r["input"]): r for r in report["files"]}
    for name, path in good.items():
        assert by[name]["status"] == "ok", by[name]
        _check_processed(path, out / name)
    for name in bad:
        assert by[name]["status"] == "failed" and name in by[name]["error"], by[name]
        assert "\n" not in by[name]["error"]
        for w in REFUSED[name][1][1:]:
            assert w in by[name]["error"], by[name]
        assert not (out / name).exists()
    assert not [p for p in out.rglob(".*")]
    err = capsys.readouterr().err
    assert "Traceback" not in err


# --------------------------------------------------------------------------------------
# Regression tests of the findings of issue 10 not covered above
# --------------------------------------------------------------------------------------


def test_surface_hausdorff_ignores_unreferenced_vertices(tmp_path, capsys):
    """Finding 2: a mesh with stray points against itself is 0 (metrics, MeshSet filter, CLI)."""
    from meshlab_rnn.metrics import surface_hausdorff

    V, F = _unreferenced()
    assert surface_hausdorff(V, F, V, F) == 0.0
    V0, F0 = _noisy_sphere()
    # the stray points do not change the distance between two surfaces
    W = gaussian_noise(V0, F0, level=0.3, seed=9)
    a = surface_hausdorff(W, F0, V0, F0, samples=20000)
    b = surface_hausdorff(np.vstack([W, [[5.0, 5.0, 5.0]]]), F0, V, F, samples=20000)
    assert a > 0 and b == pytest.approx(a, rel=0.05)
    ms = meshset_from_arrays((V, F), (V, F))
    h = mf.get_symmetric_hausdorff_distance(ms, reference_mesh=0)
    assert h["surface_hausdorff"] == 0.0 and h["vertex_hausdorff"] == 0.0
    p = save_mesh(tmp_path / "stray.ply", V, F)
    assert main(["evaluate", str(p), str(p), "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["surface_hausdorff"] == 0.0 and res["vertex_hausdorff"] == 0.0 and res["mae"] == 0.0


@pytest.mark.parametrize("command, module, extra", [
    (["train", "{d}", "-o", "{d}/m.npz"], "torch", "train"),
    (["benchmark", "--data", "{d}", "--out", "{d}/bench-out"], "matplotlib", "eval"),
])
def test_missing_optional_extra_is_named_before_any_work(command, module, extra, tmp_path, monkeypatch, capsys):
    """Finding 4: without torch / matplotlib, a one-line error names the extra and how to install it."""
    import sys

    from meshlab_rnn.cli import build_parser

    if "benchmark" in command and "benchmark" not in build_parser().format_help():
        pytest.skip("this installation has no benchmark command")
    V, F = _noisy_sphere()
    save_mesh(tmp_path / "clean.ply", V, F)
    before = sorted(p.name for p in tmp_path.iterdir())
    for name in list(sys.modules):
        if name == module or name.startswith(module + "."):
            monkeypatch.delitem(sys.modules, name)
    monkeypatch.setitem(sys.modules, module, None)  # import fails as on a plain `pip install .`
    rc = main([c.format(d=tmp_path) for c in command])
    out = capsys.readouterr()
    assert rc == 2
    line = _one_error_line(out.err)
    assert module in line and f'pip install ".[{extra}]"' in line
    if extra == "train":
        assert "pip install torch==2.13.0" in line
    assert out.out == ""  # no progress, no work
    assert sorted(p.name for p in tmp_path.iterdir()) == before  # no output file or folder
