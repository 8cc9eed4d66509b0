"""The ``meshlab-rnn`` command: subcommands, one-line errors, exit codes, no half-written files."""

from __future__ import annotations

import json
from pathlib import Path
import os
import subprocess
import sys

import numpy as np
import pytest

from model_fixtures import tiny_cascade, tiny_model_path  # noqa: F401

from meshlab_rnn.cli import build_parser, main
from meshlab_rnn.io import load_mesh, save_mesh
from meshlab_rnn.noise import gaussian_noise
from meshlab_rnn.synth.shapes import icosphere

SUBCOMMANDS = ["demo", "apply", "batch", "noise", "train", "evaluate", "info", "benchmark"]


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


def test_apply_vertex_update_option(meshes, tiny_model, capsys):
    """--vertex-update solve with a fidelity changes the result; a bad fidelity is a usage error."""
    d, clean, noisy = meshes
    a, b = d / "a.ply", d / "b.ply"
    assert main(["apply", str(noisy), str(a), "--model", tiny_model, "-q"]) == 0
    assert main(["apply", str(noisy), str(b), "--model", tiny_model, "-q", "--vertex-update", "solve", "--fidelity", "0.05"]) == 0
    Va, Vb = load_mesh(a)[0], load_mesh(b)[0]
    assert np.isfinite(Vb).all() and not np.allclose(Va, Vb)
    assert main(["apply", str(noisy), str(d / "c.ply"), "--model", tiny_model, "--vertex-update", "solve", "--fidelity", "0"]) == 2
    assert "--fidelity" in _one_error_line(capsys.readouterr().err)
    assert not (d / "c.ply").exists()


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
    out = capsys.readouterr().out
    assert out.startswith(f"model: {tiny_model}  (format {card['format_version']},")
    assert "stage  kind" in out and "sha256: " in out


def test_info_on_a_cluster_too_small_for_validation(tiny_model, tmp_path, capsys):
    # A cluster under 10 samples has no validation split: validation_mae_deg None crashed `info`
    # ("unsupported format string passed to NoneType"), first seen on the README's tiny training.
    from meshlab_rnn.cascade import CascadeDenoiser

    m = CascadeDenoiser.load(tiny_model)
    c = m.training_record_["stages"][0]["clusters"][0]
    c["validation_mae_deg"], c["size"] = None, 7
    path = m.save(tmp_path / "small.npz")
    assert main(["info", "--model", str(path)]) == 0
    row = next(ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("1 "))
    assert row.split()[-2] == "7"  # the size alone, no validation MAE


@pytest.mark.parametrize("name", ["default", "scan"])
def test_info_card_is_short_and_human(name, capsys):
    import hashlib

    from meshlab_rnn.models import model_path

    assert main(["info", "--model", name]) == 0
    out = capsys.readouterr().out
    lines = out.splitlines()
    assert len(lines) <= 40 and max(map(len, lines)) <= 100, (len(lines), max(map(len, lines)))
    assert "{" not in out.split("command:")[0]  # no JSON dumps, except inside the stored command line
    card = json.loads(subprocess.run([sys.executable, "-m", "meshlab_rnn.cli", "info", "--model", name, "--json"],
                                     capture_output=True, text=True, timeout=120, check=True).stdout)
    info = card["training_info"]
    assert f"sha256: {hashlib.sha256(model_path(name).read_bytes()).hexdigest()}" in lines
    assert f"noise: {info['noise']}, levels {' '.join(f'{v:g}' for v in info['levels'])} " in out
    # a routed model: one block per specialist, each with its stage rows
    assert f"specialists {', '.join(card['router']['classes'])}" in out
    stage_rows = [ln for ln in lines if ln[:1].isdigit()]
    expected = [s["kind"] for e in card["router"]["classes"] for s in card["experts"][e]["stages"]]
    assert [r.split()[1] for r in stage_rows] == expected
    for i, ename in enumerate(card["router"]["classes"]):
        assert f"--- specialist {ename}" in lines
        first = card["experts"][ename]["training"]["stages"][0]
        row = stage_rows[3 * i]
        assert f"{first['input_mae_deg']:.2f} -> {first['output_mae_deg']:.2f}" in row.replace("  ", " ")
        assert f"/{first['clusters'][0]['validation_mae_deg']:.1f}" in row  # validation MAE per cluster
    assert "shipped models: default, scan" in out
    # issue 31 item 14: the card said "router: logistic regression" and "noise: gaussian" alone for a
    # model whose per-face gates learned real Kinect error; each gate now has its line and its data
    flat = " ".join(out.split())
    for key, label in (("gate", "per-face gate:"), ("skip_gate", "skip gate:")):
        if card.get(key):
            assert label in out
            data = card[key]["record"].get("data")
            if data:
                assert " ".join(data.split()) in flat
    if card.get("gate"):
        assert "Kinect" in out and "per-mesh router:" in out


def test_help_texts_are_plain_and_complete(capsys):
    assert main(["noise", "--help"]) == 0
    out = " ".join(capsys.readouterr().out.split())
    assert "--kind {gaussian,impulsive,scan} gaussian:" in out and "--seed SEED random seed" in out
    assert main(["train", "--help"]) == 0
    out = " ".join(capsys.readouterr().out.split())
    import inspect

    from meshlab_rnn.training import train_from_folder

    levels = inspect.signature(train_from_folder).parameters["levels"].default
    assert f"(default: {' '.join(f'{v:g}' for v in levels)})" in out and "trainer's" not in out
    assert "faces per generated shape (default: 8000)" in out
    assert main(["benchmark", "--help"]) == 0
    out = capsys.readouterr().out
    assert "``" not in out and ":mod:" not in out and "meshlab_rnn.classical" in out and ".[eval]" in out


def test_demo_prints_mae_and_writes_a_new_folder(tmp_path, monkeypatch, capsys):
    cwd = tmp_path / "cwd"
    cwd.mkdir()
    monkeypatch.chdir(cwd)
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    import re

    m = re.search(r"noisy ([0-9.]+) -> denoised ([0-9.]+)", text)
    # the known answer: what docs/demo.json records (and the README quotes, checked by test_docs)
    demo = json.loads((Path(__file__).resolve().parents[1] / "docs" / "demo.json").read_text())
    assert m and (float(m.group(1)), float(m.group(2))) == (demo["noisy_mae"], demo["denoised_mae"]), text
    assert "meshlab " in text and str(out) in text
    assert sorted(p.name for p in out.iterdir()) == ["clean.ply", "denoised.ply", "denoised_error.ply", "noisy.ply"]
    V0, F0 = load_mesh(out / "clean.ply")
    Vd, Fd = load_mesh(out / "denoised.ply")
    assert Vd.shape == V0.shape and np.array_equal(Fd, F0) and np.isfinite(Vd).all()
    from meshlab_rnn.metrics import mean_angular_error

    assert mean_angular_error(Vd, Fd, V0) == pytest.approx(float(m.group(2)), abs=0.006)
    assert list(cwd.iterdir()) == []  # nothing in the working directory
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    assert main(["demo", "--out", str(out)]) == 2  # never overwrites
    assert "exists" in _one_error_line(capsys.readouterr().err)
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before


def test_demo_default_folder_is_a_fresh_temp_folder(tmp_path, monkeypatch, capsys, tiny_model):
    import tempfile

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    monkeypatch.chdir(tmp_path)
    assert main(["demo", "--model", tiny_model, "--seed", "3"]) == 0
    folders = [p for p in tmp_path.iterdir() if p.name.startswith("meshlab-rnn-demo-")]
    assert len(folders) == 1 and len(list(folders[0].iterdir())) == 4
    assert f"to {folders[0]}:" in capsys.readouterr().out
    assert main(["demo", "--model", tiny_model, "-q"]) == 0
    assert len([p for p in tmp_path.iterdir() if p.name.startswith("meshlab-rnn-demo-")]) == 2
    assert capsys.readouterr().out == ""


def test_demo_without_pymeshlab_samples_uses_a_generated_box(tmp_path, monkeypatch, capsys, tiny_model):
    import pymeshlab

    monkeypatch.setattr(pymeshlab, "__file__", str(tmp_path / "nowhere" / "__init__.py"))
    assert main(["demo", "--out", str(tmp_path / "d"), "--model", tiny_model]) == 0
    assert "a generated box" in capsys.readouterr().out


def test_demo_bad_input_is_one_line(tmp_path, capsys):
    assert main(["demo", "--mesh", str(tmp_path / "nope.ply"), "--out", str(tmp_path / "d")]) == 2
    assert "not found" in _one_error_line(capsys.readouterr().err)
    assert main(["demo", "--model", "no-such-model", "--out", str(tmp_path / "d")]) == 2
    _one_error_line(capsys.readouterr().err)
    assert main(["demo", "--level", "-1", "--out", str(tmp_path / "d")]) == 2
    _one_error_line(capsys.readouterr().err)
    (tmp_path / "f").write_text("x")
    assert main(["demo", "--out", str(tmp_path / "f")]) == 2
    _one_error_line(capsys.readouterr().err)
    assert not (tmp_path / "d").exists()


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
    import meshlab_rnn.cli.inspect as cli  # the module that runs evaluate

    def boom(args):
        raise RuntimeError("kaboom")

    monkeypatch.setattr(cli, "cmd_evaluate", boom)
    d, clean, noisy = meshes
    assert main(["evaluate", str(clean), str(noisy)]) == 1
    line = _one_error_line(capsys.readouterr().err)
    assert "kaboom" in line and "--verbose" in line


def test_keyboard_interrupt(meshes, monkeypatch, capsys):
    import meshlab_rnn.cli.inspect as cli  # the module that runs evaluate

    def stop(args):
        raise KeyboardInterrupt

    monkeypatch.setattr(cli, "cmd_evaluate", stop)
    d, clean, noisy = meshes
    assert main(["evaluate", str(clean), str(noisy)]) == 130
    _one_error_line(capsys.readouterr().err)


def test_benchmark_and_train_options_are_built_on_first_use():
    """The parser adds train's and benchmark's options (which import the trainer and the benchmark) lazily."""
    parser = build_parser()
    sub = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    assert {"train", "benchmark"} <= set(sub.choices)
    assert "--data" in sub.choices["benchmark"].format_help()
    assert "--levels" in sub.choices["train"].format_help()
    args = build_parser().parse_args(["benchmark", "--data", "d", "--quick"])
    assert args.data == "d" and args.quick and args.out == "benchmark-results"


def test_console_script_runs_as_a_process(meshes):
    d, clean, noisy = meshes
    r = subprocess.run(
        [sys.executable, "-m", "meshlab_rnn.cli", "apply", str(d / "missing.ply"), str(d / "o.ply")],
        capture_output=True, text=True, timeout=120,
    )
    assert r.returncode == 2
    _one_error_line(r.stderr)
