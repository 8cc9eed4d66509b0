"""Batch denoising of scan folders.

:func:`process_file` does the work for one file (paths in, a result record
out; it lives in :mod:`meshlab_rnn.jobs` and is re-exported here);
:func:`run_batch` finds the inputs, maps them to outputs under the output
folder (same relative paths), and dispatches the job to an executor: this
module's process pool or, given a Dask client, :mod:`meshlab_rnn.cluster`.
The pool's workers are recycled every few files, because PyMeshLab
leaks memory over long runs. A failing file is recorded and the rest carry
on; a worker process that dies (a segfault in PyMeshLab, the OOM killer)
costs only its own file, which is retried once alone before it is reported.
Outputs are written atomically (temporary file, then rename), so an
existing output is always a finished one and ``resume`` can skip it; the
temporary files a killed batch left behind are removed when the next batch
starts on the same output folder. Inputs are never written.

The library logs and never prints; progress is reported through a callback.
"""

from __future__ import annotations

import concurrent.futures as cf
import logging
import multiprocessing
import os
import sys
import time
from pathlib import Path
from typing import Callable, Iterable

from ._choices import DEFAULT_PATTERNS, MESH_EXTENSIONS, METHODS, REPORT_NAME, SPECIALISTS, WRITE_ONLY_EXTENSIONS
from .batch_report import (BatchReport, FileResult, carry_result, earlier_results, keep_previous_report, read_report,
                           result_key, rows_outside, write_report)
from .io import remove_stale_temporaries
# The per-file job, shared with the Dask executor (meshlab_rnn.cluster); re-exported for the public API.
from .jobs import INTERRUPT_GRACE, check_method_options, process_file, run_job

__all__ = [
    "DEFAULT_PATTERNS",
    "MESH_EXTENSIONS",
    "METHODS",
    "REPORT_NAME",
    "FileResult",
    "BatchReport",
    "check_dirs",
    "find_inputs",
    "process_file",
    "read_report",
    "keep_previous_report",
    "run_batch",
    "write_report",
]

log = logging.getLogger(__name__)


# The report's records and file: batch_report.py (re-exported here).


# --------------------------------------------------------------------------------------
# Planning
# --------------------------------------------------------------------------------------


def find_inputs(in_dir, *, patterns: Iterable[str] | None = None, recursive: bool = False) -> list[Path]:
    """Mesh files of a folder, sorted, as paths relative to ``in_dir``.

    Parameters
    ----------
    in_dir : str or os.PathLike
    patterns : iterable of str, optional
        Glob patterns matched against file names (case-insensitively); default
        :data:`DEFAULT_PATTERNS`.
    recursive : bool
        Also look in sub-folders.

    Returns
    -------
    list of pathlib.Path
        Hidden files (leading ``.``, e.g. unfinished temporary outputs) are skipped.

    Raises
    ------
    NotADirectoryError
        If ``in_dir`` is not a folder.
    """
    import fnmatch

    root = Path(in_dir)
    if not root.is_dir():
        raise NotADirectoryError(f"input folder not found: {root}")
    pats = [p.lower() for p in (patterns or DEFAULT_PATTERNS)]
    it = root.rglob("*") if recursive else root.glob("*")
    out = []
    for p in it:
        rel = p.relative_to(root)
        if any(part.startswith(".") for part in rel.parts) or not p.is_file():
            continue
        name = p.name.lower()
        if any(fnmatch.fnmatchcase(name, pat) or fnmatch.fnmatchcase(str(rel).lower(), pat) for pat in pats):
            out.append(rel)
    return sorted(out)


def _inside(a: Path, b: Path) -> bool:
    try:
        a.relative_to(b)
        return True
    except ValueError:
        return False


def check_dirs(in_dir, out_dir, *, recursive: bool = False) -> None:
    """Refuse an output folder that could clash with the inputs.

    Raises
    ------
    ValueError
        If ``out_dir`` is ``in_dir``, or lies inside it while ``recursive``.
    """
    in_dir, out_dir = Path(in_dir), Path(out_dir)
    ri, ro = in_dir.resolve(), out_dir.resolve()
    if ri == ro:
        raise ValueError(f"the output folder is the input folder ({in_dir}); choose another output folder")
    if recursive and _inside(ro, ri):
        raise ValueError(
            f"the output folder {out_dir} is inside the input folder {in_dir} and --recursive would read outputs "
            "as inputs; choose an output folder outside it"
        )


def _find_reference(reference_dir: Path, rel: Path) -> Path | None:
    cand = reference_dir / rel
    if cand.is_file():
        return cand
    for ext in MESH_EXTENSIONS:
        c = (reference_dir / rel).with_suffix("." + ext)
        if c.is_file():
            return c
    return None


def _check_format(fmt: str | None) -> str | None:
    if fmt is None:
        return None
    f = fmt.lower().lstrip(".")
    if f not in MESH_EXTENSIONS + WRITE_ONLY_EXTENSIONS:
        raise ValueError(f"unknown output format {fmt!r}; use one of {', '.join(MESH_EXTENSIONS + WRITE_ONLY_EXTENSIONS)}")
    return f


def _console_level() -> int:
    """The level from which this process prints the package's messages (its logger and handlers).

    A worker prints from the same level; its package logger still passes warnings on, so
    that a file's warnings reach its report row whatever the console shows (``batch -q``).
    """
    logger = logging.getLogger("meshlab_rnn")
    level = logger.getEffectiveLevel()
    handlers, lg = [], logger
    while lg is not None:
        # the handlers that print (a test runner's capturing handlers do not)
        handlers += [h for h in lg.handlers if getattr(h, "stream", None) in (sys.stderr, sys.stdout)]
        lg = lg.parent if lg.propagate else None
    if handlers:
        level = max(level, min(h.level for h in handlers))
    return level


def _quiet_worker_init(level: int, pin_threads: bool = False) -> None:
    import signal

    # Ctrl-C in a terminal reaches the whole process group: the batch's process decides (it waits for the
    # files its workers have, then stops them), so a worker must not be interrupted in the middle of a file
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    logging.basicConfig(level=level, format="meshlab-rnn[%(process)d]: %(levelname)s: %(message)s", stream=sys.stderr)
    for h in logging.getLogger().handlers:
        h.setLevel(level)  # the console shows what the batch's own process shows
    logging.getLogger("meshlab_rnn").setLevel(min(level, logging.WARNING))  # the report gets every warning
    if pin_threads:
        # Several workers: one BLAS/OpenMP/filter thread each, or they oversubscribe the cores.
        from threadpoolctl import threadpool_limits

        threadpool_limits(limits=1)
        os.environ["MESHLAB_RNN_THREADS"] = "1"


# --------------------------------------------------------------------------------------
# The batch
# --------------------------------------------------------------------------------------


def run_batch(
    in_dir,
    out_dir,
    *,
    patterns: Iterable[str] | None = None,
    recursive: bool = False,
    jobs: int = 1,
    resume: bool = False,
    overwrite: bool = False,
    reference_dir=None,
    model=None,
    method: str = "rnn",
    vertex_iterations: int | None = None,
    vertex_update: str | None = None,
    fidelity: float | None = None,
    float64: bool = False,
    filter_params: dict | None = None,
    weld: bool = False,
    specialist: str | None = None,
    fmt: str | None = None,
    tasks_per_worker: int = 20,
    callback: Callable[[FileResult], None] | None = None,
    client=None,
    previous: dict | None = None,
    report_path=None,
    report_every: float = 2.0,
) -> BatchReport:
    """Denoise every mesh of a folder into another folder.

    Parameters
    ----------
    in_dir, out_dir : str or os.PathLike
        Input and output folders; outputs keep their relative paths. ``out_dir`` must
        differ from ``in_dir`` (and not lie inside it with ``recursive``).
    patterns : iterable of str, optional
        File-name globs (default :data:`DEFAULT_PATTERNS`).
    recursive : bool
        Include sub-folders.
    jobs : int
        Worker processes. ``0`` runs in this process (no pool; for debugging).
    resume : bool
        Skip files whose output exists (outputs are atomic, so they are complete).
    overwrite : bool
        Replace existing outputs (without it and without ``resume`` they fail).
    reference_dir : str or os.PathLike, optional
        Clean meshes at the same relative paths (any mesh extension): adds MAE.
    model : None, str or os.PathLike
        Model for ``rnn`` (a name or path, so that workers can load it).
    method : {"rnn", "bnf", "gnf"}
    vertex_iterations : int, optional
    vertex_update : {"eq13", "solve"}, optional
    fidelity : float, optional
        As for :func:`process_file`.
    float64 : bool
        Write PLY coordinates as double (default: each input's precision).
    filter_params : dict, optional
        For ``bnf``/``gnf``, as for :func:`process_file`.
    weld : bool
        Weld unwelded seams first, as for :func:`process_file`.
    specialist : {"organic", "cad"}, optional
        Force one specialist, as for :func:`process_file`.
    fmt : str, optional
        Output format (extension); default: the input's.
    tasks_per_worker : int
        Files a worker process handles before it is replaced by a fresh one.
    callback : callable, optional
        Called in this process with each :class:`FileResult` as it completes.
    client : distributed.Client, optional
        Run the files on this Dask cluster instead of a local pool (``jobs`` and
        ``tasks_per_worker`` then do not apply); see :mod:`meshlab_rnn.cluster`.
    previous : dict, optional
        An earlier run's report (:func:`read_report`). With ``resume`` its rows for files
        this run does not match (another ``patterns``) are kept as they were. A file skipped (``resume``), or
        refused because its output exists (neither ``resume`` nor ``overwrite``), keeps
        the last successful result recorded for its output (MAE, seconds, ...).
    report_path : str or os.PathLike, optional
        Write the report there while the batch runs (atomically, at most every
        ``report_every`` seconds), so that a killed run leaves the results of the
        files it finished for ``resume``; the caller writes the final one.
    report_every : float
        Seconds between two of those writes.

    Returns
    -------
    BatchReport

    Raises
    ------
    ValueError
        Bad options (one the method would ignore: :func:`meshlab_rnn.jobs.check_method_options`),
        output folder equal to (or, recursive, inside) the input folder.
    OSError
        Input folder missing; with ``client``, a worker that cannot see the folders
        (:class:`meshlab_rnn.cluster.SharedStorageError`).
    """
    t0, start_ns = time.perf_counter(), time.time_ns()
    in_dir, out_dir = Path(in_dir), Path(out_dir)
    jobs, tasks_per_worker, vertex_iterations, fmt, ref_dir, model_arg = _check_options(
        in_dir, out_dir, recursive=recursive, jobs=jobs, tasks_per_worker=tasks_per_worker, reference_dir=reference_dir,
        model=model, method=method, vertex_iterations=vertex_iterations, vertex_update=vertex_update,
        fidelity=fidelity, specialist=specialist, fmt=fmt, filter_params=filter_params)
    job = _job_settings(vertex_iterations=vertex_iterations, vertex_update=vertex_update, fidelity=fidelity,
                        float64=float64, filter_params=filter_params, weld=weld, specialist=specialist)
    options = _report_options(job, patterns=patterns, recursive=recursive, jobs=jobs, resume=resume, method=method,
                              model=model, model_arg=model_arg, fmt=fmt, ref_dir=ref_dir, client=client)
    plugin = None
    if client is not None:  # before any work: every worker must see the folders and load the model
        from .cluster import prepare

        plugin = prepare(client, in_dir, out_dir, model=model_arg if jobs > 0 else model, reference_dir=ref_dir)
    report = BatchReport(in_dir=str(in_dir), out_dir=str(out_dir), options=options)
    tasks = _plan(report, in_dir, out_dir, job, patterns=patterns, recursive=recursive, resume=resume,
                  overwrite=overwrite, fmt=fmt, ref_dir=ref_dir, method=method,
                  model=model_arg if jobs > 0 else model, previous=previous, callback=callback)
    progress_report = _progress_writer(report, report_path, report_every, t0)
    progress_report(force=True)
    _execute(report, tasks, _finisher(callback, progress_report), client=client, plugin=plugin, jobs=jobs,
             tasks_per_worker=tasks_per_worker, start_ns=start_ns)
    report.seconds = time.perf_counter() - t0
    return report


def _check_options(in_dir: Path, out_dir: Path, *, recursive, jobs, tasks_per_worker, reference_dir, model, method,
                   vertex_iterations, vertex_update, fidelity, specialist, fmt, filter_params):
    """:func:`run_batch`'s options checked, in its order (the first bad one is the one reported).

    Returns
    -------
    tuple
        ``(jobs, tasks_per_worker, vertex_iterations, fmt, ref_dir, model_arg)``: the checked
        values, the reference folder as a path (or None) and the model as the workers get it
        (a model file's path resolved).

    Raises
    ------
    ValueError, OSError
        As :func:`run_batch`.
    """
    from .validation import check_int

    check_method_options(method, model=model, vertex_update=vertex_update, fidelity=fidelity, specialist=specialist,
                         filter_params=filter_params)
    jobs = check_int(jobs, "jobs", minimum=0)
    tasks_per_worker = check_int(tasks_per_worker, "tasks_per_worker", minimum=1)
    if vertex_iterations is not None:
        vertex_iterations = check_int(vertex_iterations, "vertex_iterations")
    if vertex_update not in (None, "eq13", "solve"):
        raise ValueError(f"vertex_update must be 'eq13' or 'solve', got {vertex_update!r}")
    if fidelity is not None and not (isinstance(fidelity, (int, float)) and fidelity > 0):
        raise ValueError(f"fidelity must be > 0, got {fidelity!r}")
    if specialist is not None and specialist not in SPECIALISTS:
        raise ValueError(f"specialist must be one of {SPECIALISTS}, got {specialist!r}")
    fmt = _check_format(fmt)
    if in_dir.is_file():
        raise NotADirectoryError(f"{in_dir} is a file, not a folder; for one file use process_file")
    if not in_dir.is_dir():
        raise NotADirectoryError(f"input folder not found: {in_dir}")
    check_dirs(in_dir, out_dir, recursive=recursive)
    ref_dir = Path(reference_dir) if reference_dir is not None else None
    if ref_dir is not None and not ref_dir.is_dir():
        raise NotADirectoryError(f"reference folder not found: {ref_dir}")
    if model is not None and not isinstance(model, (str, os.PathLike)) and jobs > 0:
        raise ValueError("with jobs > 0 pass the model as a name or path (workers load it themselves)")
    model_arg = str(model) if isinstance(model, os.PathLike) else model
    if isinstance(model_arg, str) and Path(model_arg).is_file():
        model_arg = str(Path(model_arg).resolve())
    return jobs, tasks_per_worker, vertex_iterations, fmt, ref_dir, model_arg


def _job_settings(*, vertex_iterations, vertex_update, fidelity, float64, filter_params, weld, specialist) -> dict:
    """The per-file job's settings: recorded in the report's options and handed to every task."""
    return {
        "vertex_iterations": vertex_iterations,
        "vertex_update": vertex_update,
        "fidelity": fidelity,
        "float64": float64,
        "filter_params": dict(filter_params or {}),
        "weld": weld,
        "specialist": specialist,
    }


def _report_options(job: dict, *, patterns, recursive, jobs, resume, method, model, model_arg, fmt, ref_dir,
                    client) -> dict:
    """The report's ``options``: the batch's settings and the per-file ``job``'s, as JSON values."""
    return {
        "patterns": list(patterns or DEFAULT_PATTERNS),
        "recursive": recursive,
        "jobs": jobs,
        "resume": resume,
        "method": method,
        "model": None if model_arg is None else (model_arg if isinstance(model_arg, str) else type(model).__name__),
        **job,
        "format": fmt,
        "reference_dir": None if ref_dir is None else str(ref_dir),
        "scheduler": None if client is None else str(client.scheduler.address),
    }


def _plan(report: BatchReport, in_dir: Path, out_dir: Path, job: dict, *, patterns, recursive, resume, overwrite, fmt,
          ref_dir, method, model, previous, callback) -> list[tuple[FileResult, dict]]:
    """Plan the batch: one row of ``report`` per input, and the tasks of the files to process.

    A file refused here (its output is an input or another file's output, or exists) or
    skipped (``resume``) gets its final row now, reported to ``callback``; with ``resume``,
    ``previous``'s rows for files outside this run are kept. The temporaries a killed run
    left in the output folder are removed first.

    Returns
    -------
    list of (FileResult, dict)
        Each pending row with its task for :func:`meshlab_rnn.jobs.run_job` (absolute paths).
    """
    # an earlier report's results: a skipped file (resume), or one refused because its output
    # exists (a plain rerun), keeps the last result recorded for its output
    earlier = earlier_results(previous, out_dir) if not overwrite else {}
    stale = remove_stale_temporaries(out_dir)
    if stale:
        log.warning("removed %d temporary file(s) left in %s by a killed run", len(stale), out_dir)
    rels = find_inputs(in_dir, patterns=patterns, recursive=recursive)
    inputs_resolved = {(in_dir / r).resolve() for r in rels}
    seen_outputs: dict[Path, str] = {}
    tasks: list[tuple[FileResult, dict]] = []
    for rel in rels:
        src = in_dir / rel
        dst = out_dir / (rel.with_suffix("." + fmt) if fmt else rel)
        rec = FileResult(input=str(src), output=str(dst))
        report.files.append(rec)
        key = dst.resolve()
        if key in inputs_resolved:
            rec.status, rec.error = "failed", "the output path is an input file; refusing to overwrite an input"
        elif key in seen_outputs:
            rec.status, rec.error = "failed", f"output clash: {seen_outputs[key]} writes the same output"
        elif resume and dst.exists():
            rec.status = "skipped"
            carry_result(rec, earlier.get(result_key(dst, out_dir)))
        elif not overwrite and dst.exists():
            # the output is an earlier run's finished result: refused untouched, its result kept in
            # the row so that a later --resume carries it (not only the timestamped old report)
            rec.status, rec.error = "failed", (f"{dst} exists; pass --overwrite (overwrite=True in Python) to "
                                               "replace it, or --resume to skip it")
            carry_result(rec, earlier.get(result_key(dst, out_dir)))
        if rec.status != "pending":
            if rec.status == "failed":
                log.warning("failed: %s: %s", src, rec.error)
            if callback:
                callback(rec)
            continue
        seen_outputs[key] = str(src)
        ref = _find_reference(ref_dir, rel) if ref_dir is not None else None
        rec.reference = None if ref is None else str(ref)
        if ref_dir is not None and ref is None:
            # in the row too (the worker's warnings join it), not only in the log
            rec.warning = f"no reference mesh for {rel} in {ref_dir}: no MAE"
            log.info("%s", rec.warning)
        tasks.append(
            (
                rec,
                {
                    "input": str(src.resolve()),
                    "output": str(key),
                    "method": method,
                    "model": model,
                    **job,
                    # absolute like the input and output: a Dask worker runs in another folder
                    "reference": None if ref is None else str(ref.resolve()),
                    "overwrite": overwrite,
                },
            )
        )
    if resume and previous:
        kept = rows_outside(previous, out_dir, {result_key(r.output, out_dir) for r in report.files})
        if kept:
            log.info("%d row(s) of the earlier report are outside this run (another pattern?): kept", len(kept))
            report.files.extend(kept)
    log.info("%d file(s) found, %d to process", len(rels), len(tasks))
    return tasks


def _progress_writer(report: BatchReport, report_path, report_every: float, t0: float) -> Callable[..., None]:
    """``progress_report(force=False)``: write ``report`` to ``report_path`` at most every ``report_every`` s.

    A write that fails is logged (debug) and the batch goes on; the final write reports it.
    Without ``report_path`` it does nothing.
    """
    last_write = [-float("inf")]

    def progress_report(force: bool = False) -> None:
        if report_path is None or (not force and time.perf_counter() - last_write[0] < report_every):
            return
        try:
            report.seconds = time.perf_counter() - t0
            write_report(report, report_path)
        except OSError as exc:  # the final write reports it; the batch goes on
            log.debug("cannot write the progress report %s: %s", report_path, exc)
        last_write[0] = time.perf_counter()

    return progress_report


def _finisher(callback, progress_report) -> Callable[[FileResult, dict], None]:
    """``finish(rec, res)``: record a job's result ``res`` in its row ``rec``, log it, report it."""

    def finish(rec: FileResult, res: dict) -> None:
        planned = rec.warning  # the planning's warning (no reference mesh) stays beside the job's
        for k in ("status", "error", "vertices", "faces", "seconds", "mae", "mae_input", "route", "solve_converged", "solve_fallback",
                  "solve_self_check", "solve_detail_blend", "warning"):
            if k in res:
                setattr(rec, k, res[k])
        if rec.status == "failed":
            # its error is the one reason; "no reference mesh ... no MAE" says nothing of a file that failed
            rec.warning = res.get("warning")
        elif planned and rec.warning != planned:
            rec.warning = "; ".join(w for w in (planned, rec.warning) if w)
        if rec.status == "failed":
            log.warning("failed: %s: %s", rec.input, rec.error)
        else:
            log.info("%s -> %s (%.2f s)", rec.input, rec.output, rec.seconds or 0.0)
        if callback:
            callback(rec)
        progress_report()

    return finish


def _execute(report: BatchReport, tasks: list, finish, *, client, plugin, jobs: int, tasks_per_worker: int,
             start_ns: int) -> None:
    """Run the planned ``tasks`` on the executor (Dask ``client``, this process, or a pool), then settle Ctrl-C.

    After an interrupt the report says so, and every row still pending is settled by
    :func:`_settle_interrupted` (its output written during this run, or cancelled).
    """
    try:
        if client is not None:
            from .cluster import run_tasks

            run_tasks(client, tasks, finish, plugin=plugin)
        elif jobs == 0:
            for rec, task in tasks:
                finish(rec, run_job(task))
        elif tasks:
            _run_pool(_largest_first(tasks) if jobs > 1 else tasks, jobs, tasks_per_worker, finish)
    except KeyboardInterrupt:
        report.interrupted = True
        for rec in report.files:
            if rec.status == "pending":
                _settle_interrupted(rec, since_ns=start_ns)
        log.warning("interrupted: %d file(s) cancelled", report.counts()["cancelled"])


def _settle_interrupted(rec: FileResult, *, since_ns: int) -> None:
    """A file without a result after Ctrl-C: ``ok`` if its worker wrote it during this run, else ``cancelled``.

    A Dask task cancelled while it runs goes on on its worker (a Python thread cannot
    be stopped), and writes its output atomically: an output newer than the batch's
    start is that file finished, with no metrics collected.
    """
    try:
        written = os.stat(rec.output).st_mtime_ns >= since_ns
    except OSError:
        written = False
    if written:
        rec.status = "ok"
        rec.warning = "finished after the interrupt; its metrics were not collected (rerun it with --overwrite for them)"
    else:
        rec.status = "cancelled"


def _largest_first(tasks: list) -> list:
    """The tasks by decreasing input file size (the report keeps the folder's order).

    With several workers, a large mesh that starts last leaves the others idle
    while it runs; starting the largest first (longest-processing-time order)
    keeps them busy to the end.
    """
    def size(task) -> int:
        try:
            return os.path.getsize(task[1]["input"])
        except OSError:
            return 0

    return sorted(tasks, key=size, reverse=True)


def _make_pool(jobs: int, tasks_per_worker: int) -> cf.ProcessPoolExecutor:
    ctx = multiprocessing.get_context("spawn")
    kw = {"max_workers": jobs, "mp_context": ctx, "initializer": _quiet_worker_init,
          "initargs": (_console_level(), jobs > 1)}
    if sys.version_info >= (3, 11):
        kw["max_tasks_per_child"] = tasks_per_worker
    else:  # pragma: no cover - Python 3.10
        log.warning("Python < 3.11: worker processes are not recycled")
    return cf.ProcessPoolExecutor(**kw)


WORKER_DIED = (
    "the worker process died on this file (a crash, e.g. a segfault in PyMeshLab, or killed for memory); "
    "the other files went on"
)


def _run_pool(tasks, jobs: int, tasks_per_worker: int, finish) -> None:
    """Dispatch tasks to a recycling pool; a crashed worker costs its own file, not the batch.

    When a worker dies, every file then in flight is a suspect: the pool is
    rebuilt and the suspects run one at a time, so the file that kills a
    worker while running alone is the one reported, and the others complete.
    """
    queue = list(tasks)
    suspects: list = []
    while queue or suspects:
        pool = _make_pool(jobs, tasks_per_worker)
        broken = False
        pending: dict[cf.Future, tuple] = {}
        try:
            while (queue or suspects or pending) and not broken:
                if suspects:
                    if not pending:
                        item = suspects.pop(0)
                        pending[pool.submit(run_job, item[1])] = (item, True)
                else:
                    while queue and len(pending) < 2 * jobs:
                        item = queue.pop(0)
                        pending[pool.submit(run_job, item[1])] = (item, False)
                done, _ = cf.wait(pending, return_when=cf.FIRST_COMPLETED)
                for fut in done:
                    item, alone = pending.pop(fut)
                    try:
                        res = fut.result()
                    except cf.process.BrokenProcessPool:
                        broken = True
                        if alone:
                            finish(item[0], {"status": "failed", "error": WORKER_DIED})
                        else:
                            suspects.append(item)
                        continue
                    finish(item[0], res)
            if broken:
                suspects.extend(item for item, _alone in pending.values())
                pending.clear()
                log.warning("a worker process died; restarting the pool (%d file(s) to retry one by one)", len(suspects))
        except KeyboardInterrupt:
            _drain_after_interrupt(pool, pending, finish)
            raise
        except BaseException:
            pool.shutdown(wait=False, cancel_futures=True)
            raise
        else:
            pool.shutdown(wait=True)


def _drain_after_interrupt(pool, pending: dict, finish) -> None:
    """After Ctrl-C: record the files the workers finish anyway, then stop the workers.

    The files not started yet are cancelled; those a worker already has are
    waited for (at most :data:`INTERRUPT_GRACE` seconds; a second Ctrl-C stops
    the wait) and recorded as they finish, so that the report matches the
    output folder. Workers still busy after that are terminated: their atomic
    writes leave no output, only a temporary file the next run removes.
    """
    for fut in pending:
        fut.cancel()
    busy = {f: item for f, item in pending.items() if not f.cancelled()}
    # a future the pool has moved to its workers' queue cannot be cancelled: started or next in line; one that
    # finished just before the interrupt cannot either, and is recorded below without being waited for
    waiting = sum(1 for f in busy if not f.done())
    if waiting:
        log.warning("interrupted: waiting up to %.0f s for the %d file(s) in progress or queued to the workers "
                    "(Ctrl-C again to stop now)", INTERRUPT_GRACE, waiting)
    try:
        for fut in cf.as_completed(busy, timeout=INTERRUPT_GRACE):
            item, _alone = busy.pop(fut)
            try:
                res = fut.result()
            except (KeyboardInterrupt, cf.process.BrokenProcessPool, cf.CancelledError):
                continue  # the worker was interrupted or died: the file stays cancelled
            finish(item[0], res)
    except (KeyboardInterrupt, cf.TimeoutError):
        log.warning("stopping %d file(s) still in progress", len(busy))
    procs = list((getattr(pool, "_processes", None) or {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for proc in procs:  # nothing may write after the report is written
        if proc.is_alive():
            proc.terminate()
    for proc in procs:
        proc.join(timeout=10)
