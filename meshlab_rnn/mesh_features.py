"""The per-mesh routing features of a noisy mesh: what the router and the per-face gate read about a whole mesh.

* the distribution of dihedral angles between edge-adjacent faces after 8 and after 32 steps of
  Gaussian normal smoothing (CAD parts: most angles near zero on their flat sides, a few large ones
  at the creases; organic surfaces: a broad spread), and
* a noise estimate at each scale, the median angle between the raw and the smoothed normals.

Below both :mod:`meshlab_rnn.routing` (the router) and :mod:`meshlab_rnn.mixture` (the gate, whose
mesh-level inputs they are), so that neither imports the other for them.
"""

from __future__ import annotations

import numpy as np

from .cascade import smoothed_normals
from .geometry import MeshContext
from .metrics import unit_angles

__all__ = ["FEATURE_NAMES", "route_features", "trusted_route_features"]

_ANGLE_BINS = (0.0, 1.0, 2.0, 4.0, 8.0, 16.0, 32.0, 181.0)
#: Gaussian-filter iteration counts at which the features are read off.
_SMOOTHING = (8, 32)
FEATURE_NAMES = tuple(
    name
    for its in _SMOOTHING
    for name in [f"dihedral {a:g}-{b:g} deg after {its} smoothing steps" for a, b in zip(_ANGLE_BINS[:-1], _ANGLE_BINS[1:])]
    + [f"log noise angle after {its} smoothing steps"]
)


def trusted_route_features(V: np.ndarray, ctx: MeshContext) -> np.ndarray:
    """:func:`route_features` of a vertex array ``V`` (n, 3) that ``ctx`` trusts: shape (len(FEATURE_NAMES),).

    The inner entry of the models (the mesh was validated once at the public call); no checks.
    """
    # Chosen on the validation split (benchmarks/validate_routed.py router): the dihedral-angle
    # histograms after 8 and 32 Gaussian normal-smoothing steps separated CAD from organic meshes
    # on every validation mesh (light bilateral filtering read strong noise on CAD parts as curvature).
    pairs = ctx.edge_adjacent_pairs
    if pairs.shape[0] == 0:
        return np.zeros(len(FEATURE_NAMES))
    N, ok, smoothed = smoothed_normals(V, ctx, _SMOOTHING)  # its face normals serve the checks too
    if not ok.any():
        return np.zeros(len(FEATURE_NAMES))
    good = ok[pairs[:, 0]] & ok[pairs[:, 1]]
    pairs = pairs[good] if good.any() else pairs
    out = []
    for Ns in smoothed:
        dihedral = unit_angles(Ns[pairs[:, 0]], Ns[pairs[:, 1]])
        out.append(np.histogram(dihedral, bins=_ANGLE_BINS)[0] / max(dihedral.size, 1))
        out.append([np.log1p(np.median(unit_angles(N[ok], Ns[ok])))])
    return np.concatenate(out)


def route_features(V, F, *, context: MeshContext | None = None) -> np.ndarray:
    """Per-mesh routing features of a (noisy) mesh.

    Parameters
    ----------
    V : array_like, shape (n, 3)
    F : array_like, shape (m, 3)
    context : MeshContext, optional
        Cached topology of ``F``.

    Returns
    -------
    numpy.ndarray, shape (len(FEATURE_NAMES),)
        Scale-, rotation- and translation-invariant features (see :data:`FEATURE_NAMES`).

    Raises
    ------
    MeshValidationError
        On invalid arrays.
    """
    ctx = MeshContext.ensure(V, F, context)
    return trusted_route_features(ctx.check_vertices(V), ctx)
