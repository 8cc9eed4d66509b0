"""Synthetic noise: magnitude, direction, reproducibility."""

import numpy as np
import pytest

from meshlab_rnn import MeshValidationError
from meshlab_rnn.geometry import mean_edge_length, vertex_normals
from meshlab_rnn.noise import gaussian_noise, impulsive_noise

from conftest import icosphere


@pytest.fixture(scope="module")
def big_sphere():
    return icosphere(5)  # 10242 vertices


@pytest.mark.parametrize("level", [0.1, 0.3])
def test_gaussian_normal_std_matches_level(big_sphere, level):
    V, F = big_sphere
    out = gaussian_noise(V, F, level=level, seed=0)
    d = out - V
    Nv = vertex_normals(V, F)
    along = np.einsum("ij,ij->i", d, Nv)
    e = mean_edge_length(V, F)
    assert np.std(along) / e == pytest.approx(level, rel=0.04)
    assert abs(np.mean(along)) / e < 0.01
    # purely along the normal
    np.testing.assert_allclose(d - along[:, None] * Nv, 0.0, atol=1e-12)


def test_gaussian_random_direction_isotropic(big_sphere):
    V, F = big_sphere
    level = 0.2
    d = gaussian_noise(V, F, level=level, direction="random", seed=1) - V
    e = mean_edge_length(V, F)
    # |d| is |N(0, sigma)| along a unit direction: E[d d^T] = sigma^2 / 3 * I
    C = d.T @ d / len(d)
    np.testing.assert_allclose(np.diag(C), (level * e) ** 2 / 3, rtol=0.08)
    assert np.abs(C - np.diag(np.diag(C))).max() < 0.05 * (level * e) ** 2
    # not along the normal: the normal component carries about a third of the variance
    along = np.einsum("ij,ij->i", d, vertex_normals(V, F))
    assert np.mean(along**2) == pytest.approx((level * e) ** 2 / 3, rel=0.1)


@pytest.mark.parametrize("fn", [gaussian_noise, impulsive_noise])
def test_seeded_reproducible_and_seeds_differ(fn):
    V, F = icosphere(2)
    a = fn(V, F, seed=42)
    np.testing.assert_array_equal(a, fn(V, F, seed=42))
    assert not np.allclose(a, fn(V, F, seed=43))
    g1, g2 = np.random.default_rng(7), np.random.default_rng(7)
    np.testing.assert_array_equal(fn(V, F, seed=g1), fn(V, F, seed=g2))


@pytest.mark.parametrize("fn", [gaussian_noise, impulsive_noise])
@pytest.mark.parametrize("direction", ["normal", "random"])
def test_input_unchanged(fn, direction):
    V, F = icosphere(2)
    V0, F0 = V.copy(), F.copy()
    out = fn(V, F, direction=direction, seed=0)
    np.testing.assert_array_equal(V, V0)
    np.testing.assert_array_equal(F, F0)
    assert not np.shares_memory(out, V)


def test_zero_level_is_identity_copy():
    V, F = icosphere(1)
    np.testing.assert_array_equal(gaussian_noise(V, F, level=0.0, seed=0), V)
    np.testing.assert_array_equal(impulsive_noise(V, F, level=0.0, seed=0), V)


@pytest.mark.parametrize("fraction", [0.0, 0.1, 0.5, 1.0])
def test_impulsive_moves_fraction(big_sphere, fraction):
    V, F = big_sphere
    out = impulsive_noise(V, F, level=0.5, fraction=fraction, seed=3)
    moved = np.linalg.norm(out - V, axis=1) > 0
    assert moved.sum() == pytest.approx(fraction * len(V), abs=2)


def test_impulsive_level(big_sphere):
    V, F = big_sphere
    out = impulsive_noise(V, F, level=0.5, fraction=0.5, seed=4)
    d = np.einsum("ij,ij->i", out - V, vertex_normals(V, F))
    d = d[np.abs(d) > 0]
    assert np.std(d) / mean_edge_length(V, F) == pytest.approx(0.5, rel=0.06)


@pytest.mark.parametrize("fn", [gaussian_noise, impulsive_noise])
@pytest.mark.parametrize(
    "kwargs, name",
    [
        ({"direction": "tangent"}, "direction"),
        ({"direction": None}, "direction"),
        ({"level": -0.1}, "level"),
        ({"level": np.nan}, "level"),
        ({"level": "0.2"}, "level"),
    ],
)
def test_bad_arguments(fn, kwargs, name):
    V, F = icosphere(1)
    with pytest.raises(MeshValidationError, match=name):
        fn(V, F, seed=0, **kwargs)


@pytest.mark.parametrize("fraction", [-0.1, 1.5, np.inf])
def test_bad_fraction(fraction):
    V, F = icosphere(1)
    with pytest.raises(MeshValidationError, match="fraction"):
        impulsive_noise(V, F, fraction=fraction, seed=0)


def test_bad_mesh():
    V, F = icosphere(1)
    with pytest.raises(MeshValidationError, match="F"):
        gaussian_noise(V, F + 100, seed=0)
