"""Mechanical-part training shapes from a real CAD kernel (OpenCascade through build123d).

:mod:`meshlab_rnn.synth.shapes` builds CAD-like solids by CSG of primitives: boxes,
prisms and their unions, mostly polyhedral. Real mechanical parts are not:
they are curved faces, fillets and blends meeting at creases, holes and
bores, revolved profiles. A model (and a router) that has only seen polyhedra
reads such a part as an organic surface. :func:`mechanical_part` makes random
parts of that kind with the OpenCascade kernel through ``build123d`` (the
optional ``train`` extra; inference never imports this module):

* plates and blocks with rounded corners (fillets of several radii),
  chamfers, through and blind holes, counterbores, slots, pockets, ribs and
  bosses;
* revolved profiles: stepped shafts with grooves, pulleys with a V-groove and
  a hub, knobs with a freeform (spline) profile;
* brackets (an L section with a filleted inner corner and holes in both legs);
* freeform patches meeting flat faces at creases: a sphere or a torus cut by
  planes, a loft from a rectangle to a circle.

Each part is tessellated by the kernel, then triangulated one of two ways:
``"isotropic"`` (PyMeshLab's isotropic explicit remeshing to near-equilateral
triangles, as :func:`meshlab_rnn.synth.shapes.cad_shape`) or ``"cad"`` (the kernel's
own anisotropic CAD-export triangulation, long slivers along flat faces and
fans on the caps, as in an STL exported from a CAD program).

:func:`mixed_object` makes objects that carry both regimes on one surface: a
random organic blob (:func:`meshlab_rnn.synth.shapes.organic_shape`) cut by planes
and drilled, with ``manifold3d``.

Every result is a closed, outwardly oriented two-manifold, normalised
(bounding-box diagonal 1, centred), randomly rotated, and a pure function of
its seed and arguments.
"""

from __future__ import annotations

import logging
import math
import threading

import numpy as np

from ._common import Retry, face_targets, normalise, object_seeds, remesh, retrying, rotation, target_length
from .primitives import is_closed_oriented
from ..validation import MeshValidationError, check_int

__all__ = ["PART_KINDS", "TRIANGULATIONS", "kernel_versions", "mechanical_part", "mechanical_parts", "mixed_object",
           "mixed_objects"]

logger = logging.getLogger(__name__)

#: Names accepted by ``mechanical_part(kind=...)``.
PART_KINDS: tuple[str, ...] = ("plate", "shaft", "pulley", "knob", "bracket", "boss_block", "freeform", "blend")
#: Triangulations of a part (see the module docstring).
TRIANGULATIONS: tuple[str, ...] = ("isotropic", "cad")


def _bd():
    try:
        import build123d
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise ImportError("mechanical_part needs the optional 'build123d' package: pip install 'meshlab-rnn[train]'") from exc
    return build123d


def kernel_versions() -> dict:
    """The versions of the CAD kernel that builds the parts: ``{"build123d": ..., "OCP": ...}``.

    Which features the kernel refuses (and so which parts a seed gives) depends on them;
    record them with the data (the model's ``training_info_``).

    Raises
    ------
    ImportError
        If ``build123d`` is not installed.
    """
    from importlib.metadata import PackageNotFoundError, version

    _bd()
    import OCP

    try:
        bd_version = version("build123d")
    except PackageNotFoundError:  # pragma: no cover - a source checkout
        bd_version = getattr(_bd(), "__version__", "unknown")
    return {"build123d": bd_version, "OCP": str(getattr(OCP, "__version__", "unknown"))}


_skips = threading.local()  # the features the kernel refused while this thread builds a part


def _try(op, part):
    """``op(part)``, or ``part`` unchanged when the kernel refuses the feature (a fillet too large, say).

    Each refusal is counted (:func:`mechanical_part` reports them), not dropped silently.
    """
    try:
        out = op(part)
    except Exception as exc:  # OCC raises its own exception types (StdFail_NotDone, ...) for infeasible features
        reason = f"{type(exc).__name__}: {' '.join(str(exc).split())}"
    else:
        if out is not None and _valid(out):
            return out
        reason = "the kernel returned no valid solid"
    logger.debug("feature skipped: %s", reason)
    skipped = getattr(_skips, "list", None)
    if skipped is not None:
        skipped.append(reason)
    return part


def _valid(part) -> bool:
    ok = part.is_valid
    ok = ok() if callable(ok) else ok  # a method in older build123d releases, a property in newer ones
    return bool(ok) and part.volume > 1e-9


def _fillet(bd, part, edges, radius):
    return _try(lambda p: bd.fillet(edges(p), radius=radius), part)


def _chamfer(bd, part, edges, length):
    return _try(lambda p: bd.chamfer(edges(p), length=length), part)


def _holes(bd, rng, part, *, L, W, H, n, rmax, top=True):
    """Through, blind and counterbored holes at random places in the top face of a block."""
    for _ in range(n):
        x, y = rng.uniform(-0.38, 0.38) * L, rng.uniform(-0.38, 0.38) * W
        r = rng.uniform(0.25, 1.0) * rmax
        kind = rng.choice(["through", "blind", "counterbore"])
        depth = 2 * H if kind != "blind" else rng.uniform(0.3, 0.7) * H
        cut = bd.Pos(x, y, H / 2 - depth / 2 + 1e-3) * bd.Cylinder(r, depth)
        if kind == "counterbore":
            cb = rng.uniform(0.2, 0.45) * H
            cut = cut + bd.Pos(x, y, H / 2 - cb / 2 + 1e-3) * bd.Cylinder(r * rng.uniform(1.5, 2.0), cb)
        part = _try(lambda p: p - cut, part)
    return part


def _plate(bd, rng):
    L, W, H = rng.uniform(2.0, 4.0), rng.uniform(1.2, 3.0), rng.uniform(0.3, 1.2)
    part = bd.Box(L, W, H)
    part = _fillet(bd, part, lambda p: p.edges().filter_by(bd.Axis.Z), rng.uniform(0.05, 0.45) * min(L, W))
    if rng.random() < 0.6:  # pocket with rounded corners
        pl, pw, pd = rng.uniform(0.2, 0.45) * L, rng.uniform(0.2, 0.45) * W, rng.uniform(0.2, 0.6) * H
        pocket = bd.Pos(rng.uniform(-0.2, 0.2) * L, rng.uniform(-0.2, 0.2) * W, H / 2 - pd / 2 + 1e-3) * bd.Box(pl, pw, pd)
        pocket = _fillet(bd, pocket, lambda p: p.edges().filter_by(bd.Axis.Z), rng.uniform(0.05, 0.45) * min(pl, pw))
        part = _try(lambda p: p - pocket, part)
    if rng.random() < 0.5:  # a through slot
        sl, sw = rng.uniform(0.25, 0.5) * L, rng.uniform(0.08, 0.18) * W
        slot = bd.Pos(rng.uniform(-0.2, 0.2) * L, rng.uniform(-0.3, 0.3) * W, 0) * bd.extrude(bd.SlotOverall(sl, sw), amount=2 * H, both=True)
        part = _try(lambda p: p - slot, part)
    part = _holes(bd, rng, part, L=L, W=W, H=H, n=int(rng.integers(1, 5)), rmax=0.12 * min(L, W))
    if rng.random() < 0.6:
        part = _chamfer(bd, part, lambda p: p.edges().group_by(bd.Axis.Z)[-1], rng.uniform(0.02, 0.12) * H)
    elif rng.random() < 0.6:
        part = _fillet(bd, part, lambda p: p.edges().group_by(bd.Axis.Z)[-1], rng.uniform(0.05, 0.25) * H)
    return part


def _profile_revolve(bd, pts):
    """Revolve a closed (r, z) polyline profile (r >= 0, first and last point on the axis) about Z."""
    poly = bd.Polyline(*[(float(r), 0.0, float(z)) for r, z in pts], close=True)
    face = bd.make_face(poly)
    return bd.revolve(face, axis=bd.Axis.Z)


def _shaft(bd, rng):
    n = int(rng.integers(2, 5))
    radii = rng.uniform(0.25, 0.8, n)
    lengths = rng.uniform(0.4, 1.2, n)
    z = np.concatenate([[0.0], np.cumsum(lengths)])
    pts = [(0.0, 0.0)]
    for i in range(n):
        pts += [(radii[i], z[i]), (radii[i], z[i + 1])]
    pts.append((0.0, z[-1]))
    part = _profile_revolve(bd, pts)
    # a groove on one step
    i = int(rng.integers(n))
    gz, gw, gd = (z[i] + z[i + 1]) / 2, 0.3 * lengths[i], 0.25 * radii[i]
    ring = bd.Pos(0, 0, gz) * (bd.Cylinder(radii[i] * 1.5, gw) - bd.Cylinder(radii[i] - gd, gw))
    part = _try(lambda p: p - ring, part)
    if rng.random() < 0.5:  # keyway
        j = int(rng.integers(n))
        kw = bd.Pos(radii[j], 0, (z[j] + z[j + 1]) / 2) * bd.Box(0.5 * radii[j], 0.35 * radii[j], 0.6 * lengths[j])
        part = _try(lambda p: p - kw, part)
    if rng.random() < 0.5:  # cross hole
        j = int(rng.integers(n))
        ch = bd.Pos(0, 0, (z[j] + z[j + 1]) / 2) * bd.Rot(90, 0, 0) * bd.Cylinder(0.3 * radii[j], 4 * radii.max())
        part = _try(lambda p: p - ch, part)
    part = _chamfer(bd, part, lambda p: p.edges().group_by(bd.Axis.Z)[-1], 0.1 * radii[-1])
    part = _fillet(bd, part, lambda p: p.edges().group_by(bd.Axis.Z)[0], 0.1 * radii[0])
    return part


def _pulley(bd, rng):
    R, w = rng.uniform(0.8, 1.5), rng.uniform(0.3, 0.7)
    hub_r, hub_h = rng.uniform(0.25, 0.45) * R, w + rng.uniform(0.1, 0.5)
    depth, half = rng.uniform(0.15, 0.35) * R, rng.uniform(0.15, 0.4) * w
    web = rng.uniform(0.3, 0.7) * w
    pts = [(0.0, -hub_h / 2), (hub_r, -hub_h / 2), (hub_r, -web / 2), (R - depth - 0.05, -web / 2), (R - depth - 0.05, -w / 2),
           (R, -w / 2), (R - depth, -half * 0.3), (R - depth, half * 0.3), (R, w / 2), (R - depth - 0.05, w / 2),
           (R - depth - 0.05, web / 2), (hub_r, web / 2), (hub_r, hub_h / 2), (0.0, hub_h / 2)]
    part = _profile_revolve(bd, pts)
    part = _try(lambda p: p - bd.Cylinder(rng.uniform(0.3, 0.6) * hub_r, 2 * hub_h), part)
    if rng.random() < 0.6:  # lightening holes in the web
        k, rr = int(rng.integers(3, 7)), rng.uniform(0.08, 0.16) * R
        rc = (hub_r + R - depth) / 2
        for a in np.arange(k) * 2 * np.pi / k:
            part = _try(lambda p: p - bd.Pos(rc * math.cos(a), rc * math.sin(a), 0) * bd.Cylinder(rr, 2 * w), part)
    return part


def _knob(bd, rng):
    h, r0 = rng.uniform(0.8, 1.6), rng.uniform(0.6, 1.0)
    zs = np.linspace(0, h, 5)
    rs = r0 * np.clip(1 + rng.uniform(-0.35, 0.25, 5).cumsum() * 0.5, 0.35, 1.4)
    # the spline profile from the base rim up to a rounded top on the axis
    pts = [(float(r), 0.0, float(z)) for r, z in zip(rs, zs)] + [(0.0, 0.0, float(h + rng.uniform(0.05, 0.4)))]
    spline = bd.Spline(*pts)
    wire = bd.Wire([bd.Line((0, 0, 0), pts[0]), spline, bd.Line(pts[-1], (0, 0, 0))])
    part = bd.revolve(bd.make_face(wire), axis=bd.Axis.Z)
    if rng.random() < 0.7:  # flutes: cylinders cut into the side
        k = int(rng.integers(4, 10))
        rr = rng.uniform(0.06, 0.14) * r0
        for a in np.arange(k) * 2 * np.pi / k:
            cut = bd.Pos(rs[1] * math.cos(a), rs[1] * math.sin(a), h * 0.35) * bd.Cylinder(rr, 0.5 * h)
            part = _try(lambda p, cut=cut: p - cut, part)
    part = _try(lambda p: p - bd.Pos(0, 0, 0.15 * h) * bd.Cylinder(0.15 * r0, 0.3 * h + 1e-3), part)
    return part


def _bracket(bd, rng):
    L, H, W, t = rng.uniform(1.5, 2.5), rng.uniform(1.0, 2.0), rng.uniform(1.0, 2.0), rng.uniform(0.3, 0.5)
    sec = bd.Polyline((0, 0), (L, 0), (L, t), (t, t), (t, H), (0, H), close=True)
    part = bd.extrude(bd.make_face(sec), amount=W)
    part = _fillet(bd, part, lambda p: p.edges().filter_by(bd.Axis.Z).sort_by_distance((t, t, 0))[:1], rng.uniform(0.3, 1.5) * t)
    for _ in range(int(rng.integers(1, 3))):
        # holes well inside each leg: a hole that breaks out of an edge leaves slivers no remesher handles
        r = rng.uniform(0.06, 0.12) * min(W, L - t, H - t)
        x, y, z = rng.uniform(t + 2 * r, L - 2 * r), rng.uniform(t + 2 * r, H - 2 * r), rng.uniform(2 * r, W - 2 * r)
        part = _try(lambda p: p - bd.Pos(x, 0, z) * bd.Rot(90, 0, 0) * bd.Cylinder(r, 4 * t), part)
        part = _try(lambda p: p - bd.Pos(0, y, z) * bd.Rot(0, 90, 0) * bd.Cylinder(r, 4 * t), part)
    if rng.random() < 0.6:  # a triangular rib in the corner
        rib = bd.extrude(bd.make_face(bd.Polyline((t, t), (0.6 * L, t), (t, 0.6 * H), close=True)), amount=t)
        part = _try(lambda p: p + bd.Pos(0, 0, W / 2 - t / 2) * rib, part)
    part = _fillet(bd, part, lambda p: p.edges().filter_by(bd.Axis.Y).group_by(bd.Axis.X)[-1], rng.uniform(0.2, 0.45) * t)
    return part


def _boss_block(bd, rng):
    L, W, H = rng.uniform(2.0, 3.5), rng.uniform(1.5, 3.0), rng.uniform(0.4, 1.0)
    part = bd.Box(L, W, H)
    part = _chamfer(bd, part, lambda p: p.edges().filter_by(bd.Axis.Z), rng.uniform(0.05, 0.3) * min(L, W))
    for _ in range(int(rng.integers(1, 4))):
        r, h = rng.uniform(0.1, 0.3) * min(L, W), rng.uniform(0.2, 0.8) * H
        x, y = rng.uniform(-0.3, 0.3) * L, rng.uniform(-0.3, 0.3) * W
        boss = bd.Pos(x, y, H / 2 + h / 2 - 1e-3) * bd.Cylinder(r, h)
        part = _try(lambda p: p + boss, part)
        part = _try(lambda p: p - bd.Pos(x, y, H / 2 + h / 2) * bd.Cylinder(0.5 * r, h + 1e-3), part)
    # round the joins of the bosses (edges on the top face plane that are circles)
    part = _fillet(bd, part, lambda p: p.edges().filter_by(bd.GeomType.CIRCLE).group_by(bd.Axis.Z)[1], rng.uniform(0.03, 0.1) * H)
    if rng.random() < 0.5:  # rib across the top
        part = _try(lambda p: p + bd.Pos(0, rng.uniform(-0.3, 0.3) * W, H / 2 + 0.15 * H) * bd.Box(0.8 * L, 0.1 * W, 0.3 * H), part)
    return part


def _freeform(bd, rng):
    choice = rng.integers(3)
    if choice == 0:  # a sphere cut by planes: curved patches meeting flat faces at creases
        part = bd.Sphere(1.0)
        for _ in range(int(rng.integers(2, 5))):
            n = rotation(rng)[:, 0]
            d = rng.uniform(0.3, 0.8)
            cut = bd.Box(4, 4, 4)
            loc = bd.Location(bd.Plane(origin=tuple(n * (d + 2)), z_dir=tuple(n)))
            part = _try(lambda p: p - loc * cut, part)
    elif choice == 1:  # a torus segment cut flat, or a whole torus with a flat
        part = bd.Torus(1.0, rng.uniform(0.25, 0.5))
        part = _try(lambda p: p - bd.Pos(0, 0, rng.uniform(0.1, 0.3) + 2) * bd.Box(4, 4, 4), part)
        if rng.random() < 0.6:
            part = _try(lambda p: p - bd.Pos(rng.uniform(0.3, 1.5) + 2, 0, 0) * bd.Box(4, 4, 4), part)
    else:  # a loft from a rounded rectangle to a circle
        a, b = rng.uniform(0.8, 1.5), rng.uniform(0.6, 1.2)
        bottom = bd.Plane.XY * bd.RectangleRounded(2 * a, 2 * b, rng.uniform(0.05, 0.45) * min(a, b))
        top = bd.Plane.XY.offset(rng.uniform(0.8, 2.0)) * bd.Circle(rng.uniform(0.3, 0.8) * min(a, b))
        part = bd.loft([bottom, top])
        part = _try(lambda p: p - bd.Cylinder(0.2 * min(a, b), 10), part)
    return part


def _blend(bd, rng):
    R, h = rng.uniform(0.4, 0.9), rng.uniform(1.0, 2.0)
    L, W, H = rng.uniform(1.8, 3.0), rng.uniform(1.5, 2.5), rng.uniform(0.2, 0.5)
    part = bd.Box(L, W, H) + bd.Pos(0, 0, H / 2 + h / 2 - 1e-3) * bd.Cylinder(R, h)
    # the blend between the cylinder and the plate: a fillet along their circular join
    part = _fillet(bd, part, lambda p: p.edges().filter_by(bd.GeomType.CIRCLE).sort_by(bd.Axis.Z)[:1], rng.uniform(0.1, 0.4) * R)
    part = _fillet(bd, part, lambda p: p.edges().filter_by(bd.Axis.Z), rng.uniform(0.05, 0.4) * min(L, W))
    part = _try(lambda p: p - bd.Cylinder(rng.uniform(0.3, 0.7) * R, 10), part)
    if rng.random() < 0.5:
        part = _fillet(bd, part, lambda p: p.edges().filter_by(bd.GeomType.CIRCLE).sort_by(bd.Axis.Z)[-1:], rng.uniform(0.05, 0.2) * R)
    return part


_BUILDERS = {"plate": _plate, "shaft": _shaft, "pulley": _pulley, "knob": _knob, "bracket": _bracket,
             "boss_block": _boss_block, "freeform": _freeform, "blend": _blend}


def _tessellate(part, tolerance: float, angular: float) -> tuple[np.ndarray, np.ndarray]:
    """The kernel's triangulation of ``part``, vertices welded across its faces, cleaned."""
    import pymeshlab

    verts, tris = part.tessellate(tolerance, angular)
    V = np.array([[v.X, v.Y, v.Z] for v in verts], dtype=np.float64)
    F = np.asarray(tris, dtype=np.int64).reshape(-1, 3)
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(V, F))
    # OpenCascade meshes each B-rep face separately, sharing the edge discretisation:
    # coincident boundary vertices are the same point, welded here.
    ms.meshing_merge_close_vertices(threshold=pymeshlab.PercentageValue(1e-4))
    ms.meshing_remove_duplicate_faces()
    ms.meshing_remove_null_faces()
    ms.meshing_remove_unreferenced_vertices()
    m = ms.current_mesh()
    return np.array(m.vertex_matrix(), dtype=np.float64), np.array(m.face_matrix(), dtype=np.int64)


def _oriented(V, F):
    """``F`` with outward orientation (flip all faces of a closed mesh whose signed volume is negative)."""
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    return F[:, ::-1].copy() if np.einsum("ij,ij->i", a, np.cross(b, c)).sum() < 0 else F


def _mesh_part(part, rng, target_faces: int, triangulation: str) -> tuple[np.ndarray, np.ndarray]:
    bb = part.bounding_box()
    diag = float(bb.diagonal)
    if triangulation == "cad":
        # The export triangulation's density is set by the chordal tolerance: search it so the
        # face count lands near the target (within a factor; CAD exports are never exact).
        tol = 2e-3 * diag
        for _ in range(8):
            V, F = _tessellate(part, tol, rng.uniform(0.2, 0.5))
            if 0.6 * target_faces <= F.shape[0] <= 1.6 * target_faces:
                break
            tol *= (F.shape[0] / target_faces) ** 1.0
        if not 0.4 * target_faces <= F.shape[0] <= 2.5 * target_faces:
            raise Retry(f"CAD triangulation has {F.shape[0]} faces for a target of {target_faces}")
    else:
        V, F = _tessellate(part, 1e-3 * diag, 0.2)
        # PyMeshLab's remesher folds a few triangles at some hole rims; a handful (at most 0.2 % of
        # the faces) of touching triangles does not change what a denoiser learns from the part
        V, F = remesh(V, F, target_length(float(part.area), target_faces), target_faces,
                       max_intersecting=0.002)
        if F.shape[0] < 0.5 * target_faces:
            raise Retry("remeshed part too small")
    F = _oriented(V, F)
    if not is_closed_oriented(V, F):
        raise Retry("not a closed oriented manifold")
    return V, F


def mechanical_part(*, seed: int, target_faces: int = 6000, kind: str | None = None,
                    triangulation: str = "isotropic", report: dict | None = None) -> tuple[np.ndarray, np.ndarray]:
    """One random mechanical part, built with the OpenCascade kernel (see the module docstring).

    Parameters
    ----------
    seed : int
        Seed (>= 0); the same seed and arguments give the same mesh.
    target_faces : int
        Approximate triangle count, >= 200 (within 10 % for ``"isotropic"``, within a
        factor of about 1.6 for ``"cad"``).
    kind : str or None
        One of :data:`PART_KINDS`; None picks one from ``seed``.
    triangulation : {"isotropic", "cad"}
        Near-equilateral remeshing, or the kernel's own anisotropic export triangulation.
    report : dict, optional
        Filled with ``skipped_features``: the reason of each feature (hole, fillet, ...) the
        kernel refused, so the part was built without it (also logged as one warning, with the
        :func:`kernel_versions`, without ``report``).

    Returns
    -------
    V : numpy.ndarray, shape (n, 3), float64
    F : numpy.ndarray, shape (m, 3), int64
        A closed, outwardly oriented two-manifold, normalised and randomly rotated.

    Raises
    ------
    MeshValidationError
        On a bad seed, target, kind or triangulation.
    ImportError
        If ``build123d`` is not installed.
    RuntimeError
        If no valid part could be built.
    """
    seed = check_int(seed, "seed", minimum=0)
    target_faces = check_int(target_faces, "target_faces", minimum=200)
    if kind is not None and kind not in PART_KINDS:
        raise MeshValidationError(f"kind must be None or one of {PART_KINDS}, got {kind!r}")
    if triangulation not in TRIANGULATIONS:
        raise MeshValidationError(f"triangulation must be one of {TRIANGULATIONS}, got {triangulation!r}")
    bd = _bd()
    rng = np.random.default_rng(seed)
    if kind is None:
        kind = PART_KINDS[int(rng.integers(len(PART_KINDS)))]
    def attempt():
        part = _BUILDERS[kind](bd, rng)
        if not _valid(part):
            raise Retry("invalid solid")
        V, F = _mesh_part(part, rng, target_faces, triangulation)
        return normalise(V @ rotation(rng).T), F

    what = f"mechanical_part(seed={seed}, kind={kind!r})"
    previous, _skips.list = getattr(_skips, "list", None), []
    try:
        out = retrying(attempt, what)
    finally:
        skipped, _skips.list = _skips.list, previous
    if report is not None:
        report["skipped_features"] = skipped
    elif skipped:
        logger.warning("%s: %d feature(s) refused by the CAD kernel (%s), built without them; first: %s",
                       what, len(skipped), _versions_text(), skipped[0])
    return out


def _versions_text() -> str:
    return ", ".join(f"{k} {v}" for k, v in kernel_versions().items())


def mechanical_parts(n: int, *, seed: int = 0, target_faces=6000, triangulations=TRIANGULATIONS,
                     report: dict | None = None) -> list:
    """``n`` random parts covering :data:`PART_KINDS` evenly, cycling face targets and triangulations.

    Parameters
    ----------
    n : int
        Number of parts, >= 0.
    seed : int
        Seed (>= 0) of the whole list.
    target_faces : int or sequence of int
        Face target of part ``i``: ``target_faces[i % len]``.
    triangulations : sequence of str
        Triangulation of part ``i``: ``triangulations[i % len]``.
    report : dict, optional
        Filled with ``skipped_features`` (the number of features the kernel refused, over all
        parts), ``skipped_seeds`` (``[(part, seed, reason)]``: seeds no part came from, the next
        one used) and ``versions`` (:func:`kernel_versions`). What was dropped is also logged as
        one warning.

    Returns
    -------
    list of (V, F)

    Raises
    ------
    MeshValidationError
        On bad arguments.
    """
    n, seed, seeds = object_seeds(n, seed)
    targets = face_targets(target_faces)
    tris = list(triangulations)
    if not tris:
        raise MeshValidationError("triangulations must not be empty")
    rng = np.random.default_rng(seed)
    order = rng.permutation(len(PART_KINDS))
    out = []
    features, seeds_skipped = 0, []
    for i in range(n):
        kw = dict(target_faces=int(targets[i % len(targets)]), kind=PART_KINDS[order[i % len(order)]],
                  triangulation=tris[(i // len(order)) % len(tris)])
        for k in range(4):  # a kind whose random features the remesher cannot handle: the next seed
            part_seed = (int(seeds[i]) + k) % 2**32
            rec: dict = {}
            try:
                out.append(mechanical_part(seed=part_seed, report=rec, **kw))
                features += len(rec["skipped_features"])
                break
            except RuntimeError as exc:
                logger.debug("mechanical_parts: %s", exc)
                seeds_skipped.append((i, part_seed, str(exc)))
        else:
            raise RuntimeError(f"mechanical_parts: part {i} ({kw['kind']}) could not be built")
    if features or seeds_skipped:
        logger.warning("mechanical_parts(%d, seed=%d): %d feature(s) refused by the CAD kernel and %d seed(s) "
                       "passed over (%s)", n, seed, features, len(seeds_skipped), _versions_text())
    if report is not None:
        report.update(skipped_features=features, skipped_seeds=seeds_skipped,
                      versions=kernel_versions() if n else {})
    return out


def mixed_object(*, seed: int, target_faces: int = 8000) -> tuple[np.ndarray, np.ndarray]:
    """An organic blob cut by planes and drilled: organic relief and CAD creases on one surface.

    Parameters
    ----------
    seed : int
        Seed (>= 0).
    target_faces : int
        Approximate triangle count (>= 200).

    Returns
    -------
    V : numpy.ndarray, shape (n, 3), float64
    F : numpy.ndarray, shape (m, 3), int64

    Raises
    ------
    MeshValidationError
        On bad arguments.
    ImportError
        If ``manifold3d`` is not installed.
    RuntimeError
        If no valid object could be built.
    """
    from ._common import load_manifold3d
    from .shapes import organic_shape

    seed = check_int(seed, "seed", minimum=0)
    target_faces = check_int(target_faces, "target_faces", minimum=200)
    m3d = load_manifold3d()
    rng = np.random.default_rng(seed)

    def attempt():
        V, F = organic_shape(int(rng.integers(2**31)), target_faces=2 * target_faces)
        man = m3d.Manifold(m3d.Mesh(vert_properties=np.ascontiguousarray(V, np.float32), tri_verts=np.ascontiguousarray(F, np.uint32)))
        if man.status() != m3d.Error.NoError:
            raise Retry("blob is not a manifold")
        for _ in range(int(rng.integers(1, 4))):  # planar cuts
            n = rotation(rng)[:, 0]
            man = man.trim_by_plane(tuple(-n), float(-rng.uniform(0.05, 0.3)))
        for _ in range(int(rng.integers(0, 3))):  # drilled holes
            R = rotation(rng)
            cyl = m3d.Manifold.cylinder(2.0, float(rng.uniform(0.03, 0.09)), -1, 64, True)
            A = np.hstack([R, rng.uniform(-0.1, 0.1, (3, 1))])
            man = man - cyl.transform(A.tolist())
        if man.is_empty():
            raise Retry("empty after cuts")
        parts = man.decompose()
        man = max(parts, key=lambda m: m.volume()) if len(parts) > 1 else man
        mesh = man.to_mesh()
        V = np.asarray(mesh.vert_properties, dtype=np.float64)[:, :3]
        F = np.asarray(mesh.tri_verts, dtype=np.int64)
        area = float(man.surface_area())
        V, F = remesh(V, F, target_length(area, target_faces), target_faces)
        if F.shape[0] < 0.5 * target_faces or not is_closed_oriented(V, F):
            raise Retry("remeshed object is not a closed oriented manifold of the requested size")
        return normalise(V @ rotation(rng).T), F

    return retrying(attempt, f"mixed_object(seed={seed})")


def mixed_objects(n: int, *, seed: int = 0, target_faces=8000) -> list:
    """``n`` mixed objects (see :func:`mixed_object`), each with a seed derived from ``seed``.

    Raises
    ------
    MeshValidationError
        On bad arguments.
    """
    n, seed, seeds = object_seeds(n, seed)
    targets = face_targets(target_faces)
    return [mixed_object(seed=int(seeds[i]), target_faces=int(targets[i % len(targets)])) for i in range(n)]
