"""The cascade's public stage API (issue 32, item 3): each method on its own, with known answers.

The mixture and the stage filters run a cascade only through these methods; each is checked
against what the cascade's own ``denoise`` / ``predict_normals`` give.
"""

from __future__ import annotations

import numpy as np
import pytest

from meshlab_rnn.descriptors import compute_descriptors
from meshlab_rnn.geometry import MeshContext, face_subset, mean_centroid_distance, unit_face_normals
from meshlab_rnn.validation import MeshValidationError

from model_fixtures import tiny_cascade, unseen_shape  # noqa: F401


@pytest.fixture(scope="module")
def mesh():
    Vn, _, F = unseen_shape()
    ctx, V = MeshContext.entry(Vn, F, None)
    return V, F, ctx


def test_run_stages_yields_each_stage_and_ends_at_predict_normals(tiny_cascade, mesh):
    V, F, ctx = mesh
    n = tiny_cascade.active_stage_count()
    assert n == len(tiny_cascade.stages_) == 2
    out = list(tiny_cascade.run_stages(V, ctx, n))
    assert [s for s, _, _ in out] == [0, 1]
    assert out[0][1] is V  # the first stage reads the input mesh itself
    assert not np.array_equal(out[1][1], V)  # the second one the mesh after the stage's Eq 13 steps
    for _, V_s, Np in out:
        assert V_s.shape == V.shape and Np.shape == F.shape
        np.testing.assert_allclose(np.linalg.norm(Np, axis=1), 1.0, atol=1e-12)
    np.testing.assert_array_equal(out[-1][2], tiny_cascade.predict_normals(V, F))


def test_run_stages_from_given_first_normals_skips_the_first_descriptor(tiny_cascade, mesh):
    V, F, ctx = mesh
    full = list(tiny_cascade.run_stages(V, ctx, 2))
    resumed = list(tiny_cascade.run_stages(V, ctx, 2, first=full[0][2]))
    np.testing.assert_array_equal(resumed[0][2], full[0][2])
    np.testing.assert_array_equal(resumed[1][2], full[1][2])


def test_final_update_of_the_last_stage_is_denoise(tiny_cascade, mesh):
    V, F, ctx = mesh
    stages, fidelity = tiny_cascade.run_active_stages(V, ctx)
    assert tiny_cascade.stage_plan(V, ctx) == (2, fidelity) and fidelity is None  # no light-noise stop set
    *_, (_, V_s, Np) = stages
    got = tiny_cascade.final_update(V_s, Np, ctx, original=V)
    np.testing.assert_array_equal(got, tiny_cascade.denoise(V, F))
    assert tiny_cascade.final_update(V_s, Np, ctx, cap=0) is V_s  # 0 skips the update


def test_stage_plan_stops_after_the_light_stages_below_the_noise_estimate(tiny_cascade, mesh):
    from meshlab_rnn.routing import with_inference_params

    V, _, ctx = mesh
    light = with_inference_params(tiny_cascade, light_below=90.0, light_stages=1, light_fidelity=0.2)  # a copy
    assert light.stage_plan(V, ctx) == (1, 0.2)
    assert tiny_cascade.stage_plan(V, ctx) == (2, None) and tiny_cascade.light_below is None


def test_stage_descriptors_are_what_each_stage_reads(tiny_cascade, mesh):
    V, F, ctx = mesh
    cfg, scale = tiny_cascade.descriptor_config_, mean_centroid_distance(V, F)
    d1 = tiny_cascade.stage_descriptors(V, ctx, 1)
    want1 = compute_descriptors(V, F, unit_face_normals(V, F)[0], kind=tiny_cascade.stages_[0]["kind"], config=cfg,
                                scale=scale)
    np.testing.assert_array_equal(d1.features, want1.features)
    np.testing.assert_array_equal(d1.frames, want1.frames)
    assert d1.features.shape == (F.shape[0], cfg.n_features)
    # stage 2 reads the mesh after stage 1's Eq 13 steps: its regressor on this descriptor is stage 2's output
    d2 = tiny_cascade.stage_descriptors(V, ctx, 2)
    assert d2.features.shape == d1.features.shape and not np.allclose(d2.features, d1.features)
    np.testing.assert_array_equal(tiny_cascade._predict_stage(tiny_cascade.stages_[1], d2),
                                  list(tiny_cascade.run_stages(V, ctx, 2))[1][2])
    with pytest.raises(MeshValidationError, match="stage must be at most 2"):
        tiny_cascade.stage_descriptors(V, ctx, 3)
    with pytest.raises(MeshValidationError, match="stage"):
        tiny_cascade.stage_descriptors(V, ctx, 0)


def test_first_chains_name_the_first_stages_range_filters(tiny_cascade):
    ring, requests = tiny_cascade.first_chains()
    cfg = tiny_cascade.descriptor_config_
    assert ring == cfg.ring
    assert requests == [(tiny_cascade.stages_[0]["kind"], cfg.checkpoints, cfg.sigma_s, 0.3)]  # inf needs no chain


def test_face_subset_known_answer():
    F = np.array([[0, 1, 2], [2, 1, 3], [3, 4, 5], [5, 4, 6]])
    F_sub, vertices = face_subset(F, np.array([False, True, True, False]))
    np.testing.assert_array_equal(vertices, [1, 2, 3, 4, 5])
    np.testing.assert_array_equal(F_sub, [[1, 0, 2], [2, 3, 4]])
    np.testing.assert_array_equal(vertices[F_sub], F[1:3])
