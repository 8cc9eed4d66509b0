"""PyMeshLab I/O: round trips, atomic non-overwriting writes, clear errors."""

import os
from pathlib import Path

import numpy as np
import pytest

from meshlab_rnn import MeshValidationError
from meshlab_rnn.io import MeshIOError, load_mesh, mesh_from_arrays, meshset_from_arrays, save_mesh

from conftest import box, icosphere


def _same_triangles(V, F, W, G, atol):
    # vertex order may change on load (e.g. STL welds vertices): compare triangle corners
    assert G.shape == F.shape
    np.testing.assert_allclose(np.sort(W[G].reshape(len(G), -1), axis=0), np.sort(V[F].reshape(len(F), -1), axis=0), atol=atol)


@pytest.mark.parametrize("ext", ["ply", "obj", "off", "stl"])
def test_round_trip(tmp_path, ext):
    V, F = icosphere(2)
    V = V * 2.5 + [1.0, -2.0, 0.5]
    path = tmp_path / f"mesh.{ext}"
    V0, F0 = V.copy(), F.copy()
    out = save_mesh(path, V, F)
    np.testing.assert_array_equal(V, V0)
    np.testing.assert_array_equal(F, F0)
    assert out == path and path.is_file()
    W, G = load_mesh(path)
    assert W.dtype == np.float64 and G.dtype == np.int64
    assert W.shape == V.shape
    _same_triangles(V, F, W, G, atol=1e-5)
    assert sorted(os.listdir(tmp_path)) == [path.name]  # no temp files left behind


def test_round_trip_ply_exact_order(tmp_path):
    V, F = box(3)
    save_mesh(tmp_path / "b.ply", V, F)
    W, G = load_mesh(tmp_path / "b.ply")
    np.testing.assert_array_equal(G, F)
    np.testing.assert_allclose(W, V, atol=1e-6)


def test_save_str_path_and_creates_folders(tmp_path):
    V, F = icosphere(1)
    p = tmp_path / "a" / "b" / "m.ply"
    save_mesh(str(p), V, F)
    assert p.is_file()


def test_no_overwrite_without_flag(tmp_path):
    V, F = icosphere(1)
    path = tmp_path / "m.ply"
    save_mesh(path, V, F)
    before = path.read_bytes()
    with pytest.raises(MeshIOError, match="exists"):
        save_mesh(path, V * 2, F)
    assert path.read_bytes() == before
    save_mesh(path, V * 2, F, overwrite=True)
    W, _ = load_mesh(path)
    np.testing.assert_allclose(W, V * 2, atol=1e-6)
    assert os.listdir(tmp_path) == ["m.ply"]


def test_failed_write_leaves_no_temp_and_old_file(tmp_path):
    V, F = icosphere(1)
    with pytest.raises(MeshIOError) as exc:
        save_mesh(tmp_path / "m.notaformat", V, F)
    assert "\n" not in str(exc.value)
    with pytest.raises(MeshIOError, match="extension"):
        save_mesh(tmp_path / "noext", V, F)
    assert os.listdir(tmp_path) == []
    # an invalid mesh is a validation error, and nothing is written
    with pytest.raises(MeshValidationError):
        save_mesh(tmp_path / "m.ply", V, F + 1000)
    assert os.listdir(tmp_path) == []


def test_missing_file(tmp_path):
    p = tmp_path / "missing.ply"
    with pytest.raises(MeshIOError) as exc:
        load_mesh(p)
    msg = str(exc.value)
    assert "missing.ply" in msg and "\n" not in msg
    with pytest.raises(MeshIOError):
        load_mesh(tmp_path)  # a folder is not a mesh file


@pytest.mark.parametrize("name, content", [("garbage.ply", b"this is not a ply file\n"), ("garbage.obj", b"\x00\xff\x10junk"),
                                           ("empty.off", b""), ("garbage.stl", b"solid x\nnonsense\n")])
def test_garbage_file(tmp_path, name, content):
    p = tmp_path / name
    p.write_bytes(content)
    with pytest.raises(MeshIOError) as exc:
        load_mesh(p)
    msg = str(exc.value)
    assert name in msg
    assert "\n" not in msg  # one clear line
    assert isinstance(exc.value, OSError)


def test_mesh_without_triangles(tmp_path):
    p = tmp_path / "points.ply"
    p.write_text(
        "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
        "element face 0\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n1 0 0\n0 1 0\n"
    )
    with pytest.raises(MeshIOError, match="no triangles"):
        load_mesh(p)


def test_arrays_to_pymeshlab_do_not_mutate():
    V, F = icosphere(1)
    V0, F0 = V.copy(), F.copy()
    m = mesh_from_arrays(V, F)
    assert m.vertex_number() == len(V) and m.face_number() == len(F)
    ms = meshset_from_arrays((V, F), (V, F))
    assert ms.mesh_number() == 2
    np.testing.assert_array_equal(V, V0)
    np.testing.assert_array_equal(F, F0)


def test_load_bench_mesh_matches_manifest(shared_dir):
    import json

    manifest = json.loads((shared_dir / "data" / "manifest.json").read_text())
    case = min(manifest["bench"], key=lambda c: c["faces"])
    V, F = load_mesh(shared_dir / "data" / case["noisy"])
    Vc, Fc = load_mesh(shared_dir / "data" / case["clean"])
    assert F.shape == (case["faces"], 3) and V.shape == (case["vertices"], 3)
    np.testing.assert_array_equal(F, Fc)  # identical connectivity, as documented


def test_saved_files_get_normal_permissions(tmp_path):
    """mkstemp creates 0600 files; a saved mesh must get the mode a new file would have."""
    V = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])
    F = np.array([[0, 1, 2]])
    old = os.umask(0o022)
    try:
        p = save_mesh(tmp_path / "t.ply", V, F)
    finally:
        os.umask(old)
    assert (p.stat().st_mode & 0o777) == 0o644
    assert sorted(x.name for x in tmp_path.iterdir()) == ["t.ply"]


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs /proc to see a zombie")
def test_temporaries_of_a_killed_but_unreaped_writer_are_removed(tmp_path):
    # A writer killed with its process group stays a zombie until it is reaped; it writes
    # nothing more, so its temporary files are stale (the race of test_sigkill_partway_then_resume).
    import subprocess
    import sys
    import time

    from meshlab_rnn.io import TEMP_MARK, remove_stale_temporaries

    child = subprocess.Popen([sys.executable, "-c", "pass"])
    try:
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:  # exited, not reaped: a zombie (no wait() yet)
            if Path(f"/proc/{child.pid}/stat").read_text().rsplit(")", 1)[1].split()[0] == "Z":
                break
            time.sleep(0.01)
        stale = tmp_path / f".scan_02.ply{TEMP_MARK}{child.pid}-abc"
        stale.mkdir()
        live = tmp_path / f".scan_03.ply{TEMP_MARK}{os.getpid()}-def.ply"
        live.write_bytes(b"")
        assert remove_stale_temporaries(tmp_path) == [stale]
        assert not stale.exists() and live.exists()
    finally:
        child.wait()


def _strips_ply(path, extra=""):
    """A 3 x 2 quad grid as two triangle strips (-1 restarts a strip): 12 triangles."""
    n = 3
    V = [(i, j, 0.0) for j in range(3) for i in range(n + 1)]
    strips = []
    for j in range(2):
        strips += [k for i in range(n + 1) for k in (j * 4 + 4 + i, j * 4 + i)] + [-1]
    strips = strips[:-1]
    path.write_text(f"ply\nformat ascii 1.0\nelement vertex {len(V)}\nproperty float x\nproperty float y\n"
                    f"property float z\nelement tristrips 1\nproperty list int int vertex_indices\n{extra}end_header\n"
                    + "".join("%g %g %g\n" % v for v in V) + f"{len(strips)} " + " ".join(map(str, strips))
                    + (" 7" if extra else "") + "\n")
    return path


def test_triangle_strips_load_without_a_false_warning(tmp_path, caplog):
    """Issue 17 #7: PyMeshLab reads the strips' triangles; 'does not read element tristrips' was false."""
    with caplog.at_level("WARNING", logger="meshlab_rnn"):
        V, F = load_mesh(_strips_ply(tmp_path / "strips.ply"))
    assert V.shape == (12, 3) and F.shape == (12, 3)
    assert "does not read" not in caplog.text
    caplog.clear()
    with caplog.at_level("WARNING", logger="meshlab_rnn"):  # what is really dropped is still named
        load_mesh(_strips_ply(tmp_path / "strips2.ply", extra="property int material_id\n"))
    assert "does not read tristrips 'material_id'" in caplog.text
