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
    card = load_model(name).model_card()
    info = card["training_info"]
    assert "meshlab-rnn train" in info["command"] and info["seed"] == 0
    assert info["wall_seconds"] > 0 and info["started_utc"]
    names = {d.get("mesh") for d in info["data"]}
    # Never a benchmark object.
    for bench in ("bunny", "fandisk", "nicolo", "gargoyle", "trim-star", "rocker", "pyramid", "julius"):
        assert not any(bench in (n or "") for n in names)
    assert card["params"]["n_stages"] == 3 and card["params"]["hidden"] == 10
    assert len(card["stages"]) == 3 and card["stages"][0]["kind"] == "guided"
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
    assert isinstance(load_model(None), CascadeDenoiser)
