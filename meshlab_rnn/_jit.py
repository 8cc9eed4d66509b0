"""Compiled kernels for the normal filters' inner loop (numba), with a numpy fallback.

One filter pass over a face neighbourhood (CSR) is, per face ``i``::

    n_i' = norm( sum_j ws_ij exp(coef |s_i - s_j|^2) x_j )

numpy needs ~8 full passes over the neighbourhood entries for it (two gathers,
a subtraction, squares, ``exp``, a scatter into the sparse matrix, the product,
the normalisation); the kernel below reads each entry once and keeps the
partial sums in registers, and splits the faces over threads. It computes the
same float32 expression in the same order as the numpy path, so the two agree
to float32 rounding (``exp`` may differ in the last bit).

numba is optional: without it (or with ``MESHLAB_RNN_JIT=0``, or if the first
compile fails) :func:`kernels` returns ``None`` and the filters use numpy.
Compiled code is cached on disk (numba's ``cache=True``), so only the first
run on a machine pays the compile (a second or two). The cache lives in a
per-user folder (:func:`cache_dir`), never inside the installed package:
numba's own default, the package's ``__pycache__``, leaves files that pip
does not remove, and the folder they keep then shadows a later editable
install of the package. ``NUMBA_CACHE_DIR``, when set, wins.
"""

from __future__ import annotations

import contextlib
import logging
import os
import sys
import tempfile
import threading
import warnings
from pathlib import Path

__all__ = ["kernels", "jit_enabled", "cache_dir"]

log = logging.getLogger(__name__)

_lock = threading.Lock()
_state: dict = {}


def jit_enabled() -> bool:
    """Whether ``MESHLAB_RNN_JIT`` allows the compiled kernels (default yes)."""
    return os.environ.get("MESHLAB_RNN_JIT", "1").strip().lower() not in ("0", "false", "no", "off")


def cache_dir() -> Path:
    """The per-user folder of the compiled kernels' cache.

    ``NUMBA_CACHE_DIR`` when set; else the platform's cache folder:
    ``$XDG_CACHE_HOME/meshlab-rnn/numba`` (default ``~/.cache/...``) on Linux,
    ``~/Library/Caches/meshlab-rnn/numba`` on macOS,
    ``%LOCALAPPDATA%\\meshlab-rnn\\Cache\\numba`` on Windows.

    Returns
    -------
    pathlib.Path
        Not created here (numba creates it on the first compile).
    """
    user = os.environ.get("NUMBA_CACHE_DIR")
    if user:
        return Path(user)
    if sys.platform == "win32":
        base = Path(os.environ.get("LOCALAPPDATA") or Path.home() / "AppData" / "Local")
        return base / "meshlab-rnn" / "Cache" / "numba"
    if sys.platform == "darwin":
        return Path.home() / "Library" / "Caches" / "meshlab-rnn" / "numba"
    base = os.environ.get("XDG_CACHE_HOME")
    return Path(base if base and os.path.isabs(base) else Path.home() / ".cache") / "meshlab-rnn" / "numba"


#: numba's notice that it will not use an old TBB (it then picks OpenMP or workqueue): not ours to show.
_TBB_NOTICE = r".*The TBB threading layer requires TBB version"  # numba may wrap it in ANSI bold codes


@contextlib.contextmanager
def _quiet_tbb_notice():
    """Hide numba's old-TBB notice, and only it: every other warning still reaches the user."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=_TBB_NOTICE)
        yield


def _build():
    with _quiet_tbb_notice():
        import numba

        if not os.environ.get("NUMBA_CACHE_DIR"):
            # numba reads its cache folder when a cached function is defined (the import
            # below), so setting it here works even when numba was imported before us.
            folder = cache_dir()
            try:
                folder.mkdir(parents=True, exist_ok=True)
            except OSError:  # an unwritable home: numba would fall back to the package folder
                folder = Path(tempfile.gettempdir()) / f"meshlab-rnn-{getattr(os, 'getuid', lambda: 'user')()}" / "numba"
            numba.config.CACHE_DIR = str(folder)

        from . import _filter_kernels
    return numba, _filter_kernels


class _Kernels:
    """The compiled kernels (see :mod:`meshlab_rnn._filter_kernels`); each call names its thread count."""

    def __init__(self, numba, module):
        self._numba = numba
        self._k = module
        self._guard = contextlib.nullcontext()

    def _after_first_call(self) -> None:
        # numba's "workqueue" layer (chosen when neither TBB nor OpenMP loads) aborts on
        # concurrent parallel calls from several Python threads (a Dask worker's): serialise then.
        if self._numba.threading_layer() == "workqueue":
            self._guard = threading.Lock()

    def _threads(self, n: int) -> None:
        self._numba.set_num_threads(max(1, min(int(n), self._numba.config.NUMBA_NUM_THREADS)))

    def range_pass(self, indptr, indices, ws, X, S, coef, out, *, threads: int):
        with self._guard:
            self._threads(threads)
            self._k.range_pass(indptr, indices, ws, X, S, coef, out)
        return out

    def spatial_pass(self, indptr, indices, ws, X, out, *, threads: int):
        with self._guard:
            self._threads(threads)
            self._k.spatial_pass(indptr, indices, ws, X, out)
        return out

    def multi_pass(self, indptr, indices, ws, X, S, coefs, modes, out, *, threads: int):
        with self._guard:
            self._threads(threads)
            self._k.multi_pass(indptr, indices, ws, X, S, coefs, modes, out)
        return out

    def range_mean(self, indptr, indices, ws, X, S, coef, out, *, threads: int):
        with self._guard:
            self._threads(threads)
            self._k.range_mean(indptr, indices, ws, X, S, coef, out)
        return out

    def centroid_dist2(self, indptr, indices, C, scale2, out, *, threads: int):
        with self._guard:
            self._threads(threads)
            self._k.centroid_dist2(indptr, indices, C, float(scale2), out)
        return out


def _smoke(k: _Kernels) -> None:
    # Compile (or load from the cache) now, on a 2-face problem, so that a failure falls back cleanly.
    import numpy as np

    indptr = np.array([0, 2, 4], np.int32)  # the filters pass scipy's int32 CSR index arrays
    indices = np.array([0, 1, 0, 1], np.int32)
    ws = np.ones(4, np.float32)
    X = np.array([[0, 0, 1], [0, 1, 0]], np.float32)
    out = np.empty_like(X)
    k.range_pass(indptr, indices, ws, X, X, np.float32(-1.0), out, threads=1)
    k.spatial_pass(indptr, indices, ws, X, out, threads=1)
    X2 = np.ascontiguousarray(np.stack([X, X], axis=1))
    out2 = np.empty_like(X2)
    k.multi_pass(indptr, indices, ws, X2, X2, np.array([-1.0, 0.0], np.float32), np.array([1, 0], np.int8), out2,
                 threads=1)
    k.range_mean(indptr, indices, ws, X, X, np.float32(-1.0), out, threads=1)
    d2 = np.empty(4, np.float32)
    k.centroid_dist2(indptr, indices, X.astype(np.float64), 1.0, d2, threads=1)
    if not (np.all(np.isfinite(out)) and np.all(np.isfinite(out2)) and np.all(np.isfinite(d2))):
        raise RuntimeError("compiled filter pass gave non-finite values")


def kernels() -> _Kernels | None:
    """The compiled kernels, or ``None`` when numba is missing, disabled or failed to compile."""
    if not jit_enabled():
        return None
    with _lock:
        if "kernels" not in _state:
            try:
                k = _Kernels(*_build())
                with _quiet_tbb_notice():  # the threading layer starts on the first parallel call
                    _smoke(k)
                k._after_first_call()
            except ImportError:
                k = None
            except Exception as exc:  # any compile or threading-layer failure: the numpy path still works
                log.warning("compiled filters unavailable (%s: %s); using numpy", type(exc).__name__, exc)
                k = None
            _state["kernels"] = k
        return _state["kernels"]
