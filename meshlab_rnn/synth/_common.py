"""The training-data generators' shared helpers (package-internal: the ``synth`` modules only).

Random rotations, normalisation to a unit bounding-box diagonal, PyMeshLab
isotropic remeshing to a face budget, and the retry loop that draws again on the
same random stream when a candidate shape is rejected. Moved here unchanged from
``shapes.py``, which ``cad_parts.py`` and ``depth_scan.py`` no longer reach into.
"""

from __future__ import annotations

import logging
import math

import numpy as np

from ..validation import MeshValidationError, check_int

logger = logging.getLogger(__name__)

FEATURE_DEG = 30.0
MAX_ATTEMPTS = 12


def load_manifold3d():
    try:
        import manifold3d
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise ImportError(
            "cad_shape needs the optional 'manifold3d' package: pip install 'meshlab-rnn[train]'"
        ) from exc
    return manifold3d


def rotation(rng: np.random.Generator) -> np.ndarray:
    """A uniformly random 3-D rotation matrix (QR of a Gaussian matrix)."""
    q, r = np.linalg.qr(rng.standard_normal((3, 3)))
    q = q * np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] = -q[:, 0]
    return q


def normalise(V: np.ndarray) -> np.ndarray:
    lo, hi = V.min(axis=0), V.max(axis=0)
    return (V - (lo + hi) / 2.0) / np.linalg.norm(hi - lo)


def target_length(area: float, target_faces: int) -> float:
    # a near-equilateral triangle of side L has area sqrt(3)/4 L^2
    return math.sqrt(4.0 * area / (math.sqrt(3.0) * target_faces))


def remesh(V: np.ndarray, F: np.ndarray, length: float, target_faces: int, *,
            max_intersecting: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    import pymeshlab

    from ..io import meshset_from_arrays

    def run(length: float):
        ms = meshset_from_arrays((V, F))
        # Every option explicit: PyMeshLab keeps the last values a process passed as the next
        # call's defaults, so an earlier organic_shape (no surface check, no reprojection)
        # would otherwise change these shapes. These are PyMeshLab's own defaults.
        ms.meshing_isotropic_explicit_remeshing(
            iterations=6, targetlen=pymeshlab.PureValue(length), featuredeg=FEATURE_DEG,
            adaptive=False, selectedonly=False, checksurfdist=True, maxsurfdist=pymeshlab.PercentageValue(1.0),
            splitflag=True, collapseflag=True, swapflag=True, smoothflag=True, reprojectflag=True,
        )
        ms.meshing_remove_duplicate_vertices()
        ms.meshing_remove_duplicate_faces()
        ms.meshing_remove_null_faces()
        ms.meshing_remove_unreferenced_vertices()
        return ms

    ms = run(length)
    got = ms.current_mesh().face_number()
    if abs(got - target_faces) > 0.1 * target_faces and got > 0:
        ms = run(length * math.sqrt(got / target_faces))
    ms.compute_selection_by_self_intersections_per_face()
    if ms.current_mesh().selected_face_number() > max_intersecting * ms.current_mesh().face_number():
        raise Retry("self-intersections after remeshing")
    m = ms.current_mesh()
    return np.array(m.vertex_matrix(), dtype=np.float64), np.array(m.face_matrix(), dtype=np.int64)


class Retry(Exception):
    pass


def retrying(build, what: str):
    """``build()``, called again (on the same random stream) while it raises :class:`Retry`.

    Raises
    ------
    RuntimeError
        After :data:`MAX_ATTEMPTS` rejected attempts, naming ``what`` and the last reason.
    """
    last = None
    for attempt in range(MAX_ATTEMPTS):
        try:
            return build()
        except Retry as exc:
            last = exc
            logger.debug("%s: attempt %d rejected: %s", what, attempt, exc)
    raise RuntimeError(f"{what} failed {MAX_ATTEMPTS} times: {last}")


def object_seeds(n, seed) -> tuple[int, int, np.ndarray]:
    """The checked ``n`` and ``seed`` of a ``things(n, seed=...)`` family, and its per-object seeds.

    Object ``i`` of the family draws from ``seeds[i]`` (``numpy.random.SeedSequence(seed)``'s
    first ``max(n, 1)`` 32-bit words), so that object ``i`` does not depend on ``n``.
    """
    n = check_int(n, "n", minimum=0)
    seed = check_int(seed, "seed", minimum=0)
    return n, seed, np.random.SeedSequence(seed).generate_state(max(n, 1), dtype=np.uint32)


def face_targets(target_faces) -> tuple[int, ...]:
    if isinstance(target_faces, (str, bytes)) or not np.iterable(target_faces):
        return (check_int(target_faces, "target_faces", minimum=200),)
    targets = tuple(check_int(t, "target_faces", minimum=200) for t in target_faces)
    if not targets:
        raise MeshValidationError("target_faces must be an int or a non-empty sequence of ints")
    return targets
