"""The learned cascade on tiny generated meshes: fit, predict, equivariance, save/load."""

from __future__ import annotations

import json
import zipfile

import numpy as np
import pytest
from meshlab_rnn import NotFittedError

from conftest import rotation
from model_fixtures import TINY_PARAMS, tiny_cascade, tiny_model_path, tiny_training_pairs, unseen_shape  # noqa: F401

from meshlab_rnn.cascade import CascadeDenoiser, ModelError
from meshlab_rnn.geometry import face_normals
from meshlab_rnn.metrics import mean_angular_error, normal_angular_errors
from meshlab_rnn.validation import MeshValidationError


def test_not_fitted_raises():
    V, F = unseen_shape()[::2]
    with pytest.raises(NotFittedError):
        CascadeDenoiser().predict_normals(V, F)
    with pytest.raises(NotFittedError):
        CascadeDenoiser().denoise(V, F)
    with pytest.raises(NotFittedError):
        CascadeDenoiser().save("x.npz")


def test_init_stores_params_only():
    est = CascadeDenoiser(n_clusters=7)
    assert est.get_params()["n_clusters"] == 7
    assert not any(k.endswith("_") and not k.startswith("_") for k in vars(est))


def test_fit_returns_self_and_beats_its_input(tiny_cascade):
    Vn, Vc, F = unseen_shape()
    G = face_normals(Vc, F)
    N = tiny_cascade.predict_normals(Vn, F)
    assert N.shape == F.shape and np.isfinite(N).all()
    np.testing.assert_allclose(np.linalg.norm(N, axis=1), 1.0, atol=1e-9)
    input_mae = normal_angular_errors(face_normals(Vn, F), G).mean()
    out_mae = normal_angular_errors(N, G).mean()
    assert out_mae < 0.6 * input_mae
    Vd = tiny_cascade.denoise(Vn, F)
    assert mean_angular_error(Vd, F, Vc) < mean_angular_error(Vn, F, Vc)


def test_training_record(tiny_cascade):
    rec = tiny_cascade.training_record_
    assert rec["n_pairs"] == 4 and len(rec["stages"]) == TINY_PARAMS["n_stages"]
    s1 = rec["stages"][0]
    assert s1["kind"] == "guided" and rec["stages"][1]["kind"] == "bilateral"
    assert s1["output_mae_deg"] < s1["input_mae_deg"]
    assert len(s1["clusters"]) == TINY_PARAMS["n_clusters"]


def test_inputs_not_modified(tiny_cascade):
    Vn, _, F = unseen_shape()
    V0, F0 = Vn.copy(), F.copy()
    tiny_cascade.denoise(Vn, F)
    np.testing.assert_array_equal(Vn, V0)
    np.testing.assert_array_equal(F, F0)


def test_rotation_equivariance(tiny_cascade):
    Vn, _, F = unseen_shape()
    R = rotation((0.3, -1.0, 0.5), 1.1)
    N = tiny_cascade.predict_normals(Vn, F)
    Nr = tiny_cascade.predict_normals(Vn @ R.T, F)
    err = normal_angular_errors(Nr, N @ R.T)
    # float32 descriptors: rotated, they differ in the last float32 bits (measured: median 2e-6,
    # max 3.5e-5 deg, no face switching cluster); was "98% under 0.01 deg" and 1% of the bbox.
    assert np.median(err) < 1e-4
    assert err.max() < 1e-3
    Vd = tiny_cascade.denoise(Vn, F)
    Vdr = tiny_cascade.denoise(Vn @ R.T, F)
    assert np.abs(Vdr - Vd @ R.T).max() < 1e-6 * np.ptp(Vn, axis=0).max()  # measured 1.7e-8


def test_scale_and_translation_invariance(tiny_cascade):
    Vn, _, F = unseen_shape()
    N = tiny_cascade.predict_normals(Vn, F)
    t = np.array([5.0, -2.0, 1.0])
    N2 = tiny_cascade.predict_normals(Vn * 37.0 + t, F)
    err = normal_angular_errors(N2, N)
    assert err.max() < 1e-6  # the descriptors are scale-free: measured exactly 0
    Vd, Vd2 = tiny_cascade.denoise(Vn, F), tiny_cascade.denoise(Vn * 37.0 + t, F)
    assert np.abs((Vd2 - t) / 37.0 - Vd).max() < 1e-12 * np.ptp(Vn, axis=0).max()  # measured 1.2e-15


def test_save_load_round_trip(tiny_cascade, tiny_model_path):
    loaded = CascadeDenoiser.load(tiny_model_path)
    Vn, _, F = unseen_shape()
    np.testing.assert_allclose(loaded.predict_normals(Vn, F), tiny_cascade.predict_normals(Vn, F), atol=1e-12)
    np.testing.assert_allclose(loaded.denoise(Vn, F), tiny_cascade.denoise(Vn, F), atol=1e-12)
    card = loaded.model_card()
    assert card["format_version"] == 1 and card["params"]["n_clusters"] == 2
    assert card["params"]["descriptor"]["sigma_r"][-1] == "inf"
    assert card["training"]["n_pairs"] == 4
    json.dumps(card)  # JSON-able


def test_model_file_is_data_not_pickle(tiny_model_path):
    with zipfile.ZipFile(tiny_model_path) as z:
        names = z.namelist()
    assert "metadata.npy" in names
    with np.load(tiny_model_path, allow_pickle=False) as z:  # loads without pickle
        assert z["s0_centers"].shape[0] == 2


def test_corrupt_truncated_and_wrong_files(tiny_model_path, tmp_path):
    data = tiny_model_path.read_bytes()
    trunc = tmp_path / "trunc.npz"
    trunc.write_bytes(data[: len(data) // 2])
    garbage = tmp_path / "garbage.npz"
    garbage.write_bytes(b"not a model at all")
    other = tmp_path / "other.npz"
    np.savez(other, a=np.zeros(3))
    for p in (trunc, garbage, other, tmp_path / "missing.npz"):
        with pytest.raises(ModelError):
            CascadeDenoiser.load(p)


def test_incompatible_format_version(tiny_model_path, tmp_path):
    with np.load(tiny_model_path, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    card = json.loads(bytes(arrays["metadata"]).decode())
    card["format_version"] = 99
    arrays["metadata"] = np.frombuffer(json.dumps(card).encode(), dtype=np.uint8)
    p = tmp_path / "future.npz"
    np.savez(p, **arrays)
    with pytest.raises(ModelError, match="format version 99"):
        CascadeDenoiser.load(p)
    # A weight of the wrong shape is caught too.
    arrays["metadata"] = np.frombuffer(json.dumps({**card, "format_version": 1}).encode(), dtype=np.uint8)
    arrays["s0_c0_W"] = np.zeros((3, 3))
    p2 = tmp_path / "badshape.npz"
    np.savez(p2, **arrays)
    with pytest.raises(ModelError):
        CascadeDenoiser.load(p2)


def test_fit_validation():
    with pytest.raises(MeshValidationError):
        CascadeDenoiser().fit([])
    V, F = unseen_shape()[1:]
    with pytest.raises(MeshValidationError):
        CascadeDenoiser().fit([(V, V[:-1], F)])
    with pytest.raises(MeshValidationError):
        CascadeDenoiser(stage_input="nope").fit([(V, V, F)])
    with pytest.raises(MeshValidationError):
        CascadeDenoiser().fit([(V, F)])


def test_deterministic_with_seed():
    pairs = tiny_training_pairs()[:2]
    params = {**TINY_PARAMS, "n_stages": 1, "max_epochs": 2}
    a = CascadeDenoiser(**params).fit(pairs)
    b = CascadeDenoiser(**params).fit(pairs)
    Vn, _, F = unseen_shape()
    np.testing.assert_allclose(a.predict_normals(Vn, F), b.predict_normals(Vn, F), atol=1e-6)


def test_select_stages_picks_the_best_stage_count(tiny_cascade):
    """select_stages keeps a later stage only if it lowers the validation MAE, and records why."""
    import copy

    from meshlab_rnn.metrics import mean_angular_error

    model = copy.deepcopy(tiny_cascade)
    val = [unseen_shape(seed=s, level=0.3) for s in (11, 12)]
    model.select_stages(val)
    rec = model.stage_selection_
    means = rec["mesh_mae_by_stages"]
    assert len(means) == len(model.stages_) and model.active_stages == int(np.argmin(means)) + 1
    # the recorded means are what denoise gives with that many stages
    for k in range(1, len(model.stages_) + 1):
        model.active_stages = k
        got = np.mean([mean_angular_error(model.denoise(Vn, F), F, Vc) for Vn, Vc, F in val])
        assert got == pytest.approx(means[k - 1], abs=1e-3)


def test_active_stages_and_solve_vertex_update(tiny_cascade, tmp_path):
    import copy

    model = copy.deepcopy(tiny_cascade)
    Vn, Vc, F = unseen_shape(seed=3)
    full = model.denoise(Vn, F)
    model.set_params(active_stages=1)
    one = model.denoise(Vn, F)
    assert not np.allclose(one, full)
    model.set_params(active_stages=None, vertex_update="solve", fidelity=0.02)
    solved = model.denoise(Vn, F)
    assert np.isfinite(solved).all() and not np.allclose(solved, full)
    # the choice travels with the saved model
    loaded = CascadeDenoiser.load(model.save(tmp_path / "m.npz"))
    assert loaded.vertex_update == "solve" and loaded.fidelity == 0.02
    np.testing.assert_allclose(loaded.denoise(Vn, F), solved, atol=1e-9)
    with pytest.raises(MeshValidationError, match="vertex_update"):
        CascadeDenoiser(vertex_update="magic").check_params()


def test_light_noise_stop(tiny_cascade):
    """Below light_below (the noise estimate, degrees) the cascade stops early and solves with light_fidelity."""
    import copy

    from meshlab_rnn.mesh_features import noise_angle
    from meshlab_rnn.geometry import MeshContext

    Vn, Vc, F = unseen_shape(seed=4, level=0.2)
    angle = noise_angle(Vn, MeshContext(F, len(Vn)))
    assert 0 < angle < 90
    light = copy.deepcopy(tiny_cascade).set_params(light_below=angle + 1.0, light_stages=1, light_fidelity=0.2)
    manual = copy.deepcopy(tiny_cascade).set_params(active_stages=1, vertex_update="solve", fidelity=0.2)
    np.testing.assert_allclose(light.denoise(Vn, F), manual.denoise(Vn, F), atol=1e-9)
    heavy = copy.deepcopy(tiny_cascade).set_params(light_below=angle - 1.0)
    np.testing.assert_allclose(heavy.denoise(Vn, F), tiny_cascade.denoise(Vn, F), atol=1e-12)
    # a clean, smooth mesh has a far smaller estimate than its noisy copy
    assert noise_angle(Vc, MeshContext(F, len(Vc))) < angle
