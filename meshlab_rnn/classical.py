"""Classical two-step denoisers: BNF and GNF (normal filtering, then the Eq 13 vertex update).

These are the toolkit's baselines. Defaults are the usual reference settings:
sigma_r = 0.35, 20 normal iterations, 10 vertex iterations, sigma_s = one mean
adjacent-centroid distance, vertex 1-ring neighbourhood.
"""

from __future__ import annotations

import numpy as np

from .geometry import MeshContext
from .normal_filters import bilateral_normals, guided_normals
from .vertex_update import update_vertices

__all__ = ["denoise_bnf", "denoise_gnf"]


def _two_step(filter_fn, V, F, sigma_s, sigma_r, normal_iterations, vertex_iterations, ring, context):
    ctx = MeshContext.ensure(V, F, context)
    N = filter_fn(V, ctx.F, sigma_s=sigma_s, sigma_r=sigma_r, iterations=normal_iterations, ring=ring, context=ctx)
    return update_vertices(V, ctx.F, N, iterations=vertex_iterations, context=ctx)


def denoise_bnf(
    V,
    F,
    *,
    sigma_s: float = 1.0,
    sigma_r: float = 0.35,
    normal_iterations: int = 20,
    vertex_iterations: int = 10,
    ring: int = 1,
    context: MeshContext | None = None,
) -> np.ndarray:
    """Bilateral normal filtering denoiser (Zheng et al. 2011, local iterative form).

    Parameters
    ----------
    V : array_like, shape (n, 3)
    F : array_like, shape (m, 3)
    sigma_s : float
        Spatial sigma relative to the mean adjacent-centroid distance.
    sigma_r : float
        Range sigma on normal differences.
    normal_iterations, vertex_iterations : int
        Iterations of Eq 3 and of Eq 13.
    ring : int
        Vertex-ring radius of the face neighbourhood.
    context : MeshContext, optional
        Cached topology of ``F``.

    Returns
    -------
    numpy.ndarray, shape (n, 3), float64
        Denoised vertex positions.

    Raises
    ------
    MeshValidationError
        On invalid arrays or parameters.
    """
    return _two_step(bilateral_normals, V, F, sigma_s, sigma_r, normal_iterations, vertex_iterations, ring, context)


def denoise_gnf(
    V,
    F,
    *,
    sigma_s: float = 1.0,
    sigma_r: float = 0.35,
    normal_iterations: int = 20,
    vertex_iterations: int = 10,
    ring: int = 1,
    context: MeshContext | None = None,
) -> np.ndarray:
    """Guided normal filtering denoiser with the paper's guidance (Eq 4-5).

    Parameters and return value as for :func:`denoise_bnf`.

    Raises
    ------
    MeshValidationError
        On invalid arrays or parameters.
    """
    return _two_step(guided_normals, V, F, sigma_s, sigma_r, normal_iterations, vertex_iterations, ring, context)
