"""Procedural training shapes: CAD-like solids with sharp features, organic surfaces, and simple primitives.

The training set of organic scans has few parts with sharp creases and flat
faces, while mesh-denoising benchmarks are full of them. :func:`cad_shape`
fills the gap with random solids built by constructive solid geometry
(``manifold3d``, the optional ``train`` extra) and remeshed with PyMeshLab's
isotropic explicit remeshing, so that their triangles look like those of a
scanned or benchmark mesh (near-uniform, near-equilateral) while the creases
survive (edges sharper than ``featuredeg`` = 30 degrees are kept as features).

The organic test meshes, on the other hand, are 50k-170k-face scans of
statues with detail down to the triangle scale, and the training scans are
few. :func:`organic_shape` adds random smooth blobs with large lobes, medium
bumps, fine relief at a few edge lengths and rounded wrinkles, on an
irregular triangulation, at any resolution (:func:`organic_shapes` cycles
through :data:`ORGANIC_RESOLUTIONS`, 8k to 150k faces).

Every generated shape is

* a closed, two-manifold, consistently and outwardly oriented triangle mesh
  (every undirected edge is shared by exactly two faces, each directed edge
  occurs once, the signed volume is positive), without self-intersections;
* normalised: centred on its bounding-box centre, with bounding-box diagonal 1
  (so the mean edge length follows from ``target_faces``);
* randomly rotated, and fully determined by its ``seed``.

The kinds are generic primitives and random combinations of them; none is
modelled after a benchmark object.

:func:`icosphere`, :func:`box` and :func:`plane_grid` are plain-numpy
primitives with known answers for tests and examples.
"""

from __future__ import annotations

import logging
import math

import numpy as np

from ..validation import MeshValidationError, check_int
from ._common import FEATURE_DEG, face_targets, load_manifold3d, normalise, object_seeds, remesh, retrying, Retry, rotation, target_length
from .primitives import box, icosphere, is_closed_oriented, plane_grid, sharp_edge_fraction

__all__ = [
    "SHAPE_KINDS",
    "ORGANIC_RESOLUTIONS",
    "cad_shape",
    "cad_shapes",
    "organic_shape",
    "organic_shapes",
    "icosphere",
    "box",
    "plane_grid",
    "sharp_edge_fraction",
    "is_closed_oriented",
]

logger = logging.getLogger(__name__)

#: Names accepted by ``cad_shape(kind=...)``.
SHAPE_KINDS: tuple[str, ...] = (
    "box",
    "cylinder",
    "frustum",
    "prism",
    "chamfered_box",
    "bevelled_box",
    "extrusion",
    "stepped_block",
    "holed_block",
    "revolved",
    "boolean",
    "sphere_box",
    "capped_cylinder",
)

_SEGMENTS = 96  # circular segments of round primitives: 3.75 degrees between facets, far below featuredeg
FEATURE_DEG = 30.0
MAX_ATTEMPTS = 12


# ---------------------------------------------------------------------------
# CSG building blocks (manifold3d, imported lazily)
# ---------------------------------------------------------------------------


def _place(man, R: np.ndarray, t) -> object:
    A = np.hstack([R, np.asarray(t, dtype=np.float64).reshape(3, 1)])
    return man.transform(A.tolist())


def _volume(man) -> float:
    return 0.0 if man.is_empty() else float(man.volume())


def _star_polygon(rng: np.random.Generator, *, k: int, radius: float, irregular: float) -> np.ndarray:
    """A simple (star-shaped) counter-clockwise polygon with ``k`` corners."""
    ang = np.sort(rng.uniform(0.0, 2.0 * np.pi, k) * irregular + np.arange(k) * 2.0 * np.pi / k * (1 - irregular))
    ang = np.sort(np.mod(ang, 2.0 * np.pi))
    # keep corners apart so no sliver edges appear
    gaps = np.diff(np.concatenate([ang, ang[:1] + 2 * np.pi]))
    if gaps.min() < 0.25 * 2 * np.pi / k:
        ang = np.arange(k) * 2.0 * np.pi / k + rng.uniform(0, 2 * np.pi)
    r = radius * rng.uniform(1.0 - irregular, 1.0, k)
    return np.stack([r * np.cos(ang), r * np.sin(ang)], axis=1)


def _regular_polygon(rng: np.random.Generator, *, k: int, radius: float) -> np.ndarray:
    ang = np.arange(k) * 2.0 * np.pi / k + rng.uniform(0, 2 * np.pi / k)
    ang = ang + rng.uniform(-0.15, 0.15, k) * 2.0 * np.pi / k
    r = radius * rng.uniform(0.85, 1.0, k)
    return np.stack([r * np.cos(ang), r * np.sin(ang)], axis=1)


def _extrude(m3d, poly: np.ndarray, height: float, *, scale_top=(1.0, 1.0)):
    cs = m3d.CrossSection([np.ascontiguousarray(poly, dtype=np.float64)])
    return m3d.Manifold.extrude(cs, height, scale_top=scale_top).translate((0.0, 0.0, -height / 2.0))


def _p_box(m3d, rng):
    return m3d.Manifold.cube(tuple(rng.uniform(0.35, 1.0, 3)), True)


def _p_cylinder(m3d, rng):
    return m3d.Manifold.cylinder(rng.uniform(0.4, 1.2), rng.uniform(0.15, 0.5), -1.0, _SEGMENTS, True)


def _p_frustum(m3d, rng):
    r0 = rng.uniform(0.25, 0.55)
    r1 = 0.0 if rng.random() < 0.25 else r0 * rng.uniform(0.2, 0.8)
    return m3d.Manifold.cylinder(rng.uniform(0.4, 1.0), r0, r1, _SEGMENTS, True)


def _p_prism(m3d, rng):
    k = int(rng.integers(3, 9))
    return _extrude(m3d, _regular_polygon(rng, k=k, radius=rng.uniform(0.25, 0.5)), rng.uniform(0.3, 1.2))


def _p_sphere(m3d, rng):
    return m3d.Manifold.sphere(rng.uniform(0.3, 0.55), _SEGMENTS)


def _chamfered_box(m3d, rng):
    """A box whose edges parallel to one or two of its axes are chamfered (the others stay 90 degrees)."""
    d = rng.uniform(0.4, 1.0, 3)
    half = d / 2.0
    man = m3d.Manifold.cube(tuple(d), True)
    axes = rng.choice(3, size=int(rng.integers(1, 3)), replace=False)
    for ax in axes:
        u, v = [a for a in range(3) if a != ax]
        c = rng.uniform(0.08, 0.25) * min(d[u], d[v])
        phi = np.radians(45.0) if rng.random() < 0.6 else rng.uniform(np.radians(30), np.radians(60))
        for su in (-1.0, 1.0):
            for sv in (-1.0, 1.0):
                n = np.zeros(3)
                n[u], n[v] = su * math.cos(phi), sv * math.sin(phi)
                corner = np.zeros(3)
                corner[u], corner[v] = su * half[u], sv * half[v]
                man = man.trim_by_plane(tuple(-n), float(-(n @ corner - c)))
    return man


def _bevelled_box(m3d, rng):
    d = rng.uniform(0.4, 1.0, 3)
    man = m3d.Manifold.cube(tuple(d), True)
    half = d / 2.0
    for _ in range(int(rng.integers(1, 5))):
        sgn = rng.choice([-1.0, 1.0], 3)
        if rng.random() < 0.7:  # bevel one edge, at a random angle
            ax = int(rng.integers(3))
            u, v = [a for a in range(3) if a != ax]
            phi = rng.uniform(np.radians(25), np.radians(65))
            n = np.zeros(3)
            n[u], n[v] = sgn[u] * math.cos(phi), sgn[v] * math.sin(phi)
            corner = np.zeros(3)
            corner[u], corner[v] = sgn[u] * half[u], sgn[v] * half[v]
        else:  # cut one corner
            n = sgn * rng.uniform(0.6, 1.0, 3)
            n /= np.linalg.norm(n)
            corner = sgn * half
        depth = rng.uniform(0.1, 0.3) * d.min()
        # keep the points x with n.x <= n.corner - depth
        man = man.trim_by_plane(tuple(-n), float(-(n @ corner - depth)))
    return man


def _extrusion(m3d, rng):
    k = int(rng.integers(5, 13))
    poly = _star_polygon(rng, k=k, radius=0.5, irregular=rng.uniform(0.2, 0.55))
    man = _extrude(m3d, poly, rng.uniform(0.15, 0.6))
    if rng.random() < 0.4:  # a second, crossing extrusion
        poly2 = _star_polygon(rng, k=int(rng.integers(4, 9)), radius=0.35, irregular=rng.uniform(0.1, 0.4))
        other = _extrude(m3d, poly2, rng.uniform(0.3, 0.8)).translate(tuple(rng.uniform(-0.15, 0.15, 3)))
        man = man + other
    return man


def _stepped_block(m3d, rng):
    n = int(rng.integers(2, 5))
    man = None
    if rng.random() < 0.5:  # tower of shrinking blocks
        d = np.array([rng.uniform(0.6, 1.0), rng.uniform(0.6, 1.0), rng.uniform(0.12, 0.3)])
        z, c = 0.0, np.zeros(2)
        for _ in range(n):
            blk = m3d.Manifold.cube(tuple(d), True).translate((c[0], c[1], z + d[2] / 2))
            man = blk if man is None else man + blk
            z += d[2]
            shrink = rng.uniform(0.55, 0.85, 2)
            c = c + (1 - shrink) * d[:2] / 2 * rng.uniform(-1, 1, 2)
            d = np.array([d[0] * shrink[0], d[1] * shrink[1], rng.uniform(0.12, 0.3)])
    else:  # staircase
        w, depth = rng.uniform(0.4, 1.0), rng.uniform(0.12, 0.3)
        rise = rng.uniform(0.1, 0.3)
        for i in range(n):
            h = rise * (i + 1)
            blk = m3d.Manifold.cube((depth, w, h), False).translate((i * depth, 0.0, 0.0))
            man = blk if man is None else man + blk
    return man


def _holed_block(m3d, rng):
    d = rng.uniform(0.45, 1.0, 3)
    man = m3d.Manifold.cube(tuple(d), True)
    for _ in range(int(rng.integers(1, 5))):
        ax = int(rng.integers(3))
        u, v = [a for a in range(3) if a != ax]
        r = rng.uniform(0.06, 0.2) * min(d[u], d[v])
        c = np.zeros(3)
        c[u] = rng.uniform(-1, 1) * (d[u] / 2 - 2 * r)
        c[v] = rng.uniform(-1, 1) * (d[v] / 2 - 2 * r)
        through = rng.random() < 0.6
        length = d[ax] * (1.5 if through else rng.uniform(0.3, 0.7))
        tool = m3d.Manifold.cylinder(length, r, -1.0, _SEGMENTS, True)
        if rng.random() < 0.3:  # a square pocket / slot instead of a round hole
            s = np.full(3, 2 * r)
            s[u] *= rng.uniform(1.0, 2.5)
            s[2] = length
            tool = m3d.Manifold.cube(tuple(s), True)
        # the tool is built along z: bring z onto axis ax
        R = np.eye(3)[:, [u, v, ax]]
        if np.linalg.det(R) < 0:
            R[:, 0] = -R[:, 0]
        if not through:
            c[ax] = rng.choice([-1.0, 1.0]) * d[ax] / 2
        man = man - _place(tool, R, c)
    return man


def _revolved(m3d, rng):
    n = int(rng.integers(2, 6))
    zs = np.cumsum(rng.uniform(0.1, 0.35, n + 1))
    zs -= zs[0]
    rs = rng.uniform(0.15, 0.5, n)
    r_in = rng.uniform(0.05, 0.6) * rs.min() if rng.random() < 0.4 else 0.0
    pts = [(r_in, zs[0])]
    for i in range(n):
        if rng.random() < 0.3:  # a tapered section
            pts += [(rs[i], zs[i]), (rs[i] * rng.uniform(0.6, 1.0), zs[i + 1])]
        else:  # a cylindrical step
            pts += [(rs[i], zs[i]), (rs[i], zs[i + 1])]
    pts.append((r_in, zs[-1]))
    poly = np.asarray(pts, dtype=np.float64)
    # drop consecutive duplicates so the contour is simple
    keep = np.ones(len(poly), bool)
    keep[1:] = np.abs(np.diff(poly, axis=0)).sum(axis=1) > 1e-9
    poly = poly[keep]
    cs = m3d.CrossSection([poly[::-1].copy()]) if _area2(poly) < 0 else m3d.CrossSection([poly])
    return m3d.Manifold.revolve(cs, _SEGMENTS)


def _area2(p: np.ndarray) -> float:
    x, y = p[:, 0], p[:, 1]
    return float(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y))


_PRIMITIVES = (_p_box, _p_cylinder, _p_frustum, _p_prism, _p_sphere)


def _boolean(m3d, rng):
    man = _PRIMITIVES[int(rng.integers(4))](m3d, rng)  # start from a sharp primitive
    v0 = _volume(man)
    for _ in range(int(rng.integers(1, 4))):
        p = _PRIMITIVES[int(rng.integers(len(_PRIMITIVES)))](m3d, rng)
        p = _place(p.scale(tuple(np.full(3, rng.uniform(0.5, 1.0)))), rotation(rng), rng.normal(0, 0.22, 3))
        op = rng.choice(["union", "difference", "intersection"], p=[0.45, 0.4, 0.15])
        new = {"union": lambda: man + p, "difference": lambda: man - p, "intersection": lambda: man ^ p}[op]()
        if _volume(new) > 0.25 * v0:
            man = new
    return man


def _sphere_box(m3d, rng):
    r = rng.uniform(0.4, 0.6)
    half = r * rng.uniform(0.45, 1.05, 3)
    # at least two flat cuts, meeting in a 90 degree crease inside the sphere
    half[rng.choice(3, size=2, replace=False)] = r * rng.uniform(0.3, 0.65, 2)
    b = m3d.Manifold.cube(tuple(2 * half), True).translate(tuple(rng.uniform(-0.1, 0.1, 3) * r))
    return m3d.Manifold.sphere(r, _SEGMENTS) ^ b


def _capped_cylinder(m3d, rng):
    """A cylinder with a flat bottom and a spherical cap: tangent (hemisphere) or meeting at a crease."""
    r, h = rng.uniform(0.2, 0.45), rng.uniform(0.4, 1.1)
    man = m3d.Manifold.cylinder(h, r, -1.0, _SEGMENTS, False)
    R = r * (1.0 if rng.random() < 0.3 else rng.uniform(1.1, 2.5))
    cap = m3d.Manifold.sphere(R, _SEGMENTS).translate((0.0, 0.0, h - math.sqrt(max(R * R - r * r, 0.0))))
    return man + cap.trim_by_plane((0.0, 0.0, 1.0), h)


_BUILDERS = {
    "box": _p_box,
    "cylinder": _p_cylinder,
    "frustum": _p_frustum,
    "prism": _p_prism,
    "chamfered_box": _chamfered_box,
    "bevelled_box": _bevelled_box,
    "extrusion": _extrusion,
    "stepped_block": _stepped_block,
    "holed_block": _holed_block,
    "revolved": _revolved,
    "boolean": _boolean,
    "sphere_box": _sphere_box,
    "capped_cylinder": _capped_cylinder,
}


# ---------------------------------------------------------------------------
# remeshing and the public generators
# ---------------------------------------------------------------------------


def _largest_component(man):
    parts = man.decompose()
    if len(parts) <= 1:
        return man
    return max(parts, key=_volume)


def _build(kind: str, rng: np.random.Generator, target_faces: int) -> tuple[np.ndarray, np.ndarray]:
    m3d = load_manifold3d()
    man = _BUILDERS[kind](m3d, rng)
    if man is None or man.is_empty() or man.status() != m3d.Error.NoError:
        raise Retry("empty or invalid solid")
    man = _largest_component(man)
    bb = np.asarray(man.bounding_box(), dtype=np.float64)
    lo, hi = bb[:3], bb[3:]
    if (hi - lo).min() < 0.05 * np.linalg.norm(hi - lo):
        raise Retry("too thin")
    scale = 1.0 / np.linalg.norm(hi - lo)
    man = man.translate(tuple(-(lo + hi) / 2.0)).scale((scale, scale, scale))
    area = float(man.surface_area())
    length = target_length(area, target_faces)
    # Split long CSG triangles first: the remesher starts better and creates no folds.
    mesh = man.refine_to_length(length).to_mesh()
    V = np.asarray(mesh.vert_properties, dtype=np.float64)[:, :3]
    F = np.asarray(mesh.tri_verts, dtype=np.int64)
    V, F = remesh(V, F, length, target_faces)
    if F.shape[0] < 0.5 * target_faces or not is_closed_oriented(V, F):
        raise Retry("remeshed surface is not a closed oriented manifold of the requested size")
    # The random rotation is applied to the final vertices: exact, and the remesher
    # behaves best on the construction frame.
    return normalise(V @ rotation(rng).T), F


def cad_shape(*, seed: int, target_faces: int = 8000, kind: str | None = None) -> tuple[np.ndarray, np.ndarray]:
    """One random CAD-like solid with sharp features, remeshed to near-uniform triangles.

    The solid is built with ``manifold3d`` CSG, randomly rotated, normalised
    to bounding-box diagonal 1 centred at the origin, then remeshed with
    PyMeshLab's ``meshing_isotropic_explicit_remeshing`` (6 iterations,
    target edge length from the surface area so the face count is close to
    ``target_faces``, creases sharper than 30 degrees kept as features) and
    cleaned (duplicate vertices and faces, zero-area faces, unreferenced
    vertices removed). A candidate that fails the final check (closed,
    outwardly oriented two-manifold without self-intersections) is rebuilt
    from the same random stream, so the result is still a pure function of
    ``seed``.

    Parameters
    ----------
    seed : int
        Seed (>= 0); the same seed, kind and target give the same mesh.
    target_faces : int
        Approximate number of triangles, >= 200; typically within 10 %.
    kind : str or None
        One of :data:`SHAPE_KINDS`; None picks one at random from ``seed``.

    Returns
    -------
    V : numpy.ndarray, shape (n, 3), float64
    F : numpy.ndarray, shape (m, 3), int64
        A new closed, outwardly oriented two-manifold mesh.

    Raises
    ------
    MeshValidationError
        On a bad seed, target or kind.
    ImportError
        If ``manifold3d`` is not installed.
    RuntimeError
        If no valid shape could be built (should not happen).
    """
    seed = check_int(seed, "seed", minimum=0)
    target_faces = check_int(target_faces, "target_faces", minimum=200)
    if kind is not None and kind not in SHAPE_KINDS:
        raise MeshValidationError(f"kind must be None or one of {SHAPE_KINDS}, got {kind!r}")
    rng = np.random.default_rng(seed)
    if kind is None:
        kind = SHAPE_KINDS[int(rng.integers(len(SHAPE_KINDS)))]
    return retrying(lambda: _build(kind, rng, target_faces), f"cad_shape(seed={seed}, kind={kind!r})")


def cad_shapes(n: int, *, seed: int = 0, target_faces: int = 8000) -> list[tuple[np.ndarray, np.ndarray]]:
    """``n`` random CAD-like shapes, covering the kinds evenly.

    The kinds are taken in a seeded random order of :data:`SHAPE_KINDS`,
    repeated as needed, and every shape gets its own seed derived from
    ``seed`` (``numpy.random.SeedSequence``), so the list is deterministic.

    Parameters
    ----------
    n : int
        Number of shapes, >= 0.
    seed : int
        Seed (>= 0) of the whole list.
    target_faces : int
        Approximate triangle count of each shape (see :func:`cad_shape`).

    Returns
    -------
    list of (V, F)
        ``V`` (n_i, 3) float64 and ``F`` (m_i, 3) int64 per shape.

    Raises
    ------
    MeshValidationError
        On bad arguments.
    """
    n, seed, seeds = object_seeds(n, seed)
    target_faces = check_int(target_faces, "target_faces", minimum=200)
    rng = np.random.default_rng(seed)
    order = rng.permutation(len(SHAPE_KINDS))
    return [
        cad_shape(seed=int(seeds[i]), target_faces=target_faces, kind=SHAPE_KINDS[order[i % len(order)]])
        for i in range(n)
    ]


# ---------------------------------------------------------------------------
# organic shapes: star-shaped blobs with multi-scale displacement
# ---------------------------------------------------------------------------

#: Resolutions (triangle counts) that :func:`organic_shapes` cycles through by default,
#: from a coarse training mesh to a high-resolution statue scan.
ORGANIC_RESOLUTIONS: tuple[int, ...] = (8000, 20000, 50000, 150000)

_PLANE_WAVES = 24  # random plane waves per noise band: enough to look isotropic, cheap to evaluate
_MIN_RADIAL_COS = 0.2  # every face normal within 78 degrees of the radial direction: no fold, no sliver
_CHUNK = 8192  # rows per block when evaluating the noise (bounds the temporary arrays)


def _unit(X: np.ndarray) -> np.ndarray:
    return X / np.linalg.norm(X, axis=-1, keepdims=True)


def _band(rng: np.random.Generator, omega: float, k: int = _PLANE_WAVES, *, spread: float = 0.25) -> tuple:
    """A band-limited isotropic solid noise of unit variance: ``k`` random plane waves in 3-D.

    Returns ``(D, w, phase, amp)``: directions (k, 3), angular frequencies (k,)
    within ``omega * (1 +- spread)``, phases and amplitudes ``sqrt(2 / k)``.
    """
    D = _unit(rng.standard_normal((k, 3)))
    w = omega * rng.uniform(1.0 - spread, 1.0 + spread, k)
    phase = rng.uniform(0.0, 2.0 * np.pi, k)
    return D, w, phase, np.full(k, math.sqrt(2.0 / k))


def _eval_band(P: np.ndarray, band: tuple) -> np.ndarray:
    """The noise ``band`` of :func:`_band` at points ``P`` (n, 3)."""
    D, w, phase, amp = band
    out = np.empty(P.shape[0])
    for s in range(0, P.shape[0], _CHUNK):
        out[s:s + _CHUNK] = np.sin((P[s:s + _CHUNK] @ D.T) * w + phase) @ amp
    return out


def _sigmoid(x: np.ndarray) -> np.ndarray:
    return 0.5 * (1.0 + np.tanh(0.5 * x))


class _OrganicField:
    """The log-radius ``g(u)`` of one random organic shape, ``r(u) = exp(g(u))`` along unit directions ``u``.

    Every layer is a smooth function of the direction, so the surface is a
    smooth star-shaped sphere, embedded for any finite ``g``:

    * the base: an ellipsoid (semi-axes 0.35 to 1, one at most 0.7) in a
      random frame, times 3 to 8 large Gaussian lobes (bulges up to 2.2 times
      the radius, or dents);
    * solid noise evaluated at the base point ``p(u)``, so that its
      wavelengths are lengths on the surface (a stretched lobe gets as much
      detail as the rest), added as ``D(p) / r_base(u)`` to the log-radius,
      so that ``D`` is about a radial displacement, and the radius stays
      positive:

      - medium bumps and a fractal series of finer octaves down to a
        wavelength of 3.5 to 6 edge lengths, amplitude falling as
        ``omega**-beta`` (beta 1 to 1.3, so every octave tilts the normals by
        a similar angle), the finer ones modulated by a slowly varying mask
        (smooth skin in some parts, carved detail in others);
      - wrinkles: rounded creases along the zero set of a band noise ``n``,
        ``A * (sqrt(n**2 + eps**2) - eps)``, grooves or ridges, masked to
        some regions. Their slope jump ``2 A |grad n|`` is bounded, so a
        crease bends the surface by some tens of degrees, never a CAD edge.

    The constructor draws the base; :meth:`add_detail` the rest, once the
    edge length on the base is known.
    """

    def __init__(self, rng: np.random.Generator):
        self.axes = np.sort(rng.uniform(0.45, 1.0, 3))
        self.axes[0] = min(self.axes[0], rng.uniform(0.35, 0.7))  # always somewhat elongated or flat
        self.frame = rotation(rng)
        k = int(rng.integers(3, 9))
        self.lobe_c = _unit(rng.standard_normal((k, 3)))
        self.lobe_w = rng.uniform(0.18, 0.45, k)
        self.lobe_h = np.where(rng.random(k) < 0.3, rng.uniform(-0.35, -0.1, k), rng.uniform(0.2, 1.2, k))
        self.octaves, self.wrinkles, self.detail_mask, self.scale = [], [], None, 1.0

    def add_detail(self, rng: np.random.Generator, h: float, scale: float) -> None:
        """Draw the bumps, octaves and wrinkles for edge length ``h`` on a base of mean radius ``scale``."""
        self.scale = scale
        # Octaves from medium bumps (a few per circumference) down to a wavelength of a few edges;
        # the finest still tilts the normals by some degrees between neighbouring triangles, as
        # on scans of carved stone.
        omega_max = 2.0 * np.pi / (rng.uniform(3.5, 6.0) * h)
        omega0 = rng.uniform(3.5, 6.0) / scale
        beta = rng.uniform(1.0, 1.3)
        slope_fine = rng.uniform(0.2, 0.45)  # normal tilt of the finest octave, in radians
        n_oct = max(1, int(math.ceil(math.log2(omega_max / omega0))) + 1)
        omegas = np.geomspace(omega0, max(omega_max, omega0), n_oct)
        amps = np.minimum(slope_fine / omegas[-1] * (omegas / omegas[-1]) ** -beta, 0.08 * scale)
        self.octaves = [(_band(rng, w), a) for w, a in zip(omegas, amps)]
        # mask of the octaves above the medium scale: between 0.3 and 1
        self.detail_mask = (_band(rng, rng.uniform(1.5, 3.0) / scale, 8), rng.uniform(-1.0, 1.5))
        self.wrinkles = []
        for _ in range(int(rng.integers(1, 3))):
            omega_c = rng.uniform(6.0, 16.0) / scale
            slope = rng.uniform(0.15, 0.35)  # A * omega_c: the crease's half slope jump
            eps = omega_c * scale * rng.uniform(0.004, 0.012)  # rounding width eps / omega_c
            sign = 1.0 if rng.random() < 0.5 else -1.0  # grooves or ridges
            mask = _band(rng, rng.uniform(1.5, 3.0) / scale, 8)
            self.wrinkles.append((_band(rng, omega_c), sign * slope / omega_c, eps, mask, rng.uniform(-1.5, 0.5)))

    def __call__(self, U: np.ndarray, *, detail: bool = True) -> np.ndarray:
        """Log-radius at unit directions ``U`` (n, 3); of the base alone unless ``detail``."""
        X = U @ self.frame
        g = -0.5 * np.log(((X / self.axes) ** 2).sum(axis=1))  # ellipsoid in radial form
        d2 = ((U[:, None, :] - self.lobe_c[None]) ** 2).sum(axis=2)
        g = g + np.log1p(np.clip((np.exp(-d2 / (2.0 * self.lobe_w**2)) * self.lobe_h).sum(axis=1), -0.6, None))
        if not detail or self.detail_mask is None:
            return g
        P = U * np.exp(g)[:, None]
        band, bias = self.detail_mask
        mask = 0.3 + 0.7 * _sigmoid(3.0 * _eval_band(P, band) + bias)
        D = np.zeros(U.shape[0])
        for i, (band, amp) in enumerate(self.octaves):
            D += amp * _eval_band(P, band) * (mask if i > 0 else 1.0)
        for band, amp, eps, mband, bias in self.wrinkles:
            n = _eval_band(P, band)
            D += amp * _sigmoid(4.0 * _eval_band(P, mband) + bias) * (np.sqrt(n * n + eps * eps) - eps)
        # r = r_base * exp(D / r_base), about r_base + D: the same relief on a far lobe as near the centre
        return g + D * np.exp(-g)

    def surface(self, U: np.ndarray, *, detail: bool = True) -> np.ndarray:
        """Points of the surface (of the base alone unless ``detail``) along unit directions ``U`` (n, 3)."""
        return U * np.exp(self(U, detail=detail))[:, None]


def _sphere_points(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    """An irregular Delaunay triangulation of ``n`` jittered Fibonacci points on the unit sphere.

    The jitter (a third of the point spacing, in the tangent plane) breaks
    the lattice so valences and triangle shapes vary as in a reconstructed
    scan. Returns unit directions (n, 3) and outward triangles (2n - 4, 3).
    """
    from scipy.spatial import ConvexHull

    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    phi = i * math.pi * (3.0 - math.sqrt(5.0))
    rho = np.sqrt(1.0 - z * z)
    U = np.stack([rho * np.cos(phi), rho * np.sin(phi), z], axis=1)
    U = _unit(U + rng.normal(0.0, 0.33 * math.sqrt(4.0 * math.pi / n), U.shape))
    F = ConvexHull(U).simplices.astype(np.int64)
    # the hull of points on a sphere around the origin: outward means a positive triple product
    flip = np.einsum("ij,ij->i", U[F[:, 0]], np.cross(U[F[:, 1]], U[F[:, 2]])) < 0
    F[flip] = F[flip][:, ::-1]
    return U, F


def _star_certificate(V: np.ndarray, F: np.ndarray) -> str | None:
    """Why ``(V, F)`` is not certainly an embedded star-shaped surface around the origin, or None.

    Every face must be seen from the origin counter-clockwise with its normal
    within ~78 degrees of the radial direction, and the solid angles must
    sum to 4 pi: then the radial projection onto the unit sphere is an
    orientation-preserving covering of degree one, a homeomorphism, so the
    mesh does not intersect itself.
    """
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    cr = np.cross(b - a, c - a)
    area2 = np.linalg.norm(cr, axis=1)
    if not (area2 > 1e-6 * area2.mean()).all():
        return "degenerate faces"
    radial = _unit(a + b + c)
    if (np.einsum("ij,ij->i", cr, radial) < _MIN_RADIAL_COS * area2).any():
        return "a face turns away from the centre"
    la, lb, lc = (np.linalg.norm(x, axis=1) for x in (a, b, c))
    num = np.einsum("ij,ij->i", a, np.cross(b, c))
    dot = lambda x, y: np.einsum("ij,ij->i", x, y)  # noqa: E731
    den = la * lb * lc + dot(a, b) * lc + dot(b, c) * la + dot(c, a) * lb
    total = 2.0 * np.arctan2(num, den).sum()  # Van Oosterom & Strackee solid angles
    if abs(total - 4.0 * np.pi) > 1e-6:
        return f"solid angle {total:.6f} != 4 pi"
    return None


def _topology_problem(ms) -> str | None:
    """Why the current mesh of ``ms`` is not a watertight genus-0 two-manifold in one piece, or None."""
    t = ms.get_topological_measures()
    if not t["is_mesh_two_manifold"] or t["boundary_edges"] or t["connected_components_number"] != 1:
        return f"not a closed manifold in one piece: {t}"
    if t["genus"] != 0 or t["unreferenced_vertices"]:
        return f"unexpected topology: {t}"
    return None


def _relax(field: _OrganicField, U: np.ndarray, F: np.ndarray, iterations: int = 3) -> np.ndarray:
    """Directions of the vertices after ``iterations`` rounds of tangential Laplacian smoothing on the base.

    Each vertex moves halfway to the mean of its neighbours on the base
    surface, then back onto it along its ray: cheaper than more remeshing
    passes, and it opens up the thin triangles one pass leaves behind.
    """
    import scipy.sparse as sp

    E = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    A = sp.csr_matrix((np.ones(len(E)), (E[:, 0], E[:, 1])), shape=(len(U), len(U)))
    A = sp.diags(1.0 / np.asarray(A.sum(axis=1)).ravel()) @ A  # each directed edge once: one row per ring
    for _ in range(iterations):
        X = field.surface(U, detail=False)
        U = _unit(0.5 * X + 0.5 * (A @ X))
    return U


def _area(V: np.ndarray, F: np.ndarray) -> float:
    return float(np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1).sum() / 2.0)


def _build_organic(rng: np.random.Generator, target_faces: int) -> tuple[np.ndarray, np.ndarray]:
    import pymeshlab

    from ..io import meshset_from_arrays

    field = _OrganicField(rng)
    U, F = _sphere_points(rng, target_faces // 2 + 2)
    V = field.surface(U)  # the base: ellipsoid and lobes, which set the triangle sizes
    area = _area(V, F)
    length = target_length(area, target_faces)
    field.add_detail(rng, length, math.sqrt(area / (4.0 * np.pi)))
    # One pass of isotropic remeshing of the base evens out the triangles that the lobes
    # stretched (the finer layers change the area by a few per cent only). No feature edges
    # (the surface is smooth) and no reprojection: the vertices go onto the exact surface
    # below, which keeps the finest octave instead of a piecewise-linear copy of it.
    ms = meshset_from_arrays((V, F))
    ms.meshing_isotropic_explicit_remeshing(
        iterations=1, targetlen=pymeshlab.PureValue(length * 1.02),
        featuredeg=180.0, checksurfdist=False, reprojectflag=False,
    )
    # only the vertex positions change from here on: the topology measured now is the result's
    why = _topology_problem(ms)
    m = ms.current_mesh()
    F = np.array(m.face_matrix(), dtype=np.int64)
    U = _relax(field, _unit(np.array(m.vertex_matrix(), dtype=np.float64)), F)
    V = field.surface(U)
    why = why or _star_certificate(V, F)
    if why is not None:
        raise Retry(why)
    return normalise(V @ rotation(rng).T), F


def organic_shape(seed: int, *, target_faces: int = 20000) -> tuple[np.ndarray, np.ndarray]:
    """One random smooth, closed organic surface with multi-scale detail, like a statue scan.

    The surface is star-shaped: along each unit direction ``u`` it lies at a
    radius ``r(u) > 0``. The base is an ellipsoid (semi-axes 0.35 to 1 in a
    random frame) with 3 to 8 large Gaussian lobes (bulges up to 2.2 times
    the radius, or dents). On it lies a relief of about ``D(p)`` along the
    ray, ``p`` the base point: medium bumps, a fractal series of finer
    octaves down to a wavelength of 3.5 to 6 edge lengths (fine detail at
    about the triangle scale, stronger in some regions than others), and
    rounded wrinkles (creases along the zero set of a band noise, bending the
    surface by some tens of degrees, never a sharp CAD edge: at 8k faces,
    0.003 % of the edges bend by over 60 degrees on average, at most 0.03 %,
    against 0.2 % to 5 % on CAD shapes; coarser meshes bend more per edge).
    The triangulation is irregular, like a reconstructed scan:
    a Delaunay triangulation of jittered Fibonacci points on the sphere,
    displaced, given one pass of PyMeshLab's isotropic explicit remeshing to
    even the triangle sizes at the target length, with the vertices put back
    onto the exact surface afterwards.

    Every result is checked: no degenerate face, every face seen
    counter-clockwise from the centre with a solid-angle sum of 4 pi (so the
    mesh is an embedded sphere, free of self-intersections), and PyMeshLab's
    topological measures report a watertight genus-0 two-manifold in one
    piece. A candidate that fails is rebuilt from the same random stream, so
    the result is a pure function of ``seed`` and ``target_faces``. It is then
    randomly rotated and normalised as every shape here (centred,
    bounding-box diagonal 1). A 150k-face shape takes a few seconds.

    Parameters
    ----------
    seed : int
        Seed (>= 0); the same seed and target give the same mesh.
    target_faces : int
        Approximate number of triangles, >= 200; typically within 10 %. The
        finest detail follows the triangle size, so the same seed at another
        resolution gives the same large shape with other fine detail.

    Returns
    -------
    V : numpy.ndarray, shape (n, 3), float64
    F : numpy.ndarray, shape (m, 3), int64
        A new closed, outwardly oriented genus-0 two-manifold mesh.

    Raises
    ------
    MeshValidationError
        On a bad seed or target.
    RuntimeError
        If no valid shape could be built (should not happen).
    """
    seed = check_int(seed, "seed", minimum=0)
    target_faces = check_int(target_faces, "target_faces", minimum=200)
    rng = np.random.default_rng(seed)
    return retrying(lambda: _build_organic(rng, target_faces), f"organic_shape(seed={seed})")


def organic_shapes(n: int, *, seed: int = 0, target_faces=ORGANIC_RESOLUTIONS) -> list[tuple[np.ndarray, np.ndarray]]:
    """``n`` random organic shapes (see :func:`organic_shape`), cycling through resolutions.

    Every shape gets its own seed derived from ``seed``
    (``numpy.random.SeedSequence``), so the list is deterministic.

    Parameters
    ----------
    n : int
        Number of shapes, >= 0.
    seed : int
        Seed (>= 0) of the whole list.
    target_faces : int or sequence of int
        Approximate triangle count of each shape (each >= 200); shape ``i``
        gets ``target_faces[i % len(target_faces)]``. The default cycles
        :data:`ORGANIC_RESOLUTIONS`, 8k to 150k faces.

    Returns
    -------
    list of (V, F)
        ``V`` (n_i, 3) float64 and ``F`` (m_i, 3) int64 per shape.

    Raises
    ------
    MeshValidationError
        On bad arguments.
    """
    n, seed, seeds = object_seeds(n, seed)
    targets = face_targets(target_faces)
    return [organic_shape(int(seeds[i]), target_faces=targets[i % len(targets)]) for i in range(n)]
