#!/usr/bin/env python
"""Speed of ``meshlab-rnn apply`` per bench case, next to PyMeshLab's two-step smoothing and the paper.

A benchmark, not a test: it prints figures. For every bench case it times, as the
median of ``--repeats`` runs in this one process:

- the stage split of the learned cascade: load, the router (routed models), the noise
  estimate of the light-noise stop, descriptors per stage, clustering and regression, the
  Eq 13 steps between stages, the final vertex update, save;
- the whole apply as the CLI does it (load a MeshSet, ``apply_coord_rnn_denoising``, save);
- PyMeshLab's ``apply_coord_two_steps_smoothing`` on the same mesh (load, filter, save), in the
  same run, interleaved with the apply, and the ratio apply / two-step;
- the paper's Table 3 time for the mesh (``../shared/paper/tables.json``) and the ratio;
- once per case, the ``meshlab-rnn apply`` command itself in a fresh process (interpreter
  start, imports and model loading included);
- the fixed cost of a fresh process (``--fixed-cost N``, default 5; 0 skips it): the median of
  N fresh processes of ``meshlab-rnn apply`` on a 320-face icosphere (generated and written to
  a temporary folder) and ``meshlab-rnn --version``, next to the floors they stand on, timed
  the same way in the same run: ``python -c pass``, ``import numpy``, ``import pymeshlab``,
  ``import numpy, scipy.sparse``, ``import meshlab_rnn.cli``, and the shipped model's load
  (``resolve_model``, timed inside its own fresh process). ``--compare`` times the same
  commands with another checkout, interleaved, and compares the outputs of both byte for byte:
  a folder (e.g. ``git archive`` of the base commit) runs with this interpreter, an interpreter
  (e.g. ``../main/.venv/bin/python``) with its own installation.
  ``--cases`` adds a fresh-process ``apply`` row per case. ``--fixed-cost-only`` runs only
  this section. The fixed cost over the floor is the 320-face ``apply`` less ``import numpy,
  scipy.sparse.linalg, pymeshlab`` (the libraries it needs);
- with ``--batch``, ``meshlab-rnn batch`` over the cases with ``--jobs 1`` (the default) and 2, the
  per-file times against the in-process applies, and the whole batch against their sum
  (with ``--compare`` a checkout folder, its batch too);
- with ``--scaling CASE:LEVEL``, fresh-process applies of subdivided bench meshes (``bunny_hi_n3:2``
  is 1.1M faces): seconds and peak RSS, interleaved with ``--compare``'s checkout;
- ``--all``: all of it in one run (``--batch --scaling bunny_hi_n3:2``).

The stage split follows whatever :meth:`CascadeDenoiser._run` does: it wraps the
cascade's ``compute_descriptors``, ``_predict_stage``, ``update_vertices``, ``final_update``
and ``noise_angle`` and the router with timers, so it stays right when the stage count or
the vertex update change::

    python benchmarks/speed.py --data ../shared/data
    python benchmarks/speed.py --data ../shared/data --cases nicolo_n1,fandisk_n2 --repeats 5 --json speed.json
    mkdir /tmp/base && git archive main | tar -x -C /tmp/base
    python benchmarks/speed.py --fixed-cost-only --compare /tmp/base --data ../shared/data --cases fandisk_n2,trim-star_n2
    python benchmarks/speed.py --all --bytecode-cache --compare /tmp/base --data ../shared/data

Timings on a shared machine are noisy: compare only ratios measured in the same run.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from meshlab_rnn import cascade as _cascade  # noqa: E402
from meshlab_rnn import descriptors as _descriptors  # noqa: E402
from meshlab_rnn import meshset_filters as mf  # noqa: E402
from meshlab_rnn import mixture as _mixture  # noqa: E402
from meshlab_rnn import routing as _routing  # noqa: E402
from meshlab_rnn.evaluation import SMOOTHER_DEFAULTS, machine_description  # noqa: E402
from meshlab_rnn.io import load_meshset, save_meshset_current  # noqa: E402


class StageTimer:
    """Wraps the denoiser's stage functions with timers; ``split`` holds the seconds of one denoise.

    Keys: ``route`` (the router's features), ``gate`` (the mixture's per-face gate), ``noise estimate`` (the light-noise
    stop), ``stage k descriptors`` / ``cluster+regress`` / ``vertex update`` (the Eq 13
    steps between stages) and ``final vertex update`` (the model's last update, e.g. the solve).
    A mixture's stage times are summed over its two specialists, which run side by side: their
    sum can exceed the wall time of the denoise.
    """

    _TARGETS = [
        (_cascade, "compute_descriptors", "descriptors"),
        # the shared stages' (mixture.run_shared imports it when it runs): one descriptor per stage for both
        (_descriptors, "compute_descriptors", "descriptors"),
        (_cascade.CascadeDenoiser, "_predict_stage", "cluster+regress"),
        (_cascade, "update_vertices", "vertex update"),
        (_cascade.CascadeDenoiser, "final_update", "final vertex update"),
        (_cascade, "noise_angle", "noise estimate"),
        (_routing, "trusted_route_features", "route"),  # the router's features: the route, or the gate's mesh-level input
        (_mixture.FaceGate, "weights", "gate"),
        (_cascade.CascadeDenoiser, "run_stages", "stages"),  # not timed: each run of stages counts its own
    ]

    def __init__(self):
        self._orig = [getattr(owner, name) for owner, name, _ in self._TARGETS]
        self._lock = threading.Lock()
        self.reset()

    def _stages(self, fn):
        # A mixture runs two specialists' stages side by side (threads) or interleaved (one thread):
        # every run of stages keeps its own count, made current in its thread at each step.
        def wrapper(*args, **kw):
            # The stage count is that of descriptor calls; a run that starts from the first stage's
            # normals (``first=``: the mixture's later stages on a sub-mesh) computes none for stage 1.
            gen, state = fn(*args, **kw), {"stage": 0 if kw.get("first") is None else 1, "depth": 0}
            while True:
                self._local.state = state
                try:
                    item = next(gen)
                except StopIteration:
                    return
                finally:
                    self._local.state = None
                yield item
        return wrapper

    def _timed(self, fn, key):
        if key == "stages":
            return self._stages(fn)

        def wrapper(*args, **kw):
            state = getattr(self._local, "state", None) or self._outside
            if key == "descriptors":
                state["stage"] += 1
                config = kw.get("config")
                with self._lock:  # the filter passes this descriptor costs (issue 30 item 4); not seconds
                    self.passes[f"stage {state['stage']}"] += config.filter_passes(kw.get("kind", "bilateral")) \
                        if config is not None else 0
            state["depth"] += 1
            t = time.perf_counter()
            try:
                return fn(*args, **kw)
            finally:
                state["depth"] -= 1
                dt = time.perf_counter() - t
                with self._lock:
                    if key in ("route", "gate", "noise estimate", "final vertex update"):
                        self.split[key] += dt
                    elif not (key == "vertex update" and state["depth"] > 0):  # Eq 13 inside the final update
                        self.split[f"stage {state['stage']} {key}"] += dt
        return wrapper

    def __enter__(self):
        for (owner, name, key), fn in zip(self._TARGETS, self._orig):
            setattr(owner, name, self._timed(fn, key))
        return self

    def __exit__(self, *exc):
        for (owner, name, _), fn in zip(self._TARGETS, self._orig):
            setattr(owner, name, fn)

    def reset(self):
        self.split = defaultdict(float)
        self.passes = defaultdict(int)  # one-ring filter passes per stage of one denoise
        self._local = threading.local()
        self._outside = {"stage": 0, "depth": 0}  # calls outside any run of stages (the final update)


def _apply_once(src: Path, dst: Path, model, timer: StageTimer) -> dict:
    timer.reset()
    c0, t0 = time.process_time(), time.perf_counter()
    ms = load_meshset(src)
    t1 = time.perf_counter()
    mf.apply_coord_rnn_denoising(ms, model)
    t2 = time.perf_counter()
    save_meshset_current(ms, dst, overwrite=True)
    t3 = time.perf_counter()
    return {"load": t1 - t0, **timer.split, "denoise": t2 - t1, "save": t3 - t2, "apply": t3 - t0,
            "apply_cpu": time.process_time() - c0}


def _two_step_once(src: Path, dst: Path) -> dict:
    name, params = SMOOTHER_DEFAULTS["two_step"]
    c0, t0 = time.process_time(), time.perf_counter()
    ms = load_meshset(src)
    t1 = time.perf_counter()
    getattr(ms, name)(**params)
    t2 = time.perf_counter()
    save_meshset_current(ms, dst, overwrite=True)
    t3 = time.perf_counter()
    return {"two_step_filter": t2 - t1, "two_step": t3 - t0, "two_step_cpu": time.process_time() - c0}


def _cli_once(src: Path, dst: Path, model: str | None) -> float:
    cmd = _cli_command(sys.executable)
    cmd += ["apply", str(src), str(dst), "--overwrite", "--quiet"] + (["--model", model] if model else [])
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT)] + ([env["PYTHONPATH"]] if env.get("PYTHONPATH") else []))
    t = time.perf_counter()
    subprocess.run(cmd, check=True, env=env, stdout=subprocess.DEVNULL)
    return time.perf_counter() - t


def _side_env(root: Path) -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(root)] + ([env["PYTHONPATH"]] if env.get("PYTHONPATH") else []))
    return env


def scaling_rows(spec: str, data: Path, model: str | None, *, compare: str | None = None, repeats: int = 1) -> dict:
    """Wall time, CPU time and peak RSS of one fresh-process apply of subdivided bench meshes.

    ``spec`` is ``case:level[,case:level...]`` (as :mod:`scaling`'s series, one level each).
    The mesh is subdivided once (``scaling.subdivided``); each row runs ``repeats`` fresh
    processes (``scaling.CHILD``: load, denoise, save) per side, the two sides interleaved
    when ``compare`` names another checkout's folder. Returns ``{"rows": [...]}`` with, per
    row and side, the median seconds and the largest peak RSS.
    """
    sys.path.insert(0, str(ROOT / "benchmarks"))
    import scaling

    manifest = {c["case"]: c for c in json.loads((data / "manifest.json").read_text())["bench"]}
    sides = {"this": ROOT}
    if compare and Path(compare).is_dir():
        sides["other"] = Path(compare).resolve()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for item in spec.split(","):
            case, _, level = item.partition(":")
            mesh = scaling.subdivided(data / manifest[case]["noisy"], int(level or 0), Path(tmp) / f"{case}_{level}.ply")
            runs = {k: [] for k in sides}
            for _ in range(repeats):
                for k, root in sides.items():
                    out = subprocess.run([sys.executable, "-c", scaling.CHILD, str(mesh), str(Path(tmp) / "out.ply"),
                                          model or ""], check=True, env=_side_env(root), capture_output=True, text=True)
                    runs[k].append(json.loads(out.stdout.strip().splitlines()[-1]))
            row = {"case": case, "level": int(level or 0), "faces": runs["this"][0]["faces"]}
            for k, rs in runs.items():
                row[k] = {"seconds": statistics.median(r["seconds"] for r in rs),
                          "cpu_seconds": statistics.median(r["cpu_seconds"] for r in rs),
                          "peak_rss_mb": max(r["peak_rss_mb"] for r in rs), "runs": rs}
            rows.append(row)
    return {"repeats": repeats, "sides": {k: str(v) for k, v in sides.items()}, "rows": rows}


def scaling_markdown(sc: dict) -> str:
    other = "other" in sc["sides"]
    lines = [f"Scaling: one fresh process per run (load, denoise, save; start-up and model load excluded), "
             f"median of {sc['repeats']}; this: {sc['sides']['this']}" + (f", other: {sc['sides']['other']}" if other else "")
             + ". Targets at ~1M faces: <= 15 s, <= 1.5 GB peak RSS.", ""]
    if other:
        lines += ["| mesh | faces | seconds | other | this / other | peak RSS MB | other | this / other |",
                  "|---|---|---|---|---|---|---|---|"]
        for r in sc["rows"]:
            a, b = r["this"], r["other"]
            lines.append(f"| {r['case']} x{r['level']} | {r['faces']:,} | {a['seconds']:.2f} | {b['seconds']:.2f} | "
                         f"{a['seconds'] / b['seconds']:.2f} | {a['peak_rss_mb']:.0f} | {b['peak_rss_mb']:.0f} | "
                         f"{a['peak_rss_mb'] / b['peak_rss_mb']:.2f} |")
    else:
        lines += ["| mesh | faces | seconds | CPU seconds | peak RSS MB |", "|---|---|---|---|---|"]
        for r in sc["rows"]:
            a = r["this"]
            lines.append(f"| {r['case']} x{r['level']} | {r['faces']:,} | {a['seconds']:.2f} | {a['cpu_seconds']:.2f} | "
                         f"{a['peak_rss_mb']:.0f} |")
    return "\n".join(lines)


def batch_throughput(cases: list[dict], data: Path, model: str | None, jobs=(1, 2), per_file: dict | None = None,
                     root: Path = ROOT) -> dict:
    """Wall seconds of ``meshlab-rnn batch`` over the cases' noisy meshes for each ``--jobs``.

    ``per_file``, when given, receives ``{jobs: {case: seconds}}``: each file's own time in the
    batch report (load, denoise, save in a warm worker). ``root``: the checkout that runs.
    """
    base = _cli_command(sys.executable)
    env = _side_env(root)
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        src = Path(tmp) / "in"
        src.mkdir()
        for c in cases:
            shutil.copy(data / c["noisy"], src / f"{c['case']}.ply")
        for j in jobs:
            cmd = base + ["batch", str(src), str(Path(tmp) / f"out{j}"), "--jobs", str(j), "--quiet"]
            cmd += ["--model", model] if model else []
            t = time.perf_counter()
            subprocess.run(cmd, check=True, env=env, stdout=subprocess.DEVNULL)
            out[j] = time.perf_counter() - t
            if per_file is not None:
                report = json.loads((Path(tmp) / f"out{j}" / "meshlab-rnn-report.json").read_text())
                per_file[j] = {Path(f["input"]).stem: f["seconds"] for f in report["files"]}
    return out


def _cli_command(python) -> list[str]:
    """``meshlab-rnn`` as a user runs it: the console script next to ``python``, else ``python -m meshlab_rnn.cli``."""
    script = Path(python).with_name("meshlab-rnn")
    if script.is_file():
        return [str(script)]
    exe = shutil.which("meshlab-rnn") if Path(python) == Path(sys.executable) else None
    return [exe] if exe else [str(python), "-m", "meshlab_rnn.cli"]


# --------------------------------------------------------------------------------------
# The fixed cost of a fresh process
# --------------------------------------------------------------------------------------

#: The floors under ``meshlab-rnn apply``'s start-up, each timed as ``python -c CODE``.
FLOORS = [
    ("python -c pass", "pass"),
    ('python -c "import numpy"', "import numpy"),
    ('python -c "import pymeshlab"', "import pymeshlab"),
    ('python -c "import numpy, scipy.sparse"', "import numpy, scipy.sparse"),
    ('python -c "import numpy, scipy.sparse.linalg, pymeshlab"', "import numpy, scipy.sparse.linalg, pymeshlab"),
    ('python -c "import meshlab_rnn.cli"', "import meshlab_rnn.cli"),
]
#: The floor an ``apply`` process stands on: the libraries it needs, nothing of ours (issue 24).
FLOOR = 'python -c "import numpy, scipy.sparse.linalg, pymeshlab"'
#: The fixed-cost row that is compared with the floor.
FIXED_APPLY = "meshlab-rnn apply, icosphere (320 faces)"

_MODEL_LOAD = """
import sys, time
from meshlab_rnn.meshset_filters import resolve_model
t = time.perf_counter()
resolve_model(sys.argv[1] or None)
print(time.perf_counter() - t)
"""

_WHERE = "import meshlab_rnn, os; print(os.path.dirname(meshlab_rnn.__file__))"


class _Side:
    """An interpreter and a checkout whose fresh processes are timed.

    ``root`` (a folder holding ``meshlab_rnn/``) goes first on ``PYTHONPATH``, so that its code
    runs whatever the interpreter has installed; None runs the interpreter's own installation.
    """

    def __init__(self, python, *, root: Path | None, pycache: str | None, workdir: Path, name: str):
        self.python = str(python)
        self.cli = _cli_command(python)
        self.env = dict(os.environ)
        if root is not None:
            self.env["PYTHONPATH"] = os.pathsep.join([str(root)] + ([self.env["PYTHONPATH"]] if self.env.get("PYTHONPATH") else []))
        if pycache:
            self.env.pop("PYTHONDONTWRITEBYTECODE", None)
            self.env["PYTHONPYCACHEPREFIX"] = str(Path(pycache) / name)
        # run in an empty folder: ``python -c`` puts the working directory first on sys.path,
        # which would import the checkout there instead of the side's own
        self.workdir = workdir
        self.code = self.run([self.python, "-c", _WHERE]).strip()

    def run(self, cmd: list[str]) -> str:
        r = subprocess.run(cmd, env=self.env, cwd=self.workdir, capture_output=True, text=True)
        if r.returncode != 0:
            last = (r.stderr.strip().splitlines() or ["no output"])[-1]
            raise RuntimeError(f"{' '.join(cmd)} exited with {r.returncode}: {last}")
        return r.stdout

    def timed(self, cmd: list[str]) -> float:
        t = time.perf_counter()
        self.run(cmd)
        return time.perf_counter() - t


def fixed_cost(repeats: int, *, model: str | None, compare: str | None = None, meshes=(), pycache: bool = False) -> dict:
    """Median wall seconds of fresh processes: the floors, the model load, ``--version`` and ``apply``.

    Parameters
    ----------
    repeats : int
        Fresh processes per row (after one untimed warm-up round); the rows are interleaved.
    model : str or None
        ``--model`` of the apply rows and the model-load row (None: the shipped default).
    compare : str, optional
        What to time the same rows with: another interpreter (another checkout's environment,
        its own installation), or another checkout's folder (run with this interpreter).
    meshes : sequence of (name, Path)
        Extra meshes for fresh-process ``apply`` rows (the 320-face icosphere always comes first).
    pycache : bool
        Give the processes a bytecode cache (a temporary ``PYTHONPYCACHEPREFIX``) even where
        ``PYTHONDONTWRITEBYTECODE`` is set.

    Returns
    -------
    dict
        ``repeats``, ``bytecode_cache``, ``code`` (the package folder each side imports) and
        ``rows``: ``what``, ``this_s`` / ``this_runs_s`` and, with ``compare``, ``other_s`` /
        ``other_runs_s`` and ``identical`` (apply rows: the two outputs are byte-identical).
    """
    from meshlab_rnn.io import save_mesh
    from meshlab_rnn.synth.shapes import icosphere

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        (tmp / "cwd").mkdir()
        cache = str(tmp / "pycache") if pycache else None
        sides = {"this": _Side(sys.executable, root=ROOT, pycache=cache, workdir=tmp / "cwd", name="this")}
        if compare and Path(compare).is_dir():
            sides["other"] = _Side(sys.executable, root=Path(compare).resolve(), pycache=cache, workdir=tmp / "cwd",
                                   name="other")
        elif compare:
            sides["other"] = _Side(compare, root=None, pycache=cache, workdir=tmp / "cwd", name="other")
        V, F = icosphere(2)
        sphere = save_mesh(tmp / "icosphere_320.ply", V, F)
        if model and Path(model).is_file():  # the processes run in an empty folder
            model = str(Path(model).resolve())
        model_arg = ["--model", model] if model else []
        rows = [(label, "floor", ["-c", code]) for label, code in FLOORS]
        rows.append(("model load (resolve_model, in its own process)", "model", ["-c", _MODEL_LOAD, model or ""]))
        rows.append(("meshlab-rnn --version", "cli", ["--version"]))
        for name, path in [(f"icosphere ({len(F)} faces)", sphere), *meshes]:
            rows.append((f"meshlab-rnn apply, {name}", "apply", Path(path).resolve()))

        def command(k: str, i: int, kind: str, arg):
            side = sides[k]
            if kind in ("floor", "model"):
                return [side.python, *arg]
            if kind == "cli":
                return [*side.cli, *arg]
            out = tmp / f"{k}_{i}{Path(arg).suffix}"
            return [*side.cli, "apply", str(arg), str(out), "--overwrite", "--quiet", *model_arg]

        runs = {(k, i): [] for k in sides for i in range(len(rows))}
        for rnd in range(repeats + 1):  # round 0: warm-up (page cache, numba's and the bytecode cache)
            for i, (_, kind, arg) in enumerate(rows):
                for k, side in sides.items():
                    cmd = command(k, i, kind, arg)
                    if kind == "model":
                        t = float(side.run(cmd).strip().splitlines()[-1])
                    else:
                        t = side.timed(cmd)
                    if rnd:
                        runs[(k, i)].append(t)
        out_rows = []
        for i, (label, kind, arg) in enumerate(rows):
            row = {"what": label}
            for k in sides:
                row[f"{k}_s"] = statistics.median(runs[(k, i)])
                row[f"{k}_runs_s"] = runs[(k, i)]
            if compare and kind == "apply":
                a, b = (tmp / f"{k}_{i}{Path(arg).suffix}" for k in ("this", "other"))
                row["identical"] = a.read_bytes() == b.read_bytes()
            out_rows.append(row)
        return {"repeats": repeats, "bytecode_cache": bool(pycache) or not os.environ.get("PYTHONDONTWRITEBYTECODE"),
                "model": model or "default", "code": {k: s.code for k, s in sides.items()},
                "python": {k: s.python for k, s in sides.items()}, "rows": out_rows}


def fixed_cost_markdown(fc: dict) -> str:
    other = "other" in fc["code"]
    cache = ("on" if fc["bytecode_cache"] else
             "off (PYTHONDONTWRITEBYTECODE is set: every process compiles meshlab_rnn from source)")
    lines = [f"Fixed cost of a fresh process: median of {fc['repeats']} fresh processes per row, interleaved, "
             f"wall-clock seconds; model {fc['model']}; bytecode cache of the package: {cache}.",
             f"This checkout: {fc['code']['this']} ({fc['python']['this']})."]
    if other:
        lines.append(f"Other: {fc['code']['other']} ({fc['python']['other']}).")
    lines.append("")
    if other:
        lines += ["| what | this | other | this / other | same output |", "|---|---|---|---|---|"]
        for r in fc["rows"]:
            same = {True: "yes", False: "**NO**"}.get(r.get("identical"), "")
            lines.append(f"| {r['what']} | {r['this_s']:.3f} | {r['other_s']:.3f} | {r['this_s'] / r['other_s']:.2f} | {same} |")
    else:
        lines += ["| what | seconds |", "|---|---|"]
        lines += [f"| {r['what']} | {r['this_s']:.3f} |" for r in fc["rows"]]
    rows = {r["what"]: r for r in fc["rows"]}
    if FLOOR in rows and FIXED_APPLY in rows:
        for k in ("this", "other") if other else ("this",):
            over = rows[FIXED_APPLY][f"{k}_s"] - rows[FLOOR][f"{k}_s"]
            # the same round's floor and apply ran seconds apart: their difference drifts less with the machine
            paired = statistics.median(a - f for a, f in zip(rows[FIXED_APPLY][f"{k}_runs_s"], rows[FLOOR][f"{k}_runs_s"]))
            lines.append(f"\nFixed cost over the floor ({k}): 320-face apply {rows[FIXED_APPLY][f'{k}_s']:.3f} s - "
                         f"floor ({FLOOR}) {rows[FLOOR][f'{k}_s']:.3f} s = **{over:+.3f} s**; median of the rounds' "
                         f"differences **{paired:+.3f} s** (target <= +0.10, goal +0.05)")
    return "\n".join(lines)


def paper_seconds(tables_path: Path | None, paper_row: str | None) -> float | None:
    """The paper's Table 3 time ("OURS") for a Table 1 row name such as ``"Nicolo (Gaussian 0.1)"``."""
    if not tables_path or not paper_row or not tables_path.is_file():
        return None
    t = json.loads(tables_path.read_text())["seconds"]
    row = t.get(paper_row.split(" (")[0])
    return None if row is None else float(row[t["columns"].index("OURS")])


def bench_case(case: dict, data: Path, *, repeats: int, model, model_name, tables: Path | None, cli: bool) -> dict:
    src = data / case["noisy"]
    runs = defaultdict(list)
    with tempfile.TemporaryDirectory() as tmp, StageTimer() as timer:
        dst, dst2 = Path(tmp) / "out.ply", Path(tmp) / "two_step.ply"
        _apply_once(src, dst, model, timer)  # warm-up: model, caches, page cache
        for _ in range(repeats):
            for k, v in {**_apply_once(src, dst, model, timer), **_two_step_once(src, dst2)}.items():
                runs[k].append(v)
        passes = dict(timer.passes)  # the last apply's (the two-step computes no descriptor)
        cli_s = _cli_once(src, Path(tmp) / "cli.ply", model_name) if cli else None
    med = {k: statistics.median(v) for k, v in runs.items()}
    paper = paper_seconds(tables, case.get("paper_row"))
    return {
        "case": case["case"], "faces": case.get("faces"), "repeats": repeats, "median_s": med,
        "runs_s": dict(runs), "cli_apply_s": cli_s, "paper_s": paper,
        "filter_passes": passes,
        "ratio_two_step": med["apply"] / med["two_step"],
        "ratio_two_step_cpu": med["apply_cpu"] / med["two_step_cpu"],
        "ratio_paper": None if paper is None else med["apply"] / paper,
    }


def _fmt(x, nd=2):
    return "-" if x is None else f"{x:.{nd}f}"


def markdown(results: list[dict], machine: str, repeats: int) -> str:
    stage_keys = []
    for r in results:
        for k in r["median_s"]:
            if k.startswith("stage ") and k not in stage_keys:
                stage_keys.append(k)
    lines = [f"Machine: {machine}. Median of {repeats} runs, wall-clock seconds; CPU: process CPU seconds "
             "(all threads), the steadier figure on a shared machine.", ""]
    lines += ["| case | faces | apply | two-step | apply / two-step | CPU apply / two-step | paper (Table 3) "
              "| apply / paper | CLI apply |", "|---|---|---|---|---|---|---|---|---|"]
    for r in results:
        m = r["median_s"]
        lines.append(f"| {r['case']} | {r['faces']} | {_fmt(m['apply'])} | {_fmt(m['two_step'])} | "
                     f"{_fmt(r['ratio_two_step'])} | {_fmt(m['apply_cpu'])} / {_fmt(m['two_step_cpu'])} = "
                     f"{_fmt(r['ratio_two_step_cpu'])} | {_fmt(r['paper_s'])} | {_fmt(r['ratio_paper'])} | "
                     f"{_fmt(r['cli_apply_s'])} |")
    extra = [k for k in ("route", "gate", "noise estimate") if any(k in r["median_s"] for r in results)]
    final = ["final vertex update"] if any("final vertex update" in r["median_s"] for r in results) else []
    cols = ["load", *extra, *stage_keys, *final, "save"]
    lines += ["", "Stage split (seconds):", "", "| case | " + " | ".join(cols) + " |", "|---" * (len(cols) + 1) + "|"]
    for r in results:
        lines.append(f"| {r['case']} | " + " | ".join(_fmt(r["median_s"].get(k), 3) for k in cols) + " |")
    passes = sorted({k for r in results for k in r.get("filter_passes", {})})
    if passes:  # summed over the descriptors each stage computes (a mixture of separate specialists: both)
        lines += ["", "One-ring filter passes per stage, summed over the descriptors it computes (two specialists' first "
                  "stages read chains of the input computed once: their shared chains count twice here):", "",
                  "| case | " + " | ".join(passes) + " |", "|---" * (len(passes) + 1) + "|"]
        for r in results:
            lines.append(f"| {r['case']} | " + " | ".join(str(r["filter_passes"].get(k, "-")) for k in passes) + " |")
    return "\n".join(lines)


def main(argv=None) -> int:
    default_data = ROOT.parent / "shared" / "data"
    p = argparse.ArgumentParser(prog="benchmarks/speed.py", description=__doc__.split("\n\n")[0])
    p.add_argument("--data", default=str(default_data), help="folder with manifest.json (default ../shared/data)")
    p.add_argument("--cases", help="comma-separated bench case names (default: all)")
    p.add_argument("--repeats", type=int, default=3, help="timed runs per case (median; default 3)")
    p.add_argument("--model", default=None, help="model name or file (default: the shipped default model)")
    p.add_argument("--tables", default=None, help="the paper's tables.json (default ../shared/paper/tables.json)")
    p.add_argument("--no-cli", action="store_true", help="skip the fresh-process `meshlab-rnn apply` run")
    p.add_argument("--batch", action="store_true",
                   help="also time `meshlab-rnn batch` over the cases with --jobs 1 and --jobs 2")
    p.add_argument("--fixed-cost", type=int, default=5, metavar="N",
                   help="fresh processes per row of the fixed-cost section (median; default 5; 0 skips it)")
    p.add_argument("--fixed-cost-only", action="store_true",
                   help="only the fixed-cost section (then --data is needed only with --cases)")
    p.add_argument("--compare", metavar="CHECKOUT|PYTHON",
                   help="fixed-cost section: also time another checkout (a folder, run with this interpreter) or "
                        "another interpreter (e.g. ../main/.venv/bin/python, its own installation), and compare "
                        "the outputs byte for byte (--cases adds an apply row per case)")
    p.add_argument("--bytecode-cache", action="store_true",
                   help="fixed-cost section: let the processes use a bytecode cache (a temporary PYTHONPYCACHEPREFIX) "
                        "even where PYTHONDONTWRITEBYTECODE is set")
    p.add_argument("--scaling", metavar="CASE:LEVEL[,...]",
                   help="also time fresh-process applies of bench meshes subdivided LEVEL times (4x the faces each; "
                        "bunny_hi_n3:2 is 1.1M faces): seconds and peak RSS, next to --compare's checkout when a folder")
    p.add_argument("--scaling-repeats", type=int, default=1, metavar="N", help="runs per --scaling row and side (default 1)")
    p.add_argument("--all", action="store_true",
                   help="everything in one run: the cases, the fixed cost, --batch and --scaling bunny_hi_n3:2 "
                        "(unless given)")
    p.add_argument("--json", help="also write the results to this JSON file")
    args = p.parse_args(argv)
    if args.all:
        args.batch = True
        args.scaling = args.scaling or "bunny_hi_n3:2"
    if args.repeats < 1:
        print("speed.py: error: --repeats must be >= 1", file=sys.stderr)
        return 2
    if args.fixed_cost < 0 or (args.fixed_cost_only and args.fixed_cost < 1):
        print("speed.py: error: --fixed-cost must be >= 0 (>= 1 with --fixed-cost-only)", file=sys.stderr)
        return 2
    if args.compare and not (Path(args.compare).is_file() or (Path(args.compare) / "meshlab_rnn").is_dir()):
        print(f"speed.py: error: --compare {args.compare}: neither an interpreter nor a checkout (a folder with "
              "meshlab_rnn/)", file=sys.stderr)
        return 2
    data = Path(args.data)
    manifest = data / "manifest.json"
    if args.fixed_cost_only and not args.cases:
        cases = []
    elif not manifest.is_file():
        print(f"speed.py: error: no manifest.json in {data}", file=sys.stderr)
        return 2
    else:
        cases = json.loads(manifest.read_text())["bench"]
    if args.cases:
        wanted = args.cases.split(",")
        unknown = sorted(set(wanted) - {c["case"] for c in cases})
        if unknown:
            print(f"speed.py: error: unknown case(s): {', '.join(unknown)}", file=sys.stderr)
            return 2
        cases = [c for c in cases if c["case"] in wanted]
    fc = None
    if args.fixed_cost:
        meshes = [(f"{c['case']} ({c.get('faces', '?')} faces)", data / c["noisy"]) for c in cases] if args.cases else []
        try:
            fc = fixed_cost(args.fixed_cost, model=args.model, compare=args.compare, meshes=meshes,
                            pycache=args.bytecode_cache)
        except RuntimeError as exc:
            print(f"speed.py: error: {exc}", file=sys.stderr)
            return 1
    if args.fixed_cost_only:
        print(fixed_cost_markdown(fc))
        if args.json:
            Path(args.json).write_text(json.dumps({"machine": machine_description(), "fixed_cost": fc}, indent=1))
        return 0
    tables = Path(args.tables) if args.tables else data.parent / "paper" / "tables.json"
    t = time.perf_counter()
    model = mf.resolve_model(args.model)
    model_load = time.perf_counter() - t
    machine = machine_description()
    results = []
    for c in cases:
        r = bench_case(c, data, repeats=args.repeats, model=model, model_name=args.model, tables=tables,
                       cli=not args.no_cli)
        m = r["median_s"]
        print(f"{r['case']}: apply {m['apply']:.2f} s, two-step {m['two_step']:.2f} s "
              f"(x{r['ratio_two_step']:.2f}), paper {_fmt(r['paper_s'])} s", file=sys.stderr, flush=True)
        results.append(r)
    print(markdown(results, machine, args.repeats))
    print(f"\nModel loading (once per process, not in `apply` above): {model_load:.3f} s")
    if fc is not None:
        print("\n" + fixed_cost_markdown(fc))
    batch = None
    if args.batch:
        per_file: dict = {}
        batch = batch_throughput(cases, data, args.model, per_file=per_file)
        print(f"\nBatch over {len(cases)} meshes: --jobs 1 {batch[1]:.2f} s, --jobs 2 {batch[2]:.2f} s, "
              f"throughput x{batch[1] / batch[2]:.2f}")
        if args.compare and Path(args.compare).is_dir():  # the other checkout's batch, right after this one's
            other = batch_throughput(cases, data, args.model, root=Path(args.compare).resolve())
            print(f"Batch of the other checkout ({args.compare}): --jobs 1 {other[1]:.2f} s, --jobs 2 {other[2]:.2f} s; "
                  f"this / other: --jobs 1 {batch[1] / other[1]:.2f}, --jobs 2 {batch[2] / other[2]:.2f}")
        total = sum(r["median_s"]["apply"] for r in results)
        print(f"\nBatch with the default --jobs (1) against the in-process applies: {batch[1]:.2f} s for the whole "
              f"`meshlab-rnn batch` command (worker start included) / {total:.2f} s, the sum of the {len(results)} "
              f"in-process apply medians above = **{batch[1] / total:.2f}** (target <= 1.10)")
        print("\nPer file in the batch (`--jobs 1`, the report's seconds: load, denoise, save in a warm worker) "
              "against the in-process apply above:\n")
        print("| case | batch per file | in-process apply | batch / apply |\n|---|---|---|---|")
        for r in results:
            b, a = per_file[1].get(r["case"]), r["median_s"]["apply"]
            if b is not None:
                print(f"| {r['case']} | {b:.2f} | {a:.2f} | {b / a:.2f} |")
        batch = {"wall_s": batch, "per_file_s": per_file}
    sc = None
    if args.scaling:
        sc = scaling_rows(args.scaling, data, args.model, compare=args.compare, repeats=args.scaling_repeats)
        print("\n" + scaling_markdown(sc))
    if args.json:
        Path(args.json).write_text(json.dumps({"machine": machine, "model": args.model or "default",
                                               "model_load_s": model_load, "results": results, "batch_s": batch,
                                               "fixed_cost": fc, "scaling": sc},
                                              indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
