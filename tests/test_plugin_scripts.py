"""The example scripts in plugin_scripts/ run end to end (subprocess, small inputs, timeout)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from model_fixtures import tiny_cascade, tiny_model_path  # noqa: F401

from meshlab_rnn.noise import gaussian_noise
from meshlab_rnn.shapes import icosphere

SCRIPTS = Path(__file__).resolve().parents[1] / "plugin_scripts"


@pytest.fixture(scope="module")
def tiny_model(tiny_model_path):  # noqa: F811
    """Path of the session's tiny trained model (tests/model_fixtures.py), as a string."""
    return str(tiny_model_path)


def _run(script, *args, cwd):
    r = subprocess.run([sys.executable, str(SCRIPTS / script), *map(str, args)], cwd=cwd,
                       capture_output=True, text=True, timeout=240)
    assert r.returncode == 0, f"{script} failed:\n{r.stdout[-2000:]}\n{r.stderr[-3000:]}"
    assert "Traceback" not in r.stderr
    return r.stdout


@pytest.mark.parametrize("script", ["denoise_scan.py", "cleanup_and_denoise.py", "compare_smoothers.py",
                                    "batch_folder.py"])
def test_help(script, tmp_path):
    assert "usage:" in _run(script, "--help", cwd=tmp_path)


def test_denoise_scan_demo(tiny_model, tmp_path):
    out = _run("denoise_scan.py", "--model", tiny_model, cwd=tmp_path)
    before = float(out.split("MAE before:")[1].split()[0])
    after = float(out.split("MAE after:")[1].split()[0])
    assert after < before
    assert (tmp_path / "denoised_scan.ply").is_file()


def test_denoise_scan_on_a_file(tiny_model, tmp_path):
    from meshlab_rnn.io import save_mesh

    V, F = icosphere(2)
    src = save_mesh(tmp_path / "scan.obj", gaussian_noise(V, F, level=0.2, seed=0), F)
    _run("denoise_scan.py", src, "-o", tmp_path / "o.off", "--model", tiny_model, cwd=tmp_path)
    assert (tmp_path / "o.off").is_file()


def test_cleanup_and_denoise_demo(tiny_model, tmp_path):
    out = _run("cleanup_and_denoise.py", "--model", tiny_model, cwd=tmp_path)
    assert "layers: 1, current id 0" in out
    loaded = int(out.split("loaded")[1].split(":")[1].split()[0])
    cleaned = int(out.split("cleaned:")[1].split()[0])
    assert cleaned < loaded  # duplicates and the stray vertex are gone
    assert (tmp_path / "cleaned_denoised.ply").is_file()


def test_compare_smoothers_demo(tiny_model, tmp_path):
    out = _run("compare_smoothers.py", "--model", tiny_model, "--save-dir", tmp_path / "res", cwd=tmp_path)
    rows = {ln.split("  ")[0].strip(): ln for ln in out.splitlines()[1:]}
    for name in ("noisy input", "RNN (meshlab-rnn)", "BNF", "GNF", "Laplacian (PyMeshLab)", "Taubin (PyMeshLab)",
                 "two-step (PyMeshLab)"):
        assert name in rows and "failed" not in rows[name], out
    mae = {k: float(v.split()[-4]) for k, v in rows.items()}
    assert mae["GNF"] < mae["noisy input"] and mae["RNN (meshlab-rnn)"] < mae["noisy input"]
    assert len(list((tmp_path / "res").glob("*.ply"))) == 7


def test_batch_folder_demo(tiny_model, tmp_path):
    out = _run("batch_folder.py", "--model", tiny_model, "--demo-files", "2", "--jobs", "1", cwd=tmp_path)
    assert "2 file(s): 2 ok, 0 failed" in out
    report = json.loads((tmp_path / "batch_demo" / "out" / "meshlab-rnn-report.json").read_text())
    assert all(r["mae"] < r["mae_input"] for r in report["files"])
