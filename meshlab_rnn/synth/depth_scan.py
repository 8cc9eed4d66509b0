"""Virtual depth scans: Kinect-like range meshes with exact ground truth, for training and validation.

A depth camera sees one side of an object as a grid of depth samples, and a
Kinect mesh is that grid triangulated: an open surface with image-grid
connectivity, holes where the object self-occludes, and faces dropped across
depth jumps. Its noise is not Gaussian along the normals: it runs along the
camera rays, grows with the depth squared and at grazing angles, is
correlated over the image, and is quantised. :func:`virtual_scan` renders a
clean mesh that way by ray casting (``trimesh`` with Intel Embree, the
optional ``train`` extra; inference never imports this module). The exact ray
hits are the ground truth; the noisy mesh, on the same connectivity, adds a
sensor model:

* axial noise, std ``level`` x the grid's mean edge length at the mean depth,
  growing with ``(z / z_mean)^2`` and with ``1 / cos`` of the incidence angle
  (capped);
* a low-frequency bias: a smooth random field over the image;
* depth quantisation, in steps growing with ``z^2`` (disparity quantisation);
* lateral jitter of the sample positions, a fraction of a pixel;
* flying pixels: samples next to a silhouette pulled part of the way towards
  the background.

The sensor parameters are set on validation scans of training meshes, never
on a benchmark scan.
"""

from __future__ import annotations

import logging
from typing import NamedTuple

import numpy as np

from ._common import rotation as _rotation
from ..validation import MeshValidationError, check_int, check_mesh, check_nonnegative

log = logging.getLogger(__name__)

__all__ = ["KINECT", "KINECT_LEVEL", "random_sensor", "virtual_scan", "virtual_scans"]

#: Sensor parameters fitted on the real Kinect cone (``scans/cone_kinect``, its training region
#: only: faces with centroid x below the 60th percentile), for ``virtual_scan(V, F, seed=s,
#: level=lv, **KINECT)``. Fitted by ``benchmarks/sensor_stats.py``'s coordinate-wise grid search
#: (two passes over correlation_length, correlated_share, lateral_jitter, flying_pixels, bias,
#: incidence_exponent and depth_exponent; quantisation off: the real cone's depth has no disparity
#: steps, its discrete levels are a 1.5625 mm voxel lattice of the fused surface) over side views of
#: a generated cone at ~37k faces, minimising ``sensor_stats.stat_distance`` to the real statistics,
#: whose terms include the noisy mesh's face-normal error: 6.355 with the default sensor, 0.107 with
#: these (docs/sensor.md). A first fit without the normal-error term (correlated share 0.9, length
#: 12 px) matched the displacements but made scans with 34 deg of normal error where the real cone
#: has 14: its white share was ten times too large. Randomise around it for training
#: (:func:`random_sensor`).
KINECT = {
    "correlation_length": 8.0,
    "correlated_share": 0.995,
    "bias": 0.0,
    "incidence_exponent": 1.5,
    "depth_exponent": 2.0,
    "quantization": 0.0,
    "flying_pixels": 0.5,
    "lateral_jitter": 0.15,
}
#: The ``level`` at which :data:`KINECT` scans match the real cone's error RMS (0.98 mean edge
#: along the normal on the training region).
KINECT_LEVEL = 0.79


def _intersector(V, F):
    try:
        import trimesh
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise ImportError("virtual_scan needs the optional 'trimesh' package: pip install 'meshlab-rnn[train]'") from exc
    mesh = trimesh.Trimesh(vertices=V, faces=F, process=False)
    try:
        from trimesh.ray.ray_pyembree import RayMeshIntersector  # Embree (embreex): fast

        return RayMeshIntersector(mesh)
    except ImportError:  # pragma: no cover - without embreex trimesh's own (slow) ray tests still work
        from trimesh.ray.ray_triangle import RayMeshIntersector

        return RayMeshIntersector(mesh)


def _cast(caster, origin, dirs):
    """First-hit distances along unit ``dirs`` from ``origin``, shape (k,); NaN where a ray misses."""
    t = np.full(dirs.shape[0], np.nan)
    loc, ray, _ = caster.intersects_location(np.broadcast_to(origin, dirs.shape), dirs, multiple_hits=False)
    if len(ray):
        t[ray] = np.einsum("ij,ij->i", loc - origin, dirs[ray])
    return t


def _smooth_field(rng, h, w, n_modes=6):
    y, x = np.mgrid[0:h, 0:w] / max(h, w)
    out = np.zeros((h, w))
    for _ in range(n_modes):
        k = rng.normal(0.0, 2.5, 2)
        out += np.cos(2 * np.pi * (k[0] * x + k[1] * y) + rng.uniform(0, 2 * np.pi))
    return out / np.sqrt(n_modes / 2)


def virtual_scan(V, F, *, seed, level: float = 1.0, target_faces: int = 8000, fov: float = 40.0,
                 max_incidence: float = 80.0, return_depth: bool = False, correlation_length: float = 0.0,
                 correlated_share: float = 0.0, depth_exponent: float = 2.0, incidence_exponent: float = 0.5,
                 bias: float = 0.4, quantization: float = 0.5, flying_pixels: float = 0.5,
                 lateral_jitter: float = 0.15):
    """One virtual depth scan of a clean mesh: ``(V_noisy, V_clean, F_scan)``.

    Parameters
    ----------
    V : array_like, shape (n, 3)
    F : array_like, shape (m, 3)
        The clean object.
    seed : int
        Seed (>= 0) of the viewpoint and the noise.
    level : float
        Axial noise std at the mean depth and head-on incidence, as a multiple of the scan's mean
        edge length (0 gives the exact hits, quantised and flying pixels off). The bias field and
        quantisation add to it with the defaults. The real Kinect cone corresponds to
        :data:`KINECT_LEVEL` = 0.79 with ``**KINECT`` (its RMS error along the normal is 0.98 mean
        edge, larger than the level because the error grows at grazing incidence).
    target_faces : int
        Approximate triangle count of the scan (sets the image resolution).
    fov : float
        Horizontal field of view in degrees.
    max_incidence : float
        Faces seen at a steeper angle than this (degrees) are dropped, as a sensor loses them.
    return_depth : bool
        Also return the clean depth image, shape (h, w) (NaN where a ray misses).
    correlation_length : float
        Keyword-only sensor parameters follow; their defaults reproduce the scanner of issue 16
        bit for bit, and :data:`KINECT` holds the values fitted on a real Kinect scan.
        ``correlation_length`` is the std (in pixels; one pixel is about 0.9 mean edge) of the
        Gaussian filter that smooths the correlated part of the axial noise over the image.
    correlated_share : float
        Share (0..1) of the axial noise variance that is correlated (the rest is white per pixel);
        0 = all white. Its random numbers come from a separate generator seeded by ``seed``.
    depth_exponent : float
        The axial std grows with ``(z / z_mean)^depth_exponent``.
    incidence_exponent : float
        The axial std grows with ``cos(incidence)^-incidence_exponent`` (incidence capped at 75 degrees).
    bias : float
        Amplitude of the low-frequency bias field, as a multiple of ``level`` x the mean edge.
    quantization : float
        Depth quantisation step at the mean depth, as a multiple of ``level`` x the mean edge
        (steps grow with ``z^2``); 0 = off.
    flying_pixels : float
        Probability (0..1) that a sample beside a silhouette is pulled towards the background.
    lateral_jitter : float
        Std of the lateral jitter of the sample positions, in pixels (times ``min(level, 1)``).

    Returns
    -------
    V_noisy : numpy.ndarray, shape (k, 3)
    V_clean : numpy.ndarray, shape (k, 3)
        The exact ray hits; same rows as ``V_noisy``.
    F_scan : numpy.ndarray, shape (l, 3), int64
        Image-grid triangles, oriented towards the camera.

    Raises
    ------
    MeshValidationError
        On bad arguments or a viewpoint that sees too little of the object.
    ImportError
        Without ``trimesh``.
    """
    V, F = check_mesh(V, F)
    seed = check_int(seed, "seed", minimum=0)
    level = check_nonnegative(level, "level")
    target_faces = check_int(target_faces, "target_faces", minimum=200)
    sensor = _check_sensor(correlation_length=correlation_length, correlated_share=correlated_share,
                           depth_exponent=depth_exponent, incidence_exponent=incidence_exponent, bias=bias,
                           quantization=quantization, flying_pixels=flying_pixels, lateral_jitter=lateral_jitter)
    rng = np.random.default_rng(seed)
    caster = _intersector(V, F)
    camera = _place_camera(V, rng, fov)
    D, t, z = _depth_image(caster, camera, target_faces)
    ok = np.isfinite(z)
    P = camera.origin + D * t[..., None]
    cos_inc = _incidence_cosines(P, ok, D)
    pixel = np.nanmean(z) * 2 * camera.half / z.shape[1]  # footprint of one pixel at the mean depth
    jump = 6.0 * pixel
    Fs, Vc = _grid_faces(z, ok, P, camera.origin, jump, max_incidence)
    Vn = _sensor_model(rng, seed, z, ok, D, cos_inc, Vc, Fs, camera, level=level, jump=jump, **sensor)
    # compact to the used samples
    used = np.unique(Fs)
    remap = -np.ones(int(ok.sum()), dtype=np.int64)
    remap[used] = np.arange(used.size)
    out = (Vn[used], Vc[used], remap[Fs])
    return out + (z,) if return_depth else out


def _check_sensor(*, correlation_length, correlated_share, depth_exponent, incidence_exponent, bias, quantization,
                  flying_pixels, lateral_jitter) -> dict:
    """:func:`virtual_scan`'s sensor keywords, checked (in its order) and returned as a dict.

    Raises
    ------
    MeshValidationError
        On a negative or non-finite value, a share or probability above 1, or a correlated
        share without a correlation length.
    """
    correlation_length = check_nonnegative(correlation_length, "correlation_length")
    correlated_share = check_nonnegative(correlated_share, "correlated_share")
    for name, val in (("depth_exponent", depth_exponent), ("incidence_exponent", incidence_exponent)):
        if not np.isfinite(float(val)):
            raise MeshValidationError(f"{name} must be finite, got {val!r}")
    bias = check_nonnegative(bias, "bias")
    quantization = check_nonnegative(quantization, "quantization")
    flying_pixels = check_nonnegative(flying_pixels, "flying_pixels")
    lateral_jitter = check_nonnegative(lateral_jitter, "lateral_jitter")
    if correlated_share > 1 or flying_pixels > 1:
        raise MeshValidationError("correlated_share and flying_pixels must lie in [0, 1]")
    if correlated_share > 0 and correlation_length <= 0:
        raise MeshValidationError("a correlated share needs a positive correlation_length")
    return dict(correlation_length=correlation_length, correlated_share=correlated_share,
                depth_exponent=depth_exponent, incidence_exponent=incidence_exponent, bias=bias,
                quantization=quantization, flying_pixels=flying_pixels, lateral_jitter=lateral_jitter)


class _Camera(NamedTuple):
    """A pinhole camera: its position, its frame (unit ``right``, ``up``, ``forward``) and ``tan(fov / 2)``."""

    origin: np.ndarray
    right: np.ndarray
    up: np.ndarray
    fwd: np.ndarray
    half: float

    def rays(self, w: int, h: int, jitter=None) -> np.ndarray:
        """Unit ray directions through the centres of a ``w`` x ``h`` pixel grid, shape (h, w, 3)."""
        half, right, up, fwd = self.half, self.right, self.up, self.fwd
        u = (np.arange(w) + 0.5) / w * 2 - 1
        v = (np.arange(h) + 0.5) / h * 2 - 1
        uu, vv = np.meshgrid(u * half, v * half * h / w)
        if jitter is not None:
            uu = uu + jitter[0] * 2 * half / w
            vv = vv + jitter[1] * 2 * half / w
        d = fwd + uu[..., None] * right + vv[..., None] * up
        return d / np.linalg.norm(d, axis=-1, keepdims=True)


def _place_camera(V: np.ndarray, rng: np.random.Generator, fov: float) -> _Camera:
    """A random viewpoint looking at the centre of ``V``'s bounding box from 1.2-1.8 diagonals away."""
    lo, hi = V.min(axis=0), V.max(axis=0)
    centre, diag = (lo + hi) / 2, float(np.linalg.norm(hi - lo))
    R = _rotation(rng)  # camera frame: columns right, up, forward
    right, up, fwd = R[:, 0], R[:, 1], R[:, 2]
    dist = diag * rng.uniform(1.2, 1.8)
    return _Camera(centre - fwd * dist, right, up, fwd, np.tan(np.radians(fov) / 2))


def _depth_image(caster, camera: _Camera, target_faces: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The rays ``D`` (h, w, 3), hit distances ``t`` (h, w) and depths ``z`` (h, w) of one scan (NaN: a miss).

    A coarse pass finds how much of the image the object covers, to set the resolution
    for about ``target_faces`` triangles.

    Raises
    ------
    MeshValidationError
        If the object covers less than 2% of the coarse image.
    """
    cam, fwd = camera.origin, camera.fwd
    d0 = camera.rays(64, 48).reshape(-1, 3)
    cover = np.isfinite(_cast(caster, cam, d0)).mean()
    if cover < 0.02:
        raise MeshValidationError("the viewpoint sees too little of the object")
    w = int(np.clip(np.sqrt(target_faces / 2 / cover / 0.75), 16, 2048))
    h = int(round(w * 0.75))
    D = camera.rays(w, h)
    t = _cast(caster, cam, D.reshape(-1, 3)).reshape(h, w)
    z = t * (D @ fwd)  # depth along the optical axis
    return D, t, z


def _incidence_cosines(P: np.ndarray, ok: np.ndarray, D: np.ndarray) -> np.ndarray:
    """``|cos|`` of the incidence angle per sample, shape (h, w), from finite differences of the hit grid ``P``."""
    with np.errstate(invalid="ignore"):
        gx, gy = np.gradient(np.where(ok[..., None], P, np.nan), axis=(1, 0))
    n = np.cross(gx, gy)
    n /= np.linalg.norm(n, axis=-1, keepdims=True) + 1e-30
    # a sample beside a hole has no finite difference: take it as seen head-on
    return np.nan_to_num(np.abs(np.einsum("hwk,hwk->hw", n, D)), nan=1.0)


def _grid_faces(z: np.ndarray, ok: np.ndarray, P: np.ndarray, cam: np.ndarray, jump: float,
                max_incidence: float) -> tuple[np.ndarray, np.ndarray]:
    """The scan's triangles ``Fs`` (l, 3) over its samples ``Vc = P[ok]`` (k, 3), oriented towards ``cam``.

    Two triangles per 2x2 block of present samples without a depth jump (``jump`` at the
    mean depth, growing with depth); faces seen steeper than ``max_incidence`` degrees, and
    faces of zero area, are dropped.

    Raises
    ------
    MeshValidationError
        If fewer than 100 faces are left.
    """
    h, w = z.shape
    # faces: two per 2x2 block whose samples are all present, without a depth jump
    idx = -np.ones((h, w), dtype=np.int64)
    idx[ok] = np.arange(int(ok.sum()))
    a, b, c, d = idx[:-1, :-1], idx[:-1, 1:], idx[1:, :-1], idx[1:, 1:]
    za, zb, zc, zd = z[:-1, :-1], z[:-1, 1:], z[1:, :-1], z[1:, 1:]
    tris = []
    for (i, j, k), (zi, zj, zk) in (((a, c, b), (za, zc, zb)), ((b, c, d), (zb, zc, zd))):
        good = (i >= 0) & (j >= 0) & (k >= 0)
        Z = np.stack([np.where(good, zi, 0), np.where(good, zj, 0), np.where(good, zk, 0)])
        # the jump threshold grows with depth, as the pixel footprint does
        good &= Z.max(axis=0) - Z.min(axis=0) < jump * Z.max(axis=0) / np.nanmean(z)
        tris.append(np.stack([i[good], j[good], k[good]], axis=1))
    Fs = np.concatenate(tris)
    Vc = P[ok]
    # orientation: towards the camera
    nrm = np.cross(Vc[Fs[:, 1]] - Vc[Fs[:, 0]], Vc[Fs[:, 2]] - Vc[Fs[:, 0]])
    toward = np.einsum("ij,ij->i", nrm, cam - Vc[Fs[:, 0]]) > 0
    Fs[~toward] = Fs[~toward][:, ::-1]
    # drop grazing faces (the sensor loses them) and faces of zero area
    fn = nrm / (np.linalg.norm(nrm, axis=1, keepdims=True) + 1e-30)
    view = cam - Vc[Fs].mean(axis=1)
    view /= np.linalg.norm(view, axis=1, keepdims=True)
    keep = (np.abs(np.einsum("ij,ij->i", fn, view)) > np.cos(np.radians(max_incidence))) & (np.linalg.norm(nrm, axis=1) > 0)
    Fs = Fs[keep]
    if Fs.shape[0] < 100:
        raise MeshValidationError("the viewpoint sees too little of the object")
    return Fs, Vc


def _sensor_model(rng: np.random.Generator, seed: int, z: np.ndarray, ok: np.ndarray, D: np.ndarray,
                  cos_inc: np.ndarray, Vc: np.ndarray, Fs: np.ndarray, camera: _Camera, *, level: float, jump: float,
                  correlation_length, correlated_share, depth_exponent, incidence_exponent, bias, quantization,
                  flying_pixels, lateral_jitter) -> np.ndarray:
    """The noisy samples, shape (k, 3) like ``Vc``: :func:`virtual_scan`'s sensor model on the clean depths ``z``.

    Axial noise (white and correlated), the bias field, quantisation, flying pixels and lateral
    jitter, drawn from ``rng`` in that order (the correlated part from its own generator).
    """
    h, w = z.shape
    cam, right, up, fwd, half = camera
    zv, Dv, cv = z[ok], D[ok], np.clip(cos_inc[ok], np.cos(np.radians(75.0)), 1.0)
    zv_mean = float(np.mean(zv))
    edge = np.linalg.norm(Vc[Fs[:, [1, 2, 0]]] - Vc[Fs], axis=2).mean()
    # (the default branches below keep the arithmetic of issue 16's scanner exactly)
    grow = (zv / zv_mean) ** 2 if depth_exponent == 2.0 else (zv / zv_mean) ** float(depth_exponent)
    slant = np.sqrt(cv) if incidence_exponent == 0.5 else cv ** float(incidence_exponent)
    sigma = level * edge * grow / slant
    white = rng.standard_normal(zv.shape)
    if correlated_share > 0:
        from scipy.ndimage import gaussian_filter

        # a separate generator: the main stream (and so every default scan) is unchanged
        field = gaussian_filter(np.random.default_rng([seed, 23]).standard_normal((h, w)), correlation_length,
                                mode="reflect")
        field = field[ok] / (field.std() + 1e-300)
        white = np.sqrt(1.0 - correlated_share) * white + np.sqrt(correlated_share) * field
    z_noisy = zv + sigma * white
    bias_field = _smooth_field(rng, h, w)[ok]
    z_noisy += bias * level * edge * bias_field
    if level > 0:
        if quantization > 0:
            q = quantization * level * edge * (zv / zv_mean) ** 2  # disparity quantisation: steps grow with z^2
            z_noisy = np.round(z_noisy / q) * q
        # flying pixels: samples beside a silhouette pulled towards the background
        sil = np.zeros((h, w), bool)
        for ax in (0, 1):
            for sh in (1, -1):
                nb = np.roll(np.where(ok, z, np.inf), sh, axis=ax)
                sil |= ok & (nb > z + jump)
        sil_v = sil[ok] & (rng.random(zv.shape) < flying_pixels)
        z_noisy[sil_v] += rng.uniform(0.5, 3.0, int(sil_v.sum())) * level * edge
    jit = lateral_jitter * min(level, 1.0) * rng.standard_normal((zv.size, 2))
    Dj = Dv + (jit[:, :1] * right + jit[:, 1:] * up) * 2 * half / w
    Dj /= np.linalg.norm(Dj, axis=1, keepdims=True)
    return cam + Dj * (z_noisy / (Dj @ fwd))[:, None]


def random_sensor(rng: np.random.Generator) -> dict:
    """Sensor keywords of :func:`virtual_scan` drawn around :data:`KINECT` (domain randomisation).

    The real cone's two regions disagree on the depth and incidence exponents and on the
    correlation at 16 edges (``docs/sensor.md``), and other depth cameras differ more (a raw
    depth frame keeps the per-pixel noise that the cone's fused surface averaged away): a model
    fitted to one measured sensor would be fitted to one scan. So the correlation length is drawn
    log-uniform over 3-40 pixels (about 3-37 mean edges), the white share of the variance
    (``1 - correlated_share``) log-uniform over 0.002-0.2 (the cone's is 0.005), the depth
    exponent uniform over 0-3, the incidence exponent over 0-2, the bias over 0-0.3, the lateral
    jitter over 0.05-0.25 pixel, and half of the sensors quantise (a step of 0.1-0.5 level).

    Parameters
    ----------
    rng : numpy.random.Generator

    Returns
    -------
    dict
        Keywords for :func:`virtual_scan` (the keys of :data:`KINECT` but flying pixels, which
        keep :data:`KINECT`'s).
    """
    return {
        "correlation_length": float(np.exp(rng.uniform(np.log(3.0), np.log(40.0)))),
        "correlated_share": float(1.0 - np.exp(rng.uniform(np.log(0.002), np.log(0.2)))),
        "depth_exponent": float(rng.uniform(0.0, 3.0)),
        "incidence_exponent": float(rng.uniform(0.0, 2.0)),
        "bias": float(rng.uniform(0.0, 0.3)),
        "lateral_jitter": float(rng.uniform(0.05, 0.25)),
        "quantization": float(rng.uniform(0.1, 0.5)) if rng.random() < 0.5 else 0.0,
    }


#: Viewpoints tried per mesh and level before :func:`virtual_scans` leaves that scan out.
VIEWPOINT_ATTEMPTS = 8


def virtual_scans(meshes, *, levels=(0.5,), seed: int = 0, target_faces: int = 8000, sensor=None,
                  report: dict | None = None) -> list:
    """One scan per mesh and level, each from its own random viewpoint: ``[(V_noisy, V_clean, F)]``.

    ``sensor`` is a dict of :func:`virtual_scan`'s sensor keywords (e.g. :data:`KINECT`), passed
    through; None keeps the default sensor. A viewpoint that sees too little of the object is
    replaced by the next one; after :data:`VIEWPOINT_ATTEMPTS` of them that scan is left out, with
    a warning, and counted in ``report`` (a dict, optional): ``dropped`` (``[(mesh index, level)]``)
    and ``rejected_viewpoints`` (how many were replaced, the dropped scans' included).

    Raises
    ------
    MeshValidationError
        On bad arguments.
    """
    seed = check_int(seed, "seed", minimum=0)
    out, dropped, rejected = [], [], 0
    for i, (V, F) in enumerate(meshes):
        for j, lv in enumerate(levels):
            s = int(np.random.SeedSequence([seed, i, j]).generate_state(1)[0])
            for attempt in range(VIEWPOINT_ATTEMPTS):
                try:
                    out.append(virtual_scan(V, F, seed=s + attempt, level=lv, target_faces=target_faces,
                                            **(sensor or {})))
                    break
                except MeshValidationError:
                    rejected += 1
            else:
                dropped.append((i, lv))
    if dropped:
        log.warning("virtual_scans: %d scan(s) left out, no viewpoint of %d saw enough of the object: %s",
                    len(dropped), VIEWPOINT_ATTEMPTS,
                    ", ".join(f"mesh {i} at level {lv:g}" for i, lv in dropped[:10]) + (" ..." if len(dropped) > 10 else ""))
    if report is not None:
        report.update(dropped=dropped, rejected_viewpoints=rejected)
    return out
