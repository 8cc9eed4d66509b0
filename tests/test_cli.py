"""The ``meshlab-rnn`` command: subcommands, one-line errors, exit codes, no half-written files."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from model_fixtures import tiny_cascade, tiny_model_path  # noqa: F401

from meshlab_rnn.cli import build_parser, main
from meshlab_rnn.io import load_mesh, save_mesh
from meshlab_rnn.noise import gaussian_noise
from meshlab_rnn.shapes import icosphere

SUBCOMMANDS = ["apply", "batch", "noise", "train", "evaluate", "info"]


@pytest.fixture(scope="module")
def tiny_model(tiny_model_path):  # noqa: F811
    """Path of the session's tiny trained model (tests/model_fixtures.py), as a string."""
    return str(tiny_model_path)


@pytest.fixture
def meshes(tmp_path):
    V, F = icosphere(2)
    clean = save_mesh(tmp_path / "clean.ply", V, F)
    noisy = save_mesh(tmp_path / "noisy.ply", gaussian_noise(V, F, level=0.3, seed=0), F)
    return tmp_path, clean, noisy


def _one_error_line(err: str) -> str:
    lines = [ln for ln in err.strip().splitlines() if ln.strip()]
    assert len(lines) == 1, err
    assert lines[0].startswith("meshlab-rnn: error: "), err
    assert "Traceback" not in err
    return lines[0]


@pytest.mark.parametrize("cmd", [[]] + [[c] for c in SUBCOMMANDS])
def test_help_everywhere(cmd, capsys):
    assert main(cmd + ["--help"]) == 0
    out = capsys.readouterr().out
    assert "usage: meshlab-rnn" in out


def test_version(capsys):
    assert main(["--version"]) == 0
    assert "meshlab-rnn" in capsys.readouterr().out


def test_no_command_is_a_usage_error(capsys):
    assert main([]) == 2
    _one_error_line(capsys.readouterr().err)


def test_bad_option_is_one_line(capsys):
    assert main(["apply", "--frobnicate"]) == 2
    line = _one_error_line(capsys.readouterr().err)
    assert "--help" in line


def test_apply_rnn(meshes, tiny_model, capsys):
    d, clean, noisy = meshes
    out = d / "out.obj"
    assert main(["apply", str(noisy), str(out), "--model", tiny_model, "-q"]) == 0
    V, F = load_mesh(out)
    V0, F0 = load_mesh(noisy)
    assert V.shape == V0.shape and np.array_equal(F, F0) and np.isfinite(V).all()
    assert capsys.readouterr().out == ""  # quiet


@pytest.mark.parametrize("method", ["bnf", "gnf"])
def test_apply_classical_lowers_error(meshes, method, capsys):
    d, clean, noisy = meshes
    out = d / f"{method}.ply"
    assert main(["apply", str(noisy), str(out), "--method", method]) == 0
    assert "wrote" in capsys.readouterr().out
    assert main(["evaluate", str(clean), str(out), "--json", "--no-surface"]) == 0
    after = json.loads(capsys.readouterr().out)
    assert main(["evaluate", str(clean), str(noisy), "--json", "--no-surface"]) == 0
    before = json.loads(capsys.readouterr().out)
    assert after["mae"] < before["mae"]


def test_apply_missing_input(meshes, capsys):
    d, *_ = meshes
    assert main(["apply", str(d / "nope.ply"), str(d / "o.ply"), "--method", "bnf"]) == 2
    assert "not found" in _one_error_line(capsys.readouterr().err)
    assert not (d / "o.ply").exists()


def test_apply_refuses_existing_output(meshes, capsys):
    d, clean, noisy = meshes
    before = clean.read_bytes()
    assert main(["apply", str(noisy), str(clean), "--method", "bnf"]) == 2
    assert "--overwrite" in _one_error_line(capsys.readouterr().err)
    assert clean.read_bytes() == before
    assert main(["apply", str(noisy), str(clean), "--method", "bnf", "--overwrite"]) == 0
    assert clean.read_bytes() != before


def test_apply_refuses_output_equal_input_even_with_overwrite(meshes, capsys):
    d, clean, noisy = meshes
    before = noisy.read_bytes()
    for extra in ([], ["--overwrite"]):
        assert main(["apply", str(noisy), str(d / "." / "noisy.ply"), "--method", "bnf", *extra]) == 2
        assert "input" in _one_error_line(capsys.readouterr().err)
    assert noisy.read_bytes() == before


def test_apply_garbage_file(meshes, capsys):
    d, *_ = meshes
    bad = d / "garbage.ply"
    bad.write_bytes(b"\x00\x01 this is not a mesh")
    cwd = os.getcwd()
    assert main(["apply", str(bad), str(d / "o.ply"), "--method", "bnf"]) == 2
    assert "cannot read" in _one_error_line(capsys.readouterr().err)
    assert os.getcwd() == cwd
    assert sorted(p.name for p in d.iterdir()) == ["clean.ply", "garbage.ply", "noisy.ply"]  # no temp files


def test_apply_unknown_output_format(meshes, capsys):
    d, clean, noisy = meshes
    assert main(["apply", str(noisy), str(d / "o.xyz1"), "--method", "bnf"]) == 2
    _one_error_line(capsys.readouterr().err)


def test_apply_bad_model(meshes, capsys):
    d, clean, noisy = meshes
    junk = d / "junk.npz"
    junk.write_bytes(b"junk")
    assert main(["apply", str(noisy), str(d / "o.ply"), "--model", str(junk)]) == 2
    _one_error_line(capsys.readouterr().err)
    assert main(["apply", str(noisy), str(d / "o.ply"), "--model", "no-such-model"]) == 2
    _one_error_line(capsys.readouterr().err)
    assert not (d / "o.ply").exists()


def test_noise_kinds(meshes, capsys):
    d, clean, noisy = meshes
    V0, F0 = load_mesh(clean)
    for kind in ("gaussian", "impulsive"):
        out = d / f"{kind}.off"
        assert main(["noise", str(clean), str(out), "--level", "0.2", "--kind", kind, "--seed", "1"]) == 0
        V, F = load_mesh(out)
        assert np.array_equal(F, F0) and not np.allclose(V, V0)
    # same seed -> same output
    assert main(["noise", str(clean), str(d / "g2.off"), "--level", "0.2", "--seed", "1"]) == 0
    np.testing.assert_allclose(load_mesh(d / "g2.off")[0], load_mesh(d / "gaussian.off")[0])


def test_noise_scan(meshes, capsys):
    pytest.importorskip("meshlab_rnn.noise").__dict__.get("scan_noise") or pytest.skip("no scan noise")
    d, clean, noisy = meshes
    assert main(["noise", str(clean), str(d / "scan.ply"), "--level", "0.2", "--kind", "scan", "--seed", "0"]) == 0


def test_noise_negative_level(meshes, capsys):
    d, clean, noisy = meshes
    assert main(["noise", str(clean), str(d / "n.ply"), "--level", "-1"]) == 2
    _one_error_line(capsys.readouterr().err)


def test_evaluate_text_and_json(meshes, capsys):
    d, clean, noisy = meshes
    assert main(["evaluate", str(clean), str(noisy)]) == 0
    out = capsys.readouterr().out
    assert "MAE (deg)" in out and "vertex Hausdorff" in out and "surface Hausdorff" in out
    assert main(["evaluate", str(clean), str(clean), "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["mae"] < 1e-4 and res["vertex_hausdorff"] < 1e-6


def test_evaluate_different_connectivity(meshes, capsys):
    d, clean, noisy = meshes
    V, F = icosphere(1)
    other = save_mesh(d / "other.ply", V, F)
    assert main(["evaluate", str(clean), str(other)]) == 2
    assert "connectivity" in _one_error_line(capsys.readouterr().err)
    assert main(["evaluate", str(clean), str(other), "--no-mae", "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert "mae" not in res and res["surface_hausdorff"] > 0


def test_info(tiny_model, capsys):
    assert main(["info", "--model", tiny_model, "--json"]) == 0
    card = json.loads(capsys.readouterr().out)
    assert card["format_version"] >= 1
    assert main(["info", "--model", tiny_model]) == 0
    assert "format_version" in capsys.readouterr().out


def test_train_refuses_existing_output_and_missing_dir(tmp_path, capsys):
    out = tmp_path / "m.npz"
    out.write_bytes(b"x")
    (tmp_path / "clean").mkdir()
    assert main(["train", str(tmp_path / "clean"), "-o", str(out)]) == 2
    assert "--overwrite" in _one_error_line(capsys.readouterr().err)
    assert main(["train", str(tmp_path / "nope"), "-o", str(tmp_path / "m2.npz")]) == 2
    _one_error_line(capsys.readouterr().err)


def test_train_calls_train_from_folder(tmp_path, monkeypatch, capsys):
    import meshlab_rnn.training as training

    seen = {}

    class Fake:
        def model_card(self):
            return {}

    def fake(clean_dir, output_path, **kw):
        seen.update(kw, clean_dir=clean_dir, output_path=output_path)
        return Fake()

    monkeypatch.setattr(training, "train_from_folder", fake)
    (tmp_path / "clean").mkdir()
    argv = ["train", str(tmp_path / "clean"), "-o", str(tmp_path / "m.npz"), "--levels", "0.1", "0.3",
            "--seeds", "4", "--procedural", "2", "--seed", "9", "--quiet"]
    assert main(argv) == 0
    assert seen["levels"] == (0.1, 0.3) and seen["seeds"] == (4,) and seen["procedural"] == 2
    assert seen["random_state"] == 9 and seen["progress"] is False and seen["noise"] == "gaussian"


def test_unexpected_exception_is_one_line_with_hint(meshes, monkeypatch, capsys):
    import meshlab_rnn.cli as cli

    def boom(args):
        raise RuntimeError("kaboom")

    monkeypatch.setattr(cli, "cmd_evaluate", boom)
    d, clean, noisy = meshes
    assert main(["evaluate", str(clean), str(noisy)]) == 1
    line = _one_error_line(capsys.readouterr().err)
    assert "kaboom" in line and "--verbose" in line


def test_keyboard_interrupt(meshes, monkeypatch, capsys):
    import meshlab_rnn.cli as cli

    def stop(args):
        raise KeyboardInterrupt

    monkeypatch.setattr(cli, "cmd_evaluate", stop)
    d, clean, noisy = meshes
    assert main(["evaluate", str(clean), str(noisy)]) == 130
    _one_error_line(capsys.readouterr().err)


def test_benchmark_subcommand_only_when_evaluation_exists():
    parser = build_parser()
    sub = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    try:
        import meshlab_rnn.evaluation as ev  # noqa: F401

        has = hasattr(ev, "add_arguments") and hasattr(ev, "run")
    except ImportError:
        has = False
    assert ("benchmark" in sub.choices) == has


def test_console_script_runs_as_a_process(meshes):
    d, clean, noisy = meshes
    r = subprocess.run(
        [sys.executable, "-m", "meshlab_rnn.cli", "apply", str(d / "missing.ply"), str(d / "o.ply")],
        capture_output=True, text=True, timeout=120,
    )
    assert r.returncode == 2
    _one_error_line(r.stderr)
