"""The per-mesh router and the routed model (specialists behind a router)."""

import numpy as np
import pytest

from meshlab_rnn import MeshValidationError
from meshlab_rnn.cascade import ModelError
from meshlab_rnn.noise import gaussian_noise
from meshlab_rnn.models import load_any
from meshlab_rnn.routing import FEATURE_NAMES, MeshRouter, RoutedDenoiser, route_features

from conftest import box, icosphere, rotation
from model_fixtures import tiny_cascade, tiny_model_path, unseen_shape  # noqa: F401


def _bumpy_sphere(seed, sub=3):
    V, F = icosphere(sub)
    rng = np.random.default_rng(seed)
    k = rng.normal(size=(6, 3))
    k /= np.linalg.norm(k, axis=1, keepdims=True)
    r = 1.0 + 0.08 * np.sin(4 * V @ k.T).sum(axis=1)
    return V * r[:, None], F


def _box(seed):
    rng = np.random.default_rng(seed)
    V, F = box(8)
    return V * rng.uniform(0.5, 1.5, size=3), F


def test_features_shape_and_invariance():
    V, F = _box(0)
    Vn = gaussian_noise(V, F, level=0.2, seed=0)
    f = route_features(Vn, F)
    assert f.shape == (len(FEATURE_NAMES),) and np.isfinite(f).all()
    np.testing.assert_allclose(f[:7].sum(), 1.0)
    np.testing.assert_allclose(f[8:15].sum(), 1.0)
    R = rotation()
    np.testing.assert_allclose(route_features((Vn @ R.T) * 1e3 + 5.0, F), f, atol=1e-4)


def test_features_separate_flat_parts_from_curved_surfaces():
    fb = route_features(*box(20))
    fs = route_features(*_bumpy_sphere(0, sub=4))
    # a clean box keeps many exactly flat pairs (dihedral < 1 deg) on its sides after smoothing; a bumpy sphere few
    assert fb[0] > 0.4 and fs[0] < 0.1


def test_router_learns_and_generalises():
    X, y = [], []
    for s in range(6):
        for lv, seed in ((0.1, s), (0.3, s + 10)):
            V, F = _box(s)
            X.append(route_features(gaussian_noise(V, F, level=lv, seed=seed), F))
            y.append("cad")
            V, F = _bumpy_sphere(s)
            X.append(route_features(gaussian_noise(V, F, level=lv, seed=seed), F))
            y.append("organic")
    router = MeshRouter().fit(X, y)
    assert router.classes_ == ["cad", "organic"]
    for s in (20, 21):
        V, F = _box(s)
        p = router.predict_proba(gaussian_noise(V, F, level=0.2, seed=s), F)
        assert p["cad"] > 0.5 and abs(sum(p.values()) - 1) < 1e-12
        V, F = _bumpy_sphere(s)
        assert router.predict_proba(gaussian_noise(V, F, level=0.2, seed=s), F)["organic"] > 0.5


def test_router_rejects_bad_training_data():
    with pytest.raises(MeshValidationError, match="two specialists"):
        MeshRouter().fit(np.zeros((3, len(FEATURE_NAMES))), ["a", "a", "a"])
    with pytest.raises(MeshValidationError, match="shape"):
        MeshRouter().fit(np.zeros((3, 2)), ["a", "b", "a"])


@pytest.fixture(scope="module")
def routed(tiny_cascade):
    X = [route_features(*_box(s)) for s in range(3)] + [route_features(*_bumpy_sphere(s)) for s in range(3)]
    router = MeshRouter().fit(X, ["cad"] * 3 + ["organic"] * 3)
    return RoutedDenoiser(experts={"cad": tiny_cascade, "organic": tiny_cascade}, router=router)


def test_routed_denoise_matches_the_chosen_expert(routed, tiny_cascade):
    Vn, Vc, F = unseen_shape()
    V0 = Vn.copy()
    out, N = routed.denoise(Vn, F, return_normals=True)
    assert routed.last_route_["expert"] in ("cad", "organic")
    np.testing.assert_allclose(out, tiny_cascade.denoise(Vn, F), atol=1e-12)
    np.testing.assert_array_equal(Vn, V0)
    assert np.isfinite(out).all() and out.shape == Vn.shape
    np.testing.assert_allclose(routed.predict_normals(Vn, F), N, atol=1e-12)


def test_routed_save_load_round_trip(routed, tmp_path):
    path = routed.save(tmp_path / "routed.npz")
    loaded = load_any(path)
    assert isinstance(loaded, RoutedDenoiser)
    Vn, _, F = unseen_shape(seed=7)
    np.testing.assert_allclose(loaded.denoise(Vn, F), routed.denoise(Vn, F), atol=1e-12)
    card = loaded.model_card()
    assert set(card["experts"]) == {"cad", "organic"} and card["format"] == "meshlab-rnn-routed"
    # no pickles: plain arrays only
    with np.load(path, allow_pickle=False) as z:
        assert "router_coef" in z.files and all(z[k].dtype != object for k in z.files)


def test_load_any_reads_plain_cascades_and_rejects_broken_files(tiny_model_path, tmp_path):
    from meshlab_rnn.cascade import CascadeDenoiser

    assert isinstance(load_any(tiny_model_path), CascadeDenoiser)
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a zip")
    with pytest.raises(ModelError):
        load_any(bad)
    with pytest.raises(ModelError, match="not found"):
        load_any(tmp_path / "missing.npz")


def test_routed_model_with_tampered_router_is_refused(routed, tmp_path):
    path = routed.save(tmp_path / "r.npz")
    with np.load(path, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["router_coef"] = arrays["router_coef"][:, :3]
    np.savez(tmp_path / "t.npz", **arrays)
    with pytest.raises(ModelError, match="router"):
        load_any(tmp_path / "t.npz")


def test_unfitted_routed_model_raises():
    from meshlab_rnn import NotFittedError

    V, F = icosphere(1)
    with pytest.raises(NotFittedError):
        RoutedDenoiser().denoise(V, F)


def test_update_to_true_normals_bounds_the_vertex_update(routed):
    from meshlab_rnn.geometry import face_normals
    from meshlab_rnn.metrics import mean_angular_error

    Vn, Vc, F = unseen_shape(seed=8)
    oracle = mean_angular_error(routed.update_to(Vn, F, face_normals(Vc, F)), F, Vc)
    assert oracle < mean_angular_error(routed.denoise(Vn, F), F, Vc)
    assert oracle < 0.5 * mean_angular_error(Vn, F, Vc)


def test_with_inference_params_copies(routed, tiny_cascade):
    from meshlab_rnn.routing import with_inference_params

    solved = with_inference_params(routed, vertex_update="solve", fidelity=0.05)
    assert all(m.vertex_update == "solve" and m.fidelity == 0.05 for m in solved.experts.values())
    assert all(m.vertex_update == "eq13" for m in routed.experts.values())  # the original is unchanged
    assert with_inference_params(tiny_cascade, fidelity=None) is tiny_cascade
    with pytest.raises(MeshValidationError, match="inference setting"):
        with_inference_params(tiny_cascade, hidden=3)
    with pytest.raises(MeshValidationError, match="vertex_update"):
        with_inference_params(tiny_cascade, vertex_update="nope")


def test_each_thread_gets_its_own_route_from_a_shared_model(monkeypatch):
    """Issue 25 review 3: two threads on one cached model each report their own mesh's route."""
    import copy
    import threading

    from meshlab_rnn.io import meshset_from_arrays
    from meshlab_rnn.meshset_filters import apply_coord_rnn_denoising
    from meshlab_rnn.models import load_model

    shared = copy.copy(load_model())
    cad, organic_done = shared.experts["cad"], threading.Event()

    class WaitForTheOther:  # the cad thread is routed, then waits while the organic thread runs
        def __getattr__(self, name):
            return getattr(cad, name)

        def denoise(self, *args, **kwargs):
            assert organic_done.wait(60)
            return cad.denoise(*args, **kwargs)

    shared.experts = dict(shared.experts, cad=WaitForTheOther())
    V, F = icosphere(1)
    got = {}

    def run(name):
        got[name] = apply_coord_rnn_denoising(meshset_from_arrays((V, F)), shared, specialist=name)["route"]
        if name == "organic":
            organic_done.set()

    threads = [threading.Thread(target=run, args=(n,)) for n in ("cad", "organic")]
    for t in threads:
        t.start()
    for t in threads:
        t.join(120)
    assert got["cad"]["expert"] == "cad" and got["organic"]["expert"] == "organic", got
