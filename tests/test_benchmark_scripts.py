"""Every script under benchmarks/ takes --help and does nothing else (issue 19: model_cards.py rewrote docs/models.md)."""

from __future__ import annotations

import hashlib
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCRIPTS = sorted(p.name for p in (ROOT / "benchmarks").iterdir() if p.suffix in (".py", ".sh"))


def _tree(root: Path) -> dict:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file() and "__pycache__" not in p.parts}


@pytest.mark.parametrize("script", SCRIPTS)
def test_help_has_no_side_effects(script, tmp_path):
    # A copy of the folders the scripts write to (they find them next to themselves).
    root = tmp_path / "repo"
    for folder in ("benchmarks", "docs"):
        shutil.copytree(ROOT / folder, root / folder, ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(ROOT / "README.md", root / "README.md")
    before, real_before = _tree(root), _tree(ROOT / "docs")
    cmd = ["bash"] if script.endswith(".sh") else [sys.executable]
    r = subprocess.run([*cmd, str(root / "benchmarks" / script), "--help"], cwd=root, capture_output=True,
                       text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "usage" in r.stdout.lower() or script.endswith(".sh") and "Run from the repository root" in r.stdout
    assert _tree(root) == before  # nothing written, nothing created (build/, docs/...)
    assert _tree(ROOT / "docs") == real_before
    assert sorted(p.name for p in root.iterdir()) == ["README.md", "benchmarks", "docs"]


def test_every_benchmark_script_is_covered():
    # the list is read from the folder: a new script is covered without editing this test
    assert {"model_cards.py", "doc_figures.py", "train_models.sh"} <= set(SCRIPTS)
