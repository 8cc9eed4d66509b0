"""Statistics of a depth sensor's error, measured on the real Kinect cone and on virtual scans.

From the per-vertex error ``e = noisy - clean`` of a scan with its registered ground truth
this measures the viewing direction, the error magnitude against depth and incidence angle,
its spatial correlation (correlogram and the low-frequency "wobble" share), its distribution
(kurtosis, tails, quantisation) and its behaviour at boundaries, and compares statistic sets
with one number, :func:`stat_distance`. The same statistics are taken of
:func:`meshlab_rnn.synth.depth_scan.virtual_scan` scans of a generated cone (the default sensor =
"before", :data:`meshlab_rnn.synth.depth_scan.KINECT` = "after") and of Gaussian noise along the
normals, and the sensor parameters are fitted (``--calibrate``) on the cone's training region
only (:func:`cone_regions`).

    python benchmarks/sensor_stats.py --out docs/sensor.json

Never run on a ``bench`` case: those are test data.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import scipy.sparse as sp
from scipy.spatial import cKDTree
from scipy.stats import kurtosis, skew

from meshlab_rnn.geometry import mean_edge_length, vertex_normals
from meshlab_rnn.metrics import mean_angular_error
from meshlab_rnn.synth import splits
from meshlab_rnn.validation import MeshValidationError, check_mesh

RADII = (1, 2, 4, 8, 16)  # correlogram distances, in mean edge lengths
WOBBLE_SIGMA = 2.0  # Gaussian smoothing width (mean edges) separating "wobble" from per-pixel noise
INCIDENCE_BINS = (0.0, 20.0, 40.0, 55.0, 70.0, 80.0, 90.0)  # degrees
DEPTH_BINS = 6  # quantile bins of the depth
CONE = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "scans" / "cone_kinect"


# --------------------------------------------------------------------------- regions


def cone_regions(clean_V, noisy_V, F) -> dict:
    """The cone's fixed training and validation regions (the rule of issue 23).

    On the clean mesh, with ``x`` the face centroids' x coordinates: validation = faces with
    ``x >= P70(x)``, training = faces with ``x < P60(x)``; the band between is a gap against
    leakage of the correlated error.

    Parameters
    ----------
    clean_V : array_like, shape (n, 3)
    noisy_V : array_like, shape (n, 3)
        Same rows as ``clean_V``.
    F : array_like, shape (m, 3)

    Returns
    -------
    dict
        ``{"train": (Vn, Vc, F), "val": (Vn, Vc, F)}``, each submesh compacted (unused vertices
        dropped, faces re-indexed; ``Vn`` and ``Vc`` share rows). New arrays.

    Raises
    ------
    MeshValidationError
        On bad arrays or when ``noisy_V`` does not match ``clean_V``'s shape.
    """
    Vc, F = check_mesh(clean_V, F)
    Vn = np.asarray(noisy_V, dtype=np.float64)
    if Vn.shape != Vc.shape:
        raise MeshValidationError(f"noisy_V has shape {Vn.shape}, clean_V {Vc.shape}")
    regions = splits.cone_regions(Vn, Vc, F)  # the one rule, shared with training and validation
    return {"train": regions["train"], "val": regions["val"]}


# --------------------------------------------------------------------------- camera


def camera_centre(X, E, *, weights=None) -> tuple[np.ndarray, float]:
    """The least-squares point nearest to the lines ``X_i + t E_i``.

    Parameters
    ----------
    X : array_like, shape (n, 3)
        Points on the lines (the clean vertices).
    E : array_like, shape (n, 3)
        Line directions (the errors); zero rows are ignored.
    weights : array_like, shape (n,), optional
        Per-line weights; default ``|E_i|``.

    Returns
    -------
    centre : numpy.ndarray, shape (3,)
    rms_distance : float
        Weighted RMS distance of the lines from ``centre`` (small when they meet in a point).

    Raises
    ------
    MeshValidationError
        On mismatched shapes, or fewer than two non-parallel lines.
    """
    X = np.asarray(X, dtype=np.float64)
    E = np.asarray(E, dtype=np.float64)
    if X.ndim != 2 or X.shape[1] != 3 or E.shape != X.shape:
        raise MeshValidationError(f"X and E must both have shape (n, 3), got {X.shape} and {E.shape}")
    m = np.linalg.norm(E, axis=1)
    w = m if weights is None else np.asarray(weights, dtype=np.float64)
    ok = (m > 0) & (w > 0)
    if ok.sum() < 2:
        raise MeshValidationError("need at least two non-zero error vectors")
    d, x, w = E[ok] / m[ok, None], X[ok], w[ok]
    # sum_i w_i (I - d_i d_i^T) (c - x_i) = 0
    A = w.sum() * np.eye(3) - np.einsum("i,ij,ik->jk", w, d, d)
    b = w @ x - np.einsum("i,ij,ik,ik->j", w, d, d, x)
    if np.linalg.cond(A) > 1e10:
        raise MeshValidationError("the error directions are (nearly) parallel: no camera centre")
    c = np.linalg.solve(A, b)
    r = c - x
    perp = r - np.einsum("ij,ij->i", r, d)[:, None] * d
    return c, float(np.sqrt(np.average(np.einsum("ij,ij->i", perp, perp), weights=w)))


# --------------------------------------------------------------------------- fields


def correlogram(V, s, h: float, *, radii=RADII, n_anchors: int = 1500, max_pairs: int = 200_000,
                seed: int = 0) -> np.ndarray:
    """Correlation of a scalar field between point pairs at given Euclidean distances.

    Pairs at distance ``r h (1 +- 0.2)`` are sampled with :class:`scipy.spatial.cKDTree`
    around ``n_anchors`` random anchors; the correlation is Pearson's over the pairs (each pair
    counted both ways).

    Parameters
    ----------
    V : array_like, shape (n, 3)
    s : array_like, shape (n,)
        The field (e.g. the error's normal component).
    h : float
        Unit length (the mean edge length).
    radii : sequence of float
        Distances in units of ``h``.
    n_anchors, max_pairs, seed : int
        Sampling: anchors, pairs kept per distance, seed.

    Returns
    -------
    numpy.ndarray, shape (len(radii),)
        NaN where no pair was found.

    Raises
    ------
    MeshValidationError
        On mismatched shapes or a non-positive ``h``.
    """
    V = np.asarray(V, dtype=np.float64)
    s = np.asarray(s, dtype=np.float64)
    if V.ndim != 2 or V.shape[1] != 3 or s.shape != (V.shape[0],):
        raise MeshValidationError(f"V must be (n, 3) and s (n,), got {V.shape} and {s.shape}")
    if not h > 0:
        raise MeshValidationError(f"h must be positive, got {h}")
    rng = np.random.default_rng(seed)
    tree = cKDTree(V)
    anchors = rng.choice(V.shape[0], size=min(n_anchors, V.shape[0]), replace=False)
    out = np.full(len(radii), np.nan)
    for k, r in enumerate(radii):
        lists = tree.query_ball_point(V[anchors], 1.2 * r * h)
        i = np.repeat(anchors, [len(L) for L in lists])
        j = np.fromiter((q for L in lists for q in L), dtype=np.int64, count=i.size)
        dist = np.linalg.norm(V[i] - V[j], axis=1)
        keep = dist >= 0.8 * r * h
        i, j = i[keep], j[keep]
        if i.size > max_pairs:
            pick = rng.choice(i.size, size=max_pairs, replace=False)
            i, j = i[pick], j[pick]
        if i.size > 2:
            a, b = np.concatenate([s[i], s[j]]), np.concatenate([s[j], s[i]])  # symmetric in the pair
            out[k] = float(np.corrcoef(a, b)[0, 1])
    return out


def smooth_field(V, s, h: float, *, sigma: float = WOBBLE_SIGMA) -> np.ndarray:
    """Gaussian-weighted average of a scalar field over the points within ``3 sigma h``.

    Parameters
    ----------
    V : array_like, shape (n, 3)
    s : array_like, shape (n,)
    h : float
        Unit length (the mean edge length).
    sigma : float
        Kernel width in units of ``h``.

    Returns
    -------
    numpy.ndarray, shape (n,)

    Raises
    ------
    MeshValidationError
        On mismatched shapes.
    """
    V = np.asarray(V, dtype=np.float64)
    s = np.asarray(s, dtype=np.float64)
    if s.shape != (V.shape[0],):
        raise MeshValidationError(f"s must have shape ({V.shape[0]},), got {s.shape}")
    tree = cKDTree(V)
    M = tree.sparse_distance_matrix(tree, 3 * sigma * h, output_type="coo_matrix")
    W = sp.csr_matrix((np.exp(-0.5 * (M.data / (sigma * h)) ** 2), (M.row, M.col)), shape=M.shape)
    W = W + sp.identity(V.shape[0], format="csr")  # the zero self-distance is not stored
    return np.asarray(W @ s).ravel() / np.asarray(W.sum(axis=1)).ravel()


def _boundary_vertices(F: np.ndarray, n: int) -> np.ndarray:
    E = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
    key = E[:, 0] * n + E[:, 1]
    u, c = np.unique(key, return_counts=True)
    b = u[c == 1]
    return np.unique(np.concatenate([b // n, b % n]))


def quantisation_score(depth, h: float, *, n_windows: int = 8) -> dict:
    """Look for discrete depth levels: the periodicity ``|mean exp(2 pi i depth / q)|`` over steps ``q``.

    Computed in ``n_windows`` depth windows (quantile ranges) and averaged, so a step that grows
    with depth is still found. Uniform depths give about ``1 / sqrt(window size)``.

    Parameters
    ----------
    depth : array_like, shape (n,)
        Measured depths (along the optical axis).
    h : float
        Unit of the steps (mean edge length).

    Returns
    -------
    dict
        ``step`` (the best step in units of ``h``), ``score`` (its periodicity, 0..1),
        ``floor`` (the uniform-depth score).

    Raises
    ------
    MeshValidationError
        On fewer than 100 depths.
    """
    d = np.asarray(depth, dtype=np.float64).ravel()
    if d.size < 100:
        raise MeshValidationError("need at least 100 depths")
    steps = np.geomspace(0.02, 2.0, 240) * h
    edges = np.quantile(d, np.linspace(0, 1, n_windows + 1))
    score = np.zeros(steps.size)
    nmin = d.size
    for a, b in zip(edges[:-1], edges[1:]):
        w = d[(d >= a) & (d <= b)]
        nmin = min(nmin, w.size)
        ph = np.exp(2j * np.pi * w[None, :] / steps[:, None])
        score += np.abs(ph.mean(axis=1))
    score /= n_windows
    k = int(np.argmax(score))
    return {"step": float(steps[k] / h), "score": float(score[k]), "floor": float(2.0 / np.sqrt(nmin))}


# --------------------------------------------------------------------------- the statistic set


def _binned_rms(x: np.ndarray, s: np.ndarray, edges) -> tuple[list, list, list]:
    centres, rms, count = [], [], []
    for a, b in zip(edges[:-1], edges[1:]):
        sel = (x >= a) & (x < b) if b != edges[-1] else (x >= a) & (x <= b)
        count.append(int(sel.sum()))
        centres.append(float(np.mean(x[sel])) if sel.any() else float((a + b) / 2))
        rms.append(float(np.sqrt(np.mean(s[sel] ** 2))) if sel.sum() >= 20 else float("nan"))
    return centres, rms, count


def error_stats(noisy_V, clean_V, F, *, centre=None, axis=None, seed: int = 0) -> dict:
    """The statistic set of one scan's error ``e = noisy - clean``.

    The scalar studied is ``s = e . n``, the error's component along the clean vertex normal
    (what a denoiser sees, and all a closest-point registration keeps); lengths are in mean
    edges of the clean mesh.

    Parameters
    ----------
    noisy_V, clean_V : array_like, shape (n, 3)
    F : array_like, shape (m, 3)
    centre : array_like, shape (3,), optional
        The camera centre; default the least-squares centre of the error lines
        (:func:`camera_centre`).
    axis : array_like, shape (3,), optional
        The optical axis (unit); default the mean direction from the centre to the vertices.
    seed : int
        Seed of the pair sampling.

    Returns
    -------
    dict
        JSON-ready: ``rms`` (RMS of ``s``), ``rms_3d``, ``share_normal``, ``share_ray``,
        ``centre_fit`` (the least-squares centre and its line RMS distance), ``depth`` and
        ``incidence`` (binned RMS curves), ``depth_exponent`` and ``incidence_exponent``
        (joint fit ``rms ~ (d / d_mean)^p cos^q``), ``correlogram`` (at :data:`RADII`),
        ``wobble_share``, ``kurtosis`` (excess), ``skewness``, ``quantiles`` (of ``s / rms``),
        ``mean_bias``, ``boundary_ratio``, ``quantisation``.

    Raises
    ------
    MeshValidationError
        On bad arrays.
    """
    Vc, F = check_mesh(clean_V, F)
    Vn = np.asarray(noisy_V, dtype=np.float64)
    if Vn.shape != Vc.shape:
        raise MeshValidationError(f"noisy_V has shape {Vn.shape}, clean_V {Vc.shape}")
    h = mean_edge_length(Vc, F)
    e = Vn - Vc
    N = vertex_normals(Vc, F)
    s = np.einsum("ij,ij->i", e, N)
    fit_c, fit_r = camera_centre(Vc, e)
    c = fit_c if centre is None else np.asarray(centre, dtype=np.float64)
    ray = Vc - c
    rng_ = np.linalg.norm(ray, axis=1)
    ray /= rng_[:, None]
    ax = ray.mean(axis=0) if axis is None else np.asarray(axis, dtype=np.float64)
    ax = ax / np.linalg.norm(ax)
    depth = (Vc - c) @ ax
    cos = np.clip(np.abs(np.einsum("ij,ij->i", N, ray)), 1e-3, 1.0)
    inc = np.degrees(np.arccos(cos))
    e2 = float(np.sum(e * e))
    along = np.einsum("ij,ij->i", e, ray)
    sh = s / h
    rms = float(np.sqrt(np.mean(sh**2)))
    d_rel = depth / depth.mean()
    dq = np.quantile(d_rel, np.linspace(0, 1, DEPTH_BINS + 1))
    dc, dr, dn = _binned_rms(d_rel, sh, dq)
    ic, ir, icount = _binned_rms(inc, sh, INCIDENCE_BINS)
    # joint fit of log rms over a depth x incidence grid of cells
    rows, ys, ws = [], [], []
    cq = np.quantile(cos, np.linspace(0, 1, 6))
    for a, b in zip(dq[:-1], dq[1:]):
        for u, v in zip(cq[:-1], cq[1:]):
            sel = (d_rel >= a) & (d_rel <= b) & (cos >= u) & (cos <= v)
            if sel.sum() >= 30:
                rows.append([1.0, np.log(d_rel[sel].mean()), np.log(cos[sel].mean())])
                ys.append(0.5 * np.log(np.mean(sh[sel] ** 2) + 1e-300))
                ws.append(np.sqrt(sel.sum()))
    A, y, w = np.array(rows), np.array(ys), np.array(ws)
    coef = np.linalg.lstsq(A * w[:, None], y * w, rcond=None)[0]
    # wobble vs per-pixel noise
    low = smooth_field(Vc, s, h)
    var = float(np.var(s))
    wobble = float(np.var(low) / var) if var > 0 else 0.0
    # boundaries
    bv = _boundary_vertices(F, Vc.shape[0])
    if bv.size:
        dist_b = cKDTree(Vc[bv]).query(Vc)[0] / h
        near = dist_b <= 2.0
        b_ratio = float(np.sqrt(np.mean(sh[near] ** 2)) / np.sqrt(np.mean(sh[~near] ** 2))) if (~near).any() else float("nan")
    else:
        b_ratio = float("nan")
    z = sh / rms if rms > 0 else sh
    measured_depth = (Vn - c) @ ax
    return {
        "n_vertices": int(Vc.shape[0]),
        "mean_edge": float(h),
        "rms": rms,
        "rms_3d": float(np.sqrt(np.mean(np.einsum("ij,ij->i", e, e))) / h),
        "share_normal": float(np.sum(s * s) / e2) if e2 > 0 else float("nan"),
        "share_ray": float(np.sum(along * along) / e2) if e2 > 0 else float("nan"),
        "centre_fit": {"centre": fit_c.tolist(), "line_rms_distance": fit_r / h},
        "centre_used": c.tolist(),
        "depth": {"centre": dc, "rms": dr, "count": dn},
        "incidence": {"centre": ic, "rms": ir, "count": icount},
        "depth_exponent": float(coef[1]),
        "incidence_exponent": float(coef[2]),
        "correlogram": correlogram(Vc, s, h, seed=seed).tolist(),
        "wobble_share": wobble,
        "kurtosis": float(kurtosis(z)),
        "skewness": float(skew(z)),
        "quantiles": dict(zip(("0.1%", "1%", "99%", "99.9%"), np.quantile(z, [0.001, 0.01, 0.99, 0.999]).tolist())),
        "mean_bias": float(np.mean(sh) / rms) if rms > 0 else 0.0,
        "boundary_ratio": b_ratio,
        "quantisation": quantisation_score(measured_depth, h),
        "normal_mae": mean_angular_error(Vn, F, Vc),
    }


def stat_distance(a: dict, b: dict) -> float:
    """One number between two statistic sets (0 for identical ones).

    ``D = sum_r (rho_a(r) - rho_b(r))^2 + (w_a - w_b)^2 + ln(rms_a / rms_b)^2
    + ((p_a - p_b) / 2)^2 + ((q_a - q_b) / 2)^2 + ((k_a - k_b) / 4)^2 + ln(mae_a / mae_b)^2``

    with ``rho`` the correlogram at 1, 2, 4, 8 and 16 mean edges, ``w`` the wobble share, ``rms``
    the RMS normal error in mean edges, ``p`` and ``q`` the depth and incidence exponents of the
    joint fit ``rms ~ (d / d_mean)^p cos^q``, ``k`` the excess kurtosis and ``mae`` the noisy
    mesh's mean angular face-normal error (what a denoiser has to remove: the displacement
    statistics alone leave the white share, which dominates it, loosely fixed).

    Parameters
    ----------
    a, b : dict
        Outputs of :func:`error_stats` (or averages of them).

    Returns
    -------
    float

    Raises
    ------
    KeyError
        When a statistic is missing (``normal_mae`` included: a distance without a term would
        not compare with one that has it).
    MeshValidationError
        When the correlograms differ in length, or a statistic or correlogram entry is not
        finite (a distance with the NaN entries dropped would be over fewer terms and look closer).
    """
    stats = {}
    for name, st in (("a", a), ("b", b)):
        values = {k: st[k] for k in ("normal_mae", "wobble_share", "rms", "depth_exponent", "incidence_exponent",
                                     "kurtosis")}
        rho = np.asarray(st["correlogram"], dtype=float)
        bad = [k for k, v in values.items() if not np.isfinite(v)]
        bad += [f"correlogram at {r} mean edges" for r, v in zip(RADII, rho) if not np.isfinite(v)]
        if len(rho) > len(RADII) and not np.isfinite(rho[len(RADII):]).all():
            bad.append("correlogram")
        if bad:
            raise MeshValidationError(f"stat_distance: set {name} has non-finite {', '.join(bad)}")
        stats[name] = values, rho
    (va, ra), (vb, rb) = stats["a"], stats["b"]
    if ra.shape != rb.shape:
        raise MeshValidationError(f"stat_distance: correlograms of {ra.size} and {rb.size} distances")
    return float(
        np.log(va["normal_mae"] / vb["normal_mae"]) ** 2
        + np.sum((ra - rb) ** 2)
        + (va["wobble_share"] - vb["wobble_share"]) ** 2
        + np.log(va["rms"] / vb["rms"]) ** 2
        + ((va["depth_exponent"] - vb["depth_exponent"]) / 2) ** 2
        + ((va["incidence_exponent"] - vb["incidence_exponent"]) / 2) ** 2
        + ((va["kurtosis"] - vb["kurtosis"]) / 4) ** 2
    )


def mean_stats(stats: list) -> dict:
    """Average statistic sets (numbers and lists of numbers, recursively; NaN-aware).

    Raises
    ------
    MeshValidationError
        On an empty list.
    """
    if not stats:
        raise MeshValidationError("no statistic sets to average")
    first = stats[0]
    if isinstance(first, dict):
        return {k: mean_stats([s[k] for s in stats]) for k in first}
    if isinstance(first, (list, tuple)):
        return np.nanmean(np.array(stats, dtype=float), axis=0).tolist()
    if isinstance(first, (int, float, np.floating, np.integer)):
        return float(np.nanmean(np.array(stats, dtype=float)))
    return first


# --------------------------------------------------------------------------- virtual scans

SCAN_FACES = 37_000  # about the face count of the cone's training region
SEEDS = (0, 1, 2, 3)


def virtual_cone(sections: int = 720) -> tuple[np.ndarray, np.ndarray]:
    """A generated cone like the real one (radius 1, height 2.4, a fine fan of sections).

    Returns
    -------
    V : numpy.ndarray, shape (n, 3), float64
    F : numpy.ndarray, shape (m, 3), int64

    Raises
    ------
    ImportError
        Without ``trimesh`` (the ``train`` extra).
    """
    import trimesh

    m = trimesh.creation.cone(radius=1.0, height=2.4, sections=sections)
    return np.asarray(m.vertices, dtype=np.float64), np.asarray(m.faces, dtype=np.int64)


def _scan_seeds(V, F, seeds, target_faces, level, sensor) -> list:
    """Scans from seeds whose viewpoint sees mostly the cone's side (as the real scan does)."""
    from meshlab_rnn.synth.depth_scan import virtual_scan
    from meshlab_rnn.synth._common import rotation as _rotation

    out, s = [], 0
    while len(out) < len(seeds):
        fwd = _rotation(np.random.default_rng(s))[:, 2]
        if abs(fwd[2]) < 0.5:  # the cone's axis is z: a side view, the base and the apex not head-on
            out.append((s, virtual_scan(V, F, seed=s, level=level, target_faces=target_faces, **sensor)))
        s += 1
    return out


def scan_stats(sensor: dict, *, level: float, seeds=SEEDS, target_faces: int = SCAN_FACES, cone=None) -> dict:
    """Mean statistic set of virtual scans of :func:`virtual_cone` with sensor parameters ``sensor``.

    Parameters
    ----------
    sensor : dict
        Keyword arguments of :func:`meshlab_rnn.synth.depth_scan.virtual_scan` ({} = the defaults).
    level : float
        The scans' noise level.
    seeds : sequence of int
        How many side views to take (the first side-view seeds, deterministic).
    target_faces : int
    cone : (V, F), optional
        The object; default :func:`virtual_cone`.

    Returns
    -------
    dict
        :func:`mean_stats` of :func:`error_stats` per scan, the camera frame known from the seed.

    Raises
    ------
    MeshValidationError
        On bad sensor parameters.
    """
    from meshlab_rnn.synth._common import rotation as _rotation

    V, F = virtual_cone() if cone is None else cone
    stats = []
    for s, (vn, vc, f) in _scan_seeds(V, F, seeds, target_faces, level, sensor):
        fwd = _rotation(np.random.default_rng(s))[:, 2]  # the virtual camera's optical axis
        stats.append(error_stats(vn, vc, f, axis=fwd, seed=s))
    return mean_stats(stats)


def gaussian_stats(clean_V, F, *, level: float, seeds=SEEDS) -> dict:
    """Mean statistic set of Gaussian noise along the normals (``noise.gaussian_noise``) on a mesh.

    Raises
    ------
    MeshValidationError
        On bad arrays.
    """
    from meshlab_rnn.noise import gaussian_noise

    out = []
    for s in seeds:
        Vn = gaussian_noise(clean_V, F, level=level, seed=s)
        out.append(error_stats(Vn, clean_V, F, centre=np.zeros(3), axis=[0.0, 0.0, -1.0], seed=s))
    return mean_stats(out)


# --------------------------------------------------------------------------- real cone and calibration


def real_stats(which: str = "train", *, data: Path = CONE.parents[1]) -> dict:
    """Statistic set of the real Kinect cone's error on one region (``train``, ``val`` or ``all``).

    The cone's coordinates are camera space (millimetres, camera at the origin looking down
    ``-z``); that camera is used for rays and depth.

    Raises
    ------
    FileNotFoundError
        When ``scans/cone_kinect`` is absent.
    """
    from meshlab_rnn.io import load_mesh

    folder = Path(data) / "scans" / "cone_kinect"
    Vc, F = load_mesh(str(folder / "clean.ply"))
    Vn, _ = load_mesh(str(folder / "noisy.ply"))
    mesh = (Vn, Vc, F) if which == "all" else cone_regions(Vc, Vn, F)[which]
    return error_stats(*mesh, centre=np.zeros(3), axis=[0.0, 0.0, -1.0])


GRIDS = {
    "correlation_length": (3.0, 5.0, 8.0, 12.0, 16.0),
    "correlated_share": (0.8, 0.9, 0.95, 0.98, 0.99, 0.995),
    "lateral_jitter": (0.0, 0.05, 0.15),
    "flying_pixels": (0.0, 0.5),
    "bias": (0.0, 0.4, 1.0),
    "incidence_exponent": (0.5, 1.0, 1.5, 2.0),
    "depth_exponent": (2.0, 3.0, 4.0),
}
#: The first fit, before the distance had the normal-error term: it matched the displacement
#: statistics with ten times the real white share (34 deg of normal error against 14).
FIRST_FIT = {"correlation_length": 12.0, "correlated_share": 0.9, "bias": 0.0, "incidence_exponent": 1.5,
             "depth_exponent": 2.0, "quantization": 0.0}
#: The search's start: the first fit (without the MAE term), flying pixels and jitter at the defaults.
START = {"correlation_length": 12.0, "correlated_share": 0.9, "bias": 0.0, "incidence_exponent": 1.5,
         "depth_exponent": 2.0, "quantization": 0.0, "flying_pixels": 0.5, "lateral_jitter": 0.15}


def calibrate(target: dict, *, start=START, grids=GRIDS, level: float = 0.8, rounds: int = 2,
              seeds=(0, 1), log=None) -> tuple[dict, float, float, list]:
    """Fit sensor parameters to a target statistic set by coordinate-wise grid search.

    Each parameter in turn takes the value of its grid that minimises :func:`stat_distance`,
    the others held; the level follows the RMS (``level <- level * rms_target / rms_scan``)
    after every evaluation. Deterministic.

    Parameters
    ----------
    target : dict
        The statistic set to match (the real cone's training region).
    start : dict
        Initial sensor parameters.
    grids : dict
        Candidate values per parameter.
    level : float
        Initial noise level.
    rounds : int
        Passes over the parameters.
    seeds : sequence of int
        Number of side views per evaluation.
    log : callable, optional
        Called with one line per evaluation.

    Returns
    -------
    sensor : dict
    level : float
    distance : float
    history : list of dict

    Raises
    ------
    MeshValidationError
        On bad sensor parameters.
    """
    cone = virtual_cone()
    best, lv = dict(start), float(level)
    history = []

    def evaluate(p, lv):
        st = scan_stats(p, level=lv, seeds=seeds, cone=cone)
        d = stat_distance(target, st)
        history.append({"sensor": dict(p), "level": lv, "distance": d})
        if log:
            log(f"D={d:.4f} level={lv:.3f} {p}")
        return d, lv * target["rms"] / st["rms"]

    best_d, lv = evaluate(best, lv)
    for _ in range(rounds):
        for name, grid in grids.items():
            for v in grid:
                if v == best[name]:
                    continue
                p = dict(best, **{name: v})
                d, lv_new = evaluate(p, lv)
                if d < best_d:
                    best, best_d, lv = p, d, lv_new
    return best, lv, best_d, history


# --------------------------------------------------------------------------- report

ROWS = (
    ("normal_mae", "noisy face-normal error, MAE (deg)"),
    ("rms", "RMS normal error (mean edges)"),
    ("share_normal", "share of the error along the normal"),
    ("share_ray", "share along the rays"),
    ("correlogram", "correlation at 1 / 2 / 4 / 8 / 16 edges"),
    ("wobble_share", f"wobble share (variance left after a {WOBBLE_SIGMA:g}-edge Gaussian smoothing)"),
    ("depth_exponent", "depth exponent p (rms ~ d^p)"),
    ("incidence_exponent", "incidence exponent q (rms ~ cos^q)"),
    ("kurtosis", "excess kurtosis"),
    ("skewness", "skewness"),
    ("quantiles", "quantiles 0.1% / 1% / 99% / 99.9% of s / rms"),
    ("boundary_ratio", "RMS within 2 edges of a boundary / interior"),
    ("quantisation", "best depth step (edges) / periodicity score (uniform ~ floor)"),
)


def _fmt(key, v) -> str:
    if key == "correlogram":
        return " / ".join(f"{x:.2f}" for x in v)
    if key == "quantiles":
        return " / ".join(f"{x:.2f}" for x in v.values())
    if key == "quantisation":
        return f"{v['step']:.2f} / {v['score']:.2f} ({v['floor']:.2f})"
    return f"{v:.2f}"


def table(columns: dict) -> str:
    """A markdown table of statistic sets, one column each.

    Raises
    ------
    KeyError
        When a set lacks a statistic.
    """
    head = "| statistic | " + " | ".join(columns) + " |\n|---|" + "---:|" * len(columns) + "\n"
    return head + "".join(
        f"| {label} | " + " | ".join(_fmt(k, c[k]) for c in columns.values()) + " |\n" for k, label in ROWS
    )


def plots(columns: dict, folder: Path) -> list:
    """The correlogram, RMS against depth and incidence, and the error histograms as PNGs.

    Raises
    ------
    ImportError
        Without matplotlib.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder.mkdir(parents=True, exist_ok=True)
    out = []
    fig, ax = plt.subplots(figsize=(8, 5), dpi=100)
    for name, st in columns.items():
        ax.plot(RADII, st["correlogram"], "o-", label=name)
    ax.set_xscale("log", base=2)
    ax.set_xticks(RADII, [str(r) for r in RADII])
    ax.set_xlabel("distance (mean edges)")
    ax.set_ylabel("correlation of the normal error")
    ax.set_ylim(-0.1, 1.05)
    ax.grid(alpha=0.3)
    ax.legend()
    ax.set_title("Correlogram of the error along the normal")
    fig.tight_layout()
    out.append(folder / "sensor_correlogram.png")
    fig.savefig(out[-1])
    plt.close(fig)
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(8, 5), dpi=100)
    for name, st in columns.items():
        a1.plot(st["depth"]["centre"], st["depth"]["rms"], "o-", label=name)
        a2.plot(st["incidence"]["centre"], st["incidence"]["rms"], "o-", label=name)
    a1.set_xlabel("depth / mean depth")
    a2.set_xlabel("incidence angle (degrees)")
    a1.set_ylabel("RMS normal error (mean edges)")
    for a in (a1, a2):
        a.grid(alpha=0.3)
    a1.legend(fontsize=8)
    fig.suptitle("Error against depth and incidence")
    fig.tight_layout()
    out.append(folder / "sensor_rms.png")
    fig.savefig(out[-1])
    plt.close(fig)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", default=str(CONE.parents[1]), help="the shared data folder (scans/cone_kinect is read)")
    ap.add_argument("--out", default=None, help="write the statistics here as JSON (e.g. docs/sensor.json)")
    ap.add_argument("--images", default=None, help="folder for sensor_*.png (e.g. docs/images)")
    ap.add_argument("--calibrate", action="store_true", help="rerun the parameter search (minutes) and print it")
    ap.add_argument("--seeds", type=int, default=len(SEEDS), help="virtual side views per statistic set")
    args = ap.parse_args(argv)
    from meshlab_rnn.synth.depth_scan import KINECT, KINECT_LEVEL

    t0 = time.time()
    real = {w: real_stats(w, data=Path(args.data)) for w in ("train", "val", "all")}
    seeds = tuple(range(args.seeds))
    result = {"kinect": KINECT, "kinect_level": KINECT_LEVEL}
    if args.calibrate:
        best, lv, d, hist = calibrate(real["train"], log=print)
        print(f"fitted: {best}, level {lv:.3f}, distance {d:.4f}")
        result["search"] = {"sensor": best, "level": lv, "distance": d, "history": hist}
    from meshlab_rnn.io import load_mesh

    Vc, F = load_mesh(str(Path(args.data) / "scans" / "cone_kinect" / "clean.ply"))
    Vn, _ = load_mesh(str(Path(args.data) / "scans" / "cone_kinect" / "noisy.ply"))
    _, tc, tf = cone_regions(Vc, Vn, F)["train"]
    columns = {
        "real (train)": real["train"],
        "real (val)": real["val"],
        "virtual before": scan_stats({}, level=KINECT_LEVEL, seeds=seeds),
        "virtual first fit": scan_stats(FIRST_FIT, level=KINECT_LEVEL, seeds=seeds),
        "virtual after": scan_stats(KINECT, level=KINECT_LEVEL, seeds=seeds),
        "Gaussian": gaussian_stats(tc, tf, level=real["train"]["rms"], seeds=seeds),
    }
    dist = {k: stat_distance(real["train"], v) for k, v in columns.items()}
    result.update({"stats": columns, "real_all": real["all"], "distance_to_real_train": dist,
                   "seconds": time.time() - t0})
    print(table(columns))
    print("distance to the real training region: " + ", ".join(f"{k} {v:.3f}" for k, v in dist.items()))
    if args.out:
        Path(args.out).write_text(json.dumps(result, indent=1) + "\n")
    if args.images:
        for p in plots({k: columns[k] for k in ("real (train)", "virtual before", "virtual after", "Gaussian")},
                       Path(args.images)):
            print("wrote", p)
    return 0


if __name__ == "__main__":
    sys.exit(main())
