"""Issue 25 defect D and F (load warnings): a truncated OBJ is flagged, and load warnings reach the report."""

from __future__ import annotations

import logging

from conftest import icosphere

from meshlab_rnn.batch import run_batch
from meshlab_rnn.io import load_mesh, save_mesh


def _truncated_obj(path, V, F, keep_faces):
    """An OBJ of V, F cut at a line boundary after ``keep_faces`` faces (as a copy cut short leaves it)."""
    lines = [f"v {x:.17g} {y:.17g} {z:.17g}" for x, y, z in V] + [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in F[:keep_faces]]
    path.write_text("\n".join(lines) + "\n")
    return path


def test_an_obj_truncated_at_a_line_boundary_is_flagged(tmp_path, caplog):
    V, F = icosphere(2)  # 162 vertices, 320 faces
    p = _truncated_obj(tmp_path / "cut.obj", V, F, 100)
    with caplog.at_level(logging.WARNING, logger="meshlab_rnn"):
        V1, F1 = load_mesh(p)
    assert F1.shape == (100, 3) and V1.shape == (162, 3)
    n_unused = 162 - len(set(F[:100].ravel().tolist()))
    assert n_unused > 0
    msgs = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert any(f"{n_unused} of its 162 vertices are in no face" in m and "truncated" in m for m in msgs), msgs


def test_a_whole_obj_gives_no_warning(tmp_path, caplog):
    V, F = icosphere(2)
    p = _truncated_obj(tmp_path / "whole.obj", V, F, len(F))
    with caplog.at_level(logging.WARNING, logger="meshlab_rnn"):
        load_mesh(p)
    assert not [r for r in caplog.records if r.levelno >= logging.WARNING]


def test_load_warnings_go_into_the_batch_report(tmp_path):
    V, F = icosphere(2)
    src = tmp_path / "in"
    src.mkdir()
    _truncated_obj(src / "cut.obj", V, F, 100)
    save_mesh(src / "good.ply", V, F)
    rep = run_batch(src, tmp_path / "out", method="bnf", jobs=0)
    by = {r.input.rsplit("/", 1)[-1]: r for r in rep.files}
    assert by["cut.obj"].status == "ok"  # denoised, but the report says what it saw
    assert "in no face" in (by["cut.obj"].warning or "") and "truncated" in by["cut.obj"].warning
    assert by["good.ply"].warning is None
