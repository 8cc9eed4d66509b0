"""Headless flat-shaded rendering (meshlab_rnn.render)."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import icosphere

pytest.importorskip("matplotlib")

from meshlab_rnn.render import (  # noqa: E402
    auto_view,
    error_colors,
    picture_bounds,
    render_mesh,
    save_png,
    view_direction,
)
from meshlab_rnn.validation import MeshValidationError  # noqa: E402


def two_triangles():
    """Two separate triangles in z=0: the left one faces +z, the right one (reversed winding) faces -z."""
    V = np.array([[0, 0, 0], [1, 0, 0], [0.5, 1, 0], [2, 0, 0], [3, 0, 0], [2.5, 1, 0]], dtype=np.float64)
    F = np.array([[0, 1, 2], [3, 5, 4]], dtype=np.int64)
    return V, F


def test_render_size_dtype_and_png(tmp_path):
    V, F = icosphere(2)
    img = render_mesh(V, F, size=(64, 48))
    assert img.shape == (48, 64, 3) and img.dtype == np.uint8
    # the sphere covers the middle, the corners are background
    assert (img[0, 0] == 255).all()
    assert (img[24, 32] < 250).any()
    path = save_png(tmp_path / "sub" / "sphere.png", img)
    assert path.is_file() and path.stat().st_size > 100
    from PIL import Image

    with Image.open(path) as im:
        assert im.size == (64, 48)
        assert np.array_equal(np.asarray(im.convert("RGB")), img)


def test_shading_facing_light_brighter_than_facing_away():
    V, F = two_triangles()
    img = render_mesh(V, F, view=(0, 0, 1), up=(0, 1, 0), light=(0, 0, 1), size=(120, 40), ambient=0.2)
    # centroids: left triangle at x=0.5, right at x=2.5, y=1/3 -> picture columns ~1/6 and ~5/6 of the width
    h, w = img.shape[:2]
    left = img[int(h * 0.6), int(w * 0.17)].astype(int)
    right = img[int(h * 0.6), int(w * 0.83)].astype(int)
    assert (left != 255).any() and (right != 255).any(), "both triangles are drawn"
    assert left.sum() > right.sum() + 100
    # the face turned away gets the ambient shade of the base colour only
    flat = render_mesh(V, F, view=(0, 0, 1), up=(0, 1, 0), size=(120, 40), shade=False)
    assert flat[int(h * 0.6), int(w * 0.17)].tolist() == flat[int(h * 0.6), int(w * 0.83)].tolist()


def test_sphere_shading_varies_and_face_colors():
    V, F = icosphere(3)
    img = render_mesh(V, F, size=(80, 80), view=(0, 0, 1), up=(0, 1, 0))
    inside = img[20:60, 20:60].reshape(-1, 3).astype(int).sum(axis=1)
    assert inside.max() - inside.min() > 60, "Lambert shading varies over a sphere"
    red = render_mesh(V, F, size=(40, 40), face_colors=(1.0, 0.0, 0.0), shade=False)
    assert red[20, 20].tolist() == [255, 0, 0]
    heat = error_colors(np.linspace(0, 40, F.shape[0]), vmax=30)
    assert heat.shape == (F.shape[0], 3) and heat.min() >= 0 and heat.max() <= 1
    render_mesh(V, F, size=(40, 40), face_colors=heat)


def test_views_and_bounds():
    V, F = icosphere(2)
    assert np.allclose(view_direction(0, 0), [1, 0, 0]) and np.allclose(view_direction(90, 0), [0, 0, 1], atol=1e-12)
    d, up = auto_view(V * [3.0, 1.0, 0.5], F)
    assert np.isclose(np.linalg.norm(d), 1) and np.isclose(np.linalg.norm(up), 1)
    b = picture_bounds(V, view=d, up=up, size=(100, 50))
    assert np.isclose((b[1] - b[0]) / (b[3] - b[2]), 2.0)
    # a window twice as large shows the mesh smaller: more background
    a = render_mesh(V, F, view=d, up=up, size=(100, 50), bounds=b)
    cx, cy, hx, hy = (b[0] + b[1]) / 2, (b[2] + b[3]) / 2, b[1] - b[0], b[3] - b[2]
    big = render_mesh(V, F, view=d, up=up, size=(100, 50), bounds=(cx - hx, cx + hx, cy - hy, cy + hy))
    assert (big == 255).all(axis=2).sum() > (a == 255).all(axis=2).sum()


def test_bad_arguments():
    V, F = icosphere(1)
    with pytest.raises(MeshValidationError, match="face_colors"):
        render_mesh(V, F, face_colors=np.zeros((3, 3)))
    with pytest.raises(MeshValidationError, match="view"):
        render_mesh(V, F, view=(0, 0, 0))
    with pytest.raises(MeshValidationError, match="size"):
        render_mesh(V, F, size=(0, 10))
    with pytest.raises(ValueError, match="shape"):
        save_png("x.png", np.zeros((4, 4)))


def test_one_error_scale_for_meshes_and_pictures(monkeypatch):
    """Issue 17 #11: the demo's meshes ran red = small, blue = large; the pictures dark = small."""
    import builtins

    import pymeshlab

    from meshlab_rnn import meshset_filters as mf
    from meshlab_rnn.io import meshset_from_arrays
    from meshlab_rnn.metrics import angular_errors
    from meshlab_rnn.noise import gaussian_noise
    from meshlab_rnn.render import ERROR_CMAP, ERROR_VMAX, error_colors
    from meshlab_rnn.synth.shapes import icosphere

    assert (ERROR_CMAP, ERROR_VMAX) == ("inferno", 30.0)
    V, F = icosphere(3)
    Vn = gaussian_noise(V, F, level=0.5, seed=0)
    ms = meshset_from_arrays((V, F), (Vn, F))
    ms.set_current_mesh(1)
    mf.compute_scalar_angular_error_per_face(ms, reference_mesh=0, max_angle=30.0)
    got = ms.current_mesh().face_color_matrix()[:, :3]
    e = angular_errors(Vn, F, V, F)
    np.testing.assert_allclose(got, error_colors(e, vmax=30.0), atol=1 / 255 + 1e-9)  # the pictures' colours
    small, large = np.argmin(e), np.argmax(e)
    assert got[small].sum() < 0.5 and got[large].sum() > 2.0  # dark = small, bright = large
    assert isinstance(ms, pymeshlab.MeshSet)

    # the same scale without matplotlib (the demo needs only the core install)
    real_import = builtins.__import__

    def no_matplotlib(name, *args, **kw):
        if name.startswith("matplotlib"):
            raise ImportError(name)
        return real_import(name, *args, **kw)

    expected = error_colors(e, vmax=30.0)
    monkeypatch.setattr(builtins, "__import__", no_matplotlib)
    np.testing.assert_allclose(error_colors(e, vmax=30.0), expected, atol=5 / 255)
