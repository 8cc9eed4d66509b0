"""Issue 25 review 10: `meshlab-rnn preview` works in the base install (`pip install .`)."""

from __future__ import annotations

import re
import sys
from pathlib import Path

from conftest import icosphere

from meshlab_rnn.cli import main
from meshlab_rnn.io import save_mesh

ROOT = Path(__file__).resolve().parents[1]


def _base_requirements() -> set[str]:
    text = (ROOT / "pyproject.toml").read_text()
    block = re.search(r"^dependencies = \[(.*?)^\]", text, re.S | re.M).group(1)  # [project]'s, not an extra's
    deps = re.findall(r'"([^"]+)"', block)
    return {re.split(r"[<>=!~\[ ;]", d, maxsplit=1)[0].lower() for d in deps}


def test_preview_needs_only_the_base_dependencies():
    assert "matplotlib" in _base_requirements()  # what preview draws with (meshlab_rnn/preview.py)


def test_preview_without_matplotlib_names_it_not_an_extra(tmp_path, monkeypatch, capsys):
    V, F = icosphere(1)
    src = save_mesh(tmp_path / "a.ply", V, F)
    monkeypatch.setitem(sys.modules, "matplotlib", None)  # a broken install
    assert main(["preview", str(src), "-o", str(tmp_path / "a.png")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "matplotlib" in err and "[eval]" not in err
    assert not (tmp_path / "a.png").exists()
