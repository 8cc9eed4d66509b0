"""Issue 31 item 5: the final solve's second self-check, for low-poly models (``detail_check``).

A denoiser that removed noise leaves a white residual; one that took detail one or two faces wide
for noise leaves a residual that neighbouring vertices share. On meshes of at most
``DETAIL_FACES`` faces such a result goes part of the way back to the input.
"""

import copy

import numpy as np
import pytest

from meshlab_rnn import MeshValidationError
from meshlab_rnn import vertex_update as vu
from meshlab_rnn.cascade import CascadeDenoiser
from meshlab_rnn.geometry import face_normals, mean_edge_length, vertex_normals
from meshlab_rnn.metrics import mean_angular_error
from meshlab_rnn.models import load_model
from meshlab_rnn.noise import correlated_field, gaussian_noise
from meshlab_rnn.routing import with_inference_params

from conftest import icosphere


def _residual(V, F, r):
    """``V`` moved by ``r`` (n,) mean edge lengths along its vertex normals."""
    return V - vertex_normals(V, F) * (r * mean_edge_length(V, F))[:, None]


def test_residual_detail_known_answers():
    V, F = icosphere(3)
    assert vu.residual_detail(V, V, F) == {"residual_rms": 0.0, "residual_rho": 0.0, "residual_detail": 0.0}
    white = np.random.default_rng(0).standard_normal(V.shape[0]) * 0.2
    s = vu.residual_detail(V, _residual(V, F, white), F)
    assert s["residual_rms"] == pytest.approx(np.sqrt(np.mean(white**2)), rel=1e-9)
    assert abs(s["residual_rho"]) < 0.1  # white: neighbours do not share it
    smooth = correlated_field(V, F, length=4.0, seed=1) * 0.2  # a bump several edges wide
    s = vu.residual_detail(V, _residual(V, F, smooth), F)
    assert s["residual_rms"] == pytest.approx(0.2, rel=1e-9) and s["residual_rho"] > 0.8
    assert s["residual_detail"] == pytest.approx(0.2 * np.sqrt(s["residual_rho"]))
    with pytest.raises(MeshValidationError, match="V_result"):
        vu.residual_detail(V, V[:-1], F)


def _flattening(V, F):
    """A solve target that takes the sphere's curvature for noise: every face normal pulled towards +z."""
    N = face_normals(V, F) + np.array([0.0, 0.0, 1.5])
    return N / np.linalg.norm(N, axis=1, keepdims=True)


def test_a_result_that_removed_shared_detail_goes_part_of_the_way_back():
    V, F = icosphere(2)  # 320 faces
    N = _flattening(V, F)
    X, info = vu.solve_vertices(V, F, N, fidelity=0.01, return_info=True)
    Y, info_y = vu.solve_vertices(V, F, N, fidelity=0.01, detail_check=True, return_info=True)
    s = vu.residual_detail(V, X, F)
    assert s["residual_rms"] > vu.DETAIL_RMS and s["residual_rho"] > vu.DETAIL_RHO  # the case this is for
    a = max(vu.DETAIL_FLOOR, 1.0 - vu.DETAIL_SLOPE * (s["residual_rho"] - vu.DETAIL_RHO))
    assert info["detail_blend"] is None and info_y["detail_blend"] == pytest.approx(a)
    assert info_y["residual_rho"] == pytest.approx(s["residual_rho"])
    np.testing.assert_allclose(Y, V + a * (X - V), atol=1e-12)


def test_white_noise_removal_is_kept_to_the_bit():
    V, F = icosphere(3)
    Vn = gaussian_noise(V, F, level=0.3, seed=4)
    N = face_normals(V, F)  # the truth: what is removed is the (white) noise
    X = vu.solve_vertices(Vn, F, N, fidelity=0.01)
    Y, info = vu.solve_vertices(Vn, F, N, fidelity=0.01, detail_check=True, return_info=True)
    assert info["detail_blend"] is None and info["residual_rho"] < vu.DETAIL_RHO
    np.testing.assert_array_equal(X, Y)


def test_meshes_above_the_face_cap_and_fallbacks_are_left_alone():
    V, F = icosphere(4)  # 5,120 faces > DETAIL_FACES
    assert len(F) > vu.DETAIL_FACES
    N = _flattening(V, F)
    X = vu.solve_vertices(V, F, N, fidelity=0.01)
    Y, info = vu.solve_vertices(V, F, N, fidelity=0.01, detail_check=True, return_info=True)
    np.testing.assert_array_equal(X, Y)
    assert info["detail_blend"] is None and info["residual_rho"] is None
    V2, F2 = icosphere(2)  # a self-check that already returned the input: nothing to blend
    Y2, info2 = vu.solve_vertices(V2, F2, _flattening(V2, F2), fidelity=0.01, self_check=1e-6, detail_check=True,
                                  return_info=True)
    assert info2["fallback"] == "input" and info2["detail_blend"] is None
    np.testing.assert_array_equal(Y2, V2)


def test_the_check_follows_the_self_check_unless_set_and_is_an_inference_setting():
    model = load_model(None)
    for e in model.experts.values():  # the shipped default: on, through its self-check
        assert e.detail_check is None and e.self_check is not None
    off = with_inference_params(model, detail_check=False)
    assert all(e.detail_check is False for e in off.experts.values())
    assert all(e.detail_check is None for e in model.experts.values())  # the original is unchanged
    with pytest.raises(MeshValidationError, match="detail_check"):
        with_inference_params(model, detail_check="yes")
    assert CascadeDenoiser().detail_check is None


def test_the_shipped_default_is_not_worse_than_a_decimated_organic_input():
    """A lowpoly2-tune kind of case (an organic shape decimated to 600 faces, noise 0.1): the default
    without the check made it worse than its noisy input (17.9 deg against 11.1 on validation)."""
    from meshlab_rnn.synth.lowpoly import decimated_model
    from meshlab_rnn.synth.shapes import organic_shape
    from meshlab_rnn.vertex_update import solve_reports

    V, F = decimated_model(*organic_shape(7, target_faces=8000), target_faces=600)
    Vn = gaussian_noise(V, F, level=0.1, seed=np.random.default_rng(7))
    model = load_model(None)
    off = with_inference_params(model, detail_check=False)
    noisy = mean_angular_error(Vn, F, V)
    before = mean_angular_error(off.denoise(Vn, F), F, V)
    with solve_reports() as reps:
        after = mean_angular_error(model.denoise(Vn, F), F, V)
    assert reps[-1]["detail_blend"] is not None and after < min(noisy, before)
    print(f"noisy {noisy:.2f} without the check {before:.2f} with it {after:.2f}")


def test_the_filter_and_the_batch_report_say_where_the_check_acted(tmp_path):
    import json

    import pymeshlab

    from meshlab_rnn import meshset_filters as mf
    from meshlab_rnn.batch import run_batch, write_report
    from meshlab_rnn.io import save_mesh
    from meshlab_rnn.synth.lowpoly import decimated_model
    from meshlab_rnn.synth.shapes import organic_shape

    V, F = decimated_model(*organic_shape(7, target_faces=8000), target_faces=600)
    Vn = gaussian_noise(V, F, level=0.1, seed=np.random.default_rng(7))
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(Vn, F))
    res = mf.apply_coord_rnn_denoising(ms)
    assert res["vertex_solve"]["detail_blend"] is not None and res["fallback"] is None
    (tmp_path / "in").mkdir()
    save_mesh(tmp_path / "in" / "lowpoly.ply", Vn, F)
    report = run_batch(tmp_path / "in", tmp_path / "out")
    row = report.files[0]
    assert row.status == "ok" and row.solve_detail_blend == pytest.approx(res["vertex_solve"]["detail_blend"], abs=1e-4)
    assert "detail taken for noise" in row.warning and report.summary()["detail_blends"] == 1
    write_report(report, tmp_path / "r.json")
    assert json.loads((tmp_path / "r.json").read_text())["files"][0]["solve_detail_blend"] == row.solve_detail_blend
