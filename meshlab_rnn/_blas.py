"""One BLAS thread for the products whose last bits would otherwise follow the thread count."""

from __future__ import annotations

import contextlib
import threading

__all__ = ["single_thread_blas"]

_blas_lock = threading.Lock()
_blas_state = {"depth": 0, "limiter": None, "controller": None, "modules": -1}


def _controller():
    """threadpoolctl's controller of the loaded BLAS libraries, kept while no module was imported since.

    Building one scans every loaded shared library (``realpath`` of each: ~15-25 ms in a
    fresh process with PyMeshLab's plugins loaded); ``threadpool_limits`` builds a new one at
    every call. A BLAS library arrives with an extension module, so the kept one is rebuilt
    when ``sys.modules`` has grown. Called under ``_blas_lock``.
    """
    import sys

    n = len(sys.modules)
    if _blas_state["controller"] is None or n != _blas_state["modules"]:
        from threadpoolctl import ThreadpoolController

        _blas_state["controller"] = ThreadpoolController()
        _blas_state["modules"] = len(sys.modules)  # after threadpoolctl's own import
    return _blas_state["controller"]


@contextlib.contextmanager
def single_thread_blas():
    """Run the block with one BLAS thread, so that its matrix products do not depend on the thread count.

    OpenBLAS and MKL split a product or a dot product differently for another
    thread count, which moves the result in the last bits (about 1e-14 of the
    coordinates on the cascade's output: the RNN's products and the solver's
    inner products). These products are small (10 to 40 columns) or memory
    bound, so one thread costs little. The limit is process-wide
    while a block runs (BLAS has no per-thread setting); nested and concurrent
    blocks share it, and the last one out restores the previous setting.
    """
    with _blas_lock:
        if _blas_state["depth"] == 0:
            _blas_state["limiter"] = _controller().limit(limits=1, user_api="blas")
        _blas_state["depth"] += 1
    try:
        yield
    finally:
        with _blas_lock:
            _blas_state["depth"] -= 1
            if _blas_state["depth"] == 0:
                _blas_state["limiter"].restore_original_limits()
                _blas_state["limiter"] = None
