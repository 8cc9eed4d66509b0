"""Synthetic noise for training and evaluation.

All generators are seeded, reproducible, and return new vertex arrays; the
input is never modified. Noise magnitudes are given as ``level`` times the
mean edge length of the input mesh, the convention of the benchmark data.
"""

from __future__ import annotations

import numpy as np

from .geometry import _vertex_normals, mean_edge_length
from .validation import MeshValidationError, check_mesh, check_nonnegative

__all__ = ["gaussian_noise", "impulsive_noise"]

_DIRECTIONS = ("normal", "random")


def _rng(seed) -> np.random.Generator:
    return seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)


def _directions(V: np.ndarray, F: np.ndarray, direction: str, rng: np.random.Generator) -> np.ndarray:
    if direction == "normal":
        return _vertex_normals(V, F)
    if direction == "random":
        d = rng.standard_normal(V.shape)
        return d / np.linalg.norm(d, axis=1, keepdims=True)
    raise MeshValidationError(f"direction must be one of {_DIRECTIONS}, got {direction!r}")


def gaussian_noise(V, F, *, level: float = 0.2, direction: str = "normal", seed=None) -> np.ndarray:
    """Displace every vertex by zero-mean Gaussian noise.

    Parameters
    ----------
    V : array_like, shape (n, 3)
    F : array_like, shape (m, 3)
    level : float
        Standard deviation as a multiple of the mean edge length.
    direction : {"normal", "random"}
        Along the area-weighted unit vertex normal (the benchmark's noise), or
        along an independent uniformly random unit direction per vertex.
    seed : int, numpy.random.Generator or None
        Source of randomness.

    Returns
    -------
    numpy.ndarray, shape (n, 3), float64
        The noisy vertex positions.

    Raises
    ------
    MeshValidationError
        On invalid arrays, a negative level or an unknown direction.
    """
    V, F = check_mesh(V, F)
    level = check_nonnegative(level, "level")
    rng = _rng(seed)
    D = _directions(V, F, direction, rng)
    sigma = level * mean_edge_length(V, F)
    return V + D * (sigma * rng.standard_normal(V.shape[0]))[:, None]


def impulsive_noise(
    V, F, *, level: float = 0.5, fraction: float = 0.1, direction: str = "normal", seed=None
) -> np.ndarray:
    """Displace a random fraction of the vertices by Gaussian impulses.

    Parameters
    ----------
    V : array_like, shape (n, 3)
    F : array_like, shape (m, 3)
    level : float
        Standard deviation of the impulses, as a multiple of the mean edge length.
    fraction : float
        Fraction of vertices displaced, in [0, 1].
    direction : {"normal", "random"}
        Direction of the displacement (see :func:`gaussian_noise`).
    seed : int, numpy.random.Generator or None

    Returns
    -------
    numpy.ndarray, shape (n, 3), float64

    Raises
    ------
    MeshValidationError
        On invalid arrays or parameters.
    """
    V, F = check_mesh(V, F)
    level = check_nonnegative(level, "level")
    fraction = check_nonnegative(fraction, "fraction")
    if fraction > 1:
        raise MeshValidationError(f"fraction must be in [0, 1], got {fraction}")
    rng = _rng(seed)
    D = _directions(V, F, direction, rng)
    k = int(round(fraction * V.shape[0]))
    idx = rng.choice(V.shape[0], size=k, replace=False)
    out = V.copy()
    sigma = level * mean_edge_length(V, F)
    out[idx] += D[idx] * (sigma * rng.standard_normal(k))[:, None]
    return out
