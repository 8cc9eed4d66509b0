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

from .geometry import _raw_face_normals
from .validation import MeshValidationError, check_mesh

__all__ = ["render_mesh", "save_png", "view_direction", "auto_view", "picture_bounds", "error_colors", "BASE_COLOR"]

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


def _camera(view, up) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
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
    raw = _raw_face_normals(V, F)  # length = 2 * area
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
    r, u, _ = _camera(view, up)
    P = np.stack([V @ r, V @ u], axis=1)
    w, h = int(size[0]), int(size[1])
    lo, hi = P.min(axis=0), P.max(axis=0)
    ext = np.maximum(hi - lo, 1e-12)
    lo, hi = lo - margin * ext, hi + margin * ext
    cx, cy = (lo + hi) / 2
    sx, sy = hi - lo
    scale = max(sx / w, sy / h)
    return (cx - scale * w / 2, cx + scale * w / 2, cy - scale * h / 2, cy + scale * h / 2)


def error_colors(errors, *, vmax: float = 30.0, cmap: str = "inferno") -> np.ndarray:
    """Per-face RGB colours of angular errors (degrees), clipped at ``vmax``.

    Returns
    -------
    numpy.ndarray, shape (m, 3), float64 in [0, 1]
    """
    from matplotlib import colormaps

    e = np.clip(np.asarray(errors, dtype=np.float64) / float(vmax), 0.0, 1.0)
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
    r, u, d = _camera(view, up)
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
        N = _raw_face_normals(V, F)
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
