"""Side-by-side pictures of meshes (noisy, denoised, reference), headless, for ``meshlab-rnn preview``.

Built on :mod:`meshlab_rnn.render`: every mesh is drawn from one view and at
one scale (those of the reference, else the first mesh), in columns. With a
reference of the same connectivity, a second row colours each face by its
angular error on the package's error scale (:data:`meshlab_rnn.render.ERROR_CMAP`),
with a colour bar as the legend; a zoom row repeats a detailed region
(:func:`meshlab_rnn.render.zoom_windows`, chosen on the reference), boxed in
the first row. Needs matplotlib (the ``eval`` extra).
"""

from __future__ import annotations

import logging

import numpy as np

from .validation import check_mesh

__all__ = ["preview_image"]

log = logging.getLogger(__name__)


def preview_image(meshes, *, reference=None, error: bool = False, zoom: bool = False, size: int = 320,
                  vmax: float | None = None, view=None) -> np.ndarray:
    """One RGB picture of meshes side by side.

    Parameters
    ----------
    meshes : sequence of (str, V, F)
        Label, vertices ``(n, 3)`` and faces ``(m, 3)`` of each column.
    reference : (str, V, F), optional
        The clean mesh: the view and scale follow it, it is drawn as the last
        column, and it is what ``error`` measures against.
    error : bool
        A row of per-face angular error (degrees) against ``reference``, for the
        meshes with its connectivity, and a colour bar.
    zoom : bool
        A row of close-ups of the reference's (else the first mesh's) most detailed region.
    size : int
        Pixels per panel side.
    vmax : float, optional
        Error at the top of the colour scale (default :data:`meshlab_rnn.render.ERROR_VMAX`).
    view : (elev, azim), optional
        Camera direction (default :func:`meshlab_rnn.render.auto_view` of the reference or first mesh).

    Returns
    -------
    numpy.ndarray, shape (h, w, 3), uint8

    Raises
    ------
    ValueError
        No mesh, ``error`` without a reference, ``size`` < 32, or an invalid mesh.
    ImportError
        Without matplotlib.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from .render import ERROR_VMAX, auto_view, error_colors, picture_bounds, render_mesh, zoom_windows

    cols = [(str(n), *check_mesh(V, F)) for n, V, F in meshes]
    if not cols:
        raise ValueError("preview needs at least one mesh")
    if error and reference is None:
        raise ValueError("an error row needs a reference mesh")
    if int(size) < 32:
        raise ValueError(f"size must be >= 32 pixels, got {size}")
    size = int(size)
    vmax = float(ERROR_VMAX if vmax is None else vmax)
    if reference is not None:
        rname, Vr, Fr = reference[0], *check_mesh(reference[1], reference[2])
        cols.append((f"{rname} (reference)", Vr, Fr))
    else:
        rname, Vr, Fr = cols[0]
    if view is None:
        view_v, up = auto_view(Vr, Fr)
    else:
        view_v, up = view, None
    px = (size, size)
    bounds = picture_bounds(Vr, view=view_v, up=up, size=px)
    win = zoom_windows(Vr, Fr, view=view_v, up=up, bounds=bounds, size=px)["detail"] if zoom else None

    errs = _column_errors(cols, Vr, Fr, reference=reference is not None, error=error)
    rows = ["mesh"] + (["error"] if error else []) + (["zoom"] if zoom else [])
    n = len(cols)
    fig = Figure(figsize=(n * size / 100 + (0.9 if error else 0.1), len(rows) * size / 100 + 0.45), dpi=100,
                 facecolor="white")
    FigureCanvasAgg(fig)
    axes = fig.subplots(len(rows), n, squeeze=False)
    for j, (name, V, F) in enumerate(cols):
        e = errs[j]
        for i, row in enumerate(rows):
            ax = axes[i, j]
            ax.set_xticks([])
            ax.set_yticks([])
            if row == "error" and reference is not None and j == n - 1:
                # the reference against itself is zero everywhere: a black panel said nothing
                ax.text(0.5, 0.5, "reference:\nzero error\nby definition", ha="center", va="center", fontsize=8,
                        transform=ax.transAxes)
                continue
            if row == "error" and e is None:
                ax.text(0.5, 0.5, "other connectivity:\nno error", ha="center", va="center", fontsize=8,
                        transform=ax.transAxes)
                continue
            colors = error_colors(e, vmax=vmax) if (row == "error" or (row == "zoom" and error and e is not None)) \
                else None
            img = render_mesh(V, F, face_colors=colors, view=view_v, up=up, size=px,
                              bounds=win if row == "zoom" else bounds)
            ax.imshow(img)
        title = name if errs[j] is None or j == n - 1 and reference is not None else \
            f"{name}\nMAE {float(errs[j].mean()):.2f} deg"
        axes[0, j].set_title(title, fontsize=8)
        if win is not None:  # where the zoom row looks
            x0, x1, y0, y1 = win
            bx0, bx1, by0, by1 = bounds
            s = size / (bx1 - bx0)
            from matplotlib.patches import Rectangle

            axes[0, j].add_patch(Rectangle(((x0 - bx0) * s, size - (y1 - by0) * s), (x1 - x0) * s, (y1 - y0) * s,
                                           fill=False, lw=0.8, ec="tab:red"))
    width = n * size / 100 + (0.9 if error else 0.1)
    fig.subplots_adjust(left=0.05 / width, right=1 - (0.85 if error else 0.05) / width,
                        top=1 - 0.4 / (len(rows) * size / 100 + 0.45), bottom=0.01, wspace=0.03, hspace=0.05)
    if error:  # the legend: the error scale beside the error row
        _error_legend(fig, axes[rows.index("error"), -1], width, vmax)
    fig.canvas.draw()
    return np.asarray(fig.canvas.buffer_rgba())[:, :, :3].copy()


def _column_errors(cols: list, Vr: np.ndarray, Fr: np.ndarray, *, reference: bool, error: bool) -> list:
    """Per-face angular errors (degrees) of each column against the reference, None where there are none.

    A column with the reference's connectivity (the same polygons, triangulated otherwise
    included: :func:`meshlab_rnn.metrics.shared_faces`) is scored on the reference's triangles
    and replaced in ``cols`` by the mesh on those triangles, on which its error colours are
    drawn. Without a ``reference`` nothing is scored; with ``error`` a column of another
    connectivity is logged.

    Parameters
    ----------
    cols : list of (str, V, F)
        The columns (modified in place).
    Vr : numpy.ndarray, shape (n, 3)
    Fr : numpy.ndarray, shape (m, 3)
        The reference (or, without one, the first mesh).

    Returns
    -------
    list of (numpy.ndarray of shape (k,), or None)
    """
    from .metrics import angular_errors, shared_faces

    errs = []
    for j, (name, V, F) in enumerate(cols):
        # the same polygons triangulated otherwise (a quad mesh read back) are scored on the reference's triangles
        Fs = shared_faces(F, Fr, Vr.shape[0]) if reference and V.shape == Vr.shape else None
        errs.append(angular_errors(V, Fs, Vr, Fs) if Fs is not None else None)
        if Fs is not None:
            cols[j] = (name, V, Fs)  # drawn on the triangles its error colours belong to
        if error and reference and Fs is None:
            log.warning("%s has another connectivity than the reference: no error colours", name)
    return errs


def _error_legend(fig, ax, width: float, vmax: float) -> None:
    """The colour bar of the error scale (0 to ``vmax`` degrees), beside the axes ``ax`` (the error row's last)."""
    import matplotlib as mpl

    from .render import ERROR_CMAP

    pos = ax.get_position()
    cax = fig.add_axes([pos.x1 + 0.1 / width, pos.y0, 0.12 / width, pos.height])
    sm = mpl.cm.ScalarMappable(norm=mpl.colors.Normalize(0, vmax), cmap=ERROR_CMAP)
    cb = fig.colorbar(sm, cax=cax)
    cb.set_label("angular error (deg)", fontsize=7)
    cb.ax.tick_params(labelsize=7)
