"""Implicit screened diffusion of face normals (issue 30 item 1): known answers, reach, features, invariance."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from conftest import box, filter_bank, grid, icosphere, normal_mae, rotation

from meshlab_rnn.descriptors import DescriptorConfig, compute_descriptors
from meshlab_rnn.diffusion import diffusion_system, implicit_diffusion
from meshlab_rnn.geometry import face_normals
from meshlab_rnn.noise import gaussian_noise
from meshlab_rnn.validation import MeshValidationError


def test_the_system_holds_constants_and_is_symmetric_positive_definite():
    V, F = icosphere(2)
    V = gaussian_noise(V, F, level=0.3, seed=0)
    bank = filter_bank(V, F)
    for sr in (0.3, math.inf):
        A, d = diffusion_system(bank, bank.unit_normals, t=7.0, sigma_r=sr)
        assert abs(A - A.T).max() < 1e-12
        # (1 + t) D 1 - t W 1 = d: a constant field is a fixed point of the diffusion
        np.testing.assert_allclose(A @ np.ones(A.shape[0]), d, rtol=1e-12, atol=1e-12)
        assert (d > 0).all() and np.linalg.eigvalsh(A.toarray()).min() > 0


def test_constant_normals_come_back_and_a_tiny_time_changes_nothing():
    V, F = grid(8)
    bank = filter_bank(V, F)
    for t in (0.5, 50.0):
        np.testing.assert_allclose(implicit_diffusion(bank, bank.unit_normals, t=t), bank.unit_normals, atol=1e-9)
    Vn = gaussian_noise(*icosphere(2), level=0.3, seed=1)
    F2 = icosphere(2)[1]
    bank = filter_bank(Vn, F2)
    X = implicit_diffusion(bank, bank.unit_normals, t=1e-6, rtol=1e-10)
    assert np.abs(X - bank.unit_normals).max() < 1e-5


def test_reach_grows_with_time_and_iterations_with_its_square_root():
    V, F = icosphere(4)
    Nc = face_normals(V, F)
    Vn = gaussian_noise(V, F, level=0.3, seed=2, correlation_length=4)
    bank = filter_bank(Vn, F)
    noisy = normal_mae(bank.unit_normals, Nc)
    errs, its = [], []
    for t in (8.0, 32.0, 128.0):
        info = {}
        errs.append(normal_mae(implicit_diffusion(bank, bank.unit_normals, t=t, info=info), Nc))
        its.append(info["iterations"])
        assert info["converged"]
    assert noisy > errs[0] > errs[1] > errs[2]
    # noise correlated over 4 edges: 16 explicit one-ring passes reach about 4 rings, t = 128 further
    assert errs[2] < normal_mae(bank.smooth_steps(bank.unit_normals, sigma_s=1.0, iterations=16), Nc)
    assert 2.0 < its[2] / its[0] < 6.0  # sqrt(128 / 8) = 4


def test_the_range_term_keeps_sharp_edges():
    V, F = box(10)
    Nc = face_normals(V, F)
    Vn = gaussian_noise(V, F, level=0.2, seed=3)
    bank = filter_bank(Vn, F)
    plain = normal_mae(implicit_diffusion(bank, bank.unit_normals, t=32.0), Nc)
    feature = normal_mae(implicit_diffusion(bank, bank.unit_normals, t=32.0, sigma_r=0.35), Nc)
    assert feature < 0.6 * plain


@settings(max_examples=10, deadline=None)
@given(angle=st.floats(0.1, 3.0), seed=st.integers(0, 1000))
def test_rotating_the_mesh_rotates_the_result_and_nothing_is_nan(angle, seed):
    V, F = icosphere(2)
    Vn = gaussian_noise(V, F, level=0.4, seed=seed)
    R = rotation((1.0, -2.0, 0.5), angle)
    X = implicit_diffusion(filter_bank(Vn, F), face_normals(Vn, F), t=20.0, sigma_r=0.4, rtol=1e-10)
    Y = implicit_diffusion(filter_bank(Vn @ R.T, F), face_normals(Vn @ R.T, F), t=20.0, sigma_r=0.4, rtol=1e-10)
    assert np.isfinite(X).all() and np.isfinite(Y).all()
    np.testing.assert_allclose(Y, X @ R.T, atol=1e-6)


def test_a_degenerate_face_gives_no_nan():
    V, F = icosphere(2)
    V = V.copy()
    V[F[0, 1]] = V[F[0, 0]]  # face 0 and its neighbour across that edge collapse
    bank = filter_bank(V, F)
    X = implicit_diffusion(bank, face_normals(V, F), t=16.0, sigma_r=0.4)
    assert np.isfinite(X).all() and np.allclose(np.linalg.norm(X, axis=1), 1.0)


def test_bad_arguments_are_refused_by_name():
    V, F = icosphere(1)
    bank = filter_bank(V, F)
    with pytest.raises(MeshValidationError, match="t"):
        implicit_diffusion(bank, bank.unit_normals, t=0.0)
    with pytest.raises(MeshValidationError, match="sigma_r"):
        implicit_diffusion(bank, bank.unit_normals, t=1.0, sigma_r=-1.0)
    with pytest.raises(MeshValidationError, match="N"):
        implicit_diffusion(bank, bank.unit_normals[:-1], t=1.0)


def test_descriptor_members_are_appended_and_the_default_descriptor_is_unchanged():
    V, F = box(6)
    Vn = gaussian_noise(V, F, level=0.3, seed=4)
    base = DescriptorConfig()
    more = DescriptorConfig(implicit=((0.4, 64), (math.inf, 256)))
    assert more.n_normals == base.n_normals + 2
    a = compute_descriptors(Vn, F, config=base)
    b = compute_descriptors(Vn, F, config=more)
    np.testing.assert_array_equal(b.frames, a.frames)
    np.testing.assert_array_equal(b.features[:, : base.n_features], a.features)
    # the new members, rotated back to world coordinates, are the diffused normals
    bank = filter_bank(Vn, F)
    for k, (sr, t) in enumerate(more.implicit):
        local = b.features[:, base.n_features + 3 * k: base.n_features + 3 * k + 3].astype(np.float64)
        world = np.einsum("mji,mj->mi", b.frames, local)
        np.testing.assert_allclose(world, implicit_diffusion(bank, bank.unit_normals, t=t, sigma_r=sr), atol=1e-5)


def test_the_option_round_trips_and_old_cards_read_without_it():
    cfg = DescriptorConfig(implicit=((0.4, 64), (math.inf, 256)))
    d = cfg.to_dict()
    assert d["implicit"] == [[0.4, 64.0], ["inf", 256.0]]
    assert DescriptorConfig.from_dict(d) == cfg
    assert "implicit" not in DescriptorConfig().to_dict()  # every model file so far: as it was
    assert DescriptorConfig.from_dict(DescriptorConfig().to_dict()) == DescriptorConfig()
    for bad in ((0.4,), (0.0, 8), (0.4, math.inf), (0.4, -1), "x"):
        with pytest.raises(MeshValidationError, match="implicit"):
            DescriptorConfig(implicit=(bad,))


def test_the_range_weights_by_chunks_are_the_weights_at_once(monkeypatch):
    import meshlab_rnn.diffusion as diffusion

    V, F = icosphere(2)
    Vn = gaussian_noise(V, F, level=0.3, seed=5)
    bank = filter_bank(Vn, F)
    A, d = diffusion_system(bank, bank.unit_normals, t=9.0, sigma_r=0.3)
    monkeypatch.setattr(diffusion, "_CHUNK", 7)  # far fewer entries than the mesh has
    A7, d7 = diffusion_system(bank, bank.unit_normals, t=9.0, sigma_r=0.3)
    assert (A != A7).nnz == 0 and np.array_equal(d, d7)


def test_a_card_with_a_bad_implicit_entry_is_refused_by_name():
    good = DescriptorConfig().to_dict()
    for bad in ([[True, 8]], [["0.4", "8"]], [["Infinity", 8]], None, [0.4, 8], [[0.4, 8, 1]], [[0.4, float("nan")]]):
        with pytest.raises(MeshValidationError, match="implicit"):
            DescriptorConfig.from_dict(dict(good, implicit=bad))
    assert DescriptorConfig.from_dict(dict(good, implicit=[["inf", 8], [0.4, 2]])).implicit == ((math.inf, 8.0), (0.4, 2.0))


def test_a_face_with_no_weighted_neighbour_keeps_its_normal():
    V, F = icosphere(2)
    # a lone triangle far away: its neighbourhood is itself, its weighted degree 0
    V2 = np.vstack([V, [[5.0, 0, 0], [6.0, 0, 0], [5.0, 1.0, 0]]])
    F2 = np.vstack([F, [[len(V), len(V) + 1, len(V) + 2]]])
    bank = filter_bank(V2, F2)
    A, d = diffusion_system(bank, bank.unit_normals, t=4.0)
    assert d[-1] == 0 and (d[:-1] > 0).all()
    X = implicit_diffusion(bank, bank.unit_normals, t=4.0, sigma_r=0.4)
    assert np.isfinite(X).all()
    np.testing.assert_allclose(X[-1], bank.unit_normals[-1], atol=1e-12)
