"""The per-face mixture: the gate, the blend, forced specialists, and routing with distinct experts."""

import weakref

import numpy as np
import pytest

from meshlab_rnn import MeshValidationError
from meshlab_rnn.cascade import CascadeDenoiser, ModelError
from meshlab_rnn.geometry import MeshContext
from meshlab_rnn.gate_training import TrainableFaceGate
from meshlab_rnn.mixture import GATE_FEATURES, FaceGate, gate_features, smooth_on_faces
from meshlab_rnn.models import load_any
from meshlab_rnn.routing import FEATURE_NAMES, MeshRouter, RoutedDenoiser, route_features

from conftest import box, icosphere
from model_fixtures import TINY_PARAMS, tiny_cascade, tiny_training_pairs, unseen_shape  # noqa: F401

K = len(GATE_FEATURES) + len(FEATURE_NAMES)


@pytest.fixture(scope="module")
def other_cascade():
    """A second tiny specialist, unlike ``tiny_cascade``: one stage, other seed, the converged solve."""
    pytest.importorskip("torch")
    return CascadeDenoiser(**{**TINY_PARAMS, "n_stages": 1, "random_state": 3, "vertex_update": "solve",
                              "fidelity": 0.05}).fit(tiny_training_pairs())


@pytest.fixture(scope="module")
def router():
    X = [route_features(*box(8)), route_features(*box(10))] + [route_features(*icosphere(s)) for s in (2, 3)]
    return MeshRouter().fit(X, ["cad", "cad", "organic", "organic"])


def _gate(bias):
    """A gate that gives every face the same weight, sigmoid(bias)."""
    g = FaceGate(hidden=2)
    g.mean_, g.scale_, g.W1_, g.b1_, g.w2_, g.b2_ = np.zeros(K), np.ones(K), np.zeros((K, 2)), np.zeros(2), np.zeros(2), float(bias)
    return g


@pytest.fixture(scope="module")
def experts(tiny_cascade, other_cascade):
    return {"cad": tiny_cascade, "organic": other_cascade}


def test_specialists_really_differ(experts):
    Vn, _, F = unseen_shape()
    assert np.abs(experts["cad"].denoise(Vn, F) - experts["organic"].denoise(Vn, F)).max() > 1e-4


def test_routed_model_sends_a_box_to_the_cad_expert_not_the_other(experts, router):
    model = RoutedDenoiser(experts=experts, router=router)
    Vn, _, F = unseen_shape()
    out = model.denoise(Vn, F)
    assert model.last_route_["mode"] == "routed" and model.last_route_["expert"] == "cad"
    np.testing.assert_allclose(out, experts["cad"].denoise(Vn, F), atol=1e-12)
    assert np.abs(out - experts["organic"].denoise(Vn, F)).max() > 1e-4


@pytest.mark.parametrize("name", ["cad", "organic"])
def test_forced_specialist_is_that_specialist(experts, router, name):
    model = RoutedDenoiser(experts=experts, router=router, gate=_gate(0.0))
    Vn, _, F = unseen_shape(seed=3)
    np.testing.assert_allclose(model.denoise(Vn, F, specialist=name), experts[name].denoise(Vn, F), atol=1e-12)
    assert model.last_route_ == {"mode": "forced", "expert": name, "share": {name: 1.0}, "proba": {}}
    with pytest.raises(MeshValidationError, match="specialist must be one of"):
        model.denoise(Vn, F, specialist="nope")


@pytest.mark.parametrize("intercept, name", [(80.0, "cad"), (-80.0, "organic")])
def test_a_saturated_gate_reduces_to_one_specialist(experts, router, intercept, name):
    model = RoutedDenoiser(experts=experts, router=router, gate=_gate(intercept))
    Vn, _, F = unseen_shape(seed=4)
    V0 = Vn.copy()
    out, N = model.denoise(Vn, F, return_normals=True)
    ref, Nref = experts[name].denoise(Vn, F, return_normals=True)
    np.testing.assert_allclose(N, Nref, atol=1e-12)
    np.testing.assert_allclose(out, ref, atol=1e-9)
    np.testing.assert_array_equal(Vn, V0)
    assert model.last_route_["mode"] == "mixture" and model.last_route_["share"][name] == pytest.approx(1.0)


def test_an_even_gate_blends_the_normals(experts, router):
    model = RoutedDenoiser(experts=experts, router=router, gate=_gate(0.0))
    Vn, _, F = unseen_shape(seed=6)
    N = model.predict_normals(Vn, F)
    Nc, No = experts["cad"].predict_normals(Vn, F), experts["organic"].predict_normals(Vn, F)
    mid = (Nc + No) / np.linalg.norm(Nc + No, axis=1, keepdims=True)
    np.testing.assert_allclose(N, mid, atol=1e-12)
    assert model.last_route_["share"] == pytest.approx({"cad": 0.5, "organic": 0.5})
    out = model.denoise(Vn, F)
    assert np.isfinite(out).all() and out.shape == Vn.shape


def test_gated_model_round_trip_keeps_experts_apart(experts, router, tmp_path):
    model = RoutedDenoiser(experts=experts, router=router, gate=_gate(80.0))
    loaded = load_any(model.save(tmp_path / "gated.npz"))
    assert loaded.gate is not None and loaded.model_card()["gate"]["weight_of"] == "cad"
    Vn, _, F = unseen_shape(seed=9)
    for name in ("cad", "organic"):  # a swap of the experts' prefixes on save or load would fail here
        np.testing.assert_allclose(loaded.denoise(Vn, F, specialist=name), experts[name].denoise(Vn, F), atol=1e-12)
    np.testing.assert_allclose(loaded.denoise(Vn, F), model.denoise(Vn, F), atol=1e-12)
    with np.load(tmp_path / "gated.npz", allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["gate_W1"] = arrays["gate_W1"][:3]
    np.savez(tmp_path / "bad.npz", **arrays)
    with pytest.raises(ModelError, match="gate"):
        load_any(tmp_path / "bad.npz")


def _synthetic_meshes(n, seed):
    """Spheres whose true normals are the CAD candidate's where feature 0 > 0, the organic one's elsewhere."""
    from meshlab_rnn.geometry import face_normals

    rng = np.random.default_rng(seed)
    V, F = icosphere(2)
    ctx = MeshContext(F, V.shape[0])
    G = face_normals(V, F)
    out = []
    for _ in range(n):
        X = rng.normal(size=(F.shape[0], K))
        X[:, 0] = np.sign(G[:, 0]) * rng.uniform(0.2, 2.0, F.shape[0])  # regional, as the regimes are
        tilt = lambda s: face_normals(V + s * rng.normal(size=V.shape), F)  # noqa: E731
        cad = np.where((X[:, 0] > 0)[:, None], G, tilt(0.2))
        organic = np.where((X[:, 0] > 0)[:, None], tilt(0.2), G)
        out.append({"X": X, "organic": organic, "cad": cad, "truth": G, "valid": np.ones(F.shape[0], bool), "context": ctx})
    return out


def test_gate_learns_a_known_rule():
    pytest.importorskip("torch")
    from meshlab_rnn.metrics import unit_angles as _angle

    train, test = _synthetic_meshes(6, 0), _synthetic_meshes(2, 1)
    gate = TrainableFaceGate(hidden=4, rounds=1, epochs=300, lr=0.05).fit(train)
    assert gate.fit_record_["meshes"] == 6 and gate.fit_record_["steps"] > 10
    for d in test:
        p = gate.weights(d["X"], d["context"])
        assert (p[d["X"][:, 0] > 0.5] > 0.8).mean() > 0.9 and (p[d["X"][:, 0] < -0.5] < 0.2).mean() > 0.9
        N = p[:, None] * d["cad"] + (1 - p[:, None]) * d["organic"]
        N /= np.linalg.norm(N, axis=1, keepdims=True)
        blended, either = _angle(N, d["truth"]).mean(), min(_angle(d[k], d["truth"]).mean() for k in ("cad", "organic"))
        assert blended < 0.5 * either  # far better than either candidate alone
    g0 = TrainableFaceGate(hidden=4, rounds=0, epochs=5).fit(train)
    np.testing.assert_allclose(g0.weights(test[0]["X"], test[0]["context"]),
                               1.0 / (1.0 + np.exp(-g0.logits(test[0]["X"]))), atol=1e-15)  # no smoothing: the sigmoid
    with pytest.raises(MeshValidationError, match="two training meshes"):
        TrainableFaceGate().fit(train[:1])


def test_smoothing_keeps_constants_and_spreads_a_spike():
    V, F = icosphere(2)
    ctx = MeshContext(F, V.shape[0])
    np.testing.assert_allclose(smooth_on_faces(np.full(F.shape[0], 2.5), ctx), 2.5)
    x = np.zeros(F.shape[0])
    x[0] = 1.0
    y = smooth_on_faces(x, ctx, rounds=2)
    assert 0 < y[0] < 1 and (y > 0).sum() > 4 and y.max() == y[0]


def test_gate_features_are_finite_and_named(experts):
    Vn, _, F = unseen_shape()
    ctx = MeshContext(F, Vn.shape[0])
    from meshlab_rnn.geometry import face_normals

    N0 = face_normals(Vn, F)
    X = gate_features(ctx, N0, experts["organic"].predict_normals(Vn, F), experts["cad"].predict_normals(Vn, F),
                      route_features(Vn, F))
    assert X.shape == (F.shape[0], K) and np.isfinite(X).all()
    assert X[:, GATE_FEATURES.index("boundary edge fraction of the mesh")].max() == 0.0  # a closed box: none


def test_each_gate_feature_is_what_its_name_says():
    """Each column against its name, on two triangles with hand-set normals (known answers).

    The unit square as two triangles (5 edges, 1 shared: boundary fraction 4/5); the noisy
    normals +z, the organic specialist's (+z, +z tilted 20 deg), the CAD one's (+z tilted 30 deg, +z).
    """
    from conftest import grid

    V, F = grid(1)
    ctx = MeshContext(F, V.shape[0])

    def tilt(deg):
        a = np.radians(deg)
        return np.array([0.0, -np.sin(a), np.cos(a)])

    z = tilt(0)
    N_noisy, N_organic, N_cad = np.array([z, z]), np.array([z, tilt(20)]), np.array([tilt(30), z])
    route = np.arange(1.0, len(FEATURE_NAMES) + 1)
    X = gate_features(ctx, N_noisy, N_organic, N_cad, route)
    names = GATE_FEATURES + FEATURE_NAMES
    assert X.shape == (2, len(names)) and len(set(names)) == len(names)
    col = {name: X[:, i] for i, name in enumerate(names)}
    want = {
        "log angle between the specialists' normals": np.log1p([30, 20]),
        "log roughness of the CAD specialist's normals (mean angle to edge neighbours)": np.log1p([30, 30]),
        "log roughness of the organic specialist's normals": np.log1p([20, 20]),
        "log crease strength of the CAD normals (max angle to edge neighbours)": np.log1p([30, 30]),
        "log angle between the noisy and the CAD normals": np.log1p([30, 0]),
        "log angle between the noisy and the organic normals": np.log1p([0, 20]),
        "log10 face count": np.log10([2, 2]),
        "boundary edge fraction of the mesh": [0.8, 0.8],
    }
    assert set(want) == set(GATE_FEATURES)
    for name, value in want.items():
        np.testing.assert_allclose(col[name], value, atol=1e-6, err_msg=name)
    for i, name in enumerate(FEATURE_NAMES):  # then the mesh's routing features, in their order
        np.testing.assert_array_equal(col[name], [route[i]] * 2, err_msg=name)


def test_the_shipped_default_is_a_mixture_and_reports_its_route(tmp_path):
    import json

    from meshlab_rnn.batch import run_batch, write_report
    from meshlab_rnn.io import save_mesh
    from meshlab_rnn.models import load_model
    from meshlab_rnn.noise import gaussian_noise

    model = load_model("default")
    assert model.gate is not None and set(model.experts) == {"organic", "cad"}
    src = tmp_path / "in"
    src.mkdir()
    V, F = box(8)
    save_mesh(src / "part.ply", gaussian_noise(V, F, level=0.3, seed=2), F)
    report = run_batch(src, tmp_path / "out", jobs=0)
    (rec,) = report.files
    assert rec.status == "ok" and rec.route["mode"] == "mixture"
    assert sum(rec.route["share"].values()) == pytest.approx(1.0, abs=1e-3)
    assert rec.route["expert"] == max(rec.route["share"], key=rec.route["share"].get)
    write_report(report, tmp_path / "r.json")
    assert json.loads((tmp_path / "r.json").read_text())["files"][0]["route"] == rec.route
    forced = run_batch(src, tmp_path / "out2", jobs=0, specialist="organic").files[0]
    assert forced.route == {"mode": "forced", "expert": "organic", "share": {"organic": 1.0}}
    with pytest.raises(ValueError, match="specialist"):
        run_batch(src, tmp_path / "out3", jobs=0, specialist="nope")


def test_side_by_side_specialists_give_the_sequential_result_and_share_the_first_stage(experts, router, monkeypatch):
    from meshlab_rnn import mixture
    from meshlab_rnn.normal_filters import FilterBank

    model = RoutedDenoiser(experts=experts, router=router, gate=_gate(0.3))
    Vn, _, F = unseen_shape(seed=5)
    computed = []
    real_chains = FilterBank.chains

    def counting_chains(self, kind, checkpoints, *, sigma_s, sigma_rs, normals=None, **kw):
        pinned = any(b is self for *_, b in self.context.cache.get("filter_banks_pinned", ()))
        for sigma_r in sigma_rs:
            key = (kind, float(sigma_s), float(sigma_r), tuple(checkpoints))
            if pinned and normals is None and key not in self._range_chains:  # an input-mesh chain computed here
                computed.append(key)
        return real_chains(self, kind, checkpoints, sigma_s=sigma_s, sigma_rs=sigma_rs, normals=normals, **kw)

    monkeypatch.setattr(FilterBank, "chains", counting_chains)
    outs = {}
    for label, threads, limit in (("one thread", "1", mixture.SIDE_BY_SIDE_MAX_FACES), ("side by side", "2", 10**9),
                                  ("large mesh", "2", 0)):
        monkeypatch.setenv("MESHLAB_RNN_THREADS", threads)
        monkeypatch.setattr(mixture, "SIDE_BY_SIDE_MAX_FACES", limit)
        computed.clear()
        outs[label] = model.denoise(Vn, F, return_normals=True)
        # both tiny specialists read the same first-stage chains: each is computed once
        assert len(computed) == len(set(computed)) == len(experts["cad"].first_chains()[1]) > 0
    for label in ("side by side", "large mesh"):
        np.testing.assert_array_equal(outs[label][0], outs["one thread"][0])
        np.testing.assert_array_equal(outs[label][1], outs["one thread"][1])


@pytest.mark.parametrize("compiled", [False, True], ids=["numpy", "numba"])
def test_every_threaded_path_gives_the_one_thread_result_on_a_small_mesh(experts, router, monkeypatch, compiled):
    """Issue 25 review 6: the side-by-side test above runs on a 1.2k-face box, where every inner
    threaded path is off. Their thresholds are module constants read at call time; set low here,
    the small mesh takes every path (row blocks of the filters, frames by blocks and sub-blocks,
    several prediction chunks, the compiled kernels and their threads, both specialists side by
    side), counted, and gives the one-thread result bit for bit (the same chunk size and kernels
    both ways: a product's last bits follow its row count, and numba's float32 sums differ from numpy's)."""
    from meshlab_rnn import _jit, cascade, descriptors, mixture, normal_filters
    from meshlab_rnn.normal_filters import FilterBank

    if compiled and _jit.kernels() is None:
        pytest.fail("numba is a required dependency, and its kernels do not compile here")
    for name, value in (("_THREAD_MIN_NNZ", 0), ("_JIT_THREAD_MIN_NNZ", 0),
                        ("_JIT_MIN_NNZ", 0 if compiled else 10**12)):
        monkeypatch.setattr(normal_filters, name, value)
    monkeypatch.setattr(descriptors, "_FRAME_THREAD_MIN_NNZ", 0)
    monkeypatch.setattr(descriptors, "_FRAME_ROWS", 97)
    monkeypatch.setattr(cascade, "_PREDICT_CHUNK", 256)
    monkeypatch.setattr(mixture, "SIDE_BY_SIDE_MAX_FACES", 10**9)
    seen = {"filter_row_blocks": 0, "frame_sub_blocks": 0, "jit_threads": 0, "chunks": 0, "side_by_side": 0}
    real_blocks, real_jit, real_nearest = FilterBank.pair_blocks, FilterBank._filter_jit, None

    def blocks(self, n, *, pairs=False):
        out = real_blocks(self, n, pairs=pairs)
        seen["blocks"] = seen.get("blocks", 0) + (len(out) > 1)  # the filters' and the frames' row blocks
        return out

    def filter_jit(self, jit, X, sigma_s, S, coef):
        seen["jit_threads"] += normal_filters.filter_threads() > 1
        return real_jit(self, jit, X, sigma_s, S, coef)

    real_multi = FilterBank._multi_pass

    def multi_pass(self, X, sigma_s, S, modes, coefs):  # the fused passes of the descriptors' chains
        seen["jit_threads"] += normal_filters.filter_threads() > 1
        return real_multi(self, X, sigma_s, S, modes, coefs)

    real_rows, real_f32 = FilterBank.row_block, FilterBank._filter32

    def row_block(self, W, block):
        seen["frame_sub_blocks"] += block[1] - block[0] <= 97
        return real_rows(self, W, block)

    def filter32(self, X, sigma_s, S=None, sigma_r=0.0, **kw):
        before = seen.get("blocks", 0)
        out = real_f32(self, X, sigma_s, S, sigma_r, **kw)
        seen["filter_row_blocks"] += seen.get("blocks", 0) > before
        return out

    monkeypatch.setattr(FilterBank, "pair_blocks", blocks)
    monkeypatch.setattr(FilterBank, "_filter_jit", filter_jit)
    monkeypatch.setattr(FilterBank, "_multi_pass", multi_pass)
    monkeypatch.setattr(FilterBank, "row_block", row_block)
    monkeypatch.setattr(FilterBank, "_filter32", filter32)
    clusterer = type(experts["cad"].stages_[0]["clusterer"])
    real_nearest = clusterer.nearest

    def nearest(self, X):
        seen["chunks"] += 1
        return real_nearest(self, X)

    monkeypatch.setattr(clusterer, "nearest", nearest)
    real_share = normal_filters.thread_share

    def share(threads):
        import threading

        seen["side_by_side"] += threading.current_thread() is not threading.main_thread()  # a specialist's thread
        return real_share(threads)

    monkeypatch.setattr(normal_filters, "thread_share", share)  # mixture imports it at call time
    model = RoutedDenoiser(experts=experts, router=router, gate=_gate(0.3))
    Vn, _, F = unseen_shape(seed=5)
    assert F.shape[0] < 2000
    monkeypatch.setenv("MESHLAB_RNN_THREADS", "1")
    one = model.denoise(Vn, F, return_normals=True)
    assert seen["side_by_side"] == 0 and seen["jit_threads"] == 0
    seen.update(dict.fromkeys(seen, 0))  # the one-thread run may block the frames too: count anew
    monkeypatch.setenv("MESHLAB_RNN_THREADS", "4")
    many = model.denoise(Vn, F, return_normals=True)
    assert seen["side_by_side"] > 0, seen
    assert seen["blocks"] > 0 and seen["frame_sub_blocks"] > 0 and seen["chunks"] > 2 * F.shape[0] // 256, seen
    assert seen["jit_threads" if compiled else "filter_row_blocks"] > 0, seen
    np.testing.assert_array_equal(many[0], one[0])
    np.testing.assert_array_equal(many[1], one[1])


def test_a_large_mesh_renumbered_for_locality_gives_the_same_denoised_mesh(experts, router, monkeypatch):
    from meshlab_rnn import pipeline

    Vn, _, F = unseen_shape(seed=6)
    rng = np.random.default_rng(2)
    F = F[rng.permutation(len(F))]  # scattered faces
    for model in (RoutedDenoiser(experts=experts, router=router, gate=_gate(0.3)), experts["cad"]):
        monkeypatch.setattr(pipeline, "LOCAL_ORDER_MIN_FACES", 10**9)
        ref, N_ref = model.denoise(Vn, F, return_normals=True)
        monkeypatch.setattr(pipeline, "LOCAL_ORDER_MIN_FACES", 10)
        out, N = model.denoise(Vn, F, return_normals=True)
        diag = np.linalg.norm(np.ptp(Vn, axis=0))
        assert np.abs(out - ref).max() < 1e-6 * diag  # float rounding only: the sums run in another order
        assert np.abs(N - N_ref).max() < 1e-5


def test_one_after_the_other_the_input_bank_goes_before_the_later_stages(experts, router, monkeypatch):
    from meshlab_rnn import cascade, mixture

    assert experts["cad"].active_stage_count() >= 2  # a later stage to look at
    model = RoutedDenoiser(experts=experts, router=router, gate=_gate(0.3))
    Vn, _, F = unseen_shape(seed=7)
    seen, input_banks = [], []
    real = cascade.compute_descriptors

    def recording(V, F, N, *, context, **kw):
        pinned = context.cache.get("filter_banks_pinned", ())
        is_input = np.array_equal(V, Vn)
        if is_input:
            input_banks.extend(weakref.ref(bank) for _, _, bank in pinned)
        # the input's banks are not only unlisted but freed (nothing else may hold their weights)
        seen.append((is_input, len(pinned), sum(r() is not None for r in input_banks)))
        return real(V, F, N, context=context, **kw)

    monkeypatch.setattr(cascade, "compute_descriptors", recording)
    monkeypatch.setattr(mixture, "SIDE_BY_SIDE_MAX_FACES", 0)
    model.denoise(Vn, F)
    first = [pinned for is_input, pinned, _ in seen if is_input]
    later = [(pinned, alive) for is_input, pinned, alive in seen if not is_input]
    assert first == [1, 1] and later and all(p == 0 and alive == 0 for p, alive in later)


@pytest.mark.parametrize("param", ["epochs", "hidden", "patience"])
def test_gate_fit_refuses_zero_steps_or_units(param):
    """Issue 25 review 4: FaceGate.fit(epochs=0) crashed on a None best state; now a clear refusal."""
    pytest.importorskip("torch")
    gate = TrainableFaceGate(hidden=2, epochs=3).set_params(**{param: 0})
    with pytest.raises(MeshValidationError, match=param):
        gate.fit(_synthetic_meshes(2, 0))
    assert not hasattr(gate, "W1_")
