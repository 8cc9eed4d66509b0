"""``meshlab-rnn preview``: meshes side by side in one PNG, error row with a legend, zoom row."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("matplotlib")

from conftest import icosphere  # noqa: E402

from meshlab_rnn.cli import main  # noqa: E402
from meshlab_rnn.io import save_mesh  # noqa: E402
from meshlab_rnn.noise import gaussian_noise  # noqa: E402
from meshlab_rnn.preview import preview_image  # noqa: E402


@pytest.fixture
def files(tmp_path):
    V, F = icosphere(3)
    return (save_mesh(tmp_path / "clean.ply", V, F),
            save_mesh(tmp_path / "noisy.ply", gaussian_noise(V, F, level=0.4, seed=0), F))


def _panel(img, row, col, size, n_rows):
    """Centre pixel of a panel (the layout: 0.45 in of titles on top, panels of `size` px)."""
    top = img.shape[0] - n_rows * size - 1  # rows are packed at the bottom, under the titles
    y = top + row * size + size // 2
    x = 5 + col * size + size // 2
    return img[y - 3:y + 4, x - 3:x + 4].reshape(-1, 3).mean(axis=0)


def test_preview_layout_error_row_and_legend(files):
    from meshlab_rnn.meshset_filters import load_arrays
    from meshlab_rnn.render import error_colors

    clean, noisy = files
    Vc, Fc = load_arrays(clean)
    Vn, Fn = load_arrays(noisy)
    size = 200
    img = preview_image([("noisy", Vn, Fn)], reference=("clean", Vc, Fc), error=True, zoom=True, size=size)
    # 2 columns (noisy, reference), 3 rows (mesh, error, zoom), a colour bar
    assert img.shape == (3 * size + 45, 2 * size + 90, 3) and img.dtype == np.uint8
    # the reference's own error panel (always zero, so always black) is a labelled blank (issue 31 item 14)
    top_px = img.shape[0] - 3 * size - 1
    ref_err = img[top_px + size + 5:top_px + 2 * size - 5, 5 + size + 5:5 + 2 * size - 5].reshape(-1, 3)
    assert np.mean(ref_err.min(axis=1) > 240) > 0.9
    assert np.mean(ref_err.max(axis=1) < 100) > 0.002  # its label's dark text
    dark = (error_colors([0.0])[0] * 255)
    assert _panel(img, 1, 0, size, 3).sum() > dark.sum() + 100  # the noisy one: bright
    # the legend: the top of the scale (bright yellow) appears right of the panels
    top = (error_colors([30.0])[0] * 255)
    right = img[:, 2 * size + 10:].reshape(-1, 3).astype(float)
    assert (np.abs(right - top).max(axis=1) < 12).any()
    plain = preview_image([("noisy", Vn, Fn)], size=size)
    assert plain.shape == (size + 45, size + 10, 3)
    with pytest.raises(ValueError, match="reference"):
        preview_image([("noisy", Vn, Fn)], error=True)


def test_preview_command(files, tmp_path, capsys):
    from PIL import Image

    clean, noisy = files
    out = tmp_path / "p.png"
    assert main(["preview", str(noisy), "--reference", str(clean), "--error", "--zoom", "--size", "100",
                 "-o", str(out)]) == 0
    assert f"wrote {out} (290 x 345 pixels, 2 meshes)" in capsys.readouterr().out
    assert Image.open(out).size == (290, 345)
    assert main(["preview", str(noisy), "-o", str(out)]) == 2  # exists
    assert "--overwrite" in capsys.readouterr().err
    assert main(["preview", str(noisy), "--error", "-o", str(tmp_path / "q.png")]) == 2
    assert "--reference" in capsys.readouterr().err
    assert main(["preview", str(noisy), "-o", str(tmp_path / "q.jpg")]) == 2
    assert not (tmp_path / "q.png").exists() and not (tmp_path / "q.jpg").exists()
