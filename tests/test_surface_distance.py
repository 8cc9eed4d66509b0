"""Surface distance statistics (mean, RMS, max; absolute and % of the diagonal) and ``evaluate``'s report of them."""

from __future__ import annotations

import json

import numpy as np
import pytest

from conftest import grid, icosphere

from meshlab_rnn.cli import main
from meshlab_rnn.io import save_mesh
from meshlab_rnn.surface_distance import surface_distances


def test_parallel_planes_are_their_offset_apart_everywhere():
    V, F = grid(20)
    W = V + [0.0, 0.0, 0.01]
    d = surface_distances(W, F, V, F, samples=5000)
    diag = np.sqrt(2.0)
    for k in ("mean", "rms", "max"):
        assert d[k] == pytest.approx(0.01, rel=1e-4), k
        assert d[f"{k}_pct"] == pytest.approx(100 * 0.01 / diag, rel=1e-4), k
    assert d["diag"] == pytest.approx(diag) and d["samples"] == 2 * (441 + 5000)  # every vertex + face points
    assert d["forward"]["samples"] == d["backward"]["samples"] == 441 + 5000


def test_a_mesh_against_itself_is_zero():
    V, F = icosphere(3)
    d = surface_distances(V, F, V, F, samples=2000)
    assert d["mean"] == d["rms"] == d["max"] == 0.0


def test_concentric_spheres_differ_by_the_radii():
    V, F = icosphere(4)
    d = surface_distances(V * 1.1, F, V, F, samples=20000)
    # the faceted spheres' flat faces sit up to 1 - cos(edge / 2) inside the unit sphere (~0.3%)
    assert d["mean"] == pytest.approx(0.1, abs=0.004) and d["max"] == pytest.approx(0.1, abs=0.006)
    assert d["rms"] >= d["mean"] and d["max"] >= d["rms"]
    with pytest.raises(ValueError, match="samples"):
        surface_distances(V, F, V, F, samples=0)


def test_evaluate_reports_mean_rms_and_max_absolute_and_relative(tmp_path, capsys):
    V, F = grid(20)
    clean = save_mesh(tmp_path / "clean.ply", V, F)
    other = save_mesh(tmp_path / "other.ply", V + [0.0, 0.0, 0.01], F)
    assert main(["evaluate", str(clean), str(other), "--json", "--samples", "3000"]) == 0
    res = json.loads(capsys.readouterr().out)
    for k in ("surface_mean", "surface_rms", "surface_hausdorff"):
        assert res[k] == pytest.approx(0.01, rel=1e-3), k
        assert res[k + "_pct"] == pytest.approx(100 * 0.01 / np.sqrt(2.0), rel=1e-3), k
    assert res["surface_samples"] == 2 * (441 + 3000)
    assert main(["evaluate", str(clean), str(other), "--samples", "3000"]) == 0
    out = capsys.readouterr().out
    assert "surface distance mean: 0.01  (0.7071% of the diagonal)" in out
    assert "surface distance RMS:" in out and "surface Hausdorff:     0.01  (0.7071% of the diagonal)" in out
