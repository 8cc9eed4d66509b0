"""Issue 25 defect E: a quad mesh read back from a file (other diagonals) can still be scored."""

from __future__ import annotations

import json

import numpy as np
import pytest

from meshlab_rnn.cli import main
from meshlab_rnn.io import load_mesh
from meshlab_rnn.metrics import mean_angular_error, shared_faces


def _quad_grid(path, n=6, noise=0.0, seed=0):
    """A curved height-field grid of n x n quads, written as an OBJ of quads."""
    rng = np.random.default_rng(seed)
    xs, ys = np.meshgrid(np.linspace(0, 1, n + 1), np.linspace(0, 1, n + 1))
    V = np.c_[xs.ravel(), ys.ravel(), 0.1 * np.sin(3 * xs.ravel()) * np.cos(2 * ys.ravel())]
    V[:, 2] += noise * rng.standard_normal(len(V))
    k = lambda i, j: i * (n + 1) + j + 1  # noqa: E731 - OBJ indices from 1
    lines = [f"v {x:.17g} {y:.17g} {z:.17g}" for x, y, z in V]
    lines += [f"f {k(i, j)} {k(i, j + 1)} {k(i + 1, j + 1)} {k(i + 1, j)}" for i in range(n) for j in range(n)]
    path.write_text("\n".join(lines) + "\n")
    return path


def test_shared_faces_knows_a_retriangulated_quad():
    # one quad 0-1-2-3 cut along either diagonal, and two triangles that are not those
    a, b = np.array([[0, 1, 2], [0, 2, 3]]), np.array([[1, 2, 3], [1, 3, 0]])
    assert shared_faces(a, a, 4) is a
    assert np.array_equal(shared_faces(b, a, 4), a)
    assert shared_faces(np.array([[0, 1, 2], [0, 1, 3]]), a, 4) is None


def test_evaluate_scores_a_quad_mesh_written_by_meshlab(tmp_path, capsys):
    clean = _quad_grid(tmp_path / "clean.obj")
    noisy = _quad_grid(tmp_path / "noisy.obj", noise=0.01)
    out = tmp_path / "out.obj"
    assert main(["apply", "--method", "bnf", str(noisy), str(out), "-q"]) == 0
    Vc, Fc = load_mesh(clean)
    Vo, Fo = load_mesh(out)
    assert Fo.shape == Fc.shape and not np.array_equal(Fo, Fc)  # the file's diagonals flipped
    capsys.readouterr()
    assert main(["evaluate", str(clean), str(out), "--json", "--no-surface"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["mae"] == pytest.approx(mean_angular_error(Vo, Fc, Vc, Fc), rel=1e-12) and res["mae"] > 0
    # and the batch scores it the same way from the files
    (tmp_path / "in").mkdir()
    (tmp_path / "in" / "q.obj").write_bytes(out.read_bytes())
    (tmp_path / "ref").mkdir()
    (tmp_path / "ref" / "q.obj").write_bytes(clean.read_bytes())
    assert main(["batch", str(tmp_path / "in"), str(tmp_path / "b"), "--method", "bnf", "--jobs", "0",
                 "--reference-dir", str(tmp_path / "ref"), "-q"]) == 0
    rep = json.loads((tmp_path / "b" / "meshlab-rnn-report.json").read_text())
    assert rep["files"][0]["mae_input"] == pytest.approx(res["mae"], rel=1e-12)


def test_evaluate_explains_same_counts_other_faces(tmp_path, capsys):
    clean = _quad_grid(tmp_path / "clean.obj")
    text = clean.read_text().replace("f 1 2 9 8\n", "f 1 2 10 8\n")
    other = tmp_path / "other.obj"
    other.write_text(text)
    assert main(["evaluate", str(clean), str(other), "--no-surface"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "same counts" in err and "--no-mae" in err


def test_unrelated_triangulations_of_one_closed_surface_are_not_the_same_polygons():
    """Found by the chaos work (issue 25 F): a reference whose vertices come in another order differs in
    nearly every edge; merged across all of them both sides were "one polygon of every vertex", so
    shared_faces called them the same and the batch scored 89 deg on mismatched faces instead of no MAE."""
    import numpy as np

    from meshlab_rnn.metrics import shared_faces
    from meshlab_rnn.synth.shapes import icosphere

    V, F = icosphere(2)
    perm = np.random.default_rng(0).permutation(len(V))
    assert shared_faces(F, np.argsort(perm)[F], len(V)) is None
    assert shared_faces(F, F[::-1, [1, 2, 0]], len(V)) is not None  # the same triangles, reordered: still shared
