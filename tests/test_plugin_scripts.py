"""The example scripts in plugin_scripts/ run end to end (subprocess, small inputs, timeout)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from model_fixtures import tiny_cascade, tiny_model_path  # noqa: F401

from meshlab_rnn.noise import gaussian_noise
from meshlab_rnn.synth.shapes import icosphere

SCRIPTS = Path(__file__).resolve().parents[1] / "plugin_scripts"


@pytest.fixture(scope="module")
def tiny_model(tiny_model_path):  # noqa: F811
    """Path of the session's tiny trained model (tests/model_fixtures.py), as a string."""
    return str(tiny_model_path)


def _proc(script, *args, cwd):
    # TMPDIR: the scripts' default temporary output folders land under the test's own folder
    tmp = Path(cwd).parent / (Path(cwd).name + "_tmp")
    tmp.mkdir(exist_ok=True)
    env = dict(os.environ, TMPDIR=str(tmp))
    return subprocess.run([sys.executable, str(SCRIPTS / script), *map(str, args)], cwd=cwd,
                          capture_output=True, text=True, timeout=240, env=env)


def _run(script, *args, cwd):
    r = _proc(script, *args, cwd=cwd)
    assert r.returncode == 0, f"{script} failed:\n{r.stdout[-2000:]}\n{r.stderr[-3000:]}"
    assert "Traceback" not in r.stderr
    return r.stdout


def _wrote(out: str) -> Path:
    return Path(out.split("wrote ")[-1].split()[0])


@pytest.fixture
def cwd(tmp_path):
    """An empty working folder; the demos must leave it empty (no litter in a checkout)."""
    d = tmp_path / "cwd"
    d.mkdir()
    yield d
    assert list(d.iterdir()) == []


@pytest.mark.parametrize("script", ["denoise_scan.py", "cleanup_and_denoise.py", "compare_smoothers.py",
                                    "batch_folder.py", "chain_stages.py"])
def test_help(script, tmp_path):
    assert "usage:" in _run(script, "--help", cwd=tmp_path)


def test_denoise_scan_demo(tiny_model, cwd):
    out = _run("denoise_scan.py", "--model", tiny_model, cwd=cwd)
    before = float(out.split("MAE before:")[1].split()[0])
    after = float(out.split("MAE after:")[1].split()[0])
    assert after < before
    path = _wrote(out)
    assert path.name == "denoised_scan.ply" and path.is_file() and path.parent.name.startswith("meshlab-rnn-")


def test_denoise_scan_refuses_existing_output_before_the_work(tiny_model, tmp_path):
    """Finding 6: the existing output is checked first, and the message names --overwrite."""
    from meshlab_rnn.io import save_mesh

    V, F = icosphere(2)
    src = save_mesh(tmp_path / "scan.ply", gaussian_noise(V, F, level=0.2, seed=0), F)
    dst = tmp_path / "o.ply"
    dst.write_bytes(b"mine")
    r = _proc("denoise_scan.py", src, "-o", dst, "--model", tiny_model, cwd=tmp_path)
    assert r.returncode != 0 and "Traceback" not in r.stderr
    assert "--overwrite" in r.stderr and str(dst) in r.stderr and r.stderr.strip().count("\n") == 0
    assert "denoised" not in r.stdout  # refused before denoising
    assert dst.read_bytes() == b"mine"
    out = _run("denoise_scan.py", src, "-o", dst, "--model", tiny_model, "--overwrite", cwd=tmp_path)
    assert _wrote(out) == dst and dst.read_bytes() != b"mine"


def test_denoise_scan_on_a_file(tiny_model, tmp_path):
    from meshlab_rnn.io import save_mesh

    V, F = icosphere(2)
    src = save_mesh(tmp_path / "scan.obj", gaussian_noise(V, F, level=0.2, seed=0), F)
    _run("denoise_scan.py", src, "-o", tmp_path / "o.off", "--model", tiny_model, cwd=tmp_path)
    assert (tmp_path / "o.off").is_file()


def test_cleanup_and_denoise_demo(tiny_model, cwd):
    out = _run("cleanup_and_denoise.py", "--model", tiny_model, cwd=cwd)
    assert "layers: 1, current id 0" in out
    loaded = int(out.split("loaded")[1].split(":")[1].split()[0])
    cleaned = int(out.split("cleaned:")[1].split()[0])
    assert cleaned < loaded  # duplicates and the stray vertex are gone
    path = _wrote(out)
    assert path.name == "cleaned_denoised.ply" and path.is_file()


def test_compare_smoothers_reports_a_failing_method_in_its_row(tmp_path):
    """Finding 5: PyMeshLab's two-step filter refuses a mesh with an unreferenced vertex
    ("Lack of Compactness"); its row says so and the other methods still run."""
    from meshlab_rnn.io import save_mesh

    V, F = icosphere(2)
    clean = save_mesh(tmp_path / "clean.ply", np.vstack([V, [[3.0, 3.0, 3.0]]]), F)
    out = _run("compare_smoothers.py", "--clean", clean, "--skip-rnn", cwd=tmp_path)
    rows = {ln.split("  ")[0].strip(): ln for ln in out.splitlines()[1:]}
    assert "failed: " in rows["two-step (PyMeshLab)"] and "Compactness" in rows["two-step (PyMeshLab)"]
    for name in ("noisy input", "BNF", "GNF", "Laplacian (PyMeshLab)", "Taubin (PyMeshLab)"):
        assert "failed" not in rows[name] and np.isfinite(float(rows[name].split()[-4])), out


def test_compare_smoothers_demo(tiny_model, tmp_path):
    out = _run("compare_smoothers.py", "--model", tiny_model, "--save-dir", tmp_path / "res", cwd=tmp_path)
    rows = {ln.split("  ")[0].strip(): ln for ln in out.splitlines()[1:-1]}
    assert out.splitlines()[-1] == f"results saved in {(tmp_path / 'res').resolve()}"
    for name in ("noisy input", "RNN (meshlab-rnn)", "BNF", "GNF", "Laplacian (PyMeshLab)", "Taubin (PyMeshLab)",
                 "two-step (PyMeshLab)"):
        assert name in rows and "failed" not in rows[name], out
    mae = {k: float(v.split()[-4]) for k, v in rows.items()}
    assert mae["GNF"] < mae["noisy input"] and mae["RNN (meshlab-rnn)"] < mae["noisy input"]
    assert len(list((tmp_path / "res").glob("*.ply"))) == 7


def test_batch_folder_demo(tiny_model, cwd):
    out = _run("batch_folder.py", "--model", tiny_model, "--demo-files", "2", "--jobs", "1", cwd=cwd)
    assert "2 file(s): 2 ok, 0 failed" in out
    report = json.loads(Path(out.split("report: ")[1].split()[0]).read_text())
    assert all(r["mae"] < r["mae_input"] for r in report["files"])


def test_compare_smoothers_with_a_noisy_file(tmp_path):
    """Issue 17 #3: --noisy kept a mesh of a freed MeshSet, so every method found it empty."""
    from meshlab_rnn.io import save_mesh
    from meshlab_rnn.metrics import mean_angular_error

    V, F = icosphere(2)
    Vn = gaussian_noise(V, F, level=0.3, seed=4)
    clean, noisy = save_mesh(tmp_path / "c.ply", V, F), save_mesh(tmp_path / "n.ply", Vn, F)
    out = _run("compare_smoothers.py", "--clean", clean, "--noisy", noisy, "--skip-rnn",
               "--save-dir", tmp_path / "results", cwd=tmp_path)
    rows = {ln.split("  ")[0].strip(): ln for ln in out.splitlines()[1:-1]}
    for name in ("noisy input", "BNF", "GNF", "Laplacian (PyMeshLab)", "Taubin (PyMeshLab)"):
        assert name in rows and "failed" not in rows[name], out
    # the noisy row scores the given noisy file, not fresh noise
    assert float(rows["noisy input"].split()[-4]) == pytest.approx(mean_angular_error(Vn, F, V, F), abs=2e-3)
    assert float(rows["GNF"].split()[-4]) < float(rows["noisy input"].split()[-4])
    assert len(list((tmp_path / "results").glob("*.ply"))) == 6


def test_chain_stages_demo(tiny_model, cwd):
    """Issue 33: the stages chain with PyMeshLab's filters; the RNN chain is the full filter's mesh."""
    out = _run("chain_stages.py", "--model", tiny_model, cwd=cwd)
    mae = {ln[:36].strip(): float(ln[36:]) for ln in out.splitlines()[1:]}
    assert list(mae) == ["noisy input", "full filter", "RNN normals + vertex update", "PyMeshLab normals + vertex update",
                         "PyMeshLab normals + Eq 13", "RNN on a region + PyMeshLab border"], out
    assert mae["RNN normals + vertex update"] == mae["full filter"] < mae["noisy input"]
    assert mae["PyMeshLab normals + vertex update"] < mae["noisy input"] and mae["PyMeshLab normals + Eq 13"] < mae["noisy input"]
    # half the surface denoised: between the full filter and the input
    assert mae["full filter"] < mae["RNN on a region + PyMeshLab border"] < mae["noisy input"]
