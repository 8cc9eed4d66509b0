"""An installed package stays as pip wrote it: the compiled kernels' cache lives in a per-user folder.

numba's default cache folder is the package's own ``__pycache__``: after a
non-editable install, its files outlive ``pip uninstall`` and the folder they
keep shadows a later editable install (``cannot import name '__version__'``).
"""

from __future__ import annotations

import compileall
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from meshlab_rnn import _jit

ROOT = Path(__file__).resolve().parents[1]


def _installed_copy(tmp_path: Path) -> Path:
    """The package as a non-editable install lays it out: sources plus the .pyc pip compiles."""
    site = tmp_path / "site"
    shutil.copytree(ROOT / "meshlab_rnn", site / "meshlab_rnn", ignore=shutil.ignore_patterns("__pycache__"))
    assert compileall.compile_dir(site / "meshlab_rnn", quiet=2)
    return site


def _snapshot(folder: Path) -> dict:
    return {str(p.relative_to(folder)): (p.stat().st_size, p.stat().st_mtime_ns)
            for p in sorted(folder.rglob("*"))}


def _env(tmp_path: Path, site: Path, **extra) -> dict:
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    env.update(PYTHONPATH=str(site), XDG_CACHE_HOME=str(tmp_path / "xdg"), HOME=str(tmp_path / "home"),
               MESHLAB_RNN_JIT="1", OMP_NUM_THREADS="1", **extra)
    return env


def _kernel_caches(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.rglob("*.nbi")) if folder.is_dir() else []


@pytest.fixture(scope="module")
def mesh_30k(tmp_path_factory):
    from meshlab_rnn.io import save_mesh
    from meshlab_rnn.noise import gaussian_noise
    from meshlab_rnn.synth.shapes import box

    V, F = box((1.0, 1.0, 1.0), target_faces=30000)
    assert F.shape[0] >= 22000  # large enough for the compiled filters
    return save_mesh(tmp_path_factory.mktemp("m") / "scan.ply", gaussian_noise(V, F, level=0.3, seed=0), F)


def test_apply_on_30k_faces_leaves_the_installed_package_unchanged(tmp_path, mesh_30k):
    pytest.importorskip("numba")
    site = _installed_copy(tmp_path)
    before = _snapshot(site)
    code = ("import sys, meshlab_rnn; from meshlab_rnn.cli import main; "
            "assert meshlab_rnn.__file__.startswith(sys.argv[1]), meshlab_rnn.__file__; "
            "sys.exit(main(sys.argv[2:]))")
    r = subprocess.run([sys.executable, "-c", code, str(site), "apply", str(mesh_30k), str(tmp_path / "out.ply"), "-q"],
                       env=_env(tmp_path, site), cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "out.ply").is_file()
    assert _snapshot(site) == before  # no file under the installed package was added or changed
    # the kernels were compiled and cached, in the per-user folder
    cached = _kernel_caches(tmp_path / "xdg" / "meshlab-rnn" / "numba")
    assert any(n.startswith("_filter_kernels.range_pass") for n in cached), cached


def test_a_user_set_numba_cache_dir_wins(tmp_path):
    pytest.importorskip("numba")
    site = _installed_copy(tmp_path)
    before = _snapshot(site)
    mine = tmp_path / "mine"
    code = "from meshlab_rnn import _jit; assert _jit.kernels() is not None"
    r = subprocess.run([sys.executable, "-c", code], env=_env(tmp_path, site, NUMBA_CACHE_DIR=str(mine)),
                       cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    assert _snapshot(site) == before
    assert any(n.startswith("_filter_kernels.spatial_pass") for n in _kernel_caches(mine))
    assert _kernel_caches(tmp_path / "xdg") == []


def test_cache_dir_follows_the_platform_convention(tmp_path, monkeypatch):
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    monkeypatch.setattr(sys, "platform", "linux")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "c"))
    assert _jit.cache_dir() == tmp_path / "c" / "meshlab-rnn" / "numba"
    monkeypatch.delenv("XDG_CACHE_HOME")
    monkeypatch.setenv("HOME", str(tmp_path / "h"))
    assert _jit.cache_dir() == tmp_path / "h" / ".cache" / "meshlab-rnn" / "numba"
    monkeypatch.setattr(sys, "platform", "darwin")
    assert _jit.cache_dir() == tmp_path / "h" / "Library" / "Caches" / "meshlab-rnn" / "numba"
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "n"))
    assert _jit.cache_dir() == tmp_path / "n"
