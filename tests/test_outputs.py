"""Faithful output files: PLY precision, polygons PyMeshLab cannot write back, the filter options of apply and batch."""

from __future__ import annotations

import logging

import numpy as np
import pymeshlab
import pytest

from model_fixtures import tiny_cascade, tiny_model_path  # noqa: F401

from meshlab_rnn import meshset_filters as mf
from meshlab_rnn.cli import main
from meshlab_rnn.io import coordinate_precision, load_mesh, load_meshset, save_mesh, save_meshset_current
from meshlab_rnn.noise import gaussian_noise
from meshlab_rnn.synth.shapes import icosphere


def _ply_x_type(path) -> str:
    head = path.read_bytes().split(b"end_header")[0].decode("latin-1")
    return next(ln.split()[1] for ln in head.splitlines() if ln.startswith("property") and ln.endswith(" x"))


@pytest.fixture
def float32_ply(tmp_path):
    """A binary PLY with float coordinates, as scanners and MeshLab write them."""
    V, F = icosphere(3)
    V = gaussian_noise(V, F, level=0.3, seed=0).astype(np.float32)
    path = tmp_path / "scan.ply"
    head = (f"ply\nformat binary_little_endian 1.0\nelement vertex {len(V)}\nproperty float x\nproperty float y\n"
            f"property float z\nelement face {len(F)}\nproperty list uchar int vertex_indices\nend_header\n")
    faces = np.zeros(len(F), dtype=[("n", "u1"), ("v", "<i4", 3)])
    faces["n"], faces["v"] = 3, F
    path.write_bytes(head.encode() + V.astype("<f4").tobytes() + faces.tobytes())
    return path


@pytest.mark.parametrize("command", [["apply", "--method", "bnf"], ["noise", "--level", "0.1", "--seed", "1"]])
def test_ply_output_keeps_float32_coordinates(float32_ply, tmp_path, command):
    out, out64 = tmp_path / "o.ply", tmp_path / "o64.ply"
    assert main([command[0], str(float32_ply), str(out), *command[1:], "-q"]) == 0
    assert _ply_x_type(out) == "float" and coordinate_precision(out) == "float32"
    # the same size up to the header's comment line (double coordinates made the vertex block twice as large)
    assert abs(out.stat().st_size - float32_ply.stat().st_size) < 100
    assert main([command[0], str(float32_ply), str(out64), *command[1:], "--float64", "-q"]) == 0
    assert _ply_x_type(out64) == "double"
    V32, F32 = load_mesh(out)
    V64, F64 = load_mesh(out64)
    np.testing.assert_array_equal(F32, F64)
    np.testing.assert_array_equal(V32, V64.astype(np.float32))  # the same result, rounded once


def test_a_float64_input_stays_float64(float32_ply, tmp_path):
    V, F = load_mesh(float32_ply)
    src = save_mesh(tmp_path / "double.ply", V + 1e-9, F)  # arrays are saved as PyMeshLab does: double
    assert coordinate_precision(src) == "float64"
    assert main(["apply", str(src), str(tmp_path / "o.ply"), "--method", "bnf", "-q"]) == 0
    assert _ply_x_type(tmp_path / "o.ply") == "double"


def test_float32_rewrite_keeps_colours_and_faces(tmp_path):
    V, F = icosphere(2)
    ms = pymeshlab.MeshSet()
    colours = np.tile([0.2, 0.4, 0.6, 1.0], (len(V), 1))
    ms.add_mesh(pymeshlab.Mesh(V, F, v_color_matrix=colours))
    p = save_meshset_current(ms, tmp_path / "c.ply", precision="float32")
    ms_back = load_meshset(p)  # keep it alive: the mesh is a reference into it
    back = ms_back.current_mesh()
    np.testing.assert_array_equal(back.face_matrix(), F)
    np.testing.assert_allclose(back.vertex_matrix(), V.astype(np.float32), rtol=0, atol=0)
    np.testing.assert_allclose(back.vertex_color_matrix(), colours, atol=1 / 255)
    with pytest.raises(ValueError, match="precision"):
        save_meshset_current(ms, tmp_path / "d.ply", precision="half")


def _quad_obj(path, n=4):
    x, y = np.meshgrid(np.arange(n + 1.0), np.arange(n + 1.0), indexing="ij")
    V = np.stack([x.ravel(), y.ravel(), 0.1 * np.sin(x.ravel() + 2 * y.ravel())], 1)
    idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1) + 1
    quads = [(idx[i, j], idx[i + 1, j], idx[i + 1, j + 1], idx[i, j + 1]) for i in range(n) for j in range(n)]
    path.write_text("".join("v %r %r %r\n" % tuple(map(float, v)) for v in V) + "".join("f %d %d %d %d\n" % q for q in quads))
    return path


def _faces(path):
    return [ln.split()[1:] for ln in path.read_text().splitlines() if ln.startswith("f ")]


@pytest.mark.parametrize("failure", ["bad_alloc", "repeated_vertices"])
def test_polygons_pymeshlab_cannot_write_become_triangles(tmp_path, monkeypatch, caplog, failure):
    """Issue 17 #5: PyMeshLab fails on some quad OBJs (Blender's Suzanne) at the very last step."""
    src = _quad_obj(tmp_path / "quads.obj")
    real = pymeshlab.MeshSet.save_current_mesh

    def flaky(self, file_name, *args, **kw):  # what PyMeshLab does on such a mesh, unless asked for triangles
        if kw.get("save_polygonal", True) and file_name.endswith(".obj"):
            if failure == "bad_alloc":
                raise pymeshlab.PyMeshLabException("std::bad_alloc")
            real(self, file_name, *args, **kw)
            text = open(file_name).read().replace("\nf ", "\nf 1 1 ", 1)  # an 'f 1 1 a b c d' polygon
            open(file_name, "w").write(text)
            return None
        return real(self, file_name, *args, **kw)

    monkeypatch.setattr(pymeshlab.MeshSet, "save_current_mesh", flaky)
    out = tmp_path / "out.obj"
    with caplog.at_level(logging.WARNING, logger="meshlab_rnn"):
        assert main(["apply", str(src), str(out), "--method", "bnf"]) == 0
    assert "writing its triangles instead" in caplog.text
    faces = _faces(out)
    assert len(faces) == 32 and all(len(f) == 3 for f in faces)  # the 16 quads' 32 triangles
    V0, F0 = load_mesh(src)
    V1, F1 = load_mesh(out)
    assert V1.shape == V0.shape
    np.testing.assert_array_equal(F1, F0)  # the triangles PyMeshLab made on load, in its order
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.obj", "quads.obj"]  # no temporary left


def test_quads_are_kept_when_pymeshlab_can_write_them(tmp_path):
    src = _quad_obj(tmp_path / "quads.obj")
    assert main(["apply", str(src), str(tmp_path / "out.obj"), "--method", "bnf", "-q"]) == 0
    faces = _faces(tmp_path / "out.obj")
    assert len(faces) == 16 and all(len(f) == 4 for f in faces)


@pytest.fixture
def noisy_file(tmp_path):
    V, F = icosphere(3)
    return save_mesh(tmp_path / "in" / "n.ply", gaussian_noise(V, F, level=0.3, seed=2), F)


def test_batch_takes_applys_vertex_update_and_fidelity(noisy_file, tmp_path, tiny_model_path):  # noqa: F811
    model = str(tiny_model_path)
    flags = ["--vertex-update", "solve", "--fidelity", "0.5"]
    assert main(["apply", str(noisy_file), str(tmp_path / "a.ply"), "--model", model, *flags, "-q"]) == 0
    assert main(["apply", str(noisy_file), str(tmp_path / "e.ply"), "--model", model, "--vertex-update", "eq13",
                 "-q"]) == 0
    assert main(["batch", str(noisy_file.parent), str(tmp_path / "b"), "--model", model, "-j", "0", *flags, "-q"]) == 0
    Va, _ = load_mesh(tmp_path / "a.ply")
    Vb, _ = load_mesh(tmp_path / "b" / "n.ply")
    Ve, _ = load_mesh(tmp_path / "e.ply")
    np.testing.assert_array_equal(Vb, Va)  # the same options, the same result
    assert np.abs(Ve - Va).max() > 1e-4  # and they do change it


@pytest.mark.parametrize("method", ["bnf", "gnf"])
def test_filter_sigmas_from_the_command_line(noisy_file, tmp_path, method):
    ms = load_meshset(noisy_file)
    fn = mf.apply_coord_bilateral_normal_denoising if method == "bnf" else mf.apply_coord_guided_normal_denoising
    fn(ms, sigma_s=2.0, sigma_r=0.2, normal_iterations=5)
    expected = ms.current_mesh().vertex_matrix().astype(np.float32)
    flags = ["--method", method, "--sigma-s", "2", "--sigma-r", "0.2", "--normal-iterations", "5"]
    assert main(["apply", str(noisy_file), str(tmp_path / "a.ply"), *flags, "-q"]) == 0
    assert main(["batch", str(noisy_file.parent), str(tmp_path / "b"), "-j", "0", *flags, "-q"]) == 0
    for out in (tmp_path / "a.ply", tmp_path / "b" / "n.ply"):
        np.testing.assert_array_equal(load_mesh(out)[0].astype(np.float32), expected)
    default = load_mesh(save_mesh(tmp_path / "d.ply", *load_mesh(noisy_file)))[0]
    assert np.abs(expected - default).max() > 1e-4


def test_filter_sigmas_are_checked(noisy_file, tmp_path, capsys):
    assert main(["apply", str(noisy_file), str(tmp_path / "a.ply"), "--sigma-r", "0.2"]) == 2
    assert "--method bnf" in capsys.readouterr().err
    assert main(["apply", str(noisy_file), str(tmp_path / "a.ply"), "--method", "bnf", "--sigma-s", "0"]) == 2
    assert "--sigma-s must be > 0" in capsys.readouterr().err
    assert not (tmp_path / "a.ply").exists()


def _seamed_sphere(path):
    """An icosphere whose right half has its own copies of the vertices on the cut: an unwelded seam."""
    V, F = icosphere(3)
    right = V[F].mean(axis=1)[:, 0] > 0
    shared = np.intersect1d(np.unique(F[right]), np.unique(F[~right]))
    remap = np.arange(len(V))
    remap[shared] = len(V) + np.arange(len(shared))
    F2 = F.copy()
    F2[right] = remap[F[right]]
    V2 = np.vstack([V, V[shared]])
    return save_mesh(path, V2, F2), len(V), len(V2), len(shared)


def test_unwelded_seams_are_detected_and_named(tmp_path):
    from meshlab_rnn.seams import coincident_boundary_vertices

    path, n_distinct, n_vertices, n_cut = _seamed_sphere(tmp_path / "seam.obj")
    V, F = load_mesh(path)
    idx, n_pos = coincident_boundary_vertices(V, F)
    assert (V.shape[0], n_pos) == (n_vertices, n_distinct)
    assert idx.size == 2 * n_cut  # both copies of every cut vertex
    Vc, Fc = icosphere(3)
    assert coincident_boundary_vertices(Vc, Fc)[0].size == 0  # closed: nothing
    from conftest import grid

    Vg, Fg = grid(4)
    assert coincident_boundary_vertices(Vg, Fg)[0].size == 0  # open, but welded: nothing


def test_apply_warns_about_seams_and_welds_only_when_asked(tmp_path, caplog):
    from meshlab_rnn.seams import coincident_boundary_vertices

    path, n_distinct, n_vertices, _ = _seamed_sphere(tmp_path / "seam.obj")
    with caplog.at_level(logging.WARNING, logger="meshlab_rnn"):
        assert main(["apply", str(path), str(tmp_path / "kept.ply"), "--method", "bnf"]) == 0
    assert "unwelded seams" in caplog.text and "--weld" in caplog.text and "Merge Close Vertices" in caplog.text
    assert load_mesh(tmp_path / "kept.ply")[0].shape[0] == n_vertices  # the default keeps the vertices
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="meshlab_rnn"):
        assert main(["apply", str(path), str(tmp_path / "welded.ply"), "--method", "bnf", "--weld"]) == 0
        assert main(["batch", str(tmp_path), str(tmp_path / "b"), "--pattern", "seam.obj", "--method", "bnf",
                     "--weld", "-j", "0", "-q"]) == 0
    assert "unwelded" not in caplog.text
    for out in (tmp_path / "welded.ply", tmp_path / "b" / "seam.obj"):
        V, F = load_mesh(out)
        assert V.shape[0] == n_distinct and F.shape[0] == 1280
        assert coincident_boundary_vertices(V, F)[0].size == 0
        E = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
        assert (np.unique(E, axis=0, return_counts=True)[1] == 2).all()  # closed again: no seam left
