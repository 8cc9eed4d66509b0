"""The per-file job of a batch: one mesh file in, one result record out.

:func:`process_file` denoises one file into another (atomically written);
:func:`run_job` is the task form that every executor runs, the local process
pool of :mod:`meshlab_rnn.batch` and the Dask workers of
:mod:`meshlab_rnn.cluster` alike: it takes a planned task (a dict of paths and
options) and never raises for a bad file, returning a record with its error
instead. A file is therefore denoised the same way, byte for byte, whichever
executor runs it. This module imports neither executor.
"""

from __future__ import annotations

import contextlib
import logging
import threading
import time
from pathlib import Path

import numpy as np

from ._choices import METHODS

__all__ = ["METHODS", "FILTER_PARAMS", "INTERRUPT_GRACE", "check_method_options", "process_file", "run_job"]

log = logging.getLogger(__name__)


def _one_line(exc: BaseException) -> str:
    msg = " ".join(str(exc).split()) or type(exc).__name__
    return msg


FILTER_PARAMS = ("sigma_s", "sigma_r", "normal_iterations")
"""The ``filter_params`` keys of the ``bnf`` / ``gnf`` methods."""

INTERRUPT_GRACE = 30.0
"""Seconds a batch interrupted by Ctrl-C waits for the files already in progress on its workers.

Both executors wait this long: the local process pool (:mod:`meshlab_rnn.batch`) and the Dask
workers (:mod:`meshlab_rnn.cluster`); each reads it under its own name.
"""


def check_method_options(method: str, *, model=None, vertex_update=None, fidelity=None, specialist=None,
                         filter_params=None) -> None:
    """Refuse an option that ``method`` would silently ignore (the CLI refuses the same).

    Parameters
    ----------
    method : {"rnn", "bnf", "gnf"}
    model, vertex_update, fidelity, specialist
        The learned model's options: refused unless ``method`` is ``"rnn"``.
    filter_params : dict, optional
        The classical filters' options (:data:`FILTER_PARAMS`): refused with ``"rnn"``.

    Raises
    ------
    ValueError
        If ``method`` is unknown or an option does not apply to it.
    """
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    if method != "rnn":
        given = dict(model=model, vertex_update=vertex_update, fidelity=fidelity, specialist=specialist)
        for name, value in given.items():
            if value is not None:
                raise ValueError(f"{name} applies to method 'rnn' only, not {method!r}")
    if filter_params:
        if method == "rnn":
            raise ValueError("filter_params (sigma_s, sigma_r, normal_iterations) set the bnf/gnf filters; "
                             "pass method='bnf' or method='gnf'")
        unknown = sorted(set(filter_params) - set(FILTER_PARAMS))
        if unknown:
            raise ValueError(f"filter_params takes {', '.join(FILTER_PARAMS)}; got {', '.join(map(repr, unknown))}")


class _WarningCollector(logging.Handler):
    """Collects the package's warnings logged by this thread (one file's job), for its report row."""

    def __init__(self):
        super().__init__(level=logging.WARNING)
        self.thread = threading.get_ident()
        self.messages: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        if record.thread == self.thread:
            self.messages.append(" ".join(record.getMessage().split()))


@contextlib.contextmanager
def _collect_warnings():
    handler = _WarningCollector()
    logger = logging.getLogger("meshlab_rnn")
    logger.addHandler(handler)
    try:
        yield handler.messages
    finally:
        logger.removeHandler(handler)


def process_file(
    input_path,
    output_path,
    *,
    method: str = "rnn",
    model=None,
    vertex_iterations: int | None = None,
    reference_path=None,
    overwrite: bool = False,
    vertex_update: str | None = None,
    fidelity: float | None = None,
    float64: bool = False,
    filter_params: dict | None = None,
    weld: bool = False,
    specialist: str | None = None,
) -> dict:
    """Denoise one mesh file into another (the work of one batch item).

    Parameters
    ----------
    input_path, output_path : str or os.PathLike
        Any formats PyMeshLab reads / writes; the output's extension picks its format.
        The output is written atomically.
    method : {"rnn", "bnf", "gnf"}
        The learned cascade, or the bilateral / guided normal filtering baselines.
    model : None, str, os.PathLike or model
        For ``rnn``: the model (see :func:`meshlab_rnn.meshset_filters.resolve_model`).
    vertex_iterations : int, optional
        Vertex-update iterations (None: the method's default).
    reference_path : str or os.PathLike, optional
        A clean mesh: the result records the MAE of input and output against it.
    overwrite : bool
        Replace an existing output.
    vertex_update : {"eq13", "solve"}, optional
        For ``rnn``: the final vertex update (None: the model's own).
    fidelity : float, optional
        For ``rnn`` with the ``"solve"`` update: its fidelity weight (None: the model's).
    float64 : bool
        Write a PLY output's coordinates as double; by default they keep the
        input's precision (:func:`meshlab_rnn.io.coordinate_precision`).
    filter_params : dict, optional
        For ``bnf``/``gnf``: ``sigma_s``, ``sigma_r``, ``normal_iterations``
        (see :func:`meshlab_rnn.meshset_filters.apply_coord_bilateral_normal_denoising`).
    weld : bool
        Merge vertices that share a position first (:func:`meshlab_rnn.seams.check_seams`;
        this changes the vertex count). Without it such unwelded seams are logged.
    specialist : {"organic", "cad"}, optional
        For ``rnn`` with a model of specialists: use this one for the whole mesh instead of
        the model's per-face mixture.

    Returns
    -------
    dict
        ``vertices``, ``faces``, ``seconds``, with a reference ``mae``, ``mae_input``,
        after a vertex solve ``solve_converged``, ``solve_fallback`` (None, "input" or "smooth") and,
        when the model self-checks, ``solve_self_check`` (the misfit ratio; absent where it is infinite, no face
        counted), ``solve_detail_blend`` where the low-poly
        detail check kept only that share of the change, and ``warning``: the warnings of the load (a
        truncated file, dropped faces or properties, unwelded seams) and of a solve that did not
        converge or fell back, joined by ``"; "``,
        and with a model of specialists ``route`` (mode, expert, share per specialist).

    Raises
    ------
    ValueError
        Bad method, an option the method ignores (:func:`check_method_options`), bad mesh,
        model error, or output == input.
    OSError
        Unreadable input, unwritable output (``meshlab_rnn.io.MeshIOError``).
    """
    from . import meshset_filters as mf
    from .io import MeshIOError, coordinate_precision, save_meshset_current

    t0 = time.perf_counter()
    check_method_options(method, model=model, vertex_update=vertex_update, fidelity=fidelity, specialist=specialist,
                         filter_params=filter_params)
    src, dst = Path(input_path), Path(output_path)
    if not src.is_file():
        raise MeshIOError(f"no such mesh file: {src}")
    if dst.exists() and dst.resolve() == src.resolve():
        raise ValueError(f"output {dst} is the input file; refusing to overwrite an input")
    if dst.exists() and not overwrite:
        raise MeshIOError(f"{dst} exists; pass --overwrite (overwrite=True in Python) to replace it, or --resume to skip it")
    from .seams import check_seams

    with _collect_warnings() as load_warnings:  # they go into the result (the batch report), not only the log
        ms = mf.load_meshset(src, bytes_per_face=mf.DENOISE_BYTES_PER_FACE)
        check_seams(ms, src, weld=weld)
    mesh = ms.current_mesh()
    V0 = np.array(mesh.vertex_matrix(), dtype=np.float64)
    F = np.array(mesh.face_matrix(), dtype=np.int64)
    out: dict = {}
    if method == "rnn":
        res = mf.apply_coord_rnn_denoising(ms, model, vertex_iterations=vertex_iterations, vertex_update=vertex_update,
                                           fidelity=fidelity, specialist=specialist)
        out.update(_rnn_record(res))
    else:
        fn = mf.apply_coord_bilateral_normal_denoising if method == "bnf" else mf.apply_coord_guided_normal_denoising
        kw = {} if vertex_iterations is None else {"vertex_iterations": vertex_iterations}
        fn(ms, **kw, **(filter_params or {}))
    V1 = np.array(ms.current_mesh().vertex_matrix(), dtype=np.float64)
    out.update(vertices=int(V1.shape[0]), faces=int(F.shape[0]))
    with mf.keep_cwd():
        save_meshset_current(ms, dst.resolve(), overwrite=overwrite,
                             precision="float64" if float64 else coordinate_precision(src))
    if reference_path is not None:
        _score_against_reference(out, reference_path, src, V0, V1, F)
    if load_warnings:
        out["warning"] = "; ".join([*load_warnings, *([out["warning"]] if out.get("warning") else [])])
    out["seconds"] = time.perf_counter() - t0
    return out


def _rnn_record(res: dict) -> dict:
    """The result record's entries from an ``rnn`` run: its route, and its vertex solve's report and warning.

    Parameters
    ----------
    res : dict
        What :func:`meshlab_rnn.meshset_filters.apply_coord_rnn_denoising` returns.

    Returns
    -------
    dict
        ``route``, ``solve_converged``, ``solve_fallback``, ``solve_self_check``, ``solve_detail_blend``
        and ``warning``, each where it applies (see :func:`process_file`).
    """
    out: dict = {}
    if res.get("route") is not None:
        out["route"] = res["route"]
    solve = res["vertex_solve"]
    if solve is not None:
        out["solve_converged"] = bool(solve["converged"])
        out["solve_fallback"] = solve["fallback"]
        if solve.get("self_check") is not None and np.isfinite(solve["self_check"]):
            # inf (no face counted: the check failed) is left out, so that the report stays strict JSON;
            # the warning below names it
            out["solve_self_check"] = round(float(solve["self_check"]), 4)
        if solve["fallback"] == "smooth":
            out["warning"] = (f"the vertex solve's self-check predicted harm (misfit ratio {solve['self_check']:.2f} "
                              f"> {solve['self_check_threshold']:.2f}): the output is the input after gentle "
                              f"cotangent smoothing (its misfit ratio {solve['smooth_check']:.2f})")
        elif solve["fallback"] and solve.get("fallback_reason") == "self-check":
            out["warning"] = (f"the vertex solve's self-check predicted harm (misfit ratio {solve['self_check']:.2f} "
                              f"> {solve['self_check_threshold']:.2f}): the output keeps the input's positions")
        elif solve["fallback"]:
            out["warning"] = "the vertex solve gave non-finite positions: the output is the input, unchanged"
        elif not solve["converged"]:
            out["warning"] = (f"the vertex solve did not converge in {solve['max_iterations']} iterations "
                              f"(relative residual {solve['relative_residual']:.2g})")
        if solve.get("detail_blend") is not None:
            out["solve_detail_blend"] = round(float(solve["detail_blend"]), 4)
            detail = (f"detail taken for noise on a low-poly mesh (what the update removed is shared by "
                      f"neighbouring vertices, edge correlation {solve['residual_rho']:.2f}): the output "
                      f"keeps {100 * solve['detail_blend']:.0f}% of the change")
            out["warning"] = "; ".join(w for w in (out.get("warning"), detail) if w)
    return out


def _score_against_reference(out: dict, reference_path, src: Path, V0: np.ndarray, V1: np.ndarray,
                             F: np.ndarray) -> None:
    """Add ``mae`` and ``mae_input`` to the record ``out``, or, for another connectivity, a warning.

    Parameters
    ----------
    out : dict
        The file's result record (updated in place).
    reference_path : str or os.PathLike
        The clean mesh.
    src : pathlib.Path
        The input file (named in the warning).
    V0, V1 : numpy.ndarray, shape (n, 3)
        The input's and the output's vertices.
    F : numpy.ndarray, shape (m, 3)
        Their faces.
    """
    from . import meshset_filters as mf
    from .metrics import mean_angular_error, shared_faces

    Vr, Fr = mf.load_arrays(reference_path)
    # the reference's own triangles where it triangulates the same polygons otherwise (a quad mesh)
    Fs = shared_faces(F, Fr, Vr.shape[0]) if Vr.shape == V1.shape else None
    if Fs is not None:
        out["mae"] = mean_angular_error(V1, Fs, Vr, Fs)
        out["mae_input"] = mean_angular_error(V0, Fs, Vr, Fs)
    else:
        msg = f"reference {reference_path} has another connectivity than {src}: no MAE"
        log.warning("%s", msg)
        out["warning"] = "; ".join(w for w in (out.get("warning"), msg) if w)


def run_job(task: dict) -> dict:
    """The job of one planned batch task: :func:`process_file`, with a bad file recorded instead of raised.

    Every executor runs this: the local process pool of :mod:`meshlab_rnn.batch` (and
    ``jobs=0``, in the batch's own process) and the Dask workers of :mod:`meshlab_rnn.cluster`.

    Parameters
    ----------
    task : dict
        ``input`` and ``output`` (paths), ``method``, ``model`` and ``vertex_iterations``, and
        optionally ``reference`` (:func:`process_file`'s ``reference_path``), ``overwrite``,
        ``vertex_update``, ``fidelity``, ``float64``, ``filter_params``, ``weld`` and
        ``specialist``: the arguments of :func:`process_file`.

    Returns
    -------
    dict
        ``input``, ``output`` and ``status``: ``"ok"`` with :func:`process_file`'s result, or
        ``"failed"`` with ``error`` (``"ExceptionType: message"`` on one line) and ``seconds``.

    Raises
    ------
    KeyboardInterrupt
        Passed on: an interrupt stops the batch, not only this file.
    KeyError
        If ``task`` has no ``input`` or ``output`` (any other error is the file's, recorded).
    """
    t0 = time.perf_counter()
    rec = {"input": task["input"], "output": task["output"]}
    try:
        res = process_file(
            task["input"],
            task["output"],
            method=task["method"],
            model=task["model"],
            vertex_iterations=task["vertex_iterations"],
            reference_path=task.get("reference"),
            overwrite=task.get("overwrite", False),
            vertex_update=task.get("vertex_update"),
            fidelity=task.get("fidelity"),
            float64=task.get("float64", False),
            filter_params=task.get("filter_params"),
            weld=task.get("weld", False),
            specialist=task.get("specialist"),
        )
        rec.update(res, status="ok")
    except KeyboardInterrupt:
        raise
    except Exception as exc:  # one bad file must not stop the batch
        log.debug("failed on %s", task["input"], exc_info=True)
        rec.update(status="failed", error=f"{type(exc).__name__}: {_one_line(exc)}", seconds=time.perf_counter() - t0)
    return rec
