"""Headless flat-shaded mesh pictures (PNG), for the benchmark figures.

No display, OpenGL or GPU is needed: the mesh is projected orthographically,
each face gets a Lambert shade from its normal and one fixed light, and the
faces are drawn back to front (painter's algorithm) by matplotlib's Agg
backend as a 2-D polygon collection. Every face is drawn; nothing is
subsampled. A 170k-face mesh takes a few seconds.

PyMeshLab's own snapshot needs an OpenGL context, which a headless machine
without a display does not have, so it is not used here.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from .geometry import raw_face_normals
from .validation import MeshValidationError, check_mesh

__all__ = ["render_mesh", "save_png", "view_direction", "auto_view", "picture_bounds", "error_colors",
           "zoom_windows", "BASE_COLOR", "ERROR_CMAP", "ERROR_VMAX"]

log = logging.getLogger(__name__)

#: Default surface colour (RGB in [0, 1]).
BASE_COLOR = (0.74, 0.78, 0.86)


def _unit(v) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64).reshape(3)
    n = np.linalg.norm(v)
    if not np.isfinite(n) or n == 0:
        raise MeshValidationError(f"view direction must be a finite non-zero 3-vector, got {v.tolist()}")
    return v / n


def view_direction(elev: float, azim: float) -> np.ndarray:
    """Unit vector from the object towards the camera for an elevation/azimuth in degrees.

    The convention is matplotlib's: ``azim`` turns about +z, ``elev`` lifts
    towards +z.

    Returns
    -------
    numpy.ndarray, shape (3,)
    """
    e, a = np.radians(float(elev)), np.radians(float(azim))
    return np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])


def camera_basis(view, up) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(right, up, towards-camera) orthonormal frame."""
    if isinstance(view, tuple) and len(view) == 3 and all(np.ndim(x) == 1 for x in view):
        return tuple(np.asarray(x, dtype=np.float64) for x in view)  # an already built frame
    if isinstance(view, (tuple, list)) and len(view) == 2:
        d = view_direction(*view)
        default_up = (0.0, 0.0, 1.0)  # matplotlib's z-up convention
    else:
        d = _unit(view)
        default_up = (0.0, 1.0, 0.0)
    u = _unit(up if up is not None else default_up)
    u = u - d * (u @ d)
    if np.linalg.norm(u) < 1e-6:  # up parallel to the view: pick another
        u = np.array([0.0, 0.0, 1.0]) if abs(d[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
        u = u - d * (u @ d)
    u = u / np.linalg.norm(u)
    r = np.cross(u, d)
    return r, u, d


def auto_view(V, F) -> tuple[np.ndarray, np.ndarray]:
    """A three-quarter view showing much of the surface: ``(view, up)`` vectors.

    The candidates are the eight diagonal directions of the mesh's principal
    frame; the one that sees the largest front-facing projected area wins.
    ``up`` is the principal axis closest to world +y (the usual up of scanned
    models), made positive.

    Parameters
    ----------
    V : array_like, shape (n, 3)
    F : array_like, shape (m, 3)

    Returns
    -------
    view, up : numpy.ndarray, shape (3,)
    """
    V, F = check_mesh(V, F)
    X = V - V.mean(axis=0)
    _, _, Wt = np.linalg.svd(X[:: max(1, len(X) // 20000)], full_matrices=False)
    axes = Wt  # rows: principal axes, largest spread first
    raw = raw_face_normals(V, F)  # length = 2 * area
    best, best_score = None, -np.inf
    for sx in (1, -1):
        for sy in (1, -1):
            for sz in (1, -1):
                # Lean towards the two largest axes: the face-on side of flat parts.
                d = _unit(sx * 0.45 * axes[0] + sy * 0.35 * axes[1] + sz * 1.0 * axes[2])
                score = np.clip(raw @ d, 0, None).sum()
                if best is None or score > best_score * (1 + 1e-9):
                    best, best_score = d, score
    k = int(np.argmax(np.abs(axes[:, 1])))
    up = axes[k] * np.sign(axes[k, 1] or 1.0)
    if abs(up @ best) > 0.95:
        up = axes[0]
    return best, up


def picture_bounds(V, *, view=(25.0, -60.0), up=None, size=(300, 300), margin: float = 0.03) -> tuple:
    """The default picture window of :func:`render_mesh` for ``V``, to reuse for other meshes.

    Rendering several meshes (e.g. clean, noisy, denoised) with the bounds of
    one keeps them at one scale and position.

    Returns
    -------
    (xmin, xmax, ymin, ymax) : tuple of float
    """
    V = np.asarray(V, dtype=np.float64)
    r, u, _ = camera_basis(view, up)
    P = np.stack([V @ r, V @ u], axis=1)
    w, h = int(size[0]), int(size[1])
    lo, hi = P.min(axis=0), P.max(axis=0)
    ext = np.maximum(hi - lo, 1e-12)
    lo, hi = lo - margin * ext, hi + margin * ext
    cx, cy = (lo + hi) / 2
    sx, sy = hi - lo
    scale = max(sx / w, sy / h)
    return (cx - scale * w / 2, cx + scale * w / 2, cy - scale * h / 2, cy + scale * h / 2)


def _window_sums(x, y, w, *, lo, hi, grid: int, k: int) -> np.ndarray:
    """Sums of weights ``w`` at points ``(x, y)`` over every k x k block of a grid x grid histogram."""
    H, _, _ = np.histogram2d(x, y, bins=grid, range=[[lo[0], hi[0]], [lo[1], hi[1]]], weights=w)
    S = np.zeros((grid + 1, grid + 1))
    S[1:, 1:] = H.cumsum(0).cumsum(1)
    return S[k:, k:] - S[:-k, k:] - S[k:, :-k] + S[:-k, :-k]  # (grid - k + 1, grid - k + 1)


def zoom_windows(V, F, *, view=(25.0, -60.0), up=None, bounds=None, size=(300, 300), fraction: float = 0.3,
                 sharp_angle: float = 50.0) -> dict:
    """Two close-up windows of the picture of ``(V, F)``: a detailed region and a sharp edge.

    Scores the faces that face the camera and are in front in their part of
    the picture (a coarse depth buffer): *detail* is the area-weighted bending
    between adjacent faces below ``sharp_angle`` (fine relief such as hair or
    folds), *sharp edge* the projected length of edges whose dihedral angle is
    at least ``sharp_angle`` (the steepest 2% of the edges when none is). Each
    window is the square of side ``fraction`` of the picture's smaller side
    with the largest score; the sharp-edge window avoids the detail window
    where another good place exists. Use the clean mesh, so that every
    method's crop shows the same place.

    Parameters
    ----------
    V : array_like, shape (n, 3)
    F : array_like, shape (m, 3)
    view, up, size
        As for :func:`render_mesh`.
    bounds : (xmin, xmax, ymin, ymax), optional
        The full picture's window (default :func:`picture_bounds`).
    fraction : float
        Side of a window as a fraction of the picture's smaller side, in (0, 1].
    sharp_angle : float
        Dihedral angle (degrees) from which an edge counts as sharp.

    Returns
    -------
    dict
        ``{"detail": bounds, "sharp edge": bounds}``, each ``(xmin, xmax, ymin, ymax)``
        in the camera's right/up coordinates, for ``render_mesh(..., bounds=...)``
        with a square ``size``.

    Raises
    ------
    MeshValidationError
        On invalid arrays or a ``fraction`` outside (0, 1].
    """
    from .geometry import MeshContext

    V, F = check_mesh(V, F)
    if not 0 < float(fraction) <= 1:
        raise MeshValidationError(f"fraction must be in (0, 1], got {fraction}")
    r, u, d = camera_basis(view, up)
    if bounds is None:
        bounds = picture_bounds(V, view=(r, u, d), size=size)
    xmin, xmax, ymin, ymax = map(float, bounds)
    side = float(fraction) * min(xmax - xmin, ymax - ymin)
    raw = raw_face_normals(V, F)
    area = 0.5 * np.linalg.norm(raw, axis=1)
    N = np.divide(raw, 2 * area[:, None], out=np.zeros_like(raw), where=area[:, None] > 0)
    C = V[F].mean(axis=1)
    x, y, depth = C @ r, C @ u, C @ d
    # Visible: facing the camera and near the front of its cell of a coarse depth buffer.
    grid = 48
    cell = np.clip(((x - xmin) / (xmax - xmin) * grid).astype(int), 0, grid - 1) * grid + np.clip(
        ((y - ymin) / (ymax - ymin) * grid).astype(int), 0, grid - 1)
    front = np.full(grid * grid, -np.inf)
    np.maximum.at(front, cell, depth)
    extent = float(np.ptp(V @ d)) or 1.0
    visible = (N @ d > 0.1) & (depth >= front[cell] - 0.04 * extent)
    pairs = MeshContext(F, V.shape[0]).edge_adjacent_pairs
    cosang = np.clip(np.einsum("ij,ij->i", N[pairs[:, 0]], N[pairs[:, 1]]), -1.0, 1.0)
    angle = np.degrees(np.arccos(cosang))
    vis_pair = visible[pairs[:, 0]] & visible[pairs[:, 1]]
    px, py = 0.5 * (x[pairs[:, 0]] + x[pairs[:, 1]]), 0.5 * (y[pairs[:, 0]] + y[pairs[:, 1]])
    # An edge's projected length ~ the distance between its faces' centroids, in the picture.
    plen = np.hypot(x[pairs[:, 0]] - x[pairs[:, 1]], y[pairs[:, 0]] - y[pairs[:, 1]])
    sharp_cut = sharp_angle if (angle[vis_pair] >= sharp_angle).any() else (
        float(np.percentile(angle[vis_pair], 98)) if vis_pair.any() else np.inf)
    pa = 0.5 * (area[pairs[:, 0]] + area[pairs[:, 1]])
    # A little weight for any visible surface: where nothing bends (a cube) the window still shows the mesh.
    w_detail = np.where(vis_pair, pa * (np.where(angle < sharp_cut, angle, 0.0) + 0.05), 0.0)
    w_sharp = np.where(vis_pair & (angle >= sharp_cut), plen, 0.0)
    # Windows are k x k blocks of a fine grid over the square that holds the picture.
    g = 60
    k = max(1, int(round(g * side / max(xmax - xmin, ymax - ymin))))
    lo, hi = (xmin, ymin), (xmin + max(xmax - xmin, ymax - ymin), ymin + max(xmax - xmin, ymax - ymin))
    h = (hi[0] - lo[0]) / g
    nx, ny = int(round((xmax - xmin) / h)), int(round((ymax - ymin) / h))  # blocks inside the picture
    out, taken = {}, None
    for name, w in (("detail", w_detail), ("sharp edge", w_sharp)):
        Wsum = _window_sums(px, py, w, lo=lo, hi=hi, grid=g, k=k)[: max(1, nx - k + 1), : max(1, ny - k + 1)]
        if taken is not None:  # prefer another place than the detail window
            i0, j0 = taken
            penal = Wsum.copy()
            penal[max(0, i0 - k + 1): i0 + k, max(0, j0 - k + 1): j0 + k] *= 0.25
            Wsum = penal
        i, j = np.unravel_index(int(np.argmax(Wsum)), Wsum.shape)
        taken = (i, j) if taken is None else taken
        x0, y0 = lo[0] + i * h, lo[1] + j * h
        out[name] = (x0, x0 + k * h, y0, y0 + k * h)
    log.debug("zoom windows %s", out)
    return out


#: The one error colour scale of the package (pictures, the demo's and the filters' meshes):
#: matplotlib's "inferno", dark = small, bright yellow = ``ERROR_VMAX`` degrees or more.
ERROR_CMAP = "inferno"
ERROR_VMAX = 30.0

# "inferno" at 33 evenly spaced points (from matplotlib), for error_colors without matplotlib
# (the demo needs only the core install); linear interpolation is within 5/255 of matplotlib.
_INFERNO = np.array([
    (0.0015, 0.0005, 0.0139),
    (0.0140, 0.0112, 0.0719),
    (0.0423, 0.0281, 0.1411),
    (0.0820, 0.0433, 0.2153),
    (0.1293, 0.0473, 0.2908),
    (0.1834, 0.0403, 0.3550),
    (0.2383, 0.0366, 0.3964),
    (0.2908, 0.0456, 0.4186),
    (0.3415, 0.0623, 0.4294),
    (0.3915, 0.0809, 0.4331),
    (0.4412, 0.0993, 0.4316),
    (0.4910, 0.1172, 0.4256),
    (0.5409, 0.1347, 0.4151),
    (0.5907, 0.1526, 0.4003),
    (0.6401, 0.1714, 0.3811),
    (0.6887, 0.1922, 0.3576),
    (0.7357, 0.2159, 0.3302),
    (0.7805, 0.2433, 0.2995),
    (0.8224, 0.2752, 0.2661),
    (0.8605, 0.3119, 0.2306),
    (0.8943, 0.3534, 0.1936),
    (0.9232, 0.3994, 0.1552),
    (0.9470, 0.4492, 0.1153),
    (0.9654, 0.5022, 0.0739),
    (0.9784, 0.5579, 0.0349),
    (0.9860, 0.6158, 0.0256),
    (0.9879, 0.6753, 0.0653),
    (0.9841, 0.7361, 0.1295),
    (0.9746, 0.7977, 0.2063),
    (0.9606, 0.8591, 0.2980),
    (0.9476, 0.9174, 0.4107),
    (0.9545, 0.9659, 0.5404),
    (0.9884, 0.9984, 0.6449),
])


def error_colors(errors, *, vmax: float = ERROR_VMAX, cmap: str = ERROR_CMAP) -> np.ndarray:
    """Per-face RGB colours of angular errors (degrees), clipped at ``vmax``.

    Parameters
    ----------
    errors : array_like, shape (m,)
    vmax : float
        Error at the top of the scale.
    cmap : str
        A matplotlib colormap; the default, ``"inferno"``, also works without matplotlib.

    Returns
    -------
    numpy.ndarray, shape (m, 3), float64 in [0, 1]

    Raises
    ------
    ImportError
        For another ``cmap`` when matplotlib is not installed.
    """
    e = np.clip(np.asarray(errors, dtype=np.float64) / float(vmax), 0.0, 1.0)
    try:
        from matplotlib import colormaps
    except ImportError:
        if cmap != "inferno":
            raise
        x = np.linspace(0.0, 1.0, len(_INFERNO))
        return np.stack([np.interp(e, x, _INFERNO[:, k]) for k in range(3)], axis=1)
    return colormaps[cmap](e)[:, :3]


def render_mesh(
    V,
    F,
    *,
    face_colors=None,
    view=(25.0, -60.0),
    up=None,
    size: tuple[int, int] = (300, 300),
    light=None,
    ambient: float = 0.18,
    shade: bool = True,
    background=(1.0, 1.0, 1.0),
    bounds=None,
    margin: float = 0.03,
) -> np.ndarray:
    """Render a triangle mesh with flat (per-face Lambert) shading to an RGB image.

    Parameters
    ----------
    V : array_like, shape (n, 3)
    F : array_like, shape (m, 3)
    face_colors : array_like, shape (m, 3) or (3,), optional
        RGB in [0, 1] per face (e.g. :func:`error_colors`) or one colour; default
        :data:`BASE_COLOR`. Colours are multiplied by the shade when ``shade``.
    view : (elev, azim) in degrees, or array_like shape (3,)
        Camera direction: elevation/azimuth as in matplotlib, or a vector from
        the object towards the (orthographic) camera.
    up : array_like, shape (3,), optional
        World vector that points up in the picture (default +z for an
        (elev, azim) view, else +y; another axis when that is along the view).
    size : (width, height)
        Image size in pixels.
    light : array_like, shape (3,), optional
        Direction towards the light in world coordinates; default a light above
        and to the left of the camera.
    ambient : float
        Shade of faces that turn away from the light (0..1).
    shade : bool
        Apply the Lambert shade to the colours.
    background : RGB
    bounds : (xmin, xmax, ymin, ymax), optional
        Picture-plane window (in the camera's right/up coordinates); default
        the projected bounding box with ``margin``. Use it to render a close-up
        crop or several meshes at one scale.
    margin : float
        Fraction of the extent added around the default window.

    Returns
    -------
    numpy.ndarray, shape (height, width, 3), uint8

    Raises
    ------
    MeshValidationError
        On invalid arrays, colours or view.
    """
    V, F = check_mesh(V, F)
    w, h = (int(size[0]), int(size[1]))
    if w < 1 or h < 1:
        raise MeshValidationError(f"size must be positive (width, height), got {size}")
    r, u, d = camera_basis(view, up)
    m = F.shape[0]
    if face_colors is None:
        C = np.tile(np.asarray(BASE_COLOR, dtype=np.float64), (m, 1))
    else:
        C = np.asarray(face_colors, dtype=np.float64)
        if C.shape == (3,):
            C = np.tile(C, (m, 1))
        if C.ndim != 2 or C.shape[0] != m or C.shape[1] not in (3, 4):
            raise MeshValidationError(f"face_colors must have shape ({m}, 3), got {C.shape}")
        C = np.clip(C[:, :3], 0.0, 1.0)
    if shade:
        L = _unit(light) if light is not None else _unit(d + 0.55 * u - 0.35 * r)
        N = raw_face_normals(V, F)
        ln = np.linalg.norm(N, axis=1, keepdims=True)
        N = np.divide(N, ln, out=np.zeros_like(N), where=ln > 0)
        lam = np.clip(N @ L, 0.0, 1.0)
        C = C * (ambient + (1.0 - ambient) * lam)[:, None]
    P = np.stack([V @ r, V @ u], axis=1)
    depth = (V @ d)[F].mean(axis=1)
    order = np.argsort(depth, kind="stable")  # far (small depth) first
    tri = P[F[order]]
    if bounds is None:  # the projected bounding box, at the image's aspect ratio
        bounds = picture_bounds(V, view=(r, u, d), size=(w, h), margin=margin)
    xmin, xmax, ymin, ymax = map(float, bounds)

    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.collections import PolyCollection
    from matplotlib.figure import Figure

    dpi = 100
    fig = Figure(figsize=(w / dpi, h / dpi), dpi=dpi, facecolor=background)
    canvas = FigureCanvasAgg(fig)
    ax = fig.add_axes((0, 0, 1, 1))
    ax.set_axis_off()
    ax.set_facecolor(background)
    ax.set_xlim(xmin, xmax)
    ax.set_ylim(ymin, ymax)
    cols = C[order]
    # Edges drawn in the face colour close the hairline cracks between faces.
    pc = PolyCollection(tri, facecolors=cols, edgecolors=cols, linewidths=0.3, antialiaseds=False)
    ax.add_collection(pc)
    canvas.draw()
    img = np.asarray(canvas.buffer_rgba())[:, :, :3].copy()
    if img.shape[:2] != (h, w):  # rounding of figure inches: crop or pad to the exact size
        out = np.empty((h, w, 3), dtype=np.uint8)
        out[:] = (np.asarray(background) * 255).astype(np.uint8)
        hh, ww = min(h, img.shape[0]), min(w, img.shape[1])
        out[:hh, :ww] = img[:hh, :ww]
        img = out
    return img


def save_png(path, image) -> Path:
    """Write an RGB(A) uint8 image as a compressed PNG; returns the path.

    Raises
    ------
    ValueError
        If ``image`` is not ``(h, w, 3|4)``.
    """
    from PIL import Image

    image = np.asarray(image)
    if image.ndim != 3 or image.shape[2] not in (3, 4):
        raise ValueError(f"image must have shape (h, w, 3) or (h, w, 4), got {image.shape}")
    if image.dtype != np.uint8:
        image = (np.clip(image, 0, 1) * 255).round().astype(np.uint8) if image.dtype.kind == "f" else image.astype(np.uint8)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(image).save(path, optimize=True)
    return path
