"""Unwelded seams: boundary vertices that lie exactly on another vertex.

Exporters split a mesh's vertices along texture or normal seams (an OBJ with
3,644 vertices at 3,241 distinct positions, say). The mesh then has open
boundaries along the seams, and a denoiser treats them as real holes: the
faces on either side of a seam are filtered apart. :func:`coincident_boundary_vertices`
finds such vertices; :func:`check_seams` (the PyMeshLab edge) warns about them,
or welds them when asked, which changes the vertex count, so it is never done
silently.
"""

from __future__ import annotations

import logging

import numpy as np

__all__ = ["coincident_boundary_vertices", "check_seams"]

log = logging.getLogger(__name__)

WELD_HINT = ("pass --weld to merge them (this changes the vertex count), or weld in MeshLab first: "
             "Filters > Cleaning and Repairing > Merge Close Vertices")


def coincident_boundary_vertices(V, F) -> tuple[np.ndarray, int]:
    """Boundary vertices that share their exact position with another vertex.

    Parameters
    ----------
    V : array_like, shape (n, 3)
    F : array_like, shape (m, 3), int

    Returns
    -------
    indices : numpy.ndarray, shape (k,), int64
        Sorted vertex indices: on a boundary edge (an edge of one face) and at the
        position of at least one other vertex.
    n_positions : int
        The number of distinct vertex positions.
    """
    V = np.ascontiguousarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    n = V.shape[0]
    if n == 0 or F.shape[0] == 0:
        return np.zeros(0, np.int64), n
    E = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
    keys, counts = np.unique(E[:, 0] * n + E[:, 1], return_counts=True)
    boundary = np.unique(np.concatenate([keys[counts == 1] // n, keys[counts == 1] % n]))
    V0 = V + 0.0  # -0.0 and 0.0 are one position
    _, inverse, mult = np.unique(V0.view(np.dtype((np.void, 24))).ravel(), return_inverse=True, return_counts=True)
    shared = mult[inverse.ravel()] > 1
    return boundary[shared[boundary]].astype(np.int64), int(mult.size)


def check_seams(ms, source, *, weld: bool = False) -> int:
    """Warn about unwelded seams of the current mesh of a MeshSet, or weld them.

    Parameters
    ----------
    ms : pymeshlab.MeshSet
    source : str or os.PathLike
        The file, named in the warning.
    weld : bool
        Merge the vertices that share a position (PyMeshLab's
        ``meshing_merge_close_vertices`` with a threshold of 1e-9 of the
        bounding-box diagonal), in place.

    Returns
    -------
    int
        The vertices removed by welding (0 without ``weld``).
    """
    m = ms.current_mesh()
    V, F = m.vertex_matrix(), m.face_matrix()
    if weld:
        import pymeshlab

        before = m.vertex_number()
        diag = float(np.linalg.norm(np.ptp(V, axis=0))) if len(V) else 0.0
        ms.meshing_merge_close_vertices(threshold=pymeshlab.PercentageValue(1e-7))  # 1e-9 of the diagonal
        removed = before - ms.current_mesh().vertex_number()
        log.info("%s: welded %d coincident vertices (%d -> %d vertices; threshold %.3g)", source, removed, before,
                 ms.current_mesh().vertex_number(), 1e-9 * diag)
        return removed
    idx, n_pos = coincident_boundary_vertices(V, F)
    if idx.size:
        log.warning("%s: %d boundary vertices lie on another vertex (unwelded seams: %d vertices at %d distinct "
                    "positions); the seams are treated as open boundaries and denoised apart; %s",
                    source, idx.size, V.shape[0], n_pos, WELD_HINT)
    return 0
