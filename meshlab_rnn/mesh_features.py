"""Per-mesh features of a noisy mesh: the routing features the router and the gate read, and the noise estimate.

* the distribution of dihedral angles between edge-adjacent faces after 8 and after 32 steps of
  Gaussian normal smoothing (CAD parts: most angles near zero on their flat sides, a few large ones
  at the creases; organic surfaces: a broad spread), and
* a noise estimate at each scale, the median angle between the raw and the smoothed normals.

Below both :mod:`meshlab_rnn.routing` (the router) and :mod:`meshlab_rnn.mixture` (the gate, whose
mesh-level inputs they are), so that neither imports the other for them.
"""

from __future__ import annotations

import numpy as np

from .geometry import MeshContext, unit_face_normals
from .metrics import unit_angles
from .normal_filters import FilterBank

__all__ = ["FEATURE_NAMES", "route_features", "trusted_route_features", "smoothed_normals", "noise_angle"]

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


def smoothed_normals(V, ctx: MeshContext, checkpoints) -> tuple:
    """Face normals and their Gaussian-smoothed versions: ``(N, ok, [N after each checkpoint])``.

    One-step Gaussian normal smoothing (sigma_s 1, a 1-ring) repeated, read off
    after each count in the increasing ``checkpoints``; an empty list when no
    face is valid. The noise estimate, the router's features and the first
    stage's descriptor share it (:meth:`FilterBank.gaussian`).
    """
    N, ok = unit_face_normals(V, ctx.F)
    if not ok.any():
        return N, ok, []
    bank = FilterBank.for_mesh(V, ctx, ring=1)  # shared with the first stage's descriptor
    return N, ok, [bank.gaussian(its) for its in checkpoints]


def noise_angle(V, ctx: MeshContext, *, steps: int = 8) -> float:
    """Median angle (degrees) between the face normals and their Gaussian-smoothed version.

    A scale-free estimate of how noisy a mesh is (it also grows with the
    surface's own detail per triangle); the router reads the same quantity.
    """
    N, ok, smoothed = smoothed_normals(V, ctx, (steps,))
    if not smoothed:
        return 0.0
    return float(np.median(unit_angles(N[ok], smoothed[0][ok])))
