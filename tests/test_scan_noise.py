"""Kinect-like scan noise: direction, depth dependence, quantisation, seeding, validation."""

from __future__ import annotations

import numpy as np
import pytest

from meshlab_rnn.geometry import mean_edge_length
from meshlab_rnn.noise import scan_noise
from meshlab_rnn.synth.shapes import icosphere, plane_grid
from meshlab_rnn.validation import MeshValidationError


@pytest.fixture(scope="module")
def sphere():
    return icosphere(4)


@pytest.fixture(scope="module")
def tilted_plane():
    """A 60 x 60 grid tilted 60 degrees about x: depth along z grows with y."""
    V, F = plane_grid(60)
    a = np.radians(60.0)
    R = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    return V @ R.T, F


Z = np.array([0.0, 0.0, 1.0])


def test_displacement_is_mostly_along_the_view_direction(sphere):
    V, F = sphere
    d = np.array([1.0, 2.0, -2.0]) / 3.0
    D = scan_noise(V, F, view_direction=d * 5, seed=0) - V  # any length: normalised
    along = D @ d
    assert (along**2).sum() / (D**2).sum() > 0.95
    # the per-vertex displacement is nearly parallel to d on average
    assert np.mean(np.abs(along) / np.maximum(np.linalg.norm(D, axis=1), 1e-300)) > 0.8


def test_random_view_direction_is_seeded(sphere):
    V, F = sphere
    a = scan_noise(V, F, seed=3) - V
    b = scan_noise(V, F, seed=3) - V
    np.testing.assert_array_equal(a, b)
    # one dominant direction: the displacements have rank ~1
    s = np.linalg.svd(a, compute_uv=False)
    assert s[0] ** 2 / (s**2).sum() > 0.95


@pytest.mark.parametrize("level", [0.1, 0.3, 0.6])
def test_rms_depth_error_scales_with_level(sphere, level):
    V, F = sphere
    h = mean_edge_length(V, F)
    D = scan_noise(V, F, level=level, view_direction=Z, seed=1)
    rms = np.sqrt(np.mean(((D - V) @ Z) ** 2))
    # sigma = level * h, plus white noise (10 %) and quantisation (q^2 / 12)
    assert rms == pytest.approx(level * h, rel=0.15)


def test_std_is_proportional_to_level(sphere):
    V, F = sphere
    s1 = np.std(scan_noise(V, F, level=0.2, view_direction=Z, seed=5) - V)
    s2 = np.std(scan_noise(V, F, level=0.4, view_direction=Z, seed=5) - V)
    assert s2 / s1 == pytest.approx(2.0, rel=0.1)


def test_deeper_parts_are_noisier(tilted_plane):
    V, F = tilted_plane
    z = V @ Z
    D = (scan_noise(V, F, level=0.3, view_direction=Z, seed=2, quantization=0.0) - V) @ Z
    near = z < np.percentile(z, 25)
    far = z > np.percentile(z, 75)
    assert D[far].std() > 2.0 * D[near].std()
    flat = (scan_noise(V, F, level=0.3, view_direction=Z, seed=2, quantization=0.0, depth_gain=0.0) - V) @ Z
    assert flat[far].std() / flat[near].std() == pytest.approx(1.0, abs=0.35)


def test_depth_is_quantised(tilted_plane):
    V, F = tilted_plane
    level, quant = 0.5, 0.8
    q = quant * level * mean_edge_length(V, F)
    N = scan_noise(V, F, level=level, view_direction=Z, seed=4, quantization=quant)
    steps = (N @ Z - (V @ Z).min()) / q
    np.testing.assert_allclose(steps, np.round(steps), atol=1e-6)
    # without quantisation the measured depths are continuous
    M = scan_noise(V, F, level=level, view_direction=Z, seed=4, quantization=0.0)
    steps = (M @ Z - (V @ Z).min()) / q
    assert np.abs(steps - np.round(steps)).mean() > 0.1


def test_noise_is_spatially_correlated(tilted_plane):
    V, F = tilted_plane
    E = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])

    def neighbour_corr(**kw):
        D = (scan_noise(V, F, view_direction=Z, seed=7, quantization=0.0, white=0.0, depth_gain=0.0, **kw) - V) @ Z
        return np.corrcoef(D[E[:, 0]], D[E[:, 1]])[0, 1]

    assert abs(neighbour_corr(correlated=0.0)) < 0.1
    assert neighbour_corr(correlated=1.0) > 0.9
    assert 0.2 < neighbour_corr(correlated=0.4) < 0.6


def test_seeding_and_input_untouched(sphere):
    V, F = sphere
    V0, F0 = V.copy(), F.copy()
    a = scan_noise(V, F, seed=9, view_direction=Z)
    b = scan_noise(V, F, seed=np.random.default_rng(9), view_direction=Z)
    c = scan_noise(V, F, seed=10, view_direction=Z)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)
    np.testing.assert_array_equal(V, V0)
    np.testing.assert_array_equal(F, F0)
    assert a is not V and np.isfinite(a).all() and a.dtype == np.float64 and a.shape == V.shape


def test_level_zero_is_identity_copy(sphere):
    V, F = sphere
    out = scan_noise(V, F, level=0.0, seed=0)
    np.testing.assert_array_equal(out, V)
    assert out is not V


def test_no_nan_on_degenerate_input():
    V = np.zeros((3, 3))
    F = np.array([[0, 1, 2]])
    out = scan_noise(V, F, seed=0)
    assert np.isfinite(out).all()
    V2, F2 = plane_grid(3)
    out = scan_noise(V2, F2, view_direction=[1, 0, 0], seed=0)  # grazing view, zero depth range along... x varies
    assert np.isfinite(out).all()
    out = scan_noise(V2, F2, view_direction=[0, 0, 1], seed=0)  # all at the same depth
    assert np.isfinite(out).all()


@pytest.mark.parametrize(
    "kw, match",
    [
        ({"level": -0.1}, "level"),
        ({"level": float("nan")}, "level"),
        ({"view_direction": [0, 0, 0]}, "view_direction"),
        ({"view_direction": [1, 0]}, "view_direction"),
        ({"view_direction": [np.nan, 0, 1]}, "view_direction"),
        ({"view_direction": "up"}, "view_direction"),
        ({"depth_gain": -1}, "depth_gain"),
        ({"correlated": 1.5}, "correlated"),
        ({"correlation_length": 0}, "correlation_length"),
        ({"quantization": -0.1}, "quantization"),
        ({"white": -1}, "white"),
        ({"grazing": -1}, "grazing"),
        ({"n_modes": 0}, "n_modes"),
    ],
)
def test_validation_errors(sphere, kw, match):
    V, F = sphere
    with pytest.raises(MeshValidationError, match=match):
        scan_noise(V, F, **kw)


def test_bad_mesh_and_keyword_only(sphere):
    V, F = sphere
    with pytest.raises(MeshValidationError):
        scan_noise(V[:, :2], F)
    with pytest.raises(MeshValidationError):
        scan_noise(V, F + V.shape[0])
    with pytest.raises(TypeError):
        scan_noise(V, F, 0.3)
