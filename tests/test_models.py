"""The models shipped as package data: present, loadable without pickle, documented, and useful."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import box, icosphere

from meshlab_rnn.cascade import CascadeDenoiser, ModelError
from meshlab_rnn.metrics import mean_angular_error
from meshlab_rnn.models import available_models, load_model, model_path
from meshlab_rnn.noise import gaussian_noise


def test_shipped_models_listed():
    assert {"default", "scan"} <= set(available_models())


@pytest.mark.parametrize("name", ["default", "scan"])
def test_model_card_records_how_it_was_made(name):
    """Routed models: the build command, seed, data (never a benchmark object) and both specialists' records."""
    card = load_model(name).model_card()
    assert card["format"] == "meshlab-rnn-routed"
    info = card["training_info"]
    assert "validate_routed.py build" in info["command"] and info["seed"] == 0
    assert info["wall_seconds"] > 0 and info["built_utc"] and info["recipe"] == "benchmarks/train_models.sh"
    names = set(info["data"]["clean_meshes"]) | set(info["data"]["held_out_for_validation"])
    # Never a benchmark object; the validation objects are not trained on.
    for bench in ("bunny", "fandisk", "nicolo", "gargoyle", "trim-star", "rocker", "pyramid", "julius"):
        assert not any(bench in n for n in names)
    assert not set(info["data"]["clean_meshes"]) & set(info["data"]["held_out_for_validation"])
    # the router's features feed the per-face gate; its own choice is only a fallback without a gate
    assert set(card["experts"]) == {"organic", "cad"} and card["router"]["record"]["training_accuracy"] > 0.9
    if name == "default":
        gate = card["gate"]
        assert gate["weight_of"] == "cad" and gate["record"]["meshes"] >= 100 and gate["record"]["held_out_loss_deg"] > 0
    for ecard in card["experts"].values():
        assert ecard["params"]["n_stages"] == 3 and ecard["params"]["hidden"] == 10
        assert len(ecard["stages"]) == 3 and ecard["stages"][0]["kind"] == "guided"
        assert ecard["training"]["fit_seconds"] > 0
    with model_path(name).open("rb") as fh:
        assert len(fh.read()) < 1_000_000


def test_default_is_the_default():
    a, b = load_model(), load_model("default")
    V, F = icosphere(2)
    Vn = gaussian_noise(V, F, level=0.3, seed=0)
    np.testing.assert_array_equal(a.predict_normals(Vn, F), b.predict_normals(Vn, F))
    assert load_model(a) is a


@pytest.mark.parametrize("mesh", [box(10), icosphere(3)], ids=["box", "sphere"])
def test_default_model_denoises_generated_meshes(mesh):
    V, F = mesh
    Vn = gaussian_noise(V, F, level=0.3, seed=7)
    Vd = load_model().denoise(Vn, F)
    assert np.isfinite(Vd).all()
    assert mean_angular_error(Vd, F, V) < 0.3 * mean_angular_error(Vn, F, V)


def test_unknown_name_and_path():
    with pytest.raises(ModelError, match="unknown model"):
        load_model("no-such-model")
    with pytest.raises(ModelError):
        load_model("/no/such/model.npz")
    from meshlab_rnn.routing import RoutedDenoiser

    assert isinstance(load_model(None), RoutedDenoiser)
    assert all(isinstance(m, CascadeDenoiser) for m in load_model(None).experts.values())


@pytest.mark.parametrize("error", [PermissionError(13, "Permission denied", "m.npz"), MemoryError("out of memory")])
def test_an_unreadable_model_file_is_not_called_invalid(error, monkeypatch, tmp_path):
    # Issue 19: a PermissionError or MemoryError became "not a valid model file".
    import meshlab_rnn.models.files as files

    def refuse(*a, **kw):
        raise error

    monkeypatch.setattr(files, "_read_npz", refuse)  # the reader of read_model_file (issue 24: not np.load)
    with pytest.raises(type(error)) as info:
        CascadeDenoiser.load(tmp_path / "m.npz")
    assert not isinstance(info.value, ModelError)


def test_a_file_that_is_not_an_npz_is_an_invalid_model(tmp_path):
    for name, content in (("text.npz", b"hello, not a model\n" * 10), ("zip.npz", b"PK\x03\x04 garbage" * 20),
                          ("empty.npz", b"")):
        (tmp_path / name).write_bytes(content)
        with pytest.raises(ModelError, match=f"cannot read model .*{name}: not a valid model file"):
            CascadeDenoiser.load(tmp_path / name)


def test_the_scan_model_is_deprecated_with_one_line_naming_default(caplog, tmp_path):
    """Issue 23: `scan` loses to `default` on every validation group; loading it warns, and still works."""
    import logging
    import subprocess
    import sys

    with caplog.at_level(logging.WARNING, logger="meshlab_rnn.models"):
        model = load_model("scan")
    assert hasattr(model, "denoise")
    msgs = [r.getMessage() for r in caplog.records if r.name == "meshlab_rnn.models"]
    assert len(msgs) == 1 and "deprecated" in msgs[0] and "'default'" in msgs[0] and "\n" not in msgs[0]
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="meshlab_rnn.models"):
        load_model()
    assert not [r for r in caplog.records if r.name == "meshlab_rnn.models"]
    # on the command line: one warning line on stderr, and the command still succeeds
    from meshlab_rnn.io import save_mesh
    from meshlab_rnn.synth.primitives import icosphere

    V, F = icosphere(2)
    save_mesh(tmp_path / "in.ply", V, F)
    run = subprocess.run([sys.executable, "-m", "meshlab_rnn.cli", "apply", str(tmp_path / "in.ply"),
                          str(tmp_path / "out.ply"), "--model", "scan"], capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    warned = [ln for ln in run.stderr.splitlines() if "deprecated" in ln]
    assert len(warned) == 1 and "default" in warned[0]
    assert (tmp_path / "out.ply").exists()
