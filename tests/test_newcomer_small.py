"""Issue 25 defect F: the newcomer run's smaller findings."""

from __future__ import annotations

import pytest

from conftest import icosphere

from meshlab_rnn.cli import main
from meshlab_rnn.io import MeshIOError, load_mesh, save_mesh


def test_batch_of_a_file_says_it_is_a_file(tmp_path, capsys):
    V, F = icosphere(1)
    f = save_mesh(tmp_path / "scan.ply", V, F)
    assert main(["batch", str(f), str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "is a file" in err and "apply" in err and "not found" not in err
    assert not (tmp_path / "out").exists()


def test_a_ply_under_another_extension_is_named(tmp_path):
    V, F = icosphere(1)
    ply = save_mesh(tmp_path / "scan.ply", V, F)
    xyz = tmp_path / "scan.xyz"
    xyz.write_bytes(ply.read_bytes())
    with pytest.raises(MeshIOError, match=r"scan.xyz is a PLY file named .xyz; rename it to scan.ply"):
        load_mesh(xyz)


def test_preview_panels_of_two_files_of_one_name_differ(tmp_path, monkeypatch):
    pytest.importorskip("matplotlib")
    import meshlab_rnn.preview as preview

    V, F = icosphere(1)
    (tmp_path / "in").mkdir()
    (tmp_path / "out").mkdir()
    a, b = save_mesh(tmp_path / "in" / "a.ply", V, F), save_mesh(tmp_path / "out" / "a.ply", V, F)
    seen = {}
    real = preview.preview_image

    def spy(meshes, **kw):
        seen["names"] = [m[0] for m in meshes]
        return real(meshes, **kw)

    monkeypatch.setattr(preview, "preview_image", spy)
    assert main(["preview", str(a), str(b), "-o", str(tmp_path / "p.png"), "--size", "64", "-q"]) == 0
    assert seen["names"] == [str(a), str(b)]
    assert main(["preview", str(a), "-o", str(tmp_path / "q.png"), "--size", "64", "-q"]) == 0
    assert seen["names"] == ["a.ply"]  # a lone file keeps its bare name


def test_cluster_doc_does_not_call_a_local_cluster_faster():
    from pathlib import Path

    text = (Path(__file__).resolve().parents[1] / "docs" / "cluster.md").read_text()
    assert "it is faster, because its workers" not in text and "on one machine, use `--jobs`" in text
