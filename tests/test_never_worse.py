"""Issue 25, "never worse than the input": the final update's edge weighting and self-check in the models.

Both are model parameters (CascadeDenoiser ``edge_weight``, ``edge_weight_above``, ``self_check``) stored in the
model card; a model file without them behaves as before. The self-check's fallback reaches the solve's
report, the log, the filter's result and the batch report.
"""

import copy

import numpy as np
import pytest

from meshlab_rnn.cascade import CascadeDenoiser
from meshlab_rnn.geometry import MeshContext
from meshlab_rnn.models import load_model
from meshlab_rnn.noise import gaussian_noise
from meshlab_rnn.routing import with_inference_params
from meshlab_rnn.vertex_update import solve_reports

from conftest import box


@pytest.fixture(scope="module")
def shipped():
    """The shipped default as it was before issue 25: its networks, without the edge weighting or the self-check."""
    model = copy.deepcopy(load_model(None))
    for e in model.experts.values():
        e.edge_weight, e.edge_weight_above, e.self_check, e.fallback = 0.0, 0.0, None, "input"
    return model


def test_the_shipped_default_carries_the_never_worse_update():
    for e in load_model(None).experts.values():
        assert (e.edge_weight, e.edge_weight_above, e.self_check, e.fallback) == (1.0, 0.1, 0.6, "smooth")


@pytest.fixture(scope="module")
def noisy_box():
    V, F = box(4)
    return gaussian_noise(V, F, level=0.3, seed=2), F


def test_old_cards_load_with_todays_update_and_new_ones_round_trip(shipped, tmp_path):
    cad = shipped.experts["cad"]
    card = cad.model_card()
    assert (card["params"]["edge_weight"], card["params"]["edge_weight_above"], card["params"]["self_check"]) == (0.0, 0.0, None)
    old = copy.deepcopy(card)
    for k in ("edge_weight", "edge_weight_above", "self_check"):
        del old["params"][k]  # a card written before issue 25
    arrays = cad.weight_arrays()
    again = CascadeDenoiser.from_arrays(arrays, old, "old.npz")
    assert (again.edge_weight, again.edge_weight_above, again.self_check) == (0.0, 0.0, None)
    new = with_inference_params(shipped, edge_weight=1.0, edge_weight_above=0.05, self_check=0.6)
    assert shipped.experts["cad"].self_check is None  # the original is unchanged
    path = new.save(tmp_path / "m.npz")
    back = load_model(path)
    for e in back.experts.values():
        assert (e.edge_weight, e.edge_weight_above, e.self_check) == (1.0, 0.05, 0.6)


def test_default_parameters_give_todays_output_to_the_bit(shipped, noisy_box):
    Vn, F = noisy_box
    today = shipped.denoise(Vn, F)
    # edge weighting gated off (no slivers in a box) and a self-check that passes: the same bits
    gated = with_inference_params(shipped, edge_weight=1.0, edge_weight_above=0.05, self_check=0.6)
    with solve_reports() as seen:
        out = gated.denoise(Vn, F)
    np.testing.assert_array_equal(out, today)
    assert seen[-1]["fallback"] is None and 0 < seen[-1]["self_check"] < 0.6


def test_self_check_falls_back_to_the_users_input_not_the_anchor(shipped, noisy_box, caplog):
    Vn, F = noisy_box
    strict = with_inference_params(shipped, self_check=1e-9)  # every result fails it
    with caplog.at_level("WARNING", logger="meshlab_rnn.vertex_update"), solve_reports() as seen:
        out = strict.denoise(Vn, F)
    np.testing.assert_array_equal(out, Vn)  # the mixture's anchor is a smoothed mesh: this is the input itself
    assert seen[-1]["fallback"] == "input" and seen[-1]["fallback_reason"] == "self-check"
    assert "returning the input positions unchanged" in caplog.text
    single = with_inference_params(shipped.experts["cad"], self_check=1e-9)
    np.testing.assert_array_equal(single.denoise(Vn, F), Vn)


def test_edge_weighting_applies_by_sliver_share(shipped):
    """Known answers (issue 31 item 12; it asserted only that the output changed by 1e-6): the weighting is on
    exactly from the mesh's sliver share (3/8 here) up, and then the output is the scale-free solve
    (``solve_vertices(edge_weight=1)``) of the mixture's own anchor and normals, to the bit; against the truth it
    is much closer than the squared-length solve on this stretched box (62.5 deg against 83.1, 72.9 noisy)."""
    from meshlab_rnn.metrics import mean_angular_error
    from meshlab_rnn.vertex_update import sliver_share, solve_vertices

    # a box whose faces are stretched 40:1 along x: every face a sliver
    V, F = box(4)
    V = V * np.array([40.0, 1.0, 1.0])
    Vn = gaussian_noise(V, F, level=0.2, seed=3)
    ctx = MeshContext(F, len(Vn))
    share = sliver_share(Vn, ctx)
    assert share == 0.375  # 72 of the 192 faces
    plain = shipped.denoise(Vn, F)
    on = with_inference_params(shipped, edge_weight=1.0, edge_weight_above=share).denoise(Vn, F)
    off = with_inference_params(shipped, edge_weight=1.0, edge_weight_above=np.nextafter(share, 1.0)).denoise(Vn, F)
    np.testing.assert_array_equal(off, plain)
    V_anchor, N, fidelity, share_cad = shipped._mix(Vn, ctx)
    lead = shipped.experts["cad" if share_cad >= 0.5 else "organic"]
    np.testing.assert_array_equal(plain, solve_vertices(V_anchor, F, N, fidelity=fidelity, robust=lead.robust))
    np.testing.assert_array_equal(on, solve_vertices(V_anchor, F, N, fidelity=fidelity, robust=lead.robust,
                                                     edge_weight=1.0, original=Vn))
    mae = {k: mean_angular_error(X, F, V) for k, X in (("noisy", Vn), ("plain", plain), ("on", on))}
    assert mae["on"] < mae["plain"] - 15 and mae["on"] < mae["noisy"] - 5  # 62.5, 83.1, 72.9 deg
    assert np.isfinite(on).all() and on.shape == Vn.shape


def test_inference_params_refuse_what_eq13_ignores(shipped):
    from meshlab_rnn import MeshValidationError

    eq13 = with_inference_params(shipped.experts["cad"], vertex_update="eq13")
    if eq13.light_below is None:
        with pytest.raises(MeshValidationError, match="self_check"):
            with_inference_params(eq13, self_check=0.5)
    with pytest.raises(MeshValidationError, match="edge_weight_above"):
        with_inference_params(shipped.experts["cad"], edge_weight_above=0.1)
    with pytest.raises(MeshValidationError, match="edge_weight"):
        with_inference_params(shipped, edge_weight=2.0)


def test_filter_and_batch_report_the_fallback(shipped, noisy_box, tmp_path):
    from meshlab_rnn import meshset_filters as mf
    from meshlab_rnn.batch import run_batch
    from meshlab_rnn.io import meshset_from_arrays, save_mesh

    Vn, F = noisy_box
    strict = with_inference_params(shipped, self_check=1e-9)
    res = mf.apply_coord_rnn_denoising(meshset_from_arrays((Vn, F)), strict)
    assert res["fallback"] == "input" and res["vertex_solve"]["fallback_reason"] == "self-check"
    assert res["moved_vertices"] == 0
    res = mf.apply_coord_rnn_denoising(meshset_from_arrays((Vn, F)), shipped)
    assert res["fallback"] is None and res["vertex_solve"]["self_check"] is None

    path = strict.save(tmp_path / "strict.npz")
    (tmp_path / "in").mkdir()
    save_mesh(tmp_path / "in" / "a.ply", Vn, F)
    rep = run_batch(tmp_path / "in", tmp_path / "out", jobs=0, model=str(path))
    (rec,) = rep.files
    assert rec.status == "ok" and rec.solve_fallback == "input" and rec.solve_self_check > 1e-9
    assert "self-check predicted harm" in rec.warning and "keeps the input's positions" in rec.warning
    assert rep.summary()["fallbacks"] == 1
    rep = run_batch(tmp_path / "in", tmp_path / "out2", jobs=0)
    assert rep.files[0].solve_fallback is None and rep.summary()["fallbacks"] == 0


# --- issue 25's gentler fallback: fallback="smooth" -------------------------------------------------------

@pytest.fixture(scope="module")
def fan_cylinder():
    """A CAD-export fan-capped cylinder (1k faces, most of them slivers), noisy: the self-check fires on it."""
    from meshlab_rnn.synth.lowpoly import cad_export_model

    V, F = cad_export_model("fan_cylinder", seed=0, target_faces=1000)
    return gaussian_noise(V, F, level=0.1, seed=1), F, V


def test_fallback_is_in_the_card_old_cards_return_the_input(shipped, tmp_path):
    cad = shipped.experts["cad"]
    card = cad.model_card()
    assert card["params"]["fallback"] == "input"
    old = copy.deepcopy(card)
    del old["params"]["fallback"]  # a card written before the smooth fallback
    assert CascadeDenoiser.from_arrays(cad.weight_arrays(), old, "old.npz").fallback == "input"
    new = with_inference_params(shipped, self_check=0.6, fallback="smooth")
    assert shipped.experts["cad"].fallback == "input"
    back = load_model(new.save(tmp_path / "m.npz"))
    assert all(e.fallback == "smooth" and e.self_check == 0.6 for e in back.experts.values())


def test_inference_params_refuse_a_fallback_without_a_self_check(shipped):
    from meshlab_rnn import MeshValidationError

    with pytest.raises(MeshValidationError, match="fallback"):
        with_inference_params(shipped, fallback="smooth")
    with pytest.raises(MeshValidationError, match="fallback"):
        with_inference_params(shipped, self_check=0.6, fallback="laplacian")
    with_inference_params(with_inference_params(shipped, self_check=0.6), fallback="smooth")  # set in turn: fine


def test_smooth_fallback_on_a_cad_export(shipped, fan_cylinder, caplog):
    from meshlab_rnn.metrics import mean_angular_error

    Vn, F, V = fan_cylinder
    kw = dict(edge_weight=1.0, edge_weight_above=0.1, self_check=0.6)
    with solve_reports() as seen:
        today = with_inference_params(shipped, **kw).denoise(Vn, F)
    assert seen[-1]["fallback"] == "input" and seen[-1]["smooth_check"] is None
    np.testing.assert_array_equal(today, Vn)
    with caplog.at_level("WARNING", logger="meshlab_rnn.vertex_update"), solve_reports() as seen:
        out = with_inference_params(shipped, fallback="smooth", **kw).denoise(Vn, F)
    info = seen[-1]
    assert info["fallback"] == "smooth" and info["fallback_reason"] == "self-check"
    assert info["self_check"] > 0.6 and info["smooth_check"] < info["self_check"]
    assert out.shape == Vn.shape and np.isfinite(out).all()
    assert mean_angular_error(out, F, V) < mean_angular_error(Vn, F, V) - 10  # much better than the input here
    assert "smoothed input meets the target normals better" in caplog.text


def test_filter_and_batch_report_the_smooth_fallback(shipped, fan_cylinder, tmp_path):
    from meshlab_rnn import meshset_filters as mf
    from meshlab_rnn.batch import run_batch
    from meshlab_rnn.io import meshset_from_arrays, save_mesh

    Vn, F, _ = fan_cylinder
    model = with_inference_params(shipped, edge_weight=1.0, edge_weight_above=0.1, self_check=0.6, fallback="smooth")
    res = mf.apply_coord_rnn_denoising(meshset_from_arrays((Vn, F)), model)
    assert res["fallback"] == "smooth" and res["vertex_solve"]["smooth_check"] < res["vertex_solve"]["self_check"]
    assert res["moved_vertices"] > 0
    path = model.save(tmp_path / "smooth.npz")
    (tmp_path / "in").mkdir()
    save_mesh(tmp_path / "in" / "a.ply", Vn, F)
    rep = run_batch(tmp_path / "in", tmp_path / "out", jobs=0, model=str(path))
    (rec,) = rep.files
    assert rec.status == "ok" and rec.solve_fallback == "smooth" and rec.solve_self_check > 0.6
    assert "self-check predicted harm" in rec.warning and "gentle cotangent smoothing" in rec.warning
    s = rep.summary()
    assert s["fallbacks"] == 1 and s["smooth_fallbacks"] == 1
    # the shipped default smooths it too; a model without the self-check has no smoothed fallbacks to count
    assert run_batch(tmp_path / "in", tmp_path / "out2", jobs=0).summary()["smooth_fallbacks"] == 1
    plain = shipped.save(tmp_path / "plain.npz")
    assert "smooth_fallbacks" not in run_batch(tmp_path / "in", tmp_path / "out3", jobs=0, model=str(plain)).summary()


def test_never_worse_table_counts_the_smooth_fallbacks():
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "benchmarks" / "never_worse.py"
    spec = importlib.util.spec_from_file_location("never_worse", path)
    nw = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(nw)
    row = dict(noisy=60.0, mixture=60.0, mesh_oracle=30.0)
    before = {"cadexport:a": row, "cadexport:b": row, "poly:c": dict(noisy=10.0, mixture=1.0, mesh_oracle=1.0)}
    after = {"cadexport:a": dict(row, mixture=30.0, mixture_fallback="smooth", mixture_self_check=0.9, mixture_smooth_check=0.5),
             "cadexport:b": dict(row, mixture_fallback="input", mixture_self_check=0.7, mixture_smooth_check=0.8),
             "poly:c": before["poly:c"]}
    text = "\n".join(nw.table(before, after))
    assert "| cadexport | 2 | 60.00 | 60.00 | 45.00 |" in text
    assert "fallbacks (2, 1 smoothed)" in text and "smoothed 30.00 at ratio 0.50" in text
    assert "smoothing refused at ratio 0.80" in text and "still worse than noisy (0)" in text


# --- issue 31 item 4: a non-finite solve returns the user's input, as every report says ----------------------

def _nan_cg(monkeypatch):
    import meshlab_rnn.vertex_update as vu

    def broken_cg(A, b, x0=None, **kw):
        return np.full_like(b, np.nan), 0

    monkeypatch.setattr(vu, "cg", broken_cg)


def test_a_non_finite_solve_returns_the_original_not_the_anchor(monkeypatch, caplog):
    from meshlab_rnn.geometry import face_normals
    from meshlab_rnn.vertex_update import solve_vertices

    _nan_cg(monkeypatch)
    V, F = box(4)
    Vn = gaussian_noise(V, F, level=0.3, seed=2)
    anchor = 0.5 * (V + Vn)  # a half-denoised anchor, != the user's input
    with caplog.at_level("WARNING", logger="meshlab_rnn.vertex_update"):
        X, info = solve_vertices(anchor, F, face_normals(V, F), original=Vn, return_info=True)
    np.testing.assert_array_equal(X, Vn)  # it was the anchor
    assert info["fallback"] == "input" and info["fallback_reason"] == "non-finite" and not info["converged"]
    assert "returning the input positions unchanged" in caplog.text


@pytest.mark.parametrize("checked", [False, True], ids=["no-self-check", "shipped-self-check"])
def test_a_non_finite_solve_in_the_models_returns_the_users_mesh(shipped, noisy_box, monkeypatch, checked):
    """The mixture's and a specialist's final solve start from an anchor (the blended, half-denoised mesh):
    a non-finite solve returned that anchor while reporting "input" (with or without the self-check)."""
    Vn, F = noisy_box
    model = load_model(None) if checked else shipped
    _nan_cg(monkeypatch)
    for m in (model, model.experts["cad"]):
        with solve_reports() as seen:
            out = m.denoise(Vn, F)
        np.testing.assert_array_equal(out, Vn)
        assert seen[-1]["fallback"] == "input" and seen[-1]["fallback_reason"] == "non-finite"


def test_filter_and_batch_say_what_a_non_finite_solve_returned(shipped, noisy_box, monkeypatch, tmp_path):
    from meshlab_rnn import meshset_filters as mf
    from meshlab_rnn.batch import run_batch
    from meshlab_rnn.io import load_mesh, meshset_from_arrays, save_mesh

    Vn, F = noisy_box
    _nan_cg(monkeypatch)
    ms = meshset_from_arrays((Vn, F))
    res = mf.apply_coord_rnn_denoising(ms, shipped)
    assert res["fallback"] == "input" and res["vertex_solve"]["fallback_reason"] == "non-finite"
    assert res["moved_vertices"] == 0 and res["max_displacement"] == 0.0
    np.testing.assert_array_equal(ms.current_mesh().vertex_matrix(), Vn)
    (tmp_path / "in").mkdir()
    save_mesh(tmp_path / "in" / "a.ply", Vn, F)
    rep = run_batch(tmp_path / "in", tmp_path / "out", jobs=0)
    (rec,) = rep.files
    assert rec.status == "ok" and rec.solve_fallback == "input"
    assert "non-finite" in rec.warning and "the output is the input, unchanged" in rec.warning
    np.testing.assert_array_equal(load_mesh(tmp_path / "out" / "a.ply")[0], load_mesh(tmp_path / "in" / "a.ply")[0])


def test_a_batch_report_is_strict_json_when_the_self_check_ratio_is_infinite(noisy_box, monkeypatch, tmp_path):
    """A solve that left no valid face has an infinite misfit ratio (issue 31 item 3); the batch report wrote it
    as ``Infinity``, which Python reads but strict JSON parsers (jq, JavaScript's JSON.parse) refuse. The ratio
    is recorded as null, the warning still names it."""
    import json

    import meshlab_rnn.vertex_update as vu
    from meshlab_rnn.batch import run_batch, write_report
    from meshlab_rnn.io import save_mesh

    # what misfit_ratio returns where no face counts (no face with a target of the reference is valid)
    monkeypatch.setattr(vu, "misfit_ratio", lambda *a, **kw: float("inf"))
    Vn, F = noisy_box
    (tmp_path / "in").mkdir()
    save_mesh(tmp_path / "in" / "a.ply", Vn, F)
    rep = run_batch(tmp_path / "in", tmp_path / "out", jobs=0)  # the shipped default self-checks
    (rec,) = rep.files
    assert rec.status == "ok" and rec.solve_fallback == "input" and rec.solve_self_check is None
    assert "misfit ratio inf" in rec.warning
    text = write_report(rep, tmp_path / "report.json").read_text()

    def refuse(name):
        raise ValueError(f"not strict JSON: {name}")

    files = json.loads(text, parse_constant=refuse)["files"]
    assert files[0]["solve_self_check"] is None


# --- issue 31 item 10: options another one switches off are refused at construction and at load ------------

def test_a_fallback_without_a_self_check_and_a_gate_without_edge_weight_are_refused(shipped, tmp_path):
    """Only with_inference_params refused them; CascadeDenoiser(...) and a loaded card took them and did nothing."""
    import json

    from meshlab_rnn import MeshValidationError
    from meshlab_rnn.cascade import ModelError

    with pytest.raises(MeshValidationError, match=r"fallback='smooth' has no effect with self_check=None"):
        CascadeDenoiser(vertex_update="solve", fallback="smooth")
    with pytest.raises(MeshValidationError, match=r"edge_weight_above=0.1 has no effect with edge_weight=0"):
        CascadeDenoiser(vertex_update="solve", edge_weight_above=0.1)
    CascadeDenoiser(vertex_update="solve", self_check=0.6, fallback="smooth", edge_weight=1.0, edge_weight_above=0.1)
    CascadeDenoiser(vertex_update="solve")  # the defaults: input fallback, no gate
    cad = shipped.experts["cad"]
    for key, value, argument in (("fallback", "smooth", "fallback"), ("edge_weight_above", 0.1, "edge_weight_above")):
        card = copy.deepcopy(cad.model_card())
        card["params"][key] = value  # self_check None, edge_weight 0 in this card
        with pytest.raises(ModelError, match=argument) as err:
            CascadeDenoiser.from_arrays(cad.weight_arrays(), card, "m.npz")
        assert "\n" not in str(err.value) and "has no effect" in str(err.value)
    # a saved model file (a routed one) with such a card: refused at load, naming the argument
    from meshlab_rnn.models.files import read_model_file, write_npz

    path = with_inference_params(shipped, self_check=0.6, fallback="smooth").save(tmp_path / "m.npz")
    _, arrays, card = read_model_file(path)
    for part in card["experts"].values():
        part["params"]["self_check"] = None  # a card that says smooth fallback, no self-check
    arrays = dict(arrays, metadata=np.frombuffer(json.dumps(card).encode(), dtype=np.uint8))
    bad = write_npz(tmp_path / "bad.npz", arrays)
    with pytest.raises(ModelError, match="fallback='smooth' has no effect with self_check=None"):
        load_model(bad)
    # with_inference_params turning the weighting off must say what else to turn off
    with pytest.raises(MeshValidationError, match="edge_weight_above"):
        with_inference_params(load_model(None), edge_weight=0.0)
    off = with_inference_params(load_model(None), edge_weight=0.0, edge_weight_above=0.0)
    assert all(e.edge_weight == 0.0 and e.edge_weight_above == 0.0 for e in off.experts.values())


# --- issue 31 item 11: what the self-check compares, as docs/robustness.md says it -----------------------------

def test_a_clean_mesh_is_moved_to_the_predicted_normals_and_the_check_passes():
    """docs/robustness.md said a clean mesh "comes back unchanged". Measured with the shipped default: a clean
    box(6) moves by 6.7% of its diagonal (12.9 deg of normal error), a clean low-poly torus gets 5.4 deg; the
    self-check passes on both (ratios 0.08 and 0.39): it compares with the predicted normals, not the truth."""
    from pathlib import Path

    from meshlab_rnn.metrics import mean_angular_error
    from meshlab_rnn.synth.lowpoly import quad_model

    model = load_model(None)
    for (V, F), moved, mae, blend in ((box(6), 0.01, 2.0, True), (quad_model("torus", seed=0, target_faces=1000), None, 5.0, False)):
        with solve_reports() as seen:
            X = model.denoise(V, F)
        info = seen[-1]
        assert info["fallback"] is None and info["self_check"] < 0.6
        assert mean_angular_error(X, F, V) > mae
        if moved is not None:
            assert np.linalg.norm(X - V, axis=1).max() > moved * np.linalg.norm(V.max(0) - V.min(0))
        # issue 31's detail check keeps a quarter of the box's change (12.9 -> 2.5 deg), not the torus's
        assert (info["detail_blend"] is not None) == blend
        if blend:
            assert mean_angular_error(X, F, V) < 5.0
    doc = (Path(__file__).resolve().parents[1] / "docs" / "robustness.md").read_text()
    assert "comes back unchanged" not in doc and "not with the truth" in doc
