"""Issue 30 item 3: specialists that share their stages (one descriptor per stage, the blend at every stage)."""

import json

import numpy as np
import pytest

from meshlab_rnn import descriptors
from meshlab_rnn.cascade import CascadeDenoiser
from meshlab_rnn.geometry import MeshContext, unit_face_normals
from meshlab_rnn.mesh_features import trusted_route_features
from meshlab_rnn.mixture import FaceGate, all_gate_features, blend_specialists, run_shared
from meshlab_rnn.models import load_any
from meshlab_rnn.models.files import ModelError
from meshlab_rnn.models.files import ROUTED_FORMAT_VERSION, ROUTED_SHARED_VERSION  # noqa: E402
from meshlab_rnn.routing import RoutedDenoiser

from conftest import icosphere
from model_fixtures import TINY_PARAMS, second_specialist, tiny_cascade, tiny_router, unseen_shape  # noqa: F401

K = len(all_gate_features())


@pytest.fixture(scope="module")
def experts(tiny_cascade, second_specialist):
    assert tiny_cascade.shares_stages(second_specialist)
    return {"cad": tiny_cascade, "organic": second_specialist}


def _gate(bias, *, seed=None, stage="first"):
    """A fitted-looking gate: constant weight sigmoid(bias), or small random weights with ``seed``."""
    g = FaceGate(hidden=3, stage=stage)
    rng = np.random.default_rng(seed or 0)
    g.mean_, g.scale_, g.b1_ = np.zeros(K), np.ones(K), np.zeros(3)
    g.W1_ = rng.normal(scale=0.3, size=(K, 3)) if seed is not None else np.zeros((K, 3))
    g.w2_ = rng.normal(size=3) if seed is not None else np.zeros(3)
    g.b2_, g.mesh_bias_ = float(bias), True
    return g


def _shared(experts, tiny_router, gate):
    return RoutedDenoiser(experts=experts, router=tiny_router, gate=gate, stages="shared")


def _count_descriptors(monkeypatch):
    calls = []
    real = descriptors.compute_descriptors

    def counting(V, F, N, **kw):
        calls.append(F.shape[0])
        return real(V, F, N, **kw)

    from meshlab_rnn import cascade

    monkeypatch.setattr(descriptors, "compute_descriptors", counting)  # the shared stages' (imported when run)
    monkeypatch.setattr(cascade, "compute_descriptors", counting)  # the specialists' own stages'
    return calls


def test_an_all_cad_gate_gives_the_cad_specialist_alone(experts, tiny_router):
    Vn, _, F = unseen_shape(seed=4)
    out, N = _shared(experts, tiny_router, _gate(80.0)).denoise(Vn, F, return_normals=True)
    ref, Nref = experts["cad"].denoise(Vn, F, return_normals=True)
    np.testing.assert_allclose(N, Nref, rtol=0, atol=1e-14)  # renormalised blends: rounding only
    np.testing.assert_allclose(out, ref, atol=1e-9)


def test_an_all_organic_gate_gives_the_organic_specialist_alone(experts, tiny_router):
    Vn, _, F = unseen_shape(seed=5)
    out, N = _shared(experts, tiny_router, _gate(-80.0)).denoise(Vn, F, return_normals=True)
    ref, Nref = experts["organic"].denoise(Vn, F, return_normals=True)
    np.testing.assert_allclose(N, Nref, rtol=0, atol=1e-14)
    np.testing.assert_allclose(out, ref, atol=1e-9)


def test_one_descriptor_per_stage_where_separate_specialists_compute_two(experts, tiny_router, monkeypatch):
    Vn, _, F = unseen_shape(seed=6)
    calls = _count_descriptors(monkeypatch)
    gate = _gate(0.2, seed=1)
    _shared(experts, tiny_router, gate).denoise(Vn, F)
    assert calls == [F.shape[0]] * 2  # two stages, one descriptor each
    calls.clear()
    RoutedDenoiser(experts=experts, router=tiny_router, gate=_gate(0.2, seed=1, stage="last")).denoise(Vn, F)
    assert calls == [F.shape[0]] * 4  # two specialists, two stages each


def test_every_stage_filters_the_blend(experts, tiny_router):
    """The second stage reads the first stage's blend: its descriptor is the blend's, not either specialist's."""
    Vn, _, F = unseen_shape(seed=7)
    gate = _gate(0.2, seed=1)
    model = _shared(experts, tiny_router, gate)
    ctx, V = MeshContext.entry(Vn, F, None)
    feats, _, out, p = run_shared(model, V, ctx, trusted_route_features)
    assert 0.05 < p.min() and p.max() < 0.95  # a real blend
    # by hand: stage 1 from the input's descriptor, the blend, one step of the mesh, stage 2 from the blend
    org, cad = experts["organic"], experts["cad"]
    N0 = unit_face_normals(V, F)[0]
    d1 = org.stage_descriptors(V, ctx, 1)
    No, Nc = org.predict_stage(0, d1), cad.predict_stage(0, d1)
    np.testing.assert_array_equal(gate.weights_for(ctx, N0, No, Nc, feats), p)
    blend = p[:, None] * Nc + (1 - p[:, None]) * No
    blend /= np.linalg.norm(blend, axis=1, keepdims=True)
    V1, N1 = org.next_stage_input(V, ctx, blend)  # both specialists step alike (shares_stages)
    d2 = descriptors.compute_descriptors(V1, F, N1, kind=org.stages_[1]["kind"], config=org.descriptor_config_,
                                         context=ctx, scale=_scale(V, ctx))
    No2, Nc2 = org.predict_stage(1, d2), cad.predict_stage(1, d2)
    blend2 = p[:, None] * Nc2 + (1 - p[:, None]) * No2
    blend2 /= np.linalg.norm(blend2, axis=1, keepdims=True)
    for name, N2 in (("organic", No2), ("cad", Nc2)):  # each specialist's last normals and its anchor
        np.testing.assert_array_equal(out[name][0], V1)
        np.testing.assert_array_equal(out[name][1], N2)
    _, N, _, _ = blend_specialists(model, V, ctx, out, p)  # the blend of the last stage, as when they run apart
    np.testing.assert_allclose(N, blend2, rtol=0, atol=1e-15)


def _scale(V, ctx):
    from meshlab_rnn.geometry import mean_centroid_distance

    return mean_centroid_distance(V, ctx.F, context=ctx)


def test_a_shared_model_file_round_trips_and_older_readers_refuse_it(experts, tiny_router, tmp_path):
    Vn, _, F = unseen_shape(seed=8)
    model = _shared(experts, tiny_router, _gate(0.2, seed=1))
    path = tmp_path / "shared.npz"
    model.save(path)
    back = load_any(path)
    assert back.stages == "shared"
    np.testing.assert_array_equal(back.denoise(Vn, F), model.denoise(Vn, F))
    card = back.model_card()
    assert card["stages"] == "shared" and card["format_version"] == ROUTED_SHARED_VERSION
    # a separate mixture's card is as before: no "stages" entry, version 1
    separate = RoutedDenoiser(experts=experts, router=tiny_router, gate=_gate(0.2, seed=1, stage="last")).model_card()
    assert "stages" not in separate and separate["format_version"] == ROUTED_FORMAT_VERSION
    # a shared card that says version 1 is what a reader before issue 30 would run apart: it is refused here too
    with np.load(path) as z:
        arrays = dict(z)
    meta = json.loads(arrays["metadata"].tobytes())
    meta["format_version"] = ROUTED_FORMAT_VERSION
    arrays["metadata"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
    bad = tmp_path / "bad.npz"
    np.savez(bad, **arrays)
    with pytest.raises(ModelError, match="version"):
        load_any(bad)


def test_shared_stages_need_a_first_stage_gate_and_specialists_that_share_a_descriptor(experts, tiny_router, tiny_cascade):
    with pytest.raises(ModelError, match="first-stage gate"):
        _shared(experts, tiny_router, _gate(0.0, stage="last"))._check()
    other = CascadeDenoiser(**{**TINY_PARAMS, "descriptor": dict(sigma_r=(0.4, np.inf), checkpoints=(1, 2, 4))})
    other.__dict__.update({k: v for k, v in tiny_cascade.__dict__.items() if k.endswith("_") and k != "descriptor_config_"})
    other.descriptor_config_ = descriptors.DescriptorConfig(sigma_r=(0.4, np.inf), checkpoints=(1, 2, 4))
    assert not tiny_cascade.shares_stages(other)
    with pytest.raises(ModelError, match="same descriptor"):
        _shared({"cad": tiny_cascade, "organic": other}, tiny_router, _gate(0.0))._check()
    with pytest.raises(ModelError, match="stages must be one of"):
        RoutedDenoiser(experts=experts, router=tiny_router, gate=_gate(0.0), stages="both")._check()


def test_predict_stage_names_a_stage_out_of_range(tiny_cascade):
    from meshlab_rnn.validation import MeshValidationError

    V, F = icosphere(2)
    ctx = MeshContext(F, V.shape[0])
    d = tiny_cascade.stage_descriptors(ctx.trust(V), ctx, 1)
    with pytest.raises(MeshValidationError, match="stage must be below 2"):
        tiny_cascade.predict_stage(2, d)


def test_the_stage_descriptor_of_shared_stages_is_the_blends(experts, tiny_router):
    """The descriptor filter gives, for shared stages, what stage k reads: the earlier stages' blend's."""
    Vn, _, F = unseen_shape(seed=9)
    gate = _gate(0.2, seed=1)
    model = _shared(experts, tiny_router, gate)
    ctx, V = MeshContext.entry(Vn, F, None)
    d1 = model.stage_descriptors(V, ctx, 1)
    np.testing.assert_array_equal(d1.features, experts["cad"].stage_descriptors(V, ctx, 1).features)
    d2 = model.stage_descriptors(V, ctx, 2)
    feats = trusted_route_features(V, ctx)
    No, Nc = experts["organic"].predict_stage(0, d1), experts["cad"].predict_stage(0, d1)
    p = gate.weights_for(ctx, unit_face_normals(V, F)[0], No, Nc, feats)
    blend = p[:, None] * Nc + (1 - p[:, None]) * No
    blend /= np.linalg.norm(blend, axis=1, keepdims=True)
    V1, N1 = experts["cad"].next_stage_input(V, ctx, blend)
    ref = descriptors.compute_descriptors(V1, F, N1, kind=experts["cad"].stages_[1]["kind"],
                                          config=experts["cad"].descriptor_config_, context=ctx, scale=_scale(V, ctx))
    np.testing.assert_array_equal(d2.features, ref.features)
    from meshlab_rnn.validation import MeshValidationError

    with pytest.raises(MeshValidationError, match="at most 2"):
        model.stage_descriptors(V, ctx, 3)
    with pytest.raises(MeshValidationError, match="run apart"):
        RoutedDenoiser(experts=experts, router=tiny_router, gate=_gate(0.0, stage="last")).stage_descriptors(V, ctx, 1)


def test_the_descriptor_filter_of_a_shared_model_gives_the_shared_descriptor(experts, tiny_router, tmp_path):
    pymeshlab = pytest.importorskip("pymeshlab")
    from meshlab_rnn.stage_filters import compute_descriptor_rnn_per_face

    Vn, _, F = unseen_shape(seed=10)
    model = _shared(experts, tiny_router, _gate(0.2, seed=1))
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=Vn, face_matrix=F))
    out = compute_descriptor_rnn_per_face(ms, model, stage=2)
    ctx, V = MeshContext.entry(Vn, F, None)
    np.testing.assert_array_equal(out["descriptor"], model.stage_descriptors(V, ctx, 2).features)
    assert out["specialist"] is None


def test_a_specialist_whose_plan_ends_early_keeps_its_output_and_anchor(experts, tiny_router, monkeypatch):
    """The organic specialist's light-noise stop (one stage) beside a two-stage CAD one: the later stage
    computes one descriptor, only the CAD regressor reads it, and the organic output and anchor stay its first."""
    from meshlab_rnn.routing import with_inference_params

    light = with_inference_params(experts["organic"], light_below=1e9, light_stages=1)  # every mesh is light
    pair = {"organic": light, "cad": experts["cad"]}
    Vn, _, F = unseen_shape(seed=11)
    gate = _gate(0.2, seed=1)
    model = _shared(pair, tiny_router, gate)
    calls = _count_descriptors(monkeypatch)
    ctx, V = MeshContext.entry(Vn, F, None)
    feats, _, out, p = run_shared(model, V, ctx, trusted_route_features)
    assert calls == [F.shape[0]] * 2  # two stages (the CAD specialist's), one descriptor each
    d1 = experts["cad"].stage_descriptors(V, ctx, 1)
    No, Nc = light.predict_stage(0, d1), experts["cad"].predict_stage(0, d1)
    np.testing.assert_array_equal(out["organic"][0], V)  # its anchor: its one stage's input, the input mesh
    np.testing.assert_array_equal(out["organic"][1], No)
    assert out["organic"][2] == light.light_fidelity and out["cad"][2] is None
    assert not np.array_equal(out["cad"][0], V)  # the CAD specialist's second stage read the stepped mesh
    blend = p[:, None] * Nc + (1 - p[:, None]) * No
    blend /= np.linalg.norm(blend, axis=1, keepdims=True)
    V1, N1 = experts["cad"].next_stage_input(V, ctx, blend)
    np.testing.assert_array_equal(out["cad"][0], V1)
    V_out = model.denoise(Vn, F)
    assert V_out.shape == Vn.shape and np.isfinite(V_out).all()


def test_info_says_the_specialists_share_their_stages(experts, tiny_router, tmp_path, capsys):
    from meshlab_rnn.cli import main

    path = tmp_path / "shared.npz"
    _shared(experts, tiny_router, _gate(0.2, seed=1)).save(path)
    assert main(["info", "--model", str(path)]) == 0
    out = " ".join(capsys.readouterr().out.split())
    assert "at every stage" in out and "share each stage's descriptor" in out
    RoutedDenoiser(experts=experts, router=tiny_router, gate=_gate(0.2, seed=1, stage="last")).save(tmp_path / "apart.npz")
    assert main(["info", "--model", str(tmp_path / "apart.npz")]) == 0
    assert "at every stage" not in capsys.readouterr().out


def test_shared_stages_refuse_a_skipping_threshold_a_sure_gate_and_bad_arguments(experts, tiny_router):
    from meshlab_rnn.validation import MeshValidationError

    gate = _gate(0.2, seed=1)
    gate.threshold = 0.3
    with pytest.raises(ModelError, match="threshold must be 0"):
        _shared(experts, tiny_router, gate)._check()
    gate = _gate(0.2, seed=1)
    gate.sure = "clip"
    with pytest.raises(ModelError, match="sure 'blend'"):
        _shared(experts, tiny_router, gate)._check()
    Vn, _, F = unseen_shape(seed=12)
    ctx, V = MeshContext.entry(Vn, F, None)
    model = _shared(experts, tiny_router, _gate(0.2, seed=1))
    for bad in (0, 3):
        with pytest.raises(MeshValidationError, match="describe"):
            run_shared(model, V, ctx, trusted_route_features, describe=bad)
    with pytest.raises(MeshValidationError, match="desc must be a Descriptors"):
        experts["cad"].predict_stage(0, "x")
    d = experts["cad"].stage_descriptors(V, ctx, 1)
    short = descriptors.Descriptors(features=d.features[:, :-3], frames=d.frames)
    with pytest.raises(MeshValidationError, match="desc.features must have shape"):
        experts["cad"].predict_stage(0, short)
    with pytest.raises(MeshValidationError, match="other must be a CascadeDenoiser"):
        experts["cad"].shares_stages("x")


def test_a_card_with_an_unknown_stages_value_is_refused_by_name(experts, tiny_router, tmp_path):
    path = tmp_path / "shared.npz"
    _shared(experts, tiny_router, _gate(0.2, seed=1)).save(path)
    with np.load(path) as z:
        arrays = dict(z)
    for value, version in (("Shared", ROUTED_SHARED_VERSION), ("foo", ROUTED_FORMAT_VERSION)):
        meta = json.loads(arrays["metadata"].tobytes())
        meta["stages"], meta["format_version"] = value, version
        arrays["metadata"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
        bad = tmp_path / f"bad_{value}.npz"
        np.savez(bad, **arrays)
        with pytest.raises(ModelError, match="stages"):
            load_any(bad)
