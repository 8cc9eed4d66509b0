"""Plain-numpy primitives with known answers, for tests and examples: :func:`icosphere`, :func:`box`,
:func:`plane_grid`, and the checks :func:`is_closed_oriented` and :func:`sharp_edge_fraction`.

Imported by the CLI's ``demo`` (a generated box) and by the generators; they need
no optional package.
"""

from __future__ import annotations

import math

import numpy as np

from ..geometry import MeshContext, face_normals
from ..validation import MeshValidationError, check_int, check_mesh, check_positive

__all__ = ["icosphere", "box", "plane_grid", "sharp_edge_fraction", "is_closed_oriented"]

# ---------------------------------------------------------------------------
# plain-numpy primitives
# ---------------------------------------------------------------------------


def icosphere(subdivisions: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """A unit-radius geodesic sphere centred at the origin.

    Parameters
    ----------
    subdivisions : int
        Number of 1-to-4 midpoint subdivisions of the icosahedron, >= 0.

    Returns
    -------
    V : numpy.ndarray, shape (10 * 4**s + 2, 3), float64
        Vertices, all at distance 1 from the origin.
    F : numpy.ndarray, shape (20 * 4**s, 3), int64
        Outward (counter-clockwise seen from outside) triangles.

    Raises
    ------
    MeshValidationError
        If ``subdivisions`` is not an integer >= 0.
    """
    subdivisions = check_int(subdivisions, "subdivisions", minimum=0)
    t = (1.0 + math.sqrt(5.0)) / 2.0
    V = np.array(
        [[-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0],
         [0, -1, t], [0, 1, t], [0, -1, -t], [0, 1, -t],
         [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1]],
        dtype=np.float64,
    )
    F = np.array(
        [[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11],
         [1, 5, 9], [5, 11, 4], [11, 10, 2], [10, 7, 6], [7, 1, 8],
         [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8], [3, 8, 9],
         [4, 9, 5], [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1]],
        dtype=np.int64,
    )
    V /= np.linalg.norm(V, axis=1, keepdims=True)
    for _ in range(subdivisions):
        n = V.shape[0]
        E = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
        uniq, inv = np.unique(E, axis=0, return_inverse=True)
        inv = inv.reshape(-1)
        mid = V[uniq[:, 0]] + V[uniq[:, 1]]
        mid /= np.linalg.norm(mid, axis=1, keepdims=True)
        m = F.shape[0]
        a, b, c = F[:, 0], F[:, 1], F[:, 2]
        ab, bc, ca = n + inv[:m], n + inv[m:2 * m], n + inv[2 * m:]
        F = np.concatenate([
            np.stack([a, ab, ca], 1), np.stack([b, bc, ab], 1),
            np.stack([c, ca, bc], 1), np.stack([ab, bc, ca], 1),
        ])
        V = np.vstack([V, mid])
    return V, F


def box(size=(1.0, 1.0, 1.0), *, target_faces: int = 1200) -> tuple[np.ndarray, np.ndarray]:
    """An axis-aligned box centred at the origin, each side a regular grid of right triangles.

    Parameters
    ----------
    size : sequence of 3 floats
        Edge lengths along x, y, z, each > 0.
    target_faces : int
        Approximate number of triangles (>= 12). Each axis is split into
        ``max(1, round(size_i / h))`` segments, with ``h`` chosen so the total
        is close to this number.

    Returns
    -------
    V : numpy.ndarray, shape (n, 3), float64
    F : numpy.ndarray, shape (m, 3), int64
        A closed, outwardly oriented two-manifold; the 12 box edges are 90 degree creases.

    Raises
    ------
    MeshValidationError
        On a size that is not three positive numbers, or ``target_faces`` < 12.
    """
    s = np.asarray(size, dtype=np.float64) if not isinstance(size, str) else np.array([])
    if s.shape != (3,) or not np.isfinite(s).all() or (s <= 0).any():
        raise MeshValidationError(f"size must be three positive numbers, got {size!r}")
    target_faces = check_int(target_faces, "target_faces", minimum=12)
    area = 2.0 * (s[0] * s[1] + s[1] * s[2] + s[2] * s[0])
    h = math.sqrt(2.0 * area / target_faces)
    nseg = np.maximum(1, np.rint(s / h)).astype(np.int64)
    keys, tris = [], []
    for ax in range(3):
        u, v = [a for a in range(3) if a != ax]
        iu, iv = np.meshgrid(np.arange(nseg[u]), np.arange(nseg[v]), indexing="ij")
        iu, iv = iu.ravel(), iv.ravel()
        for side in (0, nseg[ax]):
            quad = np.zeros((iu.size, 4, 3), dtype=np.int64)
            quad[:, :, ax] = side
            for k, (du, dv) in enumerate(((0, 0), (1, 0), (1, 1), (0, 1))):
                quad[:, k, u] = iu + du
                quad[:, k, v] = iv + dv
            t = np.concatenate([quad[:, [0, 1, 2]], quad[:, [0, 2, 3]]])
            # orient outward: the normal's ax-component must point away from the box
            nrm = np.cross(t[0, 1] - t[0, 0], t[0, 2] - t[0, 0])[ax]
            outward = 1 if side > 0 else -1
            if nrm * outward < 0:
                t = t[:, [0, 2, 1]]
            tris.append(t.reshape(-1, 3))
    allv = np.concatenate(tris)
    keys, inv = np.unique(allv, axis=0, return_inverse=True)
    V = keys / nseg * s - s / 2.0
    F = inv.reshape(-1, 3).astype(np.int64)
    return V.astype(np.float64), F


def plane_grid(n: int = 20) -> tuple[np.ndarray, np.ndarray]:
    """An open, flat ``n`` x ``n`` grid of squares on the unit square ``[0, 1]^2`` at z = 0.

    Parameters
    ----------
    n : int
        Squares per side, >= 1; each square is split into two triangles.

    Returns
    -------
    V : numpy.ndarray, shape ((n + 1)**2, 3), float64
    F : numpy.ndarray, shape (2 * n**2, 3), int64
        Triangles with normal +z.

    Raises
    ------
    MeshValidationError
        If ``n`` is not an integer >= 1.
    """
    n = check_int(n, "n", minimum=1)
    x, y = np.meshgrid(np.linspace(0.0, 1.0, n + 1), np.linspace(0.0, 1.0, n + 1), indexing="ij")
    V = np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], axis=1)
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    a = (i * (n + 1) + j).ravel()
    b, c, d = a + (n + 1), a + (n + 2), a + 1
    F = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)]).astype(np.int64)
    return V, F


# ---------------------------------------------------------------------------
# checks
# ---------------------------------------------------------------------------


def is_closed_oriented(V, F) -> bool:
    """Whether a mesh is a closed, consistently and outwardly oriented two-manifold.

    True when every directed edge occurs exactly once and its reverse occurs
    too (so every undirected edge has exactly two faces, oriented coherently),
    no face is degenerate in its indices, and the signed volume is positive.

    Parameters
    ----------
    V : array_like, shape (n, 3)
    F : array_like, shape (m, 3)

    Returns
    -------
    bool

    Raises
    ------
    MeshValidationError
        If the arrays are invalid.
    """
    V, F = check_mesh(V, F)
    if ((F[:, 0] == F[:, 1]) | (F[:, 1] == F[:, 2]) | (F[:, 2] == F[:, 0])).any():
        return False
    n = np.int64(V.shape[0])
    a = np.concatenate([F[:, 0], F[:, 1], F[:, 2]])
    b = np.concatenate([F[:, 1], F[:, 2], F[:, 0]])
    fwd = a * n + b
    if np.unique(fwd).size != fwd.size:
        return False
    rev = np.sort(b * n + a)
    if not np.array_equal(np.sort(fwd), rev):
        return False
    return _signed_volume(V, F) > 0


def _signed_volume(V: np.ndarray, F: np.ndarray) -> float:
    return float(np.einsum("ij,ij->i", V[F[:, 0]], np.cross(V[F[:, 1]], V[F[:, 2]])).sum() / 6.0)


def sharp_edge_fraction(V, F, *, angle: float = 60.0) -> float:
    """Fraction of interior edges whose dihedral angle (between face normals) exceeds ``angle``.

    Parameters
    ----------
    V : array_like, shape (n, 3)
    F : array_like, shape (m, 3)
    angle : float
        Threshold in degrees, > 0.

    Returns
    -------
    float
        In [0, 1]; 0 when the mesh has no edge shared by two faces.

    Raises
    ------
    MeshValidationError
        On invalid arrays or a non-positive angle.
    """
    angle = check_positive(angle, "angle")
    ctx = MeshContext.from_mesh(V, F)
    pairs = ctx.edge_adjacent_pairs
    if len(pairs) == 0:
        return 0.0
    N = face_normals(V, ctx.F)
    cos = np.clip(np.einsum("ij,ij->i", N[pairs[:, 0]], N[pairs[:, 1]]), -1.0, 1.0)
    return float((cos < math.cos(math.radians(angle))).mean())
