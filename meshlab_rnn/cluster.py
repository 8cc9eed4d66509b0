"""Batch denoising on a Dask distributed cluster (the ``dask`` extra).

:func:`meshlab_rnn.batch.run_batch` calls into this module when it is given a
``distributed.Client``: it plans the batch as usual (inputs, outputs, resume,
clashes), then :func:`prepare` checks the cluster and :func:`run_tasks` runs
the per-file job of :mod:`meshlab_rnn.jobs` on the workers, the same job the
local process pool runs, so a file is denoised the same way, byte for byte.
This module does not import :mod:`meshlab_rnn.batch`.

- **Shared storage.** Inputs and outputs must be on a path every worker sees.
  :func:`prepare` writes a probe file into the output folder; every worker
  reads it back, writes its own, and the client reads those back. A worker that
  cannot (another machine's private ``/data``, a read-only mount) makes the
  run refuse before any work starts.
- **The model** travels with the job: the client reads it once (a shipped
  model by name; a model file's bytes) and registers it as a worker plugin, so
  every worker, including one that replaces a dead worker, loads it once.
- **Fault tolerance** is distributed's: the tasks of a worker that dies are
  run again elsewhere; a file whose task was on ``allowed-failures + 1``
  workers that all died (``distributed.scheduler.allowed-failures``, a
  scheduler setting) ends in ``KilledWorker`` and is reported as failed. Outputs
  are atomic, so an attempt that died left no output, and a rerun that finds
  the output written by an earlier attempt of the same task keeps it rather
  than writing it again (it runs the job again beside it, for the file's metrics).

``distributed`` is imported lazily; without it :func:`connect` raises
:class:`ClusterUnavailableError` with the install command.
"""

from __future__ import annotations

import logging
import os
import re
import shutil
import threading
import uuid
from pathlib import Path
from typing import Callable

from .jobs import INTERRUPT_GRACE, run_job

__all__ = [
    "INSTALL_HINT",
    "ClusterUnavailableError",
    "SharedStorageError",
    "ModelPlugin",
    "connect",
    "prepare",
    "run_tasks",
]

log = logging.getLogger(__name__)

INSTALL_HINT = "pip install 'meshlab-rnn[dask]'"
"""How to get the optional Dask dependency."""

PROBE_PREFIX = ".meshlab-rnn-probe-"
"""Probe files (hidden, so a batch never reads them as inputs) of the shared-storage check."""

# Loaded models of this worker process, by plugin name (one entry per run that uses the worker).
_MODELS: dict = {}
_MODELS_LOCK = threading.Lock()


class ClusterUnavailableError(ImportError):
    """``dask.distributed`` is not installed."""


class SharedStorageError(OSError):
    """A worker cannot see the batch's input or output folder (or load its model)."""


def _distributed():
    try:
        import distributed
    except ImportError as exc:
        raise ClusterUnavailableError(
            f"running on a Dask cluster needs dask.distributed, which is not installed ({exc}); "
            f"install it with: {INSTALL_HINT}"
        ) from None
    return distributed


def connect(address: str, *, timeout: float = 20.0):
    """A ``distributed.Client`` connected to the scheduler at ``address``.

    Parameters
    ----------
    address : str
        The scheduler's address, e.g. ``tcp://10.0.0.5:8786``.
    timeout : float
        Seconds to wait for the scheduler.

    Returns
    -------
    distributed.Client
        Not the process-wide default client; close it when done.

    Raises
    ------
    ClusterUnavailableError
        If ``dask.distributed`` is not installed.
    OSError
        If the scheduler cannot be reached in time.
    ValueError
        If ``address`` is not a scheduler address.
    """
    distributed = _distributed()
    if not isinstance(address, str) or not address.strip():
        raise ValueError(f"scheduler address must be a non-empty string such as tcp://host:8786, got {address!r}")
    try:
        return distributed.Client(address, timeout=timeout, set_as_default=False)
    except (OSError, TimeoutError) as exc:
        raise OSError(f"cannot reach the Dask scheduler at {address}: {' '.join(str(exc).split()) or type(exc).__name__}") from None
    except ValueError as exc:
        raise ValueError(f"bad scheduler address {address!r}: {exc}") from None


# --------------------------------------------------------------------------------------
# The model on the workers
# --------------------------------------------------------------------------------------


def _worker_plugin_base():
    try:
        from distributed.diagnostics.plugin import WorkerPlugin
    except ImportError:  # without distributed the plugin is never registered anyway
        return object
    return WorkerPlugin


class ModelPlugin(_worker_plugin_base()):
    """A worker plugin that loads the batch's model once per worker process.

    Parameters
    ----------
    name : str
        The plugin's name on the cluster (unique per run).
    model : None, str or bytes
        None (the shipped default model), a shipped model's name, or a model
        file's contents (the client reads the file, so workers need not see it):
        any model kind :func:`meshlab_rnn.models.load_any` reads (a cascade or a
        mixture of specialists).
    label : str, optional
        The model file's name, for messages (default: the plugin's name).
    """

    def __init__(self, name: str, model=None, label: str | None = None):
        self.name = name
        self.model_spec = model
        self.label = label

    def setup(self, worker=None) -> None:
        # Load now, not on the first file; a failure shows in the probe and, for a
        # worker that joins later, in the files it gets.
        try:
            self.model()
        except Exception as exc:  # noqa: BLE001 - a plugin must not crash the worker
            log.error("cannot load the batch model on this worker: %s", exc)

    def teardown(self, worker=None) -> None:
        with _MODELS_LOCK:
            _MODELS.pop(self.name, None)

    def model(self):
        """The loaded model (cached in this process).

        Raises
        ------
        ValueError
            If the model cannot be loaded (``meshlab_rnn.cascade.ModelError``).
        """
        with _MODELS_LOCK:
            if self.name not in _MODELS:
                if isinstance(self.model_spec, bytes):
                    import io

                    from .models import load_any

                    fh = io.BytesIO(self.model_spec)
                    fh.name = getattr(self, "label", None) or self.name  # for the loader's messages
                    _MODELS[self.name] = load_any(fh)
                else:
                    from .meshset_filters import resolve_model

                    _MODELS[self.name] = resolve_model(self.model_spec)
            return _MODELS[self.name]


def _model_spec(model):
    """What the plugin carries for ``model``: None, a shipped name, a file's bytes, or a loaded model."""
    if model is None or (hasattr(model, "denoise") and hasattr(model, "predict_normals")):
        return model
    p = Path(model)
    if p.is_file():
        return p.read_bytes()
    from .models import available_models

    if str(model) in available_models():
        return str(model)
    raise ValueError(f"model {model!r} is neither a shipped model ({', '.join(available_models())}) nor a model file")


# --------------------------------------------------------------------------------------
# The up-front check
# --------------------------------------------------------------------------------------


def _probe(in_dir: str, out_dir: str, token: str, plugin: str, ref_dir: str | None = None, dask_worker=None) -> dict:
    """Run on every worker (``Client.run``): can it see the folders and load the model?"""
    me = dask_worker.address if dask_worker is not None else f"pid {os.getpid()}"
    res = {"error": None, "nthreads": getattr(dask_worker, "nthreads", None)}
    try:
        if not os.path.isdir(in_dir):
            raise OSError(f"input folder {in_dir} not found")
        if ref_dir is not None and not os.path.isdir(ref_dir):
            raise OSError(f"reference folder {ref_dir} not found")
        theirs = Path(out_dir) / f"{PROBE_PREFIX}{token}"
        try:
            seen = theirs.read_text(encoding="utf-8")
        except OSError:
            seen = None
        if seen != token:
            raise OSError(f"the client's probe file is not visible in {out_dir} (not shared storage?)")
        mine = Path(out_dir) / f"{PROBE_PREFIX}{token}-{uuid.uuid4().hex[:12]}"
        mine.write_text(me, encoding="utf-8")
        if mine.read_text(encoding="utf-8") != me:
            raise OSError(f"{out_dir} did not read back what was written")
        res["file"] = str(mine)
        if dask_worker is not None:
            try:
                dask_worker.plugins[plugin].model()
            except Exception as exc:  # noqa: BLE001 - reported to the client, per worker
                res["model_error"] = True
                raise
    except Exception as exc:  # noqa: BLE001 - reported to the client, per worker
        res["error"] = f"{type(exc).__name__}: {' '.join(str(exc).split())}"
    res["worker"] = me
    return res


def prepare(client, in_dir, out_dir, *, model=None, reference_dir=None, timeout: float = 60.0) -> str:
    """Check the cluster and send it the model, before any work starts.

    Waits for at least one worker, registers a :class:`ModelPlugin` for
    ``model`` and has every worker read a probe file written here into
    ``out_dir`` (created if missing), write its own, and load the model.

    Parameters
    ----------
    client : distributed.Client
    in_dir, out_dir : str or os.PathLike
        The batch's folders, as this process sees them; the workers get their
        absolute paths, so these must be the same on every machine.
    model : None, str, os.PathLike or model
        As for :func:`meshlab_rnn.batch.run_batch`.
    reference_dir : str or os.PathLike, optional
        Must be visible to the workers too.
    timeout : float
        Seconds to wait for the first worker.

    Returns
    -------
    str
        The name of the registered plugin (pass it to :func:`run_tasks`).

    Raises
    ------
    SharedStorageError
        If a worker cannot see the folders (the message names it).
    meshlab_rnn.models.files.ModelError
        If no failing worker has any other problem than loading the model (a
        ``ValueError``; the message names the model and the loader's reason).
    TimeoutError
        If no worker joins within ``timeout``.
    ValueError
        If ``model`` is neither a shipped model nor a model file.
    """
    in_dir, out_dir = Path(in_dir).resolve(), Path(out_dir).resolve()
    ref_dir = None if reference_dir is None else str(Path(reference_dir).resolve())
    spec = _model_spec(model)
    try:
        client.wait_for_workers(1, timeout=timeout)
    except TimeoutError:
        raise TimeoutError(f"no Dask worker joined the scheduler {client.scheduler.address} within {timeout:g} s") from None
    token = uuid.uuid4().hex
    name = f"meshlab-rnn-model-{token[:12]}"
    label = str(model) if isinstance(spec, bytes) else None
    client.register_plugin(ModelPlugin(name, spec, label), name=name)
    bad: list[str] = ["the check did not finish"]
    model_bad: list[str] = []
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
        (out_dir / f"{PROBE_PREFIX}{token}").write_text(token, encoding="utf-8")
        results = client.run(_probe, str(in_dir), str(out_dir), token, name, ref_dir)
        bad = []
        for addr, res in sorted(results.items()):
            if res["error"] is None:
                try:
                    if Path(res["file"]).read_text(encoding="utf-8") != res["worker"]:
                        res["error"] = "its probe file reads back different here"
                except OSError:
                    res["error"] = f"its probe file is not visible here in {out_dir} (not shared storage?)"
            if res["error"] is not None:
                bad.append(f"{addr}: {res['error']}")
                if res.get("model_error"):
                    model_bad.append(f"{addr}: {res['error']}")
            if (res.get("nthreads") or 1) > 1:
                log.warning("worker %s runs %d threads; PyMeshLab is safest with one (dask worker --nthreads 1)",
                            addr, res["nthreads"])
    finally:
        for p in out_dir.glob(f"{PROBE_PREFIX}{token}*"):
            p.unlink(missing_ok=True)
        if bad:
            client.unregister_worker_plugin(name)
    if bad and len(model_bad) == len(bad):
        from .models.files import ModelError

        what = "the default model" if model is None else f"the model {model}"
        first = model_bad[0].split(": ", 1)[1]
        raise ModelError(f"{len(bad)} of {len(results)} Dask worker(s) cannot load {what}: {first}"
                         + ("" if len(bad) == 1 else f" (the first of {len(bad)})"))
    if bad:
        raise SharedStorageError(
            f"{len(bad)} of {len(results)} Dask worker(s) cannot run this batch (inputs and outputs must be on "
            f"storage every worker sees, at the same path): " + "; ".join(bad)
        )
    log.info("%d Dask worker(s) see %s and %s and have the model", len(results), in_dir, out_dir)
    return name


# --------------------------------------------------------------------------------------
# The run
# --------------------------------------------------------------------------------------


def _worker_model(plugin: str):
    """The batch's model, loaded once in this worker process by its :class:`ModelPlugin`."""
    from distributed import get_worker

    return get_worker().plugins[plugin].model()


def _run_with_worker_model(task: dict, plugin: str) -> dict:
    """:func:`meshlab_rnn.jobs.run_job` on ``task``, with this worker's model for ``rnn``."""
    if task.get("method", "rnn") != "rnn":  # a classical method takes no model
        return run_job(task)
    try:
        model = _worker_model(plugin)
    except Exception as exc:  # noqa: BLE001 - the file fails, the batch goes on
        return {"input": task["input"], "output": task["output"], "status": "failed",
                "error": f"cannot load the model on this worker: {type(exc).__name__}: {exc}"}
    return run_job(dict(task, model=model))


def _recollect(task: dict, plugin: str) -> dict:
    """The record of a task whose output an earlier attempt wrote: the job run again, beside, for its metrics.

    The earlier attempt's worker died after the atomic rename and before its result
    (MAE, the vertex solve's convergence and fallback, warnings) reached the client.
    The job is run again into a temporary folder of this worker; the output in place
    is kept as it is, never written again. The record says when the new run's bytes
    differ from it, or, where the new run fails, that the metrics were not collected.
    """
    import tempfile

    from .io import load_mesh

    out = Path(task["output"])
    log.info("%s was written by an earlier attempt; running the job again beside it for its metrics, "
             "not writing it again", out)
    with tempfile.TemporaryDirectory(prefix="meshlab-rnn-recollect-") as tmp:
        again = Path(tmp) / out.name
        res = _run_with_worker_model(dict(task, output=str(again), overwrite=False), plugin)
        same = res.get("status") == "ok" and again.is_file() and again.read_bytes() == out.read_bytes()
    if res.get("status") == "ok":
        res = dict(res, output=task["output"])
        if not same:
            note = ("its output was written by an earlier attempt (kept); the metrics are from a run again, "
                    "whose output differs from it")
            res["warning"] = "; ".join(w for w in (res.get("warning"), note) if w)
        return res
    rec = {"input": task["input"], "output": task["output"], "status": "ok",
           "warning": ("written by an earlier attempt whose worker died before reporting; its metrics were not "
                       f"collected (running it again failed: {res.get('error')}); rerun it with --overwrite for them")}
    try:
        V, F = load_mesh(out)
        rec.update(vertices=int(V.shape[0]), faces=int(F.shape[0]))
    except (OSError, ValueError):  # a write-only format (u3d, json): no counts then
        log.debug("cannot read back %s for its counts", out, exc_info=True)
    return rec


def _job(task: dict, plugin: str, fresh: bool) -> dict:
    """One file on a worker: the job of :mod:`meshlab_rnn.jobs`, with the worker's loaded model."""
    if fresh and Path(task["output"]).exists():
        # The output did not exist when the batch was planned: an earlier attempt of this
        # task wrote it (atomically, so it is complete) and its worker died before reporting.
        return _recollect(task, plugin)
    return _run_with_worker_model(task, plugin)


def _remove_stale_temporaries(outputs) -> None:
    """Remove the temporaries (``io.atomic_path``, ``io.save_mesh``) that a killed worker left beside outputs.

    Only names that carry this package's own temporary mark are removed:
    ``.NAME.mrnn-tmp-PID-RANDOM.EXT`` (a file) or ``.NAME.mrnn-tmp-PID-RANDOM``
    (a folder), for an output ``NAME`` of this batch. A user's own hidden
    files beside an output (``.NAME.original.ply``, ``.NAME.20240101.ply``)
    never match. The caller passes only outputs whose tasks have ended: a
    temporary of a task that may still be writing is not to be touched.

    Parameters
    ----------
    outputs : iterable of str or os.PathLike
        Output paths of the batch.
    """
    from .io import TEMP_MARK

    by_dir: dict[Path, set[tuple[str, str]]] = {}
    for o in outputs:
        o = Path(o)
        by_dir.setdefault(o.parent, set()).add((o.name, o.suffix))
    # io's names: the writer ran on some worker, maybe on another machine, so its PID says nothing here
    ours = re.compile(r"\.(.+)" + re.escape(TEMP_MARK) + r"\d+-[A-Za-z0-9_]+(\.[^.]+|)")
    for d, names in by_dir.items():
        try:
            entries = list(d.iterdir())
        except OSError:
            continue
        bare = {n for n, _ in names}
        for p in entries:
            m = ours.fullmatch(p.name)
            # a file ends in the output's suffix; a folder (io.save_mesh's for writers with side files, e.g.
            # OBJ with its .mtl) has none
            if m and ((m.group(1), m.group(2)) in names or (m.group(2) == "" and p.is_dir() and m.group(1) in bare)):
                log.info("removing %s, left by a worker that died while writing", p)
                if p.is_dir() and not p.is_symlink():
                    shutil.rmtree(p, ignore_errors=True)
                else:
                    p.unlink(missing_ok=True)


STILL_RUNNING = ("still running on the Dask cluster when the batch stopped waiting for it: its output may appear "
                 "after this report, and its temporary files were left in place")
"""The report's warning for a file whose task may still write after the batch ends (its temporaries are kept)."""


def _running_keys(prefix: str, dask_worker=None) -> list:
    """On a worker: the keys of this run's tasks that are executing."""
    return [str(ts.key) for ts in dask_worker.state.executing if str(ts.key).startswith(prefix)]


def _executing(client, prefix: str) -> set:
    """The keys of this run's tasks executing on the workers now.

    Raises
    ------
    OSError, TimeoutError
        If the cluster cannot be asked.
    """
    return {k for keys in client.run(_running_keys, prefix).values() for k in keys}


def _wait_for_running(client, prefix: str, deadline: float) -> set | None:
    """Wait until no task of this run runs on a worker, or until ``deadline`` (``time.monotonic``).

    A cancelled task that is running finishes on its worker (a Python thread
    cannot be stopped) and writes its output; the batch settles those files
    from the folder afterwards, so its report must not be written before they
    are done.

    Returns
    -------
    set of str or None
        The keys still running at the deadline (empty: none is), or None when
        that is not known (the cluster cannot be asked, or a second Ctrl-C).
    """
    import time

    try:
        while True:
            running = _executing(client, prefix)
            if not running or time.monotonic() >= deadline:
                return running
            time.sleep(0.2)
    except KeyboardInterrupt:
        log.warning("not waiting for the tasks still running on the cluster")
    except (OSError, TimeoutError) as exc:  # the scheduler went away: nothing known
        log.warning("cannot ask the cluster for its running tasks: %s", exc)
    return None


def _result(fut, distributed, allowed) -> dict:
    """A finished future's record; a task error, a dead worker or a cancel as a failed file."""
    import asyncio
    import concurrent.futures

    # result(), not the status: a finished task whose worker died before its result was
    # read is "lost" and computed again (its job then finds the output written), and
    # result() waits for that; reading the status reported it failed with "NoneType: None"
    try:
        return fut.result()
    except distributed.KilledWorker:
        tries = "" if allowed is None else f" {allowed + 1} times"
        return {"status": "failed", "error": f"the worker process died{tries} on this file "
                "(crash or out of memory); given up (distributed.scheduler.allowed-failures)"}
    except (concurrent.futures.CancelledError, asyncio.CancelledError):
        return {"status": "failed", "error": "the task was cancelled on the cluster"}
    except Exception as exc:  # noqa: BLE001 - a task error: the file fails, the batch goes on
        return {"status": "failed", "error": f"{type(exc).__name__}: {' '.join(str(exc).split())}"}


def _record(finish: Callable, rec, task: dict, res: dict) -> None:
    """Hand a task's record to the batch; its warnings on this process's log, as the local pool's workers print them."""
    w = res.get("warning")
    if w:
        log.warning("%s", w if w.startswith(task["input"]) else f"{task['input']}: {w}")
    finish(rec, res)


def _drain_after_interrupt(client, pending: dict, finish: Callable, prefix: str, distributed, allowed) -> set:
    """After Ctrl-C: cancel the files not started, wait for those in progress, and record them.

    The tasks executing on the workers are waited for (at most
    :data:`INTERRUPT_GRACE` s; a second Ctrl-C stops the wait) and recorded as
    they finish, with their metrics, as the local batch does; the others are
    cancelled. What still runs after that is cancelled too and named.

    Parameters
    ----------
    pending : dict
        ``{future: (FileResult, task)}`` of the tasks not recorded yet.

    Returns
    -------
    set of str
        The outputs whose tasks may still be writing: their temporaries must be
        left alone, and their rows say so (:data:`STILL_RUNNING`).
    """
    import time

    deadline = time.monotonic() + INTERRUPT_GRACE
    try:
        running = _executing(client, prefix)
    except (OSError, TimeoutError) as exc:
        log.warning("interrupted: cannot ask the cluster which files are in progress (%s); cancelling all", exc)
        running = None
    busy = {f: v for f, v in pending.items() if running is not None and str(f.key) in running}
    client.cancel([f for f in pending if f not in busy])
    if busy:
        log.warning("interrupted: waiting up to %.0f s for the %d file(s) in progress on the Dask cluster "
                    "(Ctrl-C again to stop now); %d file(s) not started are cancelled",
                    INTERRUPT_GRACE, len(busy), len(pending) - len(busy))
    left = dict(busy)
    stopped = running is None
    try:
        if busy:
            for fut in distributed.as_completed(list(busy), loop=client.loop, timeout=INTERRUPT_GRACE):
                rec, task = left.pop(fut)
                _record(finish, rec, task, _result(fut, distributed, allowed))
                fut.release()
    except KeyboardInterrupt:
        log.warning("not waiting for the %d file(s) still in progress on the cluster", len(left))
        stopped = True
    except TimeoutError:
        pass
    client.cancel(list(left))
    # also the tasks that started between the question and the cancel
    still = None if stopped else _wait_for_running(client, prefix, deadline)
    if still is None:  # not known: nothing not recorded may be cleaned up
        maybe = {t["output"] for f, (rec, t) in pending.items() if f not in busy or f in left}
        named = [rec for f, (rec, _) in left.items()]
    else:
        maybe = {t["output"] for f, (rec, t) in pending.items() if str(f.key) in still}
        named = [rec for f, (rec, _) in pending.items() if str(f.key) in still]
    for rec in named:
        rec.warning = "; ".join(w for w in (rec.warning, STILL_RUNNING) if w)
    if named:
        log.warning("%d file(s) still running on the Dask cluster after the wait: reported as they stand, "
                    "their temporary files left in place", len(named))
    return maybe


def run_tasks(client, tasks, finish: Callable, *, plugin: str) -> None:
    """Run planned batch tasks on the cluster; ``finish(record, result)`` as each completes.

    Parameters
    ----------
    client : distributed.Client
    tasks : list of (FileResult, dict)
        As planned by :func:`meshlab_rnn.batch.run_batch`.
    finish : callable
        Called in this process, once per task, in completion order.
    plugin : str
        The name :func:`prepare` returned; unregistered when the run ends.

    Raises
    ------
    KeyboardInterrupt
        After cancelling the tasks not started and waiting for those in progress
        (:func:`_drain_after_interrupt`).
    """
    distributed = _distributed()
    try:
        allowed = client.run_on_scheduler(lambda dask_scheduler: dask_scheduler.allowed_failures)
    except Exception:  # noqa: BLE001 - only for the message
        allowed = None
    run = uuid.uuid4().hex[:12]
    prefix = f"meshlab-rnn-denoise-{run}-"
    futures: dict = {}
    recorded: set = set()
    unsettled: set | None = set()  # outputs whose tasks may still write (None: any not recorded)
    try:
        for i, (rec, task) in enumerate(tasks):
            fresh = not task.get("overwrite") and not os.path.exists(task["output"])
            fut = client.submit(_job, task, plugin, fresh, key=f"{prefix}{i}", pure=False)
            futures[fut] = (rec, task)
        for fut in distributed.as_completed(futures, loop=client.loop):
            rec, task = futures[fut]
            res = _result(fut, distributed, allowed)
            fut.release()
            recorded.add(fut)
            _record(finish, rec, task, res)
    except KeyboardInterrupt:
        pending = {f: v for f, v in futures.items() if f not in recorded}
        unsettled = _drain_after_interrupt(client, pending, finish, prefix, distributed, allowed)
        raise
    except BaseException:
        client.cancel(list(futures))
        unsettled = None  # not waited for: a task not recorded may still be writing
        raise
    finally:
        try:
            client.unregister_worker_plugin(plugin)
        except Exception:  # noqa: BLE001 - workers gone or scheduler down: nothing to tidy
            log.debug("could not unregister %s", plugin, exc_info=True)
        done = [t["output"] for f, (_, t) in futures.items() if unsettled is not None or f in recorded]
        _remove_stale_temporaries(o for o in done if not unsettled or o not in unsettled)
