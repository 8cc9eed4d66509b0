"""Synthetic noise for training and evaluation.

All generators are seeded, reproducible, and return new vertex arrays; the
input is never modified. Noise magnitudes are given as ``level`` times the
mean edge length of the input mesh, the convention of the benchmark data.
"""

from __future__ import annotations

import numpy as np

from .geometry import area_weighted_vertex_normals, mean_edge_length
from .validation import MeshValidationError, check_int, check_mesh, check_nonnegative, check_positive

__all__ = ["gaussian_noise", "impulsive_noise", "scan_noise", "correlated_field"]

_DIRECTIONS = ("normal", "random")


def _rng(seed) -> np.random.Generator:
    return seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)


def _directions(V: np.ndarray, F: np.ndarray, direction: str, rng: np.random.Generator) -> np.ndarray:
    if direction == "normal":
        return area_weighted_vertex_normals(V, F)
    if direction == "random":
        d = rng.standard_normal(V.shape)
        return d / np.linalg.norm(d, axis=1, keepdims=True)
    raise MeshValidationError(f"direction must be one of {_DIRECTIONS}, got {direction!r}")


def _diffusion_steps(V: np.ndarray, F: np.ndarray, E: np.ndarray, A, length: float, on: np.ndarray) -> int:
    """Rounds of ``x <- (A x + x) / (deg + 1)`` whose kernel has per-axis variance ``length**2 / 2`` edges^2.

    One round moves a walker to a neighbour with probability ``deg / (deg + 1)``, so its
    per-axis variance grows by about half the mean squared edge length times that share
    (a surface walk has two tangent axes). The Gaussian kernel of per-axis variance
    ``s**2`` smooths white noise into a field of correlation ``exp(-d**2 / (4 s**2))``,
    which is ``exp(-d**2 / (2 length**2))`` for ``s**2 = length**2 / 2``.
    ``E`` (3m, 2) are the faces' half-edges, ``A`` the vertex adjacency, ``on`` (n,) the
    vertices with an edge (the only ones a walker visits).
    """
    h2 = float(np.mean(np.sum((V[E[:, 0]] - V[E[:, 1]]) ** 2, axis=1)))
    deg = np.asarray(A.sum(axis=1)).ravel()
    move = float(np.mean(deg[on] / (deg[on] + 1.0)))
    h = mean_edge_length(V, F)
    per_round = 0.5 * move * h2 / (h * h)  # per-axis variance of one round, in mean edges^2
    return max(1, int(np.ceil(0.5 * length * length / per_round)))


def correlated_field(V, F, *, length: float, seed=None, white_share: float = 0.0) -> np.ndarray:
    """A zero-mean, unit-RMS random field over the vertices with spatial correlation ``length``.

    White Gaussian noise smoothed over the mesh by rounds of neighbour averaging
    (``x <- (A x + x) / (deg + 1)``, ``A`` the vertex adjacency), as many rounds as make
    the smoothing kernel's per-axis variance ``length**2 / 2`` edges^2: the field's
    correlation between two vertices at distance ``d`` along the surface is then about
    ``exp(-d**2 / (2 length**2))`` (a squared-exponential covariance of length scale
    ``length`` mean edge lengths). Smoothing follows the surface (its connectivity), not
    the ambient space, so the two sides of a thin part are independent. A share
    ``white_share`` of the variance stays white (per-vertex noise on top of the wobble).

    Parameters
    ----------
    V : array_like, shape (n, 3)
    F : array_like, shape (m, 3)
    length : float
        Correlation length in mean edge lengths, >= 0 (0: white noise).
    seed : int, numpy.random.Generator or None
    white_share : float
        Share of the variance left white, in [0, 1].

    Returns
    -------
    numpy.ndarray, shape (n,), float64
        Zero at every vertex without an edge (an unreferenced vertex is no part of the
        surface). With ``length > 0``: root-mean-square exactly 1 over the vertices that
        have an edge. With ``length == 0``: the standard-normal draw itself on those
        vertices (root-mean-square 1 in expectation, not exactly), so that white noise
        for a given seed is what it always was.

    Raises
    ------
    MeshValidationError
        On invalid arrays or parameters.
    """
    V, F = check_mesh(V, F)
    length = check_nonnegative(length, "length")
    white_share = _share(white_share, "white_share")
    return _correlated(V, F, _rng(seed), length, white_share)


def _share(x, name: str) -> float:
    x = check_nonnegative(x, name)
    if x > 1:
        raise MeshValidationError(f"{name} must be in [0, 1], got {x}")
    return x


def _rms_one(x: np.ndarray, on: np.ndarray) -> np.ndarray:
    """``x`` scaled to root-mean-square 1 over the vertices ``on`` (bool, (n,)), zero elsewhere."""
    x = np.where(on, x, 0.0)
    rms = float(np.sqrt(np.mean(x[on] ** 2))) if on.any() else 0.0
    return x / rms if rms > 1e-300 else np.zeros_like(x)


def _correlated(V: np.ndarray, F: np.ndarray, rng: np.random.Generator, length: float, white_share: float) -> np.ndarray:
    n = V.shape[0]
    x = rng.standard_normal(n)  # drawn first: at length 0 the field is this draw, as gaussian_noise's white noise
    on = np.zeros(n, dtype=bool)
    on[F.ravel()] = True  # a vertex without an edge stays out of the field and of its RMS
    if length == 0:
        return np.where(on, x, 0.0)
    import scipy.sparse as sp

    E = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    A = sp.coo_matrix((np.ones(len(E)), (E[:, 0], E[:, 1])), shape=(n, n)).tocsr()
    A = ((A + A.T) > 0).astype(np.float64).tocsr()
    inv = 1.0 / (np.asarray(A.sum(axis=1)).ravel() + 1.0)
    smooth = np.where(on, x, 0.0)
    for _ in range(_diffusion_steps(V, F, E, A, length, on)):
        smooth = (A @ smooth + smooth) * inv
    field = _rms_one(smooth, on)
    if white_share > 0:
        field = np.sqrt(1.0 - white_share) * field + np.sqrt(white_share) * _rms_one(rng.standard_normal(n), on)
    return _rms_one(field, on)


def gaussian_noise(V, F, *, level: float = 0.2, direction: str = "normal", seed=None,
                   correlation_length: float = 0.0, white_share: float = 0.0) -> np.ndarray:
    """Displace every vertex by zero-mean Gaussian noise, white or spatially correlated.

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
    correlation_length : float
        Spatial correlation length of the displacement's magnitude, in mean
        edge lengths, >= 0 (:func:`correlated_field`). 0, the default, is white
        noise (the benchmark's); a real scanner's error is correlated over
        several edges (``docs/sensor.md``). The RMS displacement is ``level``
        times the mean edge length at every correlation length.
    white_share : float
        With a correlation length: the share of the variance that stays white,
        in [0, 1]. Refused without one (it would change nothing).

    Returns
    -------
    numpy.ndarray, shape (n, 3), float64
        The noisy vertex positions.

    Raises
    ------
    MeshValidationError
        On invalid arrays, a negative level or correlation length, an unknown
        direction, or ``white_share`` out of range or without a correlation length.
    """
    V, F = check_mesh(V, F)
    level = check_nonnegative(level, "level")
    correlation_length = check_nonnegative(correlation_length, "correlation_length")
    white_share = _share(white_share, "white_share")
    if white_share > 0 and correlation_length == 0:
        raise MeshValidationError("white_share needs a correlation_length > 0 (white noise is all white)")
    rng = _rng(seed)
    D = _directions(V, F, direction, rng)
    sigma = level * mean_edge_length(V, F)
    return V + D * (sigma * _correlated(V, F, rng, correlation_length, white_share))[:, None]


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
    fraction = _share(fraction, "fraction")
    rng = _rng(seed)
    D = _directions(V, F, direction, rng)
    k = int(round(fraction * V.shape[0]))
    idx = rng.choice(V.shape[0], size=k, replace=False)
    out = V.copy()
    sigma = level * mean_edge_length(V, F)
    out[idx] += D[idx] * (sigma * rng.standard_normal(k))[:, None]
    return out


def _unit_direction(direction, rng: np.random.Generator) -> np.ndarray:
    if direction is None:
        d = rng.standard_normal(3)
        while np.linalg.norm(d) < 1e-12:  # pragma: no cover - probability zero
            d = rng.standard_normal(3)
        return d / np.linalg.norm(d)
    a = np.asarray(direction)
    if a.shape != (3,) or a.dtype == bool or not (np.issubdtype(a.dtype, np.floating) or np.issubdtype(a.dtype, np.integer)):
        raise MeshValidationError(f"view_direction must be a 3-vector of real numbers, got shape {a.shape} and dtype {a.dtype}")
    a = a.astype(np.float64)
    norm = float(np.linalg.norm(a)) if np.isfinite(a).all() else float("nan")
    if not np.isfinite(norm) or norm < 1e-12:
        raise MeshValidationError(f"view_direction must be finite and non-zero, got {direction!r}")
    return a / norm


def _smooth_field(V: np.ndarray, length: float, n_modes: int, rng: np.random.Generator) -> np.ndarray:
    """A standardised sample of a smooth random field over the vertices (random Fourier features).

    ``sum_k cos(w_k . x + b_k)`` with ``w_k ~ N(0, I / length^2)`` and ``b_k ~ U(0, 2 pi)``
    approximates a Gaussian process with squared-exponential covariance of that length scale.
    """
    W = rng.standard_normal((n_modes, 3))
    b = rng.uniform(0.0, 2.0 * np.pi, n_modes)
    if length <= 0:
        return np.zeros(V.shape[0])
    x = V - V.mean(axis=0)
    phi = np.cos(x @ (W.T / length) + b).sum(axis=1)
    phi -= phi.mean()
    sd = phi.std()
    return phi / sd if sd > 1e-12 else np.zeros_like(phi)


def scan_noise(
    V,
    F,
    *,
    level: float = 0.3,
    view_direction=None,
    seed=None,
    depth_gain: float = 3.0,
    correlated: float = 0.4,
    correlation_length: float = 6.0,
    quantization: float = 0.5,
    white: float = 0.1,
    grazing: float = 0.02,
    n_modes: int = 32,
) -> np.ndarray:
    """Displace the vertices like a Kinect-class depth sensor (structured light / time of flight).

    With ``h`` the mean edge length, ``sigma = level * h`` and ``d`` the unit
    viewing direction (the sensor looks along ``+d``), every vertex ``x_i`` gets

    1. its depth ``z_i = d . x_i - min_j d . x_j`` and relative depth
       ``t_i = z_i / max_j z_j`` in [0, 1];
    2. a noise gain ``g_i`` proportional to
       ``(1 + depth_gain * t_i**2) * (1 + grazing * theta_i**2 / (pi/2 - theta_i)**2)``,
       quadratic in depth (as the axial noise of these sensors, Nguyen et al.
       2012) and growing at grazing incidence, ``theta_i`` being the angle
       between the vertex normal and ``d`` (folded to [0, 90] degrees and
       capped at 80); ``g`` is scaled to root-mean-square 1 over the vertices;
    3. an axial (depth) error
       ``e_i = sigma * g_i * (sqrt(1 - correlated) * xi_i + sqrt(correlated) * phi_i)``
       with ``xi_i`` i.i.d. standard normal and ``phi`` a smooth random field
       of unit variance (``n_modes`` random Fourier modes of a Gaussian
       kernel of length scale ``correlation_length * h``): low-frequency
       bumps. The RMS of ``e`` is ``sigma``;
    4. small white noise ``w_i ~ N(0, (white * sigma)**2 I_3)``: its part
       along ``d`` joins the measured depth, its part across ``d`` is lateral jitter;
    5. depth quantisation: the measured depth ``z_i + e_i + d . w_i`` is
       rounded to a multiple of ``q = quantization * sigma`` (skipped when ``q`` is 0);

    and the output is ``x_i + (measured_i - z_i) d + (w_i - (d . w_i) d)``.
    Everything but the lateral jitter (std ``white * sigma`` per axis) is along ``d``.

    Parameters
    ----------
    V : array_like, shape (n, 3)
    F : array_like, shape (m, 3)
    level : float
        RMS depth error ``sigma`` as a multiple of the mean edge length, >= 0.
        0 returns an unchanged copy.
    view_direction : array_like, shape (3,), or None
        Viewing direction (normalised here); None draws a uniformly random
        unit vector from ``seed``.
    seed : int, numpy.random.Generator or None
        Source of randomness.
    depth_gain : float
        Extra noise at the far end: the gain grows as ``1 + depth_gain * t**2``, >= 0.
    correlated : float
        Share of the depth-error variance in the smooth field, in [0, 1].
    correlation_length : float
        Length scale of the smooth field, in mean edge lengths, > 0.
    quantization : float
        Depth step as a multiple of ``sigma``, >= 0 (0: no quantisation).
    white : float
        Std of the isotropic white noise as a multiple of ``sigma``, >= 0.
    grazing : float
        Strength of the incidence-angle term, >= 0 (0: none).
    n_modes : int
        Number of Fourier modes of the smooth field, >= 1.

    Returns
    -------
    numpy.ndarray, shape (n, 3), float64
        The noisy vertex positions (a new array; the input is not modified).

    Raises
    ------
    MeshValidationError
        On invalid arrays, a view direction that is not a finite non-zero
        3-vector, or a parameter out of range.
    """
    V, F = check_mesh(V, F)
    level = check_nonnegative(level, "level")
    depth_gain = check_nonnegative(depth_gain, "depth_gain")
    correlated = _share(correlated, "correlated")
    correlation_length = check_positive(correlation_length, "correlation_length")
    quantization = check_nonnegative(quantization, "quantization")
    white = check_nonnegative(white, "white")
    grazing = check_nonnegative(grazing, "grazing")
    n_modes = check_int(n_modes, "n_modes", minimum=1)
    rng = _rng(seed)
    d = _unit_direction(view_direction, rng)
    h = mean_edge_length(V, F)
    sigma = level * h
    n = V.shape[0]
    # draw everything regardless of sigma, so one seed gives one noise pattern at every level
    xi = rng.standard_normal(n)
    phi = _smooth_field(V, correlation_length * h, n_modes, rng)
    w = rng.standard_normal((n, 3)) * (white * sigma)
    if sigma == 0:
        return V.copy()

    proj = V @ d
    z = proj - proj.min()
    zmax = z.max()
    t = z / zmax if zmax > 0 else np.zeros(n)
    cos = np.abs(area_weighted_vertex_normals(V, F) @ d)
    theta = np.minimum(np.arccos(np.clip(cos, 0.0, 1.0)), np.radians(80.0))
    g = (1.0 + depth_gain * t**2) * (1.0 + grazing * theta**2 / (np.pi / 2 - theta) ** 2)
    g /= np.sqrt(np.mean(g**2))
    e = sigma * g * (np.sqrt(1.0 - correlated) * xi + np.sqrt(correlated) * phi)
    w_axial = w @ d
    measured = z + e + w_axial
    q = quantization * sigma
    if q > 0:
        measured = np.round(measured / q) * q
    lateral = w - w_axial[:, None] * d
    return V + (measured - z)[:, None] * d + lateral
