"""Coarse levels of the face graph (issue 30 item 1): known answers, reach, features, invariance."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from conftest import box, filter_bank, grid, icosphere, normal_mae, rotation

from meshlab_rnn.coarse import MAX_ANGLE, coarse_chain, coarse_filter, coarse_levels
from meshlab_rnn.descriptors import DescriptorConfig, compute_descriptors
from meshlab_rnn.geometry import face_normals
from meshlab_rnn.noise import gaussian_noise
from meshlab_rnn.validation import MeshValidationError


def test_every_face_has_one_aggregate_and_each_level_is_smaller():
    V, F = icosphere(4)
    bank = filter_bank(V, F)
    levels = coarse_levels(bank, V, bank.unit_normals, levels=3)
    sizes = [len(F)] + [lv.n_aggregates for lv in levels]
    assert all(a > 3 * b for a, b in zip(sizes, sizes[1:]))  # standard aggregation: a node and its neighbours
    for lv in levels:
        assert lv.of_face.shape == (len(F),) and lv.of_face.min() == 0 and lv.of_face.max() == lv.n_aggregates - 1
        assert len(np.unique(lv.of_face)) == lv.n_aggregates  # no empty aggregate
        np.testing.assert_allclose(lv.areas.sum(), bank.areas.sum(), rtol=1e-12)
        # each aggregate weighs itself by its area (relative to the mean)
        np.testing.assert_allclose(lv.weights.diagonal(), lv.areas / lv.areas.mean())
    # each level nests in the one below: the faces of one level-1 aggregate share their level-2 aggregate
    first, second = levels[0].of_face, levels[1].of_face
    assert all(len(np.unique(second[first == a])) == 1 for a in range(0, levels[0].n_aggregates, 7))


def test_no_aggregate_crosses_a_sharp_edge():
    V, F = box(8)
    N = face_normals(V, F)
    bank = filter_bank(V, F)
    for lv in coarse_levels(bank, V, N, levels=2):
        for a in range(lv.n_aggregates):
            members = N[lv.of_face == a]
            assert np.abs(members - members[0]).max() < 1e-9  # one side of the box each
    # without the strength test (180 degrees) the aggregates do cross the box's edges
    mixed = coarse_levels(bank, V, N, levels=1, max_angle=180.0)[0]
    assert any(np.abs(N[mixed.of_face == a] - N[mixed.of_face == a][0]).max() > 0.5 for a in range(mixed.n_aggregates))


def test_clean_flat_normals_are_a_fixed_point():
    V, F = grid(12)
    bank = filter_bank(V, F)
    level = coarse_levels(bank, V, bank.unit_normals, levels=1)[0]
    for sr in (0.3, math.inf):
        np.testing.assert_allclose(coarse_filter(bank, bank.unit_normals, level, sigma_r=sr, passes=20),
                                   bank.unit_normals, atol=1e-12)
    # no passes: the coarse change is zero, the normals come back
    Vn = gaussian_noise(V, F, level=0.3, seed=0)
    b = filter_bank(Vn, F)
    lv = coarse_levels(b, Vn, b.unit_normals, levels=1)[0]
    np.testing.assert_allclose(coarse_filter(b, b.unit_normals, lv, sigma_r=0.4, passes=0), b.unit_normals, atol=1e-12)


def test_the_coarse_correction_reaches_noise_that_the_fine_filter_does_not():
    V, F = icosphere(5)
    Nc = face_normals(V, F)
    Vn = gaussian_noise(V, F, level=0.3, seed=2, correlation_length=4)
    bank = filter_bank(Vn, F)
    fine16 = bank.smooth_steps(bank.unit_normals, sigma_s=1.0, iterations=16)
    level = coarse_levels(bank, Vn, fine16, levels=1)[0]
    corrected = coarse_filter(bank, fine16, level, sigma_r=math.inf, passes=16)
    fine64 = bank.smooth_steps(bank.unit_normals, sigma_s=1.0, iterations=64)
    # noise correlated over 4 edges: 16 coarse passes on top of 16 fine ones remove about what 64 fine passes do
    assert normal_mae(corrected, Nc) < 0.8 * normal_mae(fine16, Nc)
    assert normal_mae(corrected, Nc) < 1.1 * normal_mae(fine64, Nc)


def test_a_chain_reads_off_what_each_pass_count_gives_alone():
    V, F = icosphere(3)
    Vn = gaussian_noise(V, F, level=0.3, seed=6, correlation_length=3)
    bank = filter_bank(Vn, F)
    level = coarse_levels(bank, Vn, bank.unit_normals, levels=1)[0]
    for sr in (0.4, math.inf):
        chain = coarse_chain(bank, bank.unit_normals, level, sigma_r=sr, checkpoints=(0, 3, 16))
        for k, X in zip((0, 3, 16), chain):
            np.testing.assert_array_equal(X, coarse_filter(bank, bank.unit_normals, level, sigma_r=sr, passes=k))


def test_the_range_term_keeps_sharp_edges():
    V, F = box(10)
    Nc = face_normals(V, F)
    Vn = gaussian_noise(V, F, level=0.2, seed=3)
    bank = filter_bank(Vn, F)
    fine = bank.bilateral(bank.unit_normals, sigma_s=1.0, sigma_r=0.3, iterations=16)
    level = coarse_levels(bank, Vn, fine, levels=1)[0]
    feature = normal_mae(coarse_filter(bank, fine, level, sigma_r=0.3, passes=32), Nc)
    gaussian = bank.smooth_steps(bank.unit_normals, sigma_s=1.0, iterations=16)
    plain = normal_mae(coarse_filter(bank, gaussian, level, sigma_r=math.inf, passes=32), Nc)
    assert feature < 0.3 * plain and feature < normal_mae(bank.unit_normals, Nc) / 5


@settings(max_examples=8, deadline=None)
@given(angle=st.floats(0.1, 3.0), seed=st.integers(0, 1000))
def test_rotating_the_mesh_rotates_the_result_and_nothing_is_nan(angle, seed):
    V, F = icosphere(2)
    Vn = gaussian_noise(V, F, level=0.4, seed=seed)
    R = rotation((1.0, -2.0, 0.5), angle)

    def run(Vx):
        b = filter_bank(Vx, F)
        lv = coarse_levels(b, Vx, b.unit_normals, levels=2)
        return lv, coarse_filter(b, b.unit_normals, lv[1], sigma_r=0.4, passes=8)

    lv_a, X = run(Vn)
    lv_b, Y = run(Vn @ R.T)
    assert np.isfinite(X).all() and np.allclose(np.linalg.norm(X, axis=1), 1.0)
    # dot products decide the aggregates: the same ones, in any orientation
    np.testing.assert_array_equal(lv_a[1].of_face, lv_b[1].of_face)
    np.testing.assert_allclose(Y, X @ R.T, atol=1e-4)  # float32 passes


def test_a_degenerate_face_gives_no_nan():
    V, F = icosphere(2)
    V = V.copy()
    V[F[0, 1]] = V[F[0, 0]]
    bank = filter_bank(V, F)
    level = coarse_levels(bank, V, bank.unit_normals, levels=2)[1]
    X = coarse_filter(bank, face_normals(V, F), level, sigma_r=0.4, passes=8)
    assert np.isfinite(X).all() and np.allclose(np.linalg.norm(X, axis=1), 1.0)


def test_bad_arguments_are_refused_by_name():
    V, F = icosphere(1)
    bank = filter_bank(V, F)
    level = coarse_levels(bank, V, bank.unit_normals, levels=1)[0]
    with pytest.raises(MeshValidationError, match="levels"):
        coarse_levels(bank, V, bank.unit_normals, levels=0)
    with pytest.raises(MeshValidationError, match="max_angle"):
        coarse_levels(bank, V, bank.unit_normals, levels=1, max_angle=0.0)
    with pytest.raises(MeshValidationError, match="guide"):
        coarse_levels(bank, V, bank.unit_normals[:-1], levels=1)
    with pytest.raises(MeshValidationError, match="passes"):
        coarse_filter(bank, bank.unit_normals, level, sigma_r=0.4, passes=-1)
    with pytest.raises(MeshValidationError, match="sigma_r"):
        coarse_filter(bank, bank.unit_normals, level, sigma_r=0.0, passes=1)
    for bad in ((4, 2), (), (1.5,), "8"):
        with pytest.raises(MeshValidationError, match="checkpoints"):
            coarse_chain(bank, bank.unit_normals, level, sigma_r=0.4, checkpoints=bad)
    for bad in (True, np.bool_(True), "0.4"):
        with pytest.raises(MeshValidationError, match="sigma_r"):
            coarse_filter(bank, bank.unit_normals, level, sigma_r=bad, passes=1)
    # a level of another mesh is refused by name, not met with an index error
    V2, F2 = icosphere(2)
    other = coarse_levels(filter_bank(V2, F2), V2, face_normals(V2, F2), levels=1)[0]
    with pytest.raises(MeshValidationError, match="level"):
        coarse_filter(bank, bank.unit_normals, other, sigma_r=0.4, passes=1)
    with pytest.raises(MeshValidationError, match="N"):
        coarse_filter(bank, bank.unit_normals[:-1], level, sigma_r=0.4, passes=1)
    assert 0 < MAX_ANGLE < 90


def test_descriptor_members_are_appended_and_the_rest_is_unchanged():
    V, F = box(6)
    Vn = gaussian_noise(V, F, level=0.3, seed=4)
    base = DescriptorConfig(sigma_r=(0.2, math.inf))
    more = DescriptorConfig(sigma_r=(0.2, math.inf), coarse=((1, 0.2, 16), (2, math.inf, 8)))
    assert more.n_normals == base.n_normals + 2
    assert more.member_names()[-2:] == ["coarse1 bilateral sigma_r=0.2 x16", "coarse2 gaussian x8"]
    a = compute_descriptors(Vn, F, config=base)
    b = compute_descriptors(Vn, F, config=more)
    np.testing.assert_array_equal(b.frames, a.frames)
    np.testing.assert_array_equal(b.features[:, : base.n_features], a.features)
    # the new members, rotated back to world coordinates, are the coarse corrections of the chains' last checkpoints
    bank = filter_bank(Vn, F)
    last = {0.2: bank.bilateral(bank.unit_normals, sigma_s=1.0, sigma_r=0.2, iterations=16),
            math.inf: bank.gaussian(16, sigma_s=1.0)}
    levels = coarse_levels(bank, Vn, last[0.2], levels=2)
    for k, (lv, sr, passes) in enumerate(more.coarse):
        local = b.features[:, base.n_features + 3 * k: base.n_features + 3 * k + 3].astype(np.float64)
        world = np.einsum("mji,mj->mi", b.frames, local)
        np.testing.assert_allclose(world, coarse_filter(bank, last[sr], levels[lv - 1], sigma_r=sr, passes=passes),
                                   atol=1e-3)


def test_the_option_round_trips_and_old_cards_read_without_it():
    cfg = DescriptorConfig(sigma_r=(0.2, math.inf), coarse=((1, 0.2, 16), (1, math.inf, 64)))
    d = cfg.to_dict()
    assert d["coarse"] == [[1, 0.2, 16], [1, "inf", 64]]
    assert DescriptorConfig.from_dict(d) == cfg
    assert "coarse" not in DescriptorConfig().to_dict()  # every model file so far: as it was
    for bad in ((1, 0.3, 16), (0, 0.2, 16), (9, 0.2, 16), (1, 0.2, 0), (1.5, 0.2, 4), (True, 0.2, 4), (1, 0.2), "x"):
        with pytest.raises(MeshValidationError, match="coarse"):
            DescriptorConfig(sigma_r=(0.2, math.inf), coarse=(bad,))
    with pytest.raises(MeshValidationError, match="coarse"):
        DescriptorConfig(coarse=5)
    with pytest.raises(MeshValidationError, match="twice"):
        DescriptorConfig(sigma_r=(0.2, math.inf), coarse=((1, 0.2, 16), (1, 0.2, 16)))
    # numpy integers are integers
    assert DescriptorConfig(sigma_r=(0.2, math.inf), coarse=((np.int64(1), 0.2, np.int32(8)),)).coarse == ((1, 0.2, 8),)


def test_the_compiled_kernels_and_numpy_agree_to_float32_rounding(monkeypatch):
    from test_fast_paths import _kernels_or_fail

    import meshlab_rnn.coarse as coarse

    kernels = _kernels_or_fail()
    V, F = box(8)
    Vn = gaussian_noise(V, F, level=0.3, seed=9, correlation_length=2)
    bank = filter_bank(Vn, F)
    fine = bank.bilateral(bank.unit_normals, sigma_s=1.0, sigma_r=0.3, iterations=8)
    level = coarse_levels(bank, Vn, fine, levels=1)[0]
    calls = []
    real = kernels.range_mean

    def counted(*a, **k):
        calls.append(1)
        return real(*a, **k)

    monkeypatch.setattr(kernels, "range_mean", counted)
    for sr in (0.3, math.inf):
        compiled = coarse_chain(bank, fine, level, sigma_r=sr, checkpoints=(4, 16))
        with monkeypatch.context() as m:
            m.setattr(coarse._jit, "kernels", lambda: None)
            plain = coarse_chain(bank, fine, level, sigma_r=sr, checkpoints=(4, 16))
        for a, b in zip(compiled, plain):
            np.testing.assert_allclose(a, b, atol=2e-5)
    assert len(calls) == 4  # the compiled spread ran, once per read-off


def test_meshes_without_a_strong_pair_get_one_aggregate_a_face_and_no_warning():
    import warnings

    # one triangle, and an icosahedron: every dihedral angle above MAX_ANGLE, so no two faces join
    V = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])
    F = np.array([[0, 1, 2]])
    Vi, Fi = icosphere(0)
    for Vx, Fx in ((V, F), (Vi, Fi)):
        bank = filter_bank(Vx, Fx)
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            levels = coarse_levels(bank, Vx, bank.unit_normals, levels=3)
            for lv in levels:
                assert lv.n_aggregates == len(Fx)  # no empty aggregate, level after level
                assert np.isfinite(lv.weights.data).all()
            X = coarse_filter(bank, bank.unit_normals, levels[-1], sigma_r=0.3, passes=4)
        np.testing.assert_allclose(X, bank.unit_normals, atol=1e-6)  # nothing to average with


def test_a_tiny_range_sigma_keeps_every_normal_and_the_paths_agree(monkeypatch):
    import meshlab_rnn.coarse as coarse

    V, F = icosphere(2)
    Vn = gaussian_noise(V, F, level=0.3, seed=12)
    bank = filter_bank(Vn, F)
    level = coarse_levels(bank, Vn, bank.unit_normals, levels=1)[0]
    X = coarse_filter(bank, bank.unit_normals, level, sigma_r=1e-25, passes=4)
    with monkeypatch.context() as m:
        m.setattr(coarse._jit, "kernels", lambda: None)
        Y = coarse_filter(bank, bank.unit_normals, level, sigma_r=1e-25, passes=4)
    # only equal normals have weight: each aggregate and each face keeps its own
    np.testing.assert_allclose(X, bank.unit_normals, atol=1e-6)
    np.testing.assert_allclose(Y, bank.unit_normals, atol=1e-6)
