"""Issue 24 and issue 25 item 7: the first-stage gate, the skipped later stages, the gate's fit and its files."""

import json

import numpy as np
import pytest

from meshlab_rnn.validation import MeshValidationError

from meshlab_rnn.cascade import CascadeDenoiser
from meshlab_rnn.geometry import MeshContext, unit_face_normals
from meshlab_rnn.gate_training import TrainableFaceGate
from meshlab_rnn.mixture import (FACE_FEATURES, FaceGate, all_gate_features, dilate_faces, gate_features,
                                 gate_inputs)
from meshlab_rnn.models import load_any
from meshlab_rnn.mesh_features import trusted_route_features
from meshlab_rnn.routing import RoutedDenoiser, route_features

from conftest import box
from model_fixtures import second_specialist, tiny_cascade, tiny_router, unseen_shape  # noqa: F401

K = len(all_gate_features())


@pytest.fixture(scope="module")
def organic2(second_specialist):
    """A second tiny specialist with two stages (so that it has later stages to skip)."""
    return second_specialist


@pytest.fixture(scope="module")
def router(tiny_router):
    return tiny_router


def _gate(bias, *, stage="first", threshold=0.0, halo=2, seed=None, mesh_bias=True):
    """A fitted-looking gate: constant weight sigmoid(bias), or small random weights with ``seed``."""
    g = FaceGate(hidden=3, stage=stage, threshold=threshold, halo=halo)
    rng = np.random.default_rng(seed or 0)
    W1 = rng.normal(scale=0.3, size=(K, 3)) if seed is not None else np.zeros((K, 3))
    g.mean_, g.scale_, g.W1_, g.b1_ = np.zeros(K), np.ones(K), W1, np.zeros(3)
    g.w2_ = rng.normal(size=3) if seed is not None else np.zeros(3)
    g.b2_, g.mesh_bias_ = float(bias), mesh_bias
    return g


def _model(experts, router, gate):
    return RoutedDenoiser(experts=experts, router=router, gate=gate)


@pytest.fixture(scope="module")
def experts(tiny_cascade, organic2):
    assert tiny_cascade.active_stage_count() == 2 and organic2.active_stage_count() == 2
    return {"cad": tiny_cascade, "organic": organic2}


def _count_stages(monkeypatch, experts):
    """Record ``(specialist, faces)`` for every stage prediction (the later stages are where the time is)."""
    calls = []
    real = CascadeDenoiser._predict_stage
    names = {id(m): n for n, m in experts.items()}

    def counting(self, stage, d):
        calls.append((names.get(id(self), "other"), self.stages_.index(stage), d.features.shape[0]))
        return real(self, stage, d)

    monkeypatch.setattr(CascadeDenoiser, "_predict_stage", counting)
    return calls


def test_an_all_cad_first_stage_gate_runs_only_the_cad_specialists_later_stages(experts, router, monkeypatch):
    Vn, _, F = unseen_shape(seed=4)
    calls = _count_stages(monkeypatch, experts)
    model = _model(experts, router, _gate(80.0, threshold=0.05))
    out, N = model.denoise(Vn, F, return_normals=True)
    m = F.shape[0]
    assert sorted(set(calls)) == [("cad", 0, m), ("cad", 1, m), ("organic", 0, m)]  # organic: its first stage only
    assert model.last_route_["later_stage_faces"] == {"organic": 0, "cad": m}
    ref, Nref = experts["cad"].denoise(Vn, F, return_normals=True)
    np.testing.assert_allclose(N, Nref, rtol=0, atol=1e-15)  # renormalised: rounding only
    np.testing.assert_allclose(out, ref, atol=1e-9)
    calls.clear()
    model = _model(experts, router, _gate(-80.0, threshold=0.05))
    model.denoise(Vn, F)
    assert sorted(set(calls)) == [("cad", 0, m), ("organic", 0, m), ("organic", 1, m)]


@pytest.mark.parametrize("threads", ["1", "2"])
def test_threshold_zero_is_the_run_everything_path_bit_for_bit(experts, router, monkeypatch, threads):
    from meshlab_rnn.mixture import run_specialists

    monkeypatch.setenv("MESHLAB_RNN_THREADS", threads)
    Vn, _, F = unseen_shape(seed=6)
    gate = _gate(0.2, seed=1)
    model = _model(experts, router, gate)
    V_out, N_out = model.denoise(Vn, F, return_normals=True)
    assert model.last_route_["later_stage_faces"] == {"organic": F.shape[0], "cad": F.shape[0]}
    # the reference: everything run, the gate on the first stages' normals, the blend of the last ones
    ctx, V = MeshContext.entry(Vn, F, None)
    feats, _, out = run_specialists(model, V, ctx, trusted_route_features)
    first = {n: next(experts[n].run_stages(V, ctx, 2))[2] for n in ("organic", "cad")}
    p = gate.weights_for(ctx, unit_face_normals(V, ctx.F)[0], first["organic"], first["cad"], feats)
    assert 0.05 < p.min() and p.max() < 0.95  # a real blend: every face needs both specialists
    Va, N, fid, share = model._blend(V, ctx, out, p)
    np.testing.assert_array_equal(N_out, N)
    np.testing.assert_array_equal(V_out, model._final(Va, N, ctx, fid, share))


def _half_gate(experts, router, monkeypatch, **kw):
    """A first-stage gate that gives the CAD specialist the faces right of the median centroid and the organic one the rest."""
    gate = _gate(0.0, **kw)

    def weights_for(ctx, *args):
        return _right(ctx).astype(float)

    monkeypatch.setattr(gate, "weights_for", weights_for)
    return _model(experts, router, gate)


_VS = {}


def _right(ctx):
    x = _VS["V"][ctx.F].mean(axis=1)[:, 0]
    return x > np.median(x)


def test_a_partial_region_keeps_the_vertex_count_and_gives_finite_normals(experts, router, monkeypatch):
    from meshlab_rnn import mixture

    Vn, _, F = unseen_shape(seed=8)
    _VS["V"] = Vn
    monkeypatch.setattr(mixture, "WHOLE_MESH_FRACTION", 0.9)
    calls = _count_stages(monkeypatch, experts)
    model = _half_gate(experts, router, monkeypatch, threshold=0.1, halo=1)
    out, N = model.denoise(Vn, F, return_normals=True)
    later = model.last_route_["later_stage_faces"]
    m = F.shape[0]
    assert 0 < later["organic"] < m and 0 < later["cad"] < m and later["organic"] + later["cad"] < 1.6 * m
    assert {(n, s, f) for n, s, f in calls if s == 1} == {("organic", 1, later["organic"]), ("cad", 1, later["cad"])}
    assert out.shape == Vn.shape and np.isfinite(out).all() and np.isfinite(N).all()
    np.testing.assert_allclose(np.linalg.norm(N, axis=1), 1.0, atol=1e-9)
    right = _right(MeshContext(F, len(Vn)))
    # each side is its specialist's, run on its side and a ring more: close to the whole-mesh run
    from meshlab_rnn.metrics import unit_angles

    ref = {n: experts[n].predict_normals(Vn, F) for n in ("cad", "organic")}
    for side, name in ((right, "cad"), (~right, "organic")):
        err = unit_angles(N[side], ref[name][side])
        assert np.median(err) < 0.05 and np.percentile(err, 90) < 1.0


def test_a_sub_mesh_that_covers_the_whole_mesh_gives_the_whole_mesh_result_bit_for_bit(experts, router, monkeypatch):
    from meshlab_rnn import mixture

    Vn, _, F = unseen_shape(seed=8)
    _VS["V"] = Vn
    model = _half_gate(experts, router, monkeypatch, threshold=0.1, halo=50)
    whole = model.denoise(Vn, F, return_normals=True)
    monkeypatch.setattr(mixture, "WHOLE_MESH_FRACTION", 1.0)  # the same faces, through the sub-mesh path
    sub = model.denoise(Vn, F, return_normals=True)
    for a, b in zip(whole, sub):
        np.testing.assert_array_equal(a, b)


def test_dilation_adds_the_faces_that_share_a_vertex():
    V, F = box(4)
    ctx = MeshContext(F, V.shape[0])
    one = np.zeros(F.shape[0], bool)
    one[7] = True
    ring = dilate_faces(ctx, one, 1)
    expected = np.isin(F, F[7]).any(axis=1)
    np.testing.assert_array_equal(ring, expected)
    np.testing.assert_array_equal(dilate_faces(ctx, one, 0), one)
    assert dilate_faces(ctx, one, 100).all()  # a closed box is connected


def test_per_mesh_features_as_a_bias_equal_the_broadcast_gate_to_rounding(experts):
    Vn, _, F = unseen_shape(seed=2)
    ctx = MeshContext(F, Vn.shape[0])
    N0 = unit_face_normals(Vn, F)[0]
    No, Nc = experts["organic"].predict_normals(Vn, F), experts["cad"].predict_normals(Vn, F)
    feats = route_features(Vn, F)
    X = gate_features(ctx, N0, No, Nc, feats)
    Xf, mesh = gate_inputs(ctx, N0, No, Nc, feats)
    assert Xf.shape == (F.shape[0], len(FACE_FEATURES)) and mesh.shape == (K - len(FACE_FEATURES),)
    np.testing.assert_array_equal(np.hstack([Xf, np.broadcast_to(mesh, (len(Xf), len(mesh)))]), X)
    g = _gate(0.1, seed=3, stage="last", mesh_bias=False)
    g.mean_, g.scale_ = X.mean(axis=0) + 0.1, X.std(axis=0) + 0.5
    folded = _gate(0.1, seed=3, stage="last", mesh_bias=True)
    folded.mean_, folded.scale_ = g.mean_, g.scale_
    np.testing.assert_allclose(folded.logits(Xf, mesh), g.logits(X), rtol=0, atol=1e-12)
    np.testing.assert_allclose(folded.weights_for(ctx, N0, No, Nc, feats), g.weights_for(ctx, N0, No, Nc, feats),
                               rtol=0, atol=1e-12)
    drop = tuple(f for f in all_gate_features() if f != "log10 face count")
    Xd, md = gate_inputs(ctx, N0, No, Nc, feats, features=drop)
    np.testing.assert_array_equal(Xd, Xf)
    np.testing.assert_array_equal(md, np.delete(mesh, 0))


def _meshes(n, seed):
    from test_mixture import _synthetic_meshes

    out = []
    for d in _synthetic_meshes(n, seed):
        out.append({**d, "X": d["X"][:, :len(FACE_FEATURES)], "mesh": d["X"][0, len(FACE_FEATURES):]})
    return out


def test_the_gates_early_stop_holds_out_whole_objects_and_records_both_losses_at_its_best_step():
    pytest.importorskip("torch")
    meshes = _meshes(12, 0)
    groups = [f"object{i // 3}" for i in range(12)]  # every object at three noise levels
    gate = TrainableFaceGate(hidden=3, rounds=1, epochs=40, lr=0.05).fit(meshes, groups=groups)
    held = set(gate.held_out_meshes_.tolist())
    assert held and len(held) < 12
    for i in held:  # an object is held out with all its meshes, or not at all
        assert {j for j in range(12) if groups[j] == groups[i]} <= held
    r = gate.fit_record_
    assert r["held_out_groups"] == len(held) // 3 and r["groups"] == 4
    assert 0 <= r["best_step"] < r["steps"]
    # the recorded losses are those of the kept parameters
    from meshlab_rnn.metrics import unit_angles

    def loss(idx):
        errs = []
        for i in idx:
            d = meshes[i]
            p = gate.weights(d["X"], d["context"], d["mesh"])
            N = p[:, None] * d["cad"] + (1 - p[:, None]) * d["organic"]
            errs.append(unit_angles(N / np.linalg.norm(N, axis=1, keepdims=True), d["truth"]).mean())
        return float(np.mean(errs))

    assert r["held_out_loss_deg"] == pytest.approx(loss(sorted(held)), abs=2e-4)
    assert r["train_loss_deg"] == pytest.approx(loss(sorted(set(range(12)) - held)), abs=2e-4)
    with pytest.raises(Exception, match="one label per mesh"):
        TrainableFaceGate(hidden=3, epochs=2).fit(meshes, groups=groups[:5])
    with pytest.raises(Exception, match="one positive weight per mesh"):
        TrainableFaceGate(hidden=3, epochs=2).fit(meshes, groups=groups, mesh_weights=[1.0] * 11)
    # mesh weights scale each mesh in both losses: doubling all of them changes nothing
    a = TrainableFaceGate(hidden=3, rounds=1, epochs=5).fit(meshes, groups=groups, mesh_weights=[1.0] * 12)
    b = TrainableFaceGate(hidden=3, rounds=1, epochs=5).fit(meshes, groups=groups, mesh_weights=[2.0] * 12)
    np.testing.assert_allclose(a.W1_, b.W1_, atol=1e-12)
    # strata: a fifth of every kind is held out, whole objects still
    kinds = ["cad"] * 3 + ["organic"] * 9
    for seed in range(4):
        g = TrainableFaceGate(hidden=3, rounds=1, epochs=2, random_state=seed).fit(meshes, groups=groups, strata=kinds)
        held = set(g.held_out_meshes_.tolist())
        assert {0, 1, 2} & held == set()  # one CAD object: nothing to hold out without leaving the kind untrained
        assert len(held) == 3 and all({j for j in range(12) if groups[j] == groups[i]} <= held for i in held)


def test_a_gate_without_the_face_count_is_saved_with_its_feature_list_and_loads(experts, router, tmp_path):
    pytest.importorskip("torch")
    drop = tuple(f for f in all_gate_features() if f != "log10 face count")
    meshes = [{**d, "mesh": np.delete(d["mesh"], 0)} for d in _meshes(4, 1)]
    gate = TrainableFaceGate(hidden=2, rounds=1, epochs=5, features=drop, stage="first", threshold=0.05, halo=1).fit(meshes)
    model = _model(experts, router, gate)
    model.save(tmp_path / "m.npz")
    card = load_any(tmp_path / "m.npz").model_card()["gate"]
    assert card["features"] == list(drop) and card["stage"] == "first" and card["threshold"] == 0.05
    assert card["reads"] == "first stage" and card["halo"] == 1 and card["mesh_bias"] is True
    loaded = load_any(tmp_path / "m.npz")
    Vn, _, F = unseen_shape(seed=3)
    np.testing.assert_array_equal(loaded.denoise(Vn, F), model.denoise(Vn, F))
    # all the features in the broadcast layout (as gate_features gives them): the gate takes its own columns
    ctx = MeshContext(F, Vn.shape[0])
    N0 = unit_face_normals(Vn, F)[0]
    No, Nc = experts["organic"].predict_normals(Vn, F), experts["cad"].predict_normals(Vn, F)
    feats = route_features(Vn, F)
    np.testing.assert_allclose(gate.weights(gate_features(ctx, N0, No, Nc, feats), ctx),
                               gate.weights_for(ctx, N0, No, Nc, feats), rtol=0, atol=1e-12)


def test_an_old_format_gate_file_loads_and_runs_unchanged(experts, router, tmp_path):
    old = _gate(0.3, seed=2, stage="last", mesh_bias=False)
    model = _model(experts, router, old)
    model.save(tmp_path / "old.npz")
    with np.load(tmp_path / "old.npz") as z:
        card = json.loads(z["metadata"].tobytes().decode())["gate"]
    assert set(card) == {"weight_of", "hidden", "rounds", "features", "record"}  # the pre-issue-24 card
    assert card["features"] == list(all_gate_features())
    loaded = load_any(tmp_path / "old.npz")
    assert loaded.gate.stage == "last" and loaded.gate.threshold == 0.0 and not loaded.gate.mesh_bias_
    Vn, _, F = unseen_shape(seed=3)
    np.testing.assert_array_equal(loaded.denoise(Vn, F), model.denoise(Vn, F))
    ctx = MeshContext(F, Vn.shape[0])
    X = np.random.default_rng(0).normal(size=(F.shape[0], K))
    # the broadcast arithmetic of the old gate, exactly
    Z = (X - old.mean_) / old.scale_
    np.testing.assert_array_equal(loaded.gate.logits(X), np.tanh(Z @ old.W1_ + old.b1_) @ old.w2_ + old.b2_)
    assert loaded.gate.weights(X, ctx).shape == (F.shape[0],)


def test_the_shipped_default_keeps_its_gate_card_and_reads_the_last_stages():
    from meshlab_rnn.models import load_model, model_path

    with np.load(model_path("default")) as z:
        stored = json.loads(z["metadata"].tobytes().decode())
    model = load_model("default")
    if "gate" not in stored:
        pytest.skip("the shipped default has no gate")
    assert model.gate.stage == stored["gate"].get("stage", "last")
    if "stage" not in stored["gate"]:
        assert not model.gate.mesh_bias_ and model.gate.threshold == 0.0
        assert model.model_card()["gate"] == stored["gate"]


def test_a_skip_gate_beside_a_last_stage_gate(experts, router, monkeypatch, tmp_path):
    """The hybrid: the first-stage gate decides what runs, the last-stage gate blends where both ran."""
    from meshlab_rnn.mixture import run_specialists

    Vn, _, F = unseen_shape(seed=6)
    blend = _gate(0.1, seed=4, stage="last", mesh_bias=False)
    # a deciding gate that needs both everywhere: the mixture is the last-stage gate's, bit for bit
    model = RoutedDenoiser(experts=experts, router=router, gate=blend, skip_gate=_gate(0.0, threshold=0.1))
    V_out, N_out = model.denoise(Vn, F, return_normals=True)
    plain = RoutedDenoiser(experts=experts, router=router, gate=blend)
    V_ref, N_ref = plain.denoise(Vn, F, return_normals=True)
    np.testing.assert_array_equal(N_out, N_ref)
    np.testing.assert_array_equal(V_out, V_ref)
    assert model.last_route_["later_stage_faces"] == {"organic": F.shape[0], "cad": F.shape[0]}
    # a deciding gate that gives everything to the CAD specialist: its later stages only, its normals
    calls = _count_stages(monkeypatch, experts)
    model.skip_gate = _gate(80.0, threshold=0.05)
    N = model.denoise(Vn, F, return_normals=True)[1]
    assert ("organic", 1, F.shape[0]) not in calls and ("cad", 1, F.shape[0]) in calls
    np.testing.assert_allclose(N, experts["cad"].predict_normals(Vn, F), atol=1e-15)
    model.save(tmp_path / "hybrid.npz")
    loaded = load_any(tmp_path / "hybrid.npz")
    assert loaded.skip_gate.stage == "first" and loaded.skip_gate.threshold == 0.05 and loaded.gate.stage == "last"
    assert loaded.model_card()["skip_gate"]["reads"] == "first stage"
    np.testing.assert_array_equal(loaded.denoise(Vn, F), model.denoise(Vn, F))
    from meshlab_rnn.cascade import ModelError

    with pytest.raises(ModelError, match="skip_gate"):
        RoutedDenoiser(experts=experts, router=router, gate=blend, skip_gate=blend)._check()


def test_hybrid_weights_and_the_faces_with_outputs_known_answers():
    from meshlab_rnn.mixture import faces_with_outputs, hybrid_weights

    p = np.array([0.0, 1.0, 0.3, 1.0])
    q = np.array([0.2, 0.7, 0.4, 0.9])
    ran_o = np.array([True, True, True, False])
    ran_c = np.array([False, True, True, True])
    # both ran: the blend gate's weight, even where the first-stage gate was sure (face 1)
    np.testing.assert_array_equal(hybrid_weights(p, q, ran_o, ran_c), [0.0, 0.7, 0.4, 1.0])
    # sure="clip": where the first-stage gate is sure, its 0 or 1 even where both ran (face 1); the blend elsewhere
    np.testing.assert_array_equal(hybrid_weights(p, q, ran_o, ran_c, sure="clip"), [0.0, 1.0, 0.4, 1.0])
    with pytest.raises(MeshValidationError, match="sure must be"):
        hybrid_weights(p, q, ran_o, ran_c, sure="maybe")
    V, F = box(6)
    ctx = MeshContext(F, V.shape[0])
    few = np.zeros(ctx.n_faces, bool)
    few[:2] = True
    assert faces_with_outputs(ctx, few, 1, 3).all()  # a one-stage specialist: its output is its first stage's
    assert not faces_with_outputs(ctx, np.zeros(ctx.n_faces, bool), 3, 3).any()  # needed nowhere, run nowhere
    np.testing.assert_array_equal(faces_with_outputs(ctx, few, 3, 0), few)  # a small region: its needed faces
    assert faces_with_outputs(ctx, few, 3, 50).all()  # grown past the whole-mesh fraction: the whole mesh


def test_where_both_specialists_ran_on_the_whole_mesh_the_hybrid_is_the_blend_gates_bit_for_bit(
        experts, router, monkeypatch):
    """A sure first-stage gate does not overrule the blend where both specialists' outputs exist anyway."""
    import meshlab_rnn.mixture as mixture

    monkeypatch.setattr(mixture, "WHOLE_MESH_FRACTION", -1.0)  # every needed region runs on the whole mesh
    Vn, _, F = unseen_shape(seed=6)
    blend = _gate(0.1, seed=4, stage="last", mesh_bias=False)
    decider = _gate(0.0, threshold=0.05)
    sure = np.resize([0.0, 1.0, 0.5], F.shape[0])  # a third of the faces sure organic, a third sure CAD
    monkeypatch.setattr(decider, "weights_for", lambda *a, **k: sure)
    model = RoutedDenoiser(experts=experts, router=router, gate=blend, skip_gate=decider)
    V_out, N_out = model.denoise(Vn, F, return_normals=True)
    assert model.last_route_["later_stage_faces"] == {"organic": F.shape[0], "cad": F.shape[0]}
    V_ref, N_ref = RoutedDenoiser(experts=experts, router=router, gate=blend).denoise(Vn, F, return_normals=True)
    np.testing.assert_array_equal(N_out, N_ref)
    np.testing.assert_array_equal(V_out, V_ref)


def test_threshold_zero_skips_nothing_even_where_the_sigmoid_rounds_to_one(experts, router, monkeypatch):
    """Issue 31 item 8: ``1 / (1 + exp(-40)) == 1.0``, so a logit of 40 skipped the organic specialist's later
    stages at t = 0, against the docstring ("0: every face blends, nothing is skipped")."""
    from meshlab_rnn.mixture import run_specialists

    gate = _gate(40.0, threshold=0.0)
    assert 1.0 / (1.0 + np.exp(-40.0)) == 1.0
    Vn, _, F = unseen_shape(seed=6)
    m = F.shape[0]
    calls = _count_stages(monkeypatch, experts)
    model = _model(experts, router, gate)
    V_out, N_out = model.denoise(Vn, F, return_normals=True)
    assert model.last_route_["later_stage_faces"] == {"organic": m, "cad": m}
    assert ("organic", 1, m) in calls and ("cad", 1, m) in calls
    # the run-everything path's blend, bit for bit (every face's weight is 1: the CAD specialist's result)
    ctx, V = MeshContext.entry(Vn, F, None)
    _, _, out = run_specialists(model, V, ctx, trusted_route_features)
    Va, N, fid, share = model._blend(V, ctx, out, np.ones(m))
    np.testing.assert_array_equal(N_out, N)
    np.testing.assert_array_equal(V_out, model._final(Va, N, ctx, fid, share))
    # above 0 the threshold still skips: t = 0.05 runs the organic specialist's first stage only
    calls.clear()
    _model(experts, router, _gate(40.0, threshold=0.05)).denoise(Vn, F)
    assert not any(n == "organic" and s == 1 for n, s, _ in calls)
    for t, organic in ((0.0, [True, True, True]), (0.05, [True, True, False])):
        np.testing.assert_array_equal(_gate(0.0, threshold=t).needed(np.array([0.0, 0.5, 1.0]))["organic"], organic)


def _thirds(ctx):
    """CAD weights 0 on the left third of the faces (by centroid x), 0.5 on the middle one, 1 on the right one."""
    x = _VS["V"][ctx.F].mean(axis=1)[:, 0]
    lo, hi = np.percentile(x, [100 / 3, 200 / 3])
    return np.where(x <= lo, 0.0, np.where(x > hi, 1.0, 0.5))


def test_the_shipped_path_skip_gate_and_blend_gate_on_a_partial_region(experts, router, monkeypatch):
    """Issue 31 item 12: the shipped default's path, a first-stage skip gate (t = 0.02) beside a last-stage blend
    gate, with each specialist needed on part of the mesh (the sub-mesh path). The skip gate says organic on the
    left third, CAD on the right third, both in the middle. Known answers: each specialist's later stages run on
    its two thirds and a ring; on the outer thirds the weight is the skip gate's (0 or 1) and the normals are
    that specialist's whole-mesh ones; in the middle, where both ran, the blend gate's weight from their outputs."""
    from meshlab_rnn import mixture
    from meshlab_rnn.metrics import unit_angles
    from meshlab_rnn.mixture import dilate_faces

    Vn, _, F = unseen_shape(seed=8)
    _VS["V"] = Vn
    monkeypatch.setattr(mixture, "WHOLE_MESH_FRACTION", 0.9)
    decider = _gate(0.0, threshold=0.02, halo=1)
    monkeypatch.setattr(decider, "weights_for", lambda ctx, *a: _thirds(ctx))
    blend = _gate(0.1, seed=4, stage="last", mesh_bias=False)
    model = RoutedDenoiser(experts=experts, router=router, gate=blend, skip_gate=decider)
    seen = {}
    real = mixture.blend_specialists

    def spy(model_, V, ctx, out, p):
        seen.update(V=V, ctx=ctx, out=out, p=np.array(p, copy=True))
        return real(model_, V, ctx, out, p)

    monkeypatch.setattr(mixture, "blend_specialists", spy)
    calls = _count_stages(monkeypatch, experts)
    V_out, N_out = model.denoise(Vn, F, return_normals=True)
    ctx, m = seen["ctx"], F.shape[0]
    w = _thirds(ctx)
    only_o, both, only_c = w == 0.0, w == 0.5, w == 1.0
    grown = {"organic": dilate_faces(ctx, ~only_c, 1), "cad": dilate_faces(ctx, ~only_o, 1)}
    assert all(0.5 < g.mean() < 0.9 for g in grown.values())  # a partial region each: the sub-mesh path
    later = {k: int(g.sum()) for k, g in grown.items()}
    assert model.last_route_["later_stage_faces"] == later
    assert {(n, f) for n, s, f in calls if s == 1} == {("organic", later["organic"]), ("cad", later["cad"])}
    p = seen["p"]
    np.testing.assert_array_equal(p[only_c], 1.0)
    np.testing.assert_array_equal(p[only_o], 0.0)
    out = seen["out"]
    q = blend.weights_for(ctx, unit_face_normals(seen["V"], ctx.F)[0], out["organic"][1], out["cad"][1],
                          trusted_route_features(seen["V"], ctx))
    np.testing.assert_array_equal(p[both], q[both])
    assert 0.05 < q[both].min() and q[both].max() < 0.95  # a real blend where both ran
    ref = {n: experts[n].predict_normals(Vn, F) for n in ("cad", "organic")}
    for side, name in ((only_c, "cad"), (only_o, "organic")):
        err = unit_angles(N_out[side], ref[name][side])
        assert np.median(err) < 0.05 and np.percentile(err, 90) < 1.0
    assert V_out.shape == Vn.shape and np.isfinite(V_out).all() and np.isfinite(N_out).all()
    np.testing.assert_allclose(np.linalg.norm(N_out, axis=1), 1.0, atol=1e-9)
