"""Issue 30 item 4: the Gaussian member's further read-offs (reach for the cheap linear chain alone)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from conftest import box, icosphere

from meshlab_rnn.descriptors import DescriptorConfig, compute_descriptors
from meshlab_rnn.geometry import MeshContext, face_normals
from meshlab_rnn.noise import gaussian_noise
from meshlab_rnn.normal_filters import FilterBank
from meshlab_rnn.validation import MeshValidationError

BASE = DescriptorConfig(sigma_r=(0.2, math.inf), checkpoints=(1, 2, 4, 8))
FAR = DescriptorConfig(sigma_r=(0.2, math.inf), checkpoints=(1, 2, 4, 8), gaussian_checkpoints=(16, 32))


def _world(desc, k, n_features):
    local = desc.features[:, n_features + 3 * k: n_features + 3 * k + 3].astype(np.float64)
    return np.einsum("mji,mj->mi", desc.frames, local)


def _gaussian(V, F, N, steps):
    """``steps`` passes of the Gaussian filter from ``N``, by the bank's plain filter."""
    bank = FilterBank(V, MeshContext(F, V.shape[0]))
    return bank.smooth_steps(np.asarray(N, np.float64), sigma_s=1.0, iterations=steps)


@pytest.mark.parametrize("own", [True, False])
def test_the_far_members_are_the_gaussian_chain_further_on_and_the_rest_is_unchanged(own):
    V, F = box(6)
    Vn = gaussian_noise(V, F, level=0.3, seed=4)
    # from the mesh's own normals (the bank's shared chain), or from other normals (a later stage's)
    N = None if own else face_normals(gaussian_noise(V, F, level=0.2, seed=5), F)
    a = compute_descriptors(Vn, F, N, config=BASE)
    b = compute_descriptors(Vn, F, N, config=FAR)
    assert FAR.n_normals == BASE.n_normals + 2
    np.testing.assert_array_equal(b.frames, a.frames)
    np.testing.assert_array_equal(b.features[:, : BASE.n_features], a.features)
    start = face_normals(Vn, F) if own else N
    for k, steps in enumerate(FAR.gaussian_checkpoints):
        # float32 passes, stored as float32: a few ulps of float32
        np.testing.assert_allclose(_world(b, k, BASE.n_features), _gaussian(Vn, F, start, steps), atol=2e-5)
    assert FAR.member_names()[-2:] == ["gaussian x16", "gaussian x32"]


def test_filter_passes_count_each_chain_to_its_last_read_off():
    assert DescriptorConfig().filter_passes() == 3 * 16
    assert BASE.filter_passes() == 2 * 8
    assert FAR.filter_passes() == 8 + 32
    assert DescriptorConfig(sigma_r=(0.2, math.inf), checkpoints=(1, 2, 4, 8, 16, 32, 64)).filter_passes() == 128
    # the guided filter: its guidance's spatial pass and the range pass for every range sigma, one for the Gaussian
    assert DescriptorConfig().filter_passes("guided") == 2 * 2 * 16 + 16
    assert FAR.filter_passes("guided") == 2 * 8 + 32
    with pytest.raises(MeshValidationError, match="kind"):
        FAR.filter_passes("median")


def test_the_option_round_trips_and_old_cards_read_without_it():
    d = FAR.to_dict()
    assert d["gaussian_checkpoints"] == [16, 32]
    assert DescriptorConfig.from_dict(d) == FAR
    assert "gaussian_checkpoints" not in DescriptorConfig().to_dict()  # every model file so far: as it was


@pytest.mark.parametrize("bad", [(8,), (4,), (32, 16), (16, 16), (16.5,), (True,), "16", 16, None, (float("nan"),)])
def test_bad_read_offs_are_refused_by_name(bad):
    with pytest.raises(MeshValidationError, match="gaussian_checkpoints"):
        DescriptorConfig(sigma_r=(0.2, math.inf), checkpoints=(1, 2, 4, 8), gaussian_checkpoints=bad)
    # and from a card or a --params dict, where the value arrives as JSON
    card = dict(BASE.to_dict(), gaussian_checkpoints=bad)
    with pytest.raises(MeshValidationError, match="gaussian_checkpoints"):
        DescriptorConfig.from_dict(card)


def test_numpy_integers_are_read_offs_too():
    cfg = DescriptorConfig(sigma_r=(0.2, math.inf), checkpoints=(1, 2, 4, 8), gaussian_checkpoints=(np.int64(16),))
    assert cfg.gaussian_checkpoints == (16,) and isinstance(cfg.gaussian_checkpoints[0], int)


def test_far_read_offs_need_the_gaussian_member():
    with pytest.raises(MeshValidationError, match="gaussian_checkpoints needs math.inf"):
        DescriptorConfig(sigma_r=(0.2, 0.4), checkpoints=(1, 2), local_frame=False, gaussian_checkpoints=(4,))


def test_non_power_of_two_read_offs_from_the_own_normals():
    V, F = icosphere(2)
    Vn = gaussian_noise(V, F, level=0.3, seed=1)
    cfg = DescriptorConfig(sigma_r=(0.2, math.inf), checkpoints=(1, 2, 4, 8), gaussian_checkpoints=(12, 24))
    b = compute_descriptors(Vn, F, config=cfg)
    n0 = cfg.n_features - 6
    for k, steps in enumerate(cfg.gaussian_checkpoints):
        np.testing.assert_allclose(_world(b, k, n0), _gaussian(Vn, F, face_normals(Vn, F), steps), atol=2e-5)
    assert np.isfinite(b.features).all()
