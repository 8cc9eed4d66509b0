"""Classical two-step denoisers (normal filtering, then the Eq 13 vertex update): BNF, GNF and GJF.

These are the toolkit's baselines:

- **BNF**: bilateral normal filtering (Zheng et al. 2011, paper Eq 3).
- **GNF**: guided mesh normal filtering (Zhang et al. 2015), the paper's GNF
  column; see :mod:`meshlab_rnn.gnf`. Defaults are those of the authors'
  GuidedDenoising program.
- **GJF**: the guided joint filter of the paper's Eq 4-5, whose guidance is the
  plain spatially weighted mean normal; it builds the stage-1 descriptor.

BNF and GJF defaults are the usual reference settings: sigma_r = 0.35, 20
normal iterations, 10 vertex iterations, sigma_s = one mean adjacent-centroid
distance, vertex 1-ring neighbourhood.
"""

from __future__ import annotations

import numpy as np

from .geometry import MeshContext
from .gnf import denoise_guided_mesh
from .normal_filters import bilateral_normals, guided_normals
from .vertex_update import update_vertices

__all__ = ["denoise_bnf", "denoise_gnf", "denoise_gjf"]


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


def denoise_gjf(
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
    """Guided joint filter denoiser with the paper's guidance (Eq 4-5), then Eq 13.

    The guidance is the spatially weighted mean normal (Eq 5), not Zhang et
    al.'s patch-consistent guidance: it blurs sharp creases (see
    :func:`denoise_gnf` for the real GNF).

    Parameters and return value as for :func:`denoise_bnf`.

    Raises
    ------
    MeshValidationError
        On invalid arrays or parameters.
    """
    return _two_step(guided_normals, V, F, sigma_s, sigma_r, normal_iterations, vertex_iterations, ring, context)


def denoise_gnf(
    V,
    F,
    *,
    sigma_s: float = 1.0,
    sigma_r: float = 0.35,
    normal_iterations: int = 20,
    vertex_iterations: int = 10,
    radius: float | None = 2.0,
    ring: int | None = None,
    context: MeshContext | None = None,
) -> np.ndarray:
    """Guided mesh normal filtering denoiser (Zhang et al. 2015), GuidedDenoising's defaults.

    Each of the ``normal_iterations`` passes takes every face's guidance from
    its most consistent vertex-1-ring patch, applies the joint bilateral filter
    and then ``vertex_iterations`` of Eq 13 (see
    :func:`meshlab_rnn.gnf.denoise_guided_mesh`, which has further options).

    Parameters
    ----------
    V : array_like, shape (n, 3)
    F : array_like, shape (m, 3)
    sigma_s : float
        Spatial sigma relative to the mean adjacent-centroid distance of the current mesh.
    sigma_r : float
        Range sigma on guidance-normal differences.
    normal_iterations : int
        Filter passes (0 returns a copy of ``V``).
    vertex_iterations : int
        Eq 13 iterations after each pass.
    radius : float or None
        Filter neighbourhood: faces whose centroid is within ``radius`` x the
        mean adjacent-centroid distance.
    ring : int or None
        If given, a vertex-ring filter neighbourhood instead of ``radius``.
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
    return denoise_guided_mesh(V, F, sigma_s=sigma_s, sigma_r=sigma_r, normal_iterations=normal_iterations,
                               vertex_iterations=vertex_iterations, radius=radius, ring=ring, context=context)
