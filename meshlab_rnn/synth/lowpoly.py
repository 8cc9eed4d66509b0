"""Low-poly models of the kind users bring (issue 25): ~1k faces, as modelling tools and CAD exporters write them.

Two families, plain numpy, every shape from a seed:

* :func:`quad_model`: quad-dominant models from a modelling tool (a box with per-axis quad
  counts, a UV sphere with its pole fans, a cylinder, a torus), every quad split along one
  diagonal, as an exporter triangulates it;
* :func:`cad_export_model`: CAD-export triangulations, which are mostly slivers: a cylinder or a
  rounded slot (an extruded convex profile) whose walls are one strip of tall quads and whose
  caps are fans from one rim vertex, and a stretched box whose faces are long thin quad strips.

Each function returns a closed, consistently outward-oriented ``(V, F)`` (checked by
:func:`~meshlab_rnn.synth.primitives.is_closed_oriented` in the tests), scaled to unit bounding-box
diagonal and randomly rotated.
"""

from __future__ import annotations

import numpy as np

from ..validation import MeshValidationError, check_int
from ._common import rotation

__all__ = ["quad_model", "cad_export_model", "organic_lowpoly_model", "decimated_model", "QUAD_KINDS", "CAD_EXPORT_KINDS",
           "ORGANIC_LOWPOLY_KINDS", "sliver_fraction"]

#: The kinds of :func:`quad_model`.
QUAD_KINDS = ("box", "uv_sphere", "cylinder", "torus")
#: The kinds of :func:`cad_export_model`.
CAD_EXPORT_KINDS = ("fan_cylinder", "fan_slot", "strip_box")
#: The kinds of :func:`organic_lowpoly_model`.
ORGANIC_LOWPOLY_KINDS = ("head", "limb", "cage")


def sliver_fraction(V, F, *, quality: float = 0.2) -> float:
    """Share of faces whose quality ``4 sqrt(3) area / sum of squared edges`` is below ``quality``.

    The mean of :func:`meshlab_rnn.vertex_update.sliver_faces` (the solver's sliver test; its
    default threshold, :data:`~meshlab_rnn.vertex_update.SLIVER_QUALITY`, is this one's). Unlike
    :func:`~meshlab_rnn.vertex_update.sliver_share` it takes the raw arrays, unchecked; without
    faces it is NaN.
    """
    from ..vertex_update import sliver_faces  # here, so that importing this module stays as light as it was (no scipy)

    return float(np.mean(sliver_faces(V, F, quality=quality)))


def _quad_corners(P: np.ndarray) -> tuple[np.ndarray, ...]:
    """The corners ``p, q, r, s`` (each (k,)) of the quads of a (a + 1, b + 1, 3) point grid, in (u, v) order."""
    a, b = P.shape[0] - 1, P.shape[1] - 1
    idx = np.arange((a + 1) * (b + 1)).reshape(a + 1, b + 1)
    return idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()


def _grid(P: np.ndarray, *, flip_diagonal: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Quads of a (a + 1, b + 1, 3) point grid, each split in two: ``(V, F)``, oriented as (u, v, u x v)."""
    p, q, r, s = _quad_corners(P)
    if flip_diagonal:
        F = np.concatenate([np.c_[p, q, s], np.c_[q, r, s]])
    else:
        F = np.concatenate([np.c_[p, q, r], np.c_[p, r, s]])
    return P.reshape(-1, 3), F


def _weld(parts) -> tuple[np.ndarray, np.ndarray]:
    """Join ``[(V, F)]``, merge coincident vertices, drop the faces that collapse (a pole's)."""
    Vs, Fs, off = [], [], 0
    for V, F in parts:
        Vs.append(V)
        Fs.append(F + off)
        off += len(V)
    V, F = np.concatenate(Vs), np.concatenate(Fs)
    key = np.round(V / 1e-9).astype(np.int64)
    _, first, inv = np.unique(key, axis=0, return_index=True, return_inverse=True)
    inv = inv.ravel()
    F = inv[F]
    F = F[(F[:, 0] != F[:, 1]) & (F[:, 1] != F[:, 2]) & (F[:, 2] != F[:, 0])]
    used = np.unique(F)
    remap = np.full(len(first), -1)
    remap[used] = np.arange(used.size)
    return V[first][used], remap[F]


def _orient(V, F, inside) -> np.ndarray:
    """Flip the faces whose normal points towards ``inside(centroids)`` (a point inside, per face)."""
    P = V[F]
    n = np.cross(P[:, 1] - P[:, 0], P[:, 2] - P[:, 0])
    c = P.mean(axis=1)
    bad = np.einsum("ij,ij->i", n, c - inside(c)) < 0
    F = F.copy()
    F[bad] = F[bad][:, [0, 2, 1]]
    return F


def _finish(V, F, rng) -> tuple[np.ndarray, np.ndarray]:
    V = V - 0.5 * (V.min(axis=0) + V.max(axis=0))
    V = V / np.linalg.norm(V.max(axis=0) - V.min(axis=0))
    return V @ rotation(rng).T, F.astype(np.int64)


def _box_faces(size, counts, rng, *, jitter: float = 0.0, fan_share: float | None = None):
    """The six faces of a box as quad grids; ``counts`` quads along each axis (jittered spacing).

    Each face's quads are split along one diagonal, the same for the face and drawn per face; with
    ``fan_share`` instead that share of them is fanned from a centre vertex (:func:`_grid_mixed`).
    """
    def ticks(n, length):
        t = np.linspace(0.0, 1.0, n + 1)
        if jitter and n > 1:
            t[1:-1] += rng.uniform(-jitter, jitter, n - 1) / n
        return (t - 0.5) * length

    ax = [ticks(c, s) for c, s in zip(counts, size)]
    parts = []
    for k in range(3):
        i, j = [a for a in range(3) if a != k]
        u, v = np.meshgrid(ax[i], ax[j], indexing="ij")
        for sign in (-1.0, 1.0):
            P = np.zeros(u.shape + (3,))
            P[..., i], P[..., j], P[..., k] = u, v, sign * size[k] / 2
            parts.append(_grid(P, flip_diagonal=bool(rng.integers(2))) if fan_share is None
                         else _grid_mixed(P, rng, fan_share))
    V, F = _weld(parts)
    return V, _orient(V, F, lambda c: np.zeros_like(c))


def _revolve(profile_r, profile_z, n_seg):
    """Surface of revolution of the polyline (r, z) about z: a (len, n_seg + 1) grid (welded seam)."""
    t = np.linspace(0.0, 2 * np.pi, n_seg + 1)
    P = np.stack([profile_r[:, None] * np.cos(t), profile_r[:, None] * np.sin(t),
                  np.broadcast_to(profile_z[:, None], (len(profile_r), n_seg + 1))], axis=-1)
    return _grid(P)


def quad_model(kind: str, *, seed: int, target_faces: int = 1000) -> tuple[np.ndarray, np.ndarray]:
    """A quad-dominant low-poly model, quads triangulated along one diagonal.

    Parameters
    ----------
    kind : {"box", "uv_sphere", "cylinder", "torus"}
    seed : int
        Seed of the proportions, the quad counts, the diagonals and the rotation.
    target_faces : int
        About this many triangles (>= 100).

    Returns
    -------
    V : numpy.ndarray, shape (n, 3)
    F : numpy.ndarray, shape (m, 3), int64

    Raises
    ------
    MeshValidationError
        On an unknown ``kind`` or a bad ``target_faces``.
    """
    if kind not in QUAD_KINDS:
        raise MeshValidationError(f"kind must be one of {QUAD_KINDS}, got {kind!r}")
    target_faces = check_int(target_faces, "target_faces", minimum=100)
    rng = np.random.default_rng(seed)
    quads = target_faces / 2
    if kind == "box":
        size = rng.uniform(0.3, 1.0, 3)
        # quads per unit length the same on every face: sum over faces of counts_i * counts_j = quads
        area = 2 * (size[0] * size[1] + size[1] * size[2] + size[0] * size[2])
        density = np.sqrt(quads / area)
        counts = np.maximum(1, np.round(size * density * rng.uniform(0.6, 1.4, 3))).astype(int)
        V, F = _box_faces(size, counts, rng, jitter=0.3)
    elif kind == "uv_sphere":
        rings = int(round(np.sqrt(quads / 2)))
        seg = int(round(quads / rings))
        phi = np.linspace(0.0, np.pi, rings + 1)
        ab = rng.uniform(0.6, 1.0, 2)
        V, F = _weld([_revolve(np.sin(phi), -np.cos(phi), seg)])
        V = V * np.array([1.0, ab[0], ab[1]])
        F = _orient(V, F, lambda c: np.zeros_like(c))
    elif kind == "cylinder":
        r, h = rng.uniform(0.2, 0.5), rng.uniform(0.6, 1.2)
        seg = int(rng.integers(16, 33))
        rings = max(1, int(round(quads / seg - 2)))
        side = _revolve(np.full(rings + 1, r), np.linspace(-h / 2, h / 2, rings + 1), seg)
        caps = [_revolve(np.array([0.0, r]), np.full(2, z), seg) for z in (-h / 2, h / 2)]  # pole fans
        V, F = _weld([side, *caps])
        F = _orient(V, F, lambda c: np.zeros_like(c))
    else:  # torus
        R, r = 0.5, rng.uniform(0.12, 0.3)
        minor = int(round(np.sqrt(quads * r / R)))
        major = int(round(quads / max(minor, 3)))
        minor = max(minor, 3)
        t = np.linspace(0.0, 2 * np.pi, minor + 1)
        V, F = _weld([_revolve(R + r * np.cos(t), r * np.sin(t), major)])

        def tube_centre(c):
            rho = np.maximum(np.linalg.norm(c[:, :2], axis=1, keepdims=True), 1e-12)
            return np.c_[R * c[:, :2] / rho, np.zeros(len(c))]

        F = _orient(V, F, tube_centre)
    return _finish(V, F, rng)


def _profile_prism(profile: np.ndarray, h: float, rings: int):
    """A convex profile (k, 2) extruded by ``h``: walls of ``rings`` strips of quads, caps fanned from vertex 0."""
    k = len(profile)
    z = np.linspace(-h / 2, h / 2, rings + 1)
    ring = np.r_[np.arange(k), 0]
    P = np.stack([np.broadcast_to(profile[ring, 0], (rings + 1, k + 1)), np.broadcast_to(profile[ring, 1], (rings + 1, k + 1)),
                  np.broadcast_to(z[:, None], (rings + 1, k + 1))], axis=-1)
    parts = [_grid(P)]
    fan = np.c_[np.zeros(k - 2, int), np.arange(1, k - 1), np.arange(2, k)]  # the CAD exporter's fan from one corner
    for zc in (-h / 2, h / 2):
        parts.append((np.c_[profile, np.full(k, zc)], fan))
    V, F = _weld(parts)
    return V, _orient(V, F, lambda c: np.zeros_like(c))  # convex about the origin


def cad_export_model(kind: str, *, seed: int, target_faces: int = 1000) -> tuple[np.ndarray, np.ndarray]:
    """A CAD-export triangulation: long wall strips and corner fans, mostly slivers.

    Parameters
    ----------
    kind : {"fan_cylinder", "fan_slot", "strip_box"}
        A cylinder, or a rounded slot (two half circles joined by straight sides), with one strip of
        tall quads around the wall and caps fanned from one rim vertex; or a box whose faces are
        strips of long thin quads (a few along one axis, many along the other).
    seed : int
    target_faces : int
        About this many triangles (>= 100).

    Returns
    -------
    V : numpy.ndarray, shape (n, 3)
    F : numpy.ndarray, shape (m, 3), int64

    Raises
    ------
    MeshValidationError
        On an unknown ``kind`` or a bad ``target_faces``.
    """
    if kind not in CAD_EXPORT_KINDS:
        raise MeshValidationError(f"kind must be one of {CAD_EXPORT_KINDS}, got {kind!r}")
    target_faces = check_int(target_faces, "target_faces", minimum=100)
    rng = np.random.default_rng(seed)
    if kind == "strip_box":
        size = rng.uniform(0.3, 1.0, 3)
        long_axis = int(rng.integers(3))
        counts = np.full(3, 2)
        counts[long_axis] = 1
        # faces along the long axis: many thin strips across it
        strips = int(round(target_faces / 12))  # 4 faces of 2 x strips quads, 2 end faces of 2 x 2
        counts[(long_axis + 1) % 3] = strips
        V, F = _box_faces(size, counts, rng)
        return _finish(V, F, rng)
    h = rng.uniform(0.3, 1.2)
    rings = int(rng.integers(1, 3))
    # k rim vertices: k quads per ring on the wall (2 k rings triangles) and 2 (k - 2) in the fans
    k = max(8, int(round((target_faces + 4) / (2 * rings + 2))))
    if kind == "fan_cylinder":
        t = np.linspace(0.0, 2 * np.pi, k, endpoint=False)
        profile = np.c_[np.cos(t), np.sin(t) * rng.uniform(0.6, 1.0)] * rng.uniform(0.3, 0.6)
    else:
        half, length = k // 2, rng.uniform(0.5, 1.5)
        t = np.linspace(-np.pi / 2, np.pi / 2, half)
        right = np.c_[length / 2 + 0.3 * np.cos(t), 0.3 * np.sin(t)]
        profile = np.concatenate([right, -right])
    V, F = _profile_prism(profile, h, rings)
    return _finish(V, F, rng)


def _warped(n: int, rng, strength: float, *, dense: float = 1.0, centre: float = 0.5, width: float = 0.15) -> np.ndarray:
    """``n + 1`` increasing ticks from 0 to 1, unevenly spaced: neighbouring gaps differ up to
    ``exp(2 strength)``, and about ``centre`` (within ``width``) they are ``dense`` times smaller
    (a modeller's detail region: the face of a head, a hand)."""
    x = (np.arange(n) + 0.5) / n
    gaps = np.exp(rng.uniform(-strength, strength, n)) / (1.0 + (dense - 1.0) * np.exp(-((x - centre) / width) ** 2))
    t = np.concatenate([[0.0], np.cumsum(gaps)])
    return t / t[-1]


def _radial_bumps(dirs: np.ndarray, rng, n_bumps: int, width: tuple, height: tuple) -> np.ndarray:
    """A smooth scale factor per unit direction (k, 3): 1 plus a few Gaussian bumps and dents."""
    centres = rng.normal(size=(n_bumps, 3))
    centres /= np.linalg.norm(centres, axis=1, keepdims=True)
    w = rng.uniform(*width, n_bumps)
    h = rng.uniform(*height, n_bumps) * rng.choice([-1.0, 1.0, 1.0], n_bumps)
    cos = np.clip(dirs @ centres.T, -1.0, 1.0)
    return 1.0 + (h * np.exp(-(np.arccos(cos) / w) ** 2)).sum(axis=1)


def _grid_mixed(P: np.ndarray, rng, share: float) -> tuple[np.ndarray, np.ndarray]:
    """Quads of a (a + 1, b + 1, 3) point grid as :func:`_grid` makes them, but a ``share`` of them fanned
    into four triangles from a new centre vertex (a modeller's triangles among the quads)."""
    p, q, r, s = _quad_corners(P)
    V = P.reshape(-1, 3)
    fan = rng.random(p.size) < share
    c = V.shape[0] + np.arange(int(fan.sum()))
    centres = 0.25 * (V[p[fan]] + V[q[fan]] + V[r[fan]] + V[s[fan]])
    pf, qf, rf, sf = p[fan], q[fan], r[fan], s[fan]
    keep = ~fan
    F = np.concatenate([np.c_[p[keep], q[keep], r[keep]], np.c_[p[keep], r[keep], s[keep]],
                        np.c_[pf, qf, c], np.c_[qf, rf, c], np.c_[rf, sf, c], np.c_[sf, pf, c]])
    return np.concatenate([V, centres]), F


def organic_lowpoly_model(kind: str, *, seed: int, target_faces: int = 1000) -> tuple[np.ndarray, np.ndarray]:
    """An organic low-poly model as a modelling tool exports it: large, unevenly sized quads and triangles.

    Issue 31 item 5: a 968-face low-poly head came back worse than its noisy input. These are
    closed models of that kind, every quad split along one diagonal and a share of them fanned
    from a centre vertex (a modeller's triangles among the quads), with unevenly spaced edge loops:

    * ``head``: a UV sphere with warped ring and segment spacing, stretched into an ellipsoid and
      bent by a few broad bumps and dents (a nose, a brow, cheeks);
    * ``limb``: a tube along a bent axis whose radius swells and narrows, capped by pole fans;
    * ``cage``: a box with uneven quad counts and spacing inflated towards a blob (a subdivision
      cage, as a character's base mesh).

    Parameters
    ----------
    kind : {"head", "limb", "cage"}
    seed : int
        Seed of the shape, the spacing, the triangle share and the rotation.
    target_faces : int
        About this many triangles (>= 100).

    Returns
    -------
    V : numpy.ndarray, shape (n, 3)
    F : numpy.ndarray, shape (m, 3), int64
        Closed and consistently outward-oriented, scaled to unit bounding-box diagonal, then rotated.

    Raises
    ------
    MeshValidationError
        On an unknown ``kind`` or a bad ``target_faces``.
    """
    if kind not in ORGANIC_LOWPOLY_KINDS:
        raise MeshValidationError(f"kind must be one of {ORGANIC_LOWPOLY_KINDS}, got {kind!r}")
    target_faces = check_int(target_faces, "target_faces", minimum=100)
    rng = np.random.default_rng(seed)
    share = rng.uniform(0.1, 0.3)  # quads fanned into four triangles: each adds two faces
    quads = target_faces / (2 * (1 + share))
    if kind == "cage":
        size = rng.uniform(0.5, 1.0, 3)
        area = 2 * (size[0] * size[1] + size[1] * size[2] + size[0] * size[2])
        counts = np.maximum(2, np.round(size * np.sqrt(quads / area) * rng.uniform(0.7, 1.3, 3))).astype(int)
        V, F = _box_faces(size, counts, rng, jitter=0.45, fan_share=share)
        r = np.linalg.norm(V, axis=1, keepdims=True)
        d = V / r
        h = np.pi / (2 * counts.mean())  # about one quad, as an angle seen from the centre
        blob = (_radial_bumps(d, rng, 5, (0.4, 0.9), (0.05, 0.25))
                + _radial_bumps(d, rng, int(rng.integers(4, 9)), (1.0 * h, 2.5 * h), (0.08, 0.2)) - 1.0)[:, None]
        # half-way from the box to a sphere of its mean radius: a rounded cage, corners kept soft
        V = (0.5 * V + 0.5 * d * r.mean()) * blob
        return _finish(V, _orient(V, F, lambda c: np.zeros_like(c)), rng)
    if kind == "head":
        rings = max(4, int(round(np.sqrt(quads / 2) * rng.uniform(0.8, 1.2))))
        seg = max(6, int(round(quads / rings)))
        dense = rng.uniform(10.0, 30.0)  # the face: loops this many times closer than on the back of the head
        phi = np.pi * _warped(rings, rng, 0.6, dense=dense, centre=rng.uniform(0.4, 0.6), width=0.12)
        t = 2 * np.pi * _warped(seg, rng, 0.5, dense=dense, centre=rng.uniform(0.3, 0.7), width=0.1)
        P = np.stack([np.sin(phi)[:, None] * np.cos(t), np.sin(phi)[:, None] * np.sin(t),
                      np.broadcast_to(-np.cos(phi)[:, None], (rings + 1, seg + 1))], axis=-1)
        P[:, -1] = P[:, 0]  # the seam closes exactly
        P[0], P[-1] = P[0, 0], P[-1, 0]  # and so do the poles
        V, F = _weld([_grid_mixed(P, rng, share)])
        d = V / np.maximum(np.linalg.norm(V, axis=1, keepdims=True), 1e-12)
        h = np.pi / rings  # the mean angular edge length: a nose, ears, eye sockets are one to three of it
        scale = (_radial_bumps(d, rng, 4, (0.4, 0.8), (0.05, 0.2))
                 + _radial_bumps(d, rng, int(rng.integers(5, 11)), (1.0 * h, 2.5 * h), (0.08, 0.25)) - 1.0)
        V = d * scale[:, None] * np.r_[rng.uniform(0.7, 1.0, 2), 1.0]
        return _finish(V, _orient(V, F, lambda c: np.zeros_like(c)), rng)
    # limb: a tube whose centre line bends in one plane; radius swells along it
    seg = max(6, int(round(np.sqrt(quads * 1.13) * rng.uniform(0.6, 1.0))))  # 1.13: the mean girth
    rings = max(2, int(round(quads / seg - 2)))
    s = _warped(rings, rng, 0.6)
    radius = 0.18 * (1.0 + 0.35 * np.sin(2 * np.pi * (s * rng.uniform(1.0, 2.5) + rng.uniform())))
    # knuckles and creases one to three edge loops wide
    for _ in range(int(rng.integers(3, 7))):
        c, w = rng.uniform(0.1, 0.9), rng.uniform(1.0, 3.0) / rings
        radius = radius * (1.0 + rng.uniform(-0.25, 0.3) * np.exp(-((s - c) / w) ** 2))
    bend = rng.uniform(0.3, 1.0)
    t = 2 * np.pi * _warped(seg, rng, 0.4)
    prof_r, prof_z = np.r_[0.0, radius, 0.0], np.r_[0.0, s, 1.0]
    P = np.stack([prof_r[:, None] * np.cos(t), prof_r[:, None] * np.sin(t),
                  np.broadcast_to(prof_z[:, None], (len(prof_r), seg + 1))], axis=-1)
    P[:, -1] = P[:, 0]
    P[0], P[-1] = P[0, 0], P[-1, 0]
    V, F = _weld([_grid_mixed(P, rng, share)])
    z = V[:, 2]
    centre = np.c_[bend * (z - 0.5) ** 2, np.zeros_like(z), z]  # the centre line, a parabola in x-z
    V = V.copy()
    V[:, 0] += centre[:, 0]

    def axis_point(c):
        zc = np.clip(c[:, 2], 0.02, 0.98)  # inside the caps too
        return np.c_[bend * (zc - 0.5) ** 2, np.zeros_like(zc), zc]

    return _finish(V, _orient(V, F, axis_point), rng)


def decimated_model(V, F, *, target_faces: int) -> tuple[np.ndarray, np.ndarray]:
    """A dense mesh simplified to ``target_faces`` by PyMeshLab's quadric edge collapse, as a user's
    low-poly export: triangles of very uneven size, large on flat parts and small where it bends,
    so that real detail stands one or two faces wide (issue 31 item 5: the default made such models
    worse than their noisy input, where the self-check saw nothing).

    Parameters
    ----------
    V : array_like, shape (n, 3)
    F : array_like, shape (m, 3)
    target_faces : int
        About this many triangles (>= 100, fewer than ``m``).

    Returns
    -------
    V : numpy.ndarray, shape (k, 3)
    F : numpy.ndarray, shape (j, 3), int64
        Scaled to unit bounding-box diagonal, unreferenced vertices removed.

    Raises
    ------
    MeshValidationError
        On invalid arrays or a bad ``target_faces``.
    """
    from ..io import meshset_from_arrays
    from ..validation import check_mesh

    V, F = check_mesh(V, F)
    target_faces = check_int(target_faces, "target_faces", minimum=100)
    if target_faces >= len(F):
        raise MeshValidationError(f"target_faces must be below the mesh's {len(F)} faces, got {target_faces}")
    ms = meshset_from_arrays((V, F))
    # every option explicit: PyMeshLab keeps a process's last values as the next call's defaults
    ms.meshing_decimation_quadric_edge_collapse(
        targetfacenum=target_faces, targetperc=0.0, qualitythr=0.3, preserveboundary=False, boundaryweight=1.0,
        preservenormal=True, preservetopology=True, optimalplacement=True, planarquadric=False,
        planarweight=0.001, qualityweight=False, autoclean=True, selected=False)
    ms.meshing_remove_unreferenced_vertices()
    m = ms.current_mesh()
    Vd = np.array(m.vertex_matrix(), dtype=np.float64)
    Vd = Vd - 0.5 * (Vd.min(axis=0) + Vd.max(axis=0))
    return Vd / np.linalg.norm(Vd.max(axis=0) - Vd.min(axis=0)), np.array(m.face_matrix(), dtype=np.int64)
