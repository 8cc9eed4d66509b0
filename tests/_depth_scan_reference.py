"""Frozen copy of meshlab_rnn/depth_scan.py at 078baf4 (before the sensor parameters), for the bit-for-bit test.

Do not edit: tests/test_sensor_stats.py checks that today's virtual_scan with default sensor
parameters reproduces this output exactly.

Original docstring follows.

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

import numpy as np

from meshlab_rnn.synth._common import rotation as _rotation
from meshlab_rnn.validation import MeshValidationError, check_int, check_mesh, check_nonnegative

__all__ = ["virtual_scan", "virtual_scans"]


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
                 max_incidence: float = 80.0, return_depth: bool = False):
    """One virtual depth scan of a clean mesh: ``(V_noisy, V_clean, F_scan)``.

    Parameters
    ----------
    V : array_like, shape (n, 3)
    F : array_like, shape (m, 3)
        The clean object.
    seed : int
        Seed (>= 0) of the viewpoint and the noise.
    level : float
        Axial noise std at the mean depth, as a multiple of the scan's mean edge length
        (0 gives the exact hits, quantised and flying pixels off).
    target_faces : int
        Approximate triangle count of the scan (sets the image resolution).
    fov : float
        Horizontal field of view in degrees.
    max_incidence : float
        Faces seen at a steeper angle than this (degrees) are dropped, as a sensor loses them.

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
    rng = np.random.default_rng(seed)
    caster = _intersector(V, F)
    lo, hi = V.min(axis=0), V.max(axis=0)
    centre, diag = (lo + hi) / 2, float(np.linalg.norm(hi - lo))
    R = _rotation(rng)  # camera frame: columns right, up, forward
    right, up, fwd = R[:, 0], R[:, 1], R[:, 2]
    dist = diag * rng.uniform(1.2, 1.8)
    cam = centre - fwd * dist
    half = np.tan(np.radians(fov) / 2)
    # a coarse pass finds how much of the image the object covers, to set the resolution
    def rays(w, h, jitter=None):
        u = (np.arange(w) + 0.5) / w * 2 - 1
        v = (np.arange(h) + 0.5) / h * 2 - 1
        uu, vv = np.meshgrid(u * half, v * half * h / w)
        if jitter is not None:
            uu = uu + jitter[0] * 2 * half / w
            vv = vv + jitter[1] * 2 * half / w
        d = fwd + uu[..., None] * right + vv[..., None] * up
        return d / np.linalg.norm(d, axis=-1, keepdims=True)

    d0 = rays(64, 48).reshape(-1, 3)
    cover = np.isfinite(_cast(caster, cam, d0)).mean()
    if cover < 0.02:
        raise MeshValidationError("the viewpoint sees too little of the object")
    w = int(np.clip(np.sqrt(target_faces / 2 / cover / 0.75), 16, 2048))
    h = int(round(w * 0.75))
    D = rays(w, h)
    t = _cast(caster, cam, D.reshape(-1, 3)).reshape(h, w)
    z = t * (D @ fwd)  # depth along the optical axis
    ok = np.isfinite(z)
    P = cam + D * t[..., None]
    # incidence angle per sample from the hit geometry (finite differences of the hit grid)
    with np.errstate(invalid="ignore"):
        gx, gy = np.gradient(np.where(ok[..., None], P, np.nan), axis=(1, 0))
    n = np.cross(gx, gy)
    n /= np.linalg.norm(n, axis=-1, keepdims=True) + 1e-30
    # a sample beside a hole has no finite difference: take it as seen head-on
    cos_inc = np.nan_to_num(np.abs(np.einsum("hwk,hwk->hw", n, D)), nan=1.0)
    pixel = np.nanmean(z) * 2 * half / w  # footprint of one pixel at the mean depth
    # faces: two per 2x2 block whose samples are all present, without a depth jump
    idx = -np.ones((h, w), dtype=np.int64)
    idx[ok] = np.arange(int(ok.sum()))
    a, b, c, d = idx[:-1, :-1], idx[:-1, 1:], idx[1:, :-1], idx[1:, 1:]
    za, zb, zc, zd = z[:-1, :-1], z[:-1, 1:], z[1:, :-1], z[1:, 1:]
    jump = 6.0 * pixel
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
    # --- the sensor model ---
    zv, Dv, cv = z[ok], D[ok], np.clip(cos_inc[ok], np.cos(np.radians(75.0)), 1.0)
    zv_mean = float(np.mean(zv))
    used = np.unique(Fs)
    edge = np.linalg.norm(Vc[Fs[:, [1, 2, 0]]] - Vc[Fs], axis=2).mean()
    sigma = level * edge * (zv / zv_mean) ** 2 / np.sqrt(cv)
    z_noisy = zv + sigma * rng.standard_normal(zv.shape)
    bias = _smooth_field(rng, h, w)[ok]
    z_noisy += 0.4 * level * edge * bias
    if level > 0:
        q = 0.5 * level * edge * (zv / zv_mean) ** 2  # disparity quantisation: steps grow with z^2
        z_noisy = np.round(z_noisy / q) * q
        # flying pixels: samples beside a silhouette pulled towards the background
        sil = np.zeros((h, w), bool)
        for ax in (0, 1):
            for sh in (1, -1):
                nb = np.roll(np.where(ok, z, np.inf), sh, axis=ax)
                sil |= ok & (nb > z + jump)
        sil_v = sil[ok] & (rng.random(zv.shape) < 0.5)
        z_noisy[sil_v] += rng.uniform(0.5, 3.0, int(sil_v.sum())) * level * edge
    jit = 0.15 * min(level, 1.0) * rng.standard_normal((zv.size, 2))
    Dj = Dv + (jit[:, :1] * right + jit[:, 1:] * up) * 2 * half / w
    Dj /= np.linalg.norm(Dj, axis=1, keepdims=True)
    Vn = cam + Dj * (z_noisy / (Dj @ fwd))[:, None]
    # compact to the used samples
    remap = -np.ones(zv.size, dtype=np.int64)
    remap[used] = np.arange(used.size)
    out = (Vn[used], Vc[used], remap[Fs])
    return out + (z,) if return_depth else out


def virtual_scans(meshes, *, levels=(0.5,), seed: int = 0, target_faces: int = 8000) -> list:
    """One scan per mesh and level, each from its own random viewpoint: ``[(V_noisy, V_clean, F)]``.

    Raises
    ------
    MeshValidationError
        On bad arguments.
    """
    seed = check_int(seed, "seed", minimum=0)
    out = []
    for i, (V, F) in enumerate(meshes):
        for j, lv in enumerate(levels):
            s = int(np.random.SeedSequence([seed, i, j]).generate_state(1)[0])
            for attempt in range(8):
                try:
                    out.append(virtual_scan(V, F, seed=s + attempt, level=lv, target_faces=target_faces))
                    break
                except MeshValidationError:
                    continue
    return out
