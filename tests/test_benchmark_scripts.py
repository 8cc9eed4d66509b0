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


def test_training_steps_resume_skip_what_finished_and_redo_what_changed_or_failed(tmp_path):
    """Issue 30 item 5: benchmarks/steps.sh, which makes benchmarks/train_models.sh resumable."""
    import os

    steps = Path(__file__).resolve().parents[1] / "benchmarks" / "steps.sh"
    script = f"""
source {steps}
work() {{ echo run >> runs.txt; cat "$2" > "$1"; echo "$3" >> "$1"; }}
fail() {{ echo run >> runs.txt; echo half > out.npz; return 3; }}
case $1 in
  a) step out.npz work out.npz in.txt one ;;
  b) step out.npz work out.npz in.txt two ;;
  next) step next.npz work next.npz out.npz more ;;
  f) step out.npz fail ;;
  missing) step out.npz true ;;
esac
"""
    (tmp_path / "in.txt").write_text("input 1\n")

    def run(arg, **env):
        r = subprocess.run(["bash", "-c", script, "_", arg], cwd=tmp_path, capture_output=True, text=True,
                           env={**os.environ, **env}, timeout=60)
        runs = tmp_path / "runs.txt"
        return r.returncode, runs.read_text().count("run") if runs.exists() else 0

    assert run("a") == (0, 1) and (tmp_path / "out.npz").read_text() == "input 1\none\n"
    assert run("a") == (0, 1)  # done: skipped
    assert run("next") == (0, 2) and run("next") == (0, 2)  # a step after it, done once
    assert list((tmp_path / "build" / "steps").glob("*.step")) and not list(tmp_path.glob("*.step"))
    assert run("a", STEPS_FRESH="1") == (0, 3)  # redone on request...
    assert run("next") == (0, 3)  # ...to the same bytes: the step after it stays done
    (tmp_path / "in.txt").write_text("input 2\n")
    assert run("a") == (0, 4)  # an input changed: redone...
    assert run("next") == (0, 5)  # ...and so the step that reads its output
    assert run("b") == (0, 6) and (tmp_path / "out.npz").read_text() == "input 2\ntwo\n"  # another command
    rc, n = run("f")
    assert rc == 3 and n == 7 and not list((tmp_path / "build" / "steps").glob("out.npz.step"))  # failed: no stamp...
    assert run("b") == (0, 8)  # ...so the rerun redoes it
    assert run("missing")[0] == 1 and not (tmp_path / "out.npz").exists()  # a step that writes nothing fails
