"""Benchmark every denoiser of the toolkit on clean/noisy pairs; the paper's Tables 1-3 and Figures 9-10.

Runs the learned cascade (the shipped models, or ``--model``), BNF and GNF
(:mod:`meshlab_rnn.classical`, defaults) and PyMeshLab's Laplacian, Taubin and
two-step smoothing (fixed defaults, never tuned per case) on each case, and
scores each output, the noisy input itself and any published peer outputs
shipped with a case with MAE (Eq 14, degrees), vertex Hausdorff (Eq 15-16),
surface-sampled Hausdorff (PyMeshLab) and seconds. Writes
``benchmarks.json``, ``benchmarks.md`` (tables laid out like the paper's, with
the paper's columns next to ours where a case has a ``paper_row``) and
PNG figures under ``images/``.

Cases come from a ``manifest.json`` with a ``bench`` list (the format of the
project's shared data), or from any folder of pairs: ``DIR/<case>/clean.ply``
+ ``noisy.ply`` (+ ``peer_<name>.ply``), or ``DIR/clean/`` + ``DIR/noisy/``
with matching file names.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import logging
import os
import platform
import re
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

# The report (tables, page, figures, pictures) lives in report.py; its names stay importable from here.
from .report import (  # noqa: F401
    DASH,
    FIGURE_CASES,
    PAPER_METHODS,
    RENDER_VIEWS,
    bar_series,
    best_result,
    classical_keys,
    format_cell,
    key_colors,
    lead_table,
    markdown_report,
    metric_table,
    plot_bars,
    plot_histogram,
    plot_sweep,
    pyplot,
    render_comparison,
    rnn_keys,
    seconds_pair,
)

__all__ = [
    "TARGETS",
    "SMOOTHER_DEFAULTS",
    "FIGURE_CASES",
    "Case",
    "Method",
    "discover_cases",
    "build_methods",
    "score_output",
    "evaluate_case",
    "paper_columns",
    "group_means",
    "noise_sweep",
    "lead_table",
    "bar_series",
    "markdown_report",
    "evaluate",
    "add_arguments",
    "run",
]

log = logging.getLogger(__name__)

#: The RNN's MAE targets (degrees) per bench case.
TARGETS = {
    "nicolo_n1": 3.77, "trim-star_n2": 4.06, "bunny_hi_n3": 5.47, "gargoyle_n2": 5.31,
    "fandisk_n2": 1.64, "fandisk_n9": 8.0, "fandisk_n6": 3.95, "rockerarm_n3": 5.07,
    "trim-star_n3": 5.32, "trim-star_n5": 8.0, "pyramid_kinect": 6.17, "fandisk_tgv": 2.07,
    "julius_n2": 6.10,
}

#: Case-name prefixes of the CAD-like (sharp-featured) cases; every other case is organic.
CAD_PREFIXES = ("fandisk", "trim-star", "pyramid")

#: PyMeshLab smoothers and their fixed parameters (PyMeshLab's own defaults, stated explicitly).
SMOOTHER_DEFAULTS = {
    "laplacian": ("apply_coord_laplacian_smoothing", {"stepsmoothnum": 3, "boundary": True, "cotangentweight": True}),
    "taubin": ("apply_coord_taubin_smoothing", {"lambda_": 0.5, "mu": -0.53, "stepsmoothnum": 10}),
    "two_step": ("apply_coord_two_steps_smoothing",
                 {"stepsmoothnum": 3, "normalthr": 60.0, "stepnormalnum": 20, "stepfitnum": 20}),
}

METHOD_CHOICES = ("rnn", "bnf", "gnf", "laplacian", "taubin", "two_step")
PEER_LABELS = {"gcn": "GCN", "tgv": "MeshTGV", "nllr": "NLLR"}
SWEEP_LEVELS = tuple(round(0.1 * k, 1) for k in range(1, 10))
MESH_SUFFIXES = (".ply", ".obj", ".off", ".stl")
METRICS = ("mae", "vertex_hausdorff", "surface_hausdorff", "seconds")


# --------------------------------------------------------------------------------------
# Cases
# --------------------------------------------------------------------------------------


@dataclass
class Case:
    """One benchmark case: a clean mesh, its noisy version (same connectivity) and optional peers."""

    name: str
    clean: Path
    noisy: Path
    level: float | None = None
    noise: str | None = None
    paper_row: str | None = None
    source: str | None = None
    peers: dict = field(default_factory=dict)  # peer name -> Path

    @property
    def group(self) -> str:
        return "cad" if self.name.lower().startswith(CAD_PREFIXES) else "organic"


def _mesh_file(folder: Path, stem: str) -> Path | None:
    for suf in MESH_SUFFIXES:
        p = folder / f"{stem}{suf}"
        if p.is_file():
            return p
    return None


def discover_cases(data, *, cases=None) -> list[Case]:
    """The cases of a data folder.

    Parameters
    ----------
    data : str or os.PathLike
        A folder with ``manifest.json`` (its ``bench`` list), a folder of
        ``<case>/clean.*`` + ``<case>/noisy.*`` sub-folders, a folder with
        ``clean/`` and ``noisy/`` sub-folders of same-named meshes, or one
        folder holding ``clean.*`` and ``noisy.*``.
    cases : iterable of str, optional
        Keep only these case names (in the data's order).

    Returns
    -------
    list of Case

    Raises
    ------
    FileNotFoundError
        If the folder does not exist or holds no case.
    ValueError
        If a requested case is not in the data.
    """
    data = Path(data)
    if not data.is_dir():
        raise FileNotFoundError(f"data folder not found: {data}")
    found: list[Case] = []
    manifest = data / "manifest.json"
    if manifest.is_file():
        spec = json.loads(manifest.read_text())
        for b in spec.get("bench", []):
            peers = {k: data / v for k, v in (b.get("peers") or {}).items()}
            found.append(Case(b["case"], data / b["clean"], data / b["noisy"], b.get("level"), b.get("noise"),
                              b.get("paper_row"), b.get("source"), peers))
    elif (data / "clean").is_dir() and (data / "noisy").is_dir():
        for p in sorted((data / "clean").iterdir()):
            if p.suffix.lower() in MESH_SUFFIXES:
                q = _mesh_file(data / "noisy", p.stem)
                if q is not None:
                    found.append(Case(p.stem, p, q))
    elif _mesh_file(data, "clean") and _mesh_file(data, "noisy"):
        found.append(Case(data.name, _mesh_file(data, "clean"), _mesh_file(data, "noisy"),
                          peers=_peers_in(data)))
    else:
        for d in sorted(p for p in data.iterdir() if p.is_dir()):
            c, n = _mesh_file(d, "clean"), _mesh_file(d, "noisy")
            if c and n:
                found.append(Case(d.name, c, n, peers=_peers_in(d)))
    if not found:
        raise FileNotFoundError(
            f"no cases in {data}: expected manifest.json, <case>/clean.ply + noisy.ply, or clean/ + noisy/"
        )
    if cases:
        want = list(dict.fromkeys(cases))
        names = [c.name for c in found]
        missing = [w for w in want if w not in names]
        if missing:
            raise ValueError(f"unknown case(s) {', '.join(missing)}; the data has: {', '.join(names)}")
        found = [c for c in found if c.name in want]
    return found


def _peers_in(folder: Path) -> dict:
    return {p.stem[5:]: p for p in sorted(folder.glob("peer_*")) if p.suffix.lower() in MESH_SUFFIXES}


# --------------------------------------------------------------------------------------
# Methods
# --------------------------------------------------------------------------------------


@dataclass
class Method:
    """A denoiser: ``fn(V, F) -> (V_new, normals or None)``."""

    key: str
    label: str
    kind: str  # "rnn", "classical" or "pymeshlab"
    fn: Callable
    params: dict = field(default_factory=dict)
    description: str = ""
    #: ``oracle(V_noisy, F, N_true) -> V``: the method's own vertex update fed the true normals, or None.
    oracle: Callable | None = None


def _smoother(filter_name: str, params: dict):
    def fn(V, F):
        from .io import meshset_from_arrays

        ms = meshset_from_arrays((V, F))
        getattr(ms, filter_name)(**params)
        out = np.array(ms.current_mesh().vertex_matrix(), dtype=np.float64)
        if out.shape != V.shape:
            raise RuntimeError(f"{filter_name} changed the vertex count ({V.shape[0]} -> {out.shape[0]})")
        return out, None

    return fn


def _model_key(spec) -> tuple[str, str]:
    if spec is None or spec == "default":
        return "rnn", "RNN"
    name = Path(str(spec)).stem if str(spec).endswith(".npz") or "/" in str(spec) else str(spec)
    slug = re.sub(r"[^A-Za-z0-9]+", "_", name).strip("_").lower() or "model"
    return f"rnn_{slug}", f"RNN ({name})"


def _model_digest(spec) -> str | None:
    """SHA-256 of a shipped model's or a model path's file (None for in-memory models)."""
    import hashlib

    from .models import available_models, model_path

    try:
        if spec is None or (isinstance(spec, str) and spec in available_models()):
            data = model_path("default" if spec is None else spec).read_bytes()
        elif isinstance(spec, (str, os.PathLike)) and Path(spec).is_file():
            data = Path(spec).read_bytes()
        else:
            return None
    except OSError:
        return None
    return hashlib.sha256(data).hexdigest()


def default_models() -> list:
    """The shipped models to evaluate: ``default`` (when shipped) and ``scan`` (when shipped)."""
    from .models import available_models

    names = available_models()
    return [n for n in ("default", "scan") if n in names]


#: What a benchmark case may fail with and still let the others run: invalid or unreadable
#: input (MeshValidationError and ModelError are ValueErrors), I/O, memory, a numerical failure.
CASE_ERRORS = (ValueError, OSError, MemoryError, ArithmeticError, RuntimeError)


def _card_summary(model) -> dict:
    """Stage count and parameters of a cascade, per specialist for a routed model (for the report)."""
    card = model.model_card() if hasattr(model, "model_card") else {}
    if "experts" in card:
        return {"experts": {k: {"n_stages": len(c["stages"]), "params": c["params"]} for k, c in card["experts"].items()}}
    if "stages" in card:
        return {"n_stages": len(card["stages"]), "params": card.get("params", {})}
    return {}


def build_methods(methods=None, models=None) -> list[Method]:
    """The denoisers to run, in table order.

    Parameters
    ----------
    methods : iterable of str, optional
        Subset of ``rnn, bnf, gnf, laplacian, taubin, two_step``; default all.
    models : list, optional
        Models for ``rnn``: names, ``.npz`` paths or loaded ``CascadeDenoiser``
        objects; default :func:`default_models`. With no model available the
        RNN is left out (with a warning).

    Returns
    -------
    list of Method

    Raises
    ------
    ValueError
        On an unknown method.
    meshlab_rnn.cascade.ModelError
        If a model cannot be loaded.
    """
    from .classical import denoise_bnf, denoise_gnf
    from .models import load_model

    methods = list(METHOD_CHOICES if not methods else methods)
    bad = [m for m in methods if m not in METHOD_CHOICES]
    if bad:
        raise ValueError(f"unknown method(s) {', '.join(bad)}; choose from {', '.join(METHOD_CHOICES)}")
    out: list[Method] = []
    if "rnn" in methods:
        specs = default_models() if models is None else list(models)
        if not specs:
            log.warning("no shipped RNN model (meshlab_rnn/models/*.npz) and no --model given: the RNN is left out")
        seen = set()
        for spec in specs:
            model = load_model(None if spec == "default" else spec)
            key, label = _model_key(spec if not hasattr(spec, "denoise") else f"model{len(seen)}")
            while key in seen:
                key, label = key + "_", label + "'"
            seen.add(key)

            def fn(V, F, _m=model):
                return _m.denoise(V, F, return_normals=True)

            card: dict = {}
            digest = _model_digest(spec)
            if digest:
                card["sha256"] = digest
            card.update(_card_summary(model))
            out.append(Method(key, label, "rnn", fn, {"model": str(spec)} | card,
                              "learned cascade (RNN normal regression stages + the model's vertex update)",
                              oracle=getattr(model, "update_to", None)))
    classical = dict(sigma_s=1.0, sigma_r=0.35, normal_iterations=20, vertex_iterations=10, ring=1)
    if "bnf" in methods:
        out.append(Method("bnf", "BNF", "classical", lambda V, F: (denoise_bnf(V, F), None), classical,
                          "bilateral normal filtering + Eq 13 (meshlab_rnn.classical.denoise_bnf defaults)"))
    if "gnf" in methods:
        gnf = dict(sigma_s=1.0, sigma_r=0.35, normal_iterations=20, vertex_iterations=10, radius=2.0)
        out.append(Method("gnf", "GNF", "classical", lambda V, F: (denoise_gnf(V, F), None), gnf,
                          "guided mesh normal filtering (Zhang et al. 2015) with Eq 13 after each pass "
                          "(meshlab_rnn.classical.denoise_gnf, GuidedDenoising's defaults)"))
    labels = {"laplacian": "Laplacian", "taubin": "Taubin", "two_step": "Two-step"}
    for k in ("laplacian", "taubin", "two_step"):
        if k in methods:
            name, params = SMOOTHER_DEFAULTS[k]
            out.append(Method(k, labels[k], "pymeshlab", _smoother(name, params), dict(params),
                              f"PyMeshLab {name}"))
    return out


# --------------------------------------------------------------------------------------
# Scoring (array core)
# --------------------------------------------------------------------------------------


def score_output(V, F, V_clean, *, surface: bool = True, samples: int | None = None) -> dict:
    """MAE (degrees), vertex Hausdorff and surface Hausdorff of ``V`` against ``V_clean`` (same ``F``).

    Returns
    -------
    dict with ``mae``, ``vertex_hausdorff``, ``surface_hausdorff`` (None without ``surface``)
    """
    from .metrics import mean_angular_error, surface_hausdorff, vertex_hausdorff

    return {
        "mae": mean_angular_error(V, F, V_clean),
        "vertex_hausdorff": vertex_hausdorff(V, V_clean),
        "surface_hausdorff": surface_hausdorff(V, F, V_clean, F, samples=samples) if surface else None,
    }


def evaluate_case(V_clean, V_noisy, F, methods, *, peers=None, surface: bool = True, samples=None,
                  keep=False) -> tuple[dict, dict]:
    """Run and score every method on one case.

    Parameters
    ----------
    V_clean, V_noisy : array_like, shape (n, 3)
    F : array_like, shape (m, 3)
        The shared connectivity.
    methods : list of Method
    peers : dict, optional
        Published outputs ``{name: V (n, 3)}`` on the same connectivity.
    surface : bool
        Also the PyMeshLab surface-sampled Hausdorff.
    samples : int, optional
        Surface samples per direction (default the metric's own).
    keep : bool
        Return the output vertex arrays too.

    Returns
    -------
    results : dict
        ``{key: {mae, vertex_hausdorff, surface_hausdorff, seconds[, mae_normals]}}``
        for ``clean`` (the reference against itself), ``noisy``, each peer
        (``peer_<name>``) and each method.
    outputs : dict
        ``{key: V}`` when ``keep`` (else empty), and ``key + ":normals"`` for the RNN.

    Raises
    ------
    MeshValidationError
        If the arrays are invalid or of different sizes.
    """
    from .geometry import face_normals
    from .metrics import normal_angular_errors
    from .validation import MeshValidationError, check_mesh

    V_clean, F = check_mesh(V_clean, F, v_name="V_clean")
    V_noisy, _ = check_mesh(V_noisy, F, v_name="V_noisy")
    if V_noisy.shape != V_clean.shape:
        raise MeshValidationError(f"V_noisy has shape {V_noisy.shape} but V_clean has shape {V_clean.shape}")
    res: dict = {}
    outs: dict = {}
    res["clean"] = dict(score_output(V_clean, F, V_clean, surface=surface, samples=samples), seconds=None)
    res["noisy"] = dict(score_output(V_noisy, F, V_clean, surface=surface, samples=samples), seconds=None)
    if keep:
        outs["clean"], outs["noisy"] = V_clean, V_noisy
    for name, Vp in (peers or {}).items():
        Vp = np.asarray(Vp, dtype=np.float64)
        if Vp.shape != V_clean.shape:
            log.warning("peer %s has %s vertices, the clean mesh %s: skipped", name, Vp.shape, V_clean.shape)
            continue
        res[f"peer_{name}"] = dict(score_output(Vp, F, V_clean, surface=surface, samples=samples), seconds=None)
        if keep:
            outs[f"peer_{name}"] = Vp
    N_clean = face_normals(V_clean, F)
    for m in methods:
        t0 = time.perf_counter()
        V_out, N = m.fn(V_noisy, F)
        sec = time.perf_counter() - t0
        r = score_output(V_out, F, V_clean, surface=surface, samples=samples)
        r["seconds"] = sec
        if N is not None:
            r["mae_normals"] = float(normal_angular_errors(N, N_clean).mean())
            if keep:
                outs[m.key + ":normals"] = N
        if m.oracle is not None:
            # What the vertex update reaches from the true normals: a bound on the final mesh.
            r["mae_oracle"] = score_output(m.oracle(V_noisy, F, N_clean), F, V_clean, surface=False)["mae"]
        res[m.key] = r
        if keep:
            outs[m.key] = V_out
        log.info("  %-12s MAE %7.3f deg  H %.4g  %.2f s", m.label, r["mae"], r["vertex_hausdorff"], sec)
    return res, outs


def paper_columns(tables: dict | None, row: str | None) -> dict | None:
    """The paper's Tables 1-3 numbers for an exact ``paper_row``, or None.

    Returns
    -------
    dict or None
        ``{"row", "mae": {method: v}, "hausdorff": {...}, "seconds": {...}}``.
    """
    if not tables or not row or row not in tables.get("mae_deg", {}):
        return None
    methods = tables["methods"]
    out = {"row": row, "mae": dict(zip(methods, tables["mae_deg"][row]))}
    h = tables.get("hausdorff", {}).get(row)
    out["hausdorff"] = dict(zip(methods, h)) if h else {}
    sec = tables.get("seconds", {})
    short = row.split(" (")[0]
    if short in sec:
        vals = dict(zip(sec["columns"], sec[short]))
        alias = {"OURS": ("OURS", "Ours")}
        out["seconds"] = {}
        for m in methods:
            for name in alias.get(m, (m,)):
                if name in vals:
                    out["seconds"][m] = vals[name]
                    break
        out["size"] = {k: vals[k] for k in ("vertices", "faces", "edges") if k in vals}
    else:
        out["seconds"] = {}
    return out


def group_means(cases: list[dict], keys: list[str], metric: str = "mae") -> dict:
    """Mean of ``metric`` per method over the CAD and the organic cases.

    A method missing on some case of a group gets None for that group.

    Returns
    -------
    dict ``{"cad": {key: mean or None}, "organic": {...}}`` plus ``n_cad``, ``n_organic``.
    """
    out: dict = {}
    for g in ("cad", "organic"):
        rows = [c for c in cases if c.get("group") == g and "results" in c]
        out[f"n_{g}"] = len(rows)
        out[g] = {}
        for k in keys:
            vals = [c["results"].get(k, {}).get(metric) for c in rows]
            out[g][k] = float(np.mean(vals)) if rows and all(v is not None for v in vals) else None
    return out


def noise_sweep(V, F, methods, *, levels=SWEEP_LEVELS, seed: int = 1000) -> dict:
    """MAE of each method against Gaussian noise level on one clean mesh (evaluation only).

    Level ``levels[i]`` uses noise seed ``seed + i`` (normal direction, std =
    level x mean edge length).

    Returns
    -------
    dict ``{"levels": [...], "seeds": [...], "mae": {key: [...]}}`` (``noisy`` included).
    """
    from .metrics import mean_angular_error
    from .noise import gaussian_noise

    out = {"levels": list(levels), "seeds": [seed + i for i in range(len(levels))], "mae": {"noisy": []}}
    for m in methods:
        out["mae"][m.key] = []
    for i, lv in enumerate(levels):
        Vn = gaussian_noise(V, F, level=lv, seed=seed + i)
        out["mae"]["noisy"].append(mean_angular_error(Vn, F, V))
        for m in methods:
            out["mae"][m.key].append(mean_angular_error(m.fn(Vn, F)[0], F, V))
        log.info("  sweep level %.1f: %s", lv, ", ".join(f"{k} {v[-1]:.2f}" for k, v in out["mae"].items()))
    return out


# --------------------------------------------------------------------------------------
# The file layer
# --------------------------------------------------------------------------------------


def machine_description() -> str:
    """CPU model, cores available, OS, Python and numpy versions, for benchmark reports."""
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover
        cores = os.cpu_count()
    return (f"{cpu}, {cores}-core CPU, no GPU used, {platform.system()} {platform.release()}, "
            f"Python {platform.python_version()}, numpy {np.__version__}")


CAVEATS = [
    "The paper's columns are the paper's numbers on the paper's data (its Tables 1-3); ours are measured here, "
    "on this data set, on this machine.",
    "The Boy (Kinect V1) scan of the paper is not publicly available: its rows are not reproduced.",
    "`pyramid_kinect` is a Kinect pyramid scan with 6,627 vertices (the paper's has 6,915).",
    "`rockerarm_n3` is a 10,044-vertex tessellation of the rocker arm (the paper's has 9,413).",
    "The noise of `gargoyle_n2`, `fandisk_n2`, `fandisk_n9` and `rockerarm_n3` was generated for this set with "
    "fixed seeds; the other Gaussian cases carry the published noisy meshes.",
    "No model was trained on, or tuned against, any bench case or any mesh of the same objects.",
]


def _load_tables(path) -> dict | None:
    if path is None:
        return None
    p = Path(path)
    if not p.is_file():
        return None
    return json.loads(p.read_text())


def _run_case(case: Case, meth, report, labels, descriptions, samples, keep):
    """Load one case (clean, noisy, peers) and run :func:`evaluate_case` on it."""
    from .meshset_filters import load_arrays

    Vc, Fc = load_arrays(case.clean)
    Vn, Fn = load_arrays(case.noisy)
    if Vc.shape != Vn.shape or not np.array_equal(Fc, Fn):
        raise ValueError(f"clean ({case.clean.name}) and noisy ({case.noisy.name}) connectivity differ")
    peers = {}
    for pname, ppath in case.peers.items():
        Vp, Fp = load_arrays(ppath)
        if Vp.shape != Vc.shape or not np.array_equal(Fp, Fc):
            log.warning("%s: peer %s has another connectivity: skipped", case.name, pname)
            continue
        peers[pname] = Vp
        key = f"peer_{pname}"
        if key not in report["peer_keys"]:
            report["peer_keys"].append(key)
            lab = PEER_LABELS.get(pname, pname)
            labels[key] = f"{lab} (published)"
            descriptions[key] = f"the published output of {lab} on exactly this noisy input (`peer_{pname}.ply`)"
    results, outs = evaluate_case(Vc, Vn, Fc, meth, peers=peers, samples=samples, keep=keep)
    return Vc, Fc, results, outs


def evaluate(data, out, *, methods=None, models=None, cases=None, tables="auto", quick: bool = False,
             images: bool = True, render_cases=None, sweep_case=None, histogram_case=None,
             command: str | None = None, markdown_name: str = "benchmarks.md",
             json_name: str = "benchmarks.json") -> dict:
    """Run the whole benchmark and write ``out/benchmarks.{json,md}`` and ``out/images/*.png``.

    Parameters
    ----------
    data : path
        See :func:`discover_cases`.
    out : path
        Output folder (created).
    methods, models : see :func:`build_methods`.
    cases : list of str, optional
        Case names to keep.
    tables : path, "auto" or None
        The paper's ``tables.json``; "auto": ``data/../paper/tables.json`` when present.
    quick : bool
        Small figures, a two-level noise sweep and fewer surface samples (for tests).
    images : bool
        Write the figures and pictures.
    render_cases : list of str, optional
        Cases to picture; default those of :data:`FIGURE_CASES` present, else the first case.
    sweep_case, histogram_case : str, optional
        Case whose clean mesh is swept over noise levels (default the first
        ``fandisk*``, else the first case) and case of the error histogram
        (default ``fandisk_n2``, else the first case).

    Returns
    -------
    dict
        The report written to the JSON.
    """
    t_start = time.perf_counter()
    data, out = Path(data), Path(out)
    case_list = discover_cases(data, cases=cases)
    if tables == "auto":
        tables = data.parent / "paper" / "tables.json"
    tab = _load_tables(tables)
    meth = build_methods(methods, models)
    names = [c.name for c in case_list]
    if render_cases is None:
        render_cases = [c for c in FIGURE_CASES if c in names] or names[:1]
    render_cases = [c for c in render_cases if c in names]
    if sweep_case is None:
        sweep_case = next((n for n in names if n.startswith("fandisk")), names[0])
    if histogram_case is None:
        histogram_case = "fandisk_n2" if "fandisk_n2" in names else names[0]
    samples = 4000 if quick else None
    out.mkdir(parents=True, exist_ok=True)
    report = _new_report(meth, data=data, tables=tables, tab=tab, quick=quick, command=command)
    rnn_methods = [m.key for m in meth if m.kind == "rnn"]
    kept = _score_cases(report, case_list, meth, tab=tab, samples=samples, keep_for=set(render_cases) | {histogram_case},
                        rnn_methods=rnn_methods)
    ok = [c for c in report["cases"] if "results" in c]
    _summarise(report, ok, rnn_methods)
    if images and ok:
        _draw_figures(report, out, case_list, meth, kept, quick=quick, sweep_case=sweep_case,
                      histogram_case=histogram_case, render_cases=render_cases, rnn_methods=rnn_methods)
    report["wall_seconds"] = time.perf_counter() - t_start
    (out / json_name).write_text(json.dumps(report, indent=1, default=_json_default) + "\n")
    (out / markdown_name).write_text(markdown_report(report, command=command))
    return report


def _new_report(meth, *, data: Path, tables, tab, quick: bool, command) -> dict:
    """The report before any case ran: the methods' keys, labels, descriptions and parameters, the machine."""
    labels = {"clean": "clean", "noisy": "noisy"}
    descriptions = {"noisy": "the noisy input itself", "clean": "the clean mesh against itself (sanity check: 0)"}
    params = {}
    for m in meth:
        labels[m.key] = m.label
        descriptions[m.key] = m.description + (f", parameters {json.dumps({k: v for k, v in m.params.items() if k != 'params'}, default=str)}"
                                               if m.kind != "rnn" else f", model `{m.params.get('model')}`"
                                               + (f" (sha256 {m.params['sha256'][:12]}…)" if m.params.get("sha256") else ""))
        params[m.key] = m.params
    return {
        "generated": _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
        "machine": machine_description(),
        "command": command,
        "data": str(data),
        "tables": str(tables) if tab else None,
        "quick": bool(quick),
        "method_keys": [m.key for m in meth],
        "kinds": {m.key: m.kind for m in meth},
        "peer_keys": [],
        "labels": labels,
        "descriptions": descriptions,
        "params": params,
        "targets": dict(TARGETS),
        "caveats": CAVEATS,
        "cases": [],
        "failed": [],
        "images": {},
    }


def _score_cases(report: dict, case_list, meth, *, tab, samples, keep_for: set, rnn_methods: list) -> dict:
    """Run and score every case into ``report["cases"]`` (a failed case is recorded in ``report["failed"]``).

    Returns
    -------
    dict
        ``{case name: (V_clean, F, outputs)}`` of the cases in ``keep_for`` that ran: what the
        pictures and the histogram draw.
    """
    labels, descriptions = report["labels"], report["descriptions"]
    kept: dict = {}
    for case in case_list:
        log.info("case %s", case.name)
        t0 = time.perf_counter()
        rec = {"case": case.name, "group": case.group, "noise": case.noise, "level": case.level,
               "paper_row": case.paper_row, "source": case.source}
        try:
            Vc, Fc, results, outs = _run_case(case, meth, report, labels, descriptions, samples, case.name in keep_for)
        except CASE_ERRORS as exc:
            # One broken case (a bad file, a refused mesh, a failed solve) is recorded in the report and the
            # benchmark goes on; it is not retried, which would hide a flaky failure and time a warmer
            # second run. A programming error (TypeError, KeyError ...) stops the benchmark.
            log.error("case %s failed: %s: %s", case.name, type(exc).__name__, exc, exc_info=log.isEnabledFor(logging.DEBUG))
            rec["error"] = f"{type(exc).__name__}: {' '.join(str(exc).split())}"
            report["failed"].append({"case": case.name, "error": rec["error"]})
            report["cases"].append(rec)
            continue
        rec.update(faces=int(Fc.shape[0]), vertices=int(Vc.shape[0]),
                   diag=float(np.linalg.norm(np.ptp(Vc, axis=0))), results=results)
        rec["paper"] = paper_columns(tab, case.paper_row)
        if rnn_methods and case.name in TARGETS:
            mae = results[rnn_methods[0]]["mae"]
            rec["target"] = {"method": rnn_methods[0], "target": TARGETS[case.name], "mae": mae,
                             "met": bool(mae <= TARGETS[case.name])}
            for k in rnn_methods[1:]:
                rec["target"][f"met_{k}"] = bool(results[k]["mae"] <= TARGETS[case.name])
        rec["case_seconds"] = time.perf_counter() - t0
        report["cases"].append(rec)
        if outs:
            kept[case.name] = (Vc, Fc, outs)
    return kept


def _summarise(report: dict, ok: list, rnn_methods: list) -> None:
    """Add the group means (MAE, with the RNN normals and oracle; vertex Hausdorff) and the targets' summary."""
    all_keys = ["noisy"] + report["method_keys"] + report["peer_keys"]
    gm = group_means(ok, all_keys, "mae")
    for g in ("cad", "organic"):
        for what in ("normals", "oracle"):
            gm[f"{g}_{what}"] = {}
            for k in rnn_methods:
                vals = [c["results"][k].get(f"mae_{what}") for c in ok if c["group"] == g]
                gm[f"{g}_{what}"][k] = float(np.mean(vals)) if vals and None not in vals else None
    report["group_means"] = gm
    report["group_means_hausdorff"] = group_means(ok, all_keys, "vertex_hausdorff")
    tg = [c for c in ok if c.get("target")]
    if tg:
        report["targets_summary"] = {
            "method": rnn_methods[0], "total": len(tg), "met": sum(c["target"]["met"] for c in tg),
            "met_cases": [c["case"] for c in tg if c["target"]["met"]],
            "missed_cases": [c["case"] for c in tg if not c["target"]["met"]],
        }


def _draw_figures(report: dict, out: Path, case_list, meth, kept: dict, *, quick: bool, sweep_case, histogram_case,
                  render_cases, rnn_methods: list) -> None:
    """Draw the figures under ``out/images`` (bars, noise sweep, histogram, pictures) into ``report["images"]``."""
    from .meshset_filters import load_arrays

    img_dir = out / "images"
    labels = report["labels"]
    imgs = report["images"]
    imgs["mae_bars"] = plot_bars(report, "mae", img_dir / "bench_mae.png").relative_to(out).as_posix()
    imgs["hausdorff_bars"] = plot_bars(report, "vertex_hausdorff", img_dir / "bench_hausdorff.png",
                                       relative=True).relative_to(out).as_posix()
    sc = next(c for c in case_list if c.name == sweep_case)
    Vs, Fs = load_arrays(sc.clean)
    log.info("noise sweep on %s", sc.name)
    levels = (0.2, 0.6) if quick else SWEEP_LEVELS
    sw = noise_sweep(Vs, Fs, meth, levels=levels)
    sw["case"] = sc.name
    report["noise_sweep"] = sw
    imgs["noise_sweep"] = plot_sweep(sw, labels, img_dir / "noise_sweep.png").relative_to(out).as_posix()
    if histogram_case in kept:
        from .metrics import angular_errors

        Vc, Fc, outs = kept[histogram_case]
        errs = {k: angular_errors(outs[k], Fc, Vc) for k in ["noisy"] + report["method_keys"] if k in outs}
        errs = {k: e[np.isfinite(e)] for k, e in errs.items()}  # faces without a reference normal are not scored
        report["histogram_case"] = histogram_case
        imgs["error_histogram"] = plot_histogram(
            errs, labels, histogram_case, img_dir / f"error_hist_{histogram_case}.png"
        ).relative_to(out).as_posix()
    imgs["renders"] = {}
    for name in render_cases:
        if name not in kept:
            continue
        Vc, Fc, outs = kept[name]
        # Laplacian and Taubin first among the methods: what PyMeshLab users run today
        cols = [(labels[k], outs[k]) for k in ["noisy", "laplacian", "taubin", "bnf", "gnf"] + rnn_methods[:1]
                + report["peer_keys"] if k in outs]
        log.info("rendering %s", name)
        p = render_comparison(Vc, Fc, cols, img_dir / f"render_{name}.png", case=name, panel=120 if quick else 190)
        imgs["renders"][name] = p.relative_to(out).as_posix()


def _json_default(o):
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


# --------------------------------------------------------------------------------------
# Command line (the ``meshlab-rnn benchmark`` subcommand and benchmarks/evaluate.py)
# --------------------------------------------------------------------------------------


def _csv(s: str) -> list[str]:
    return [x for x in re.split(r"[,\s]+", s.strip()) if x]


def add_arguments(parser: argparse.ArgumentParser, *, default_data: str | None = None) -> None:
    """Add the benchmark's options to ``parser``."""
    parser.add_argument("--data", metavar="DIR", default=default_data, required=default_data is None,
                        help="manifest folder (manifest.json with a 'bench' list, e.g. ../shared/data) or a folder "
                             "of pairs: DIR/<case>/clean.ply + noisy.ply, or DIR/clean/ + DIR/noisy/")
    parser.add_argument("--out", metavar="DIR", default="benchmark-results",
                        help="output folder for benchmarks.json, benchmarks.md and images/ (default: benchmark-results)")
    parser.add_argument("--methods", type=_csv, metavar="LIST", default=None,
                        help=f"comma-separated subset of {','.join(METHOD_CHOICES)} (default: all)")
    parser.add_argument("--cases", type=_csv, metavar="LIST", default=None,
                        help="comma-separated case names (default: every case)")
    parser.add_argument("--model", action="append", metavar="NAME|PATH", default=None,
                        help="RNN model name or .npz path, repeatable (default: the shipped 'default' and 'scan' models)")
    parser.add_argument("--tables", metavar="PATH", default="auto",
                        help="the paper's tables.json (default: DATA/../paper/tables.json when present)")
    parser.add_argument("--render-cases", type=_csv, metavar="LIST", default=None,
                        help="cases to picture (default: those of the paper's Figures 3-8 present, else the first)")
    parser.add_argument("--sweep-case", metavar="CASE", default=None,
                        help="case whose clean mesh the noise-level sweep uses (default: the first fandisk*)")
    parser.add_argument("--no-images", action="store_true", help="tables and JSON only")
    parser.add_argument("--quick", action="store_true",
                        help="small figures, a 2-level noise sweep, fewer Hausdorff samples (for tests)")


def run(args) -> int:
    """Run the benchmark from parsed arguments; returns the exit code (1 if a case failed)."""
    t0 = time.perf_counter()
    quiet = getattr(args, "quiet", False)
    cmd = getattr(args, "benchmark_command", None) or getattr(args, "command_line", None)
    rep = evaluate(
        args.data, args.out, methods=args.methods, models=args.model, cases=args.cases,
        tables=None if args.tables in ("", "none") else args.tables, quick=args.quick,
        images=not args.no_images, render_cases=args.render_cases, sweep_case=args.sweep_case,
        command=cmd,
    )
    if not quiet:
        out = Path(args.out)
        keys = rep["method_keys"] + rep["peer_keys"]
        print(f"{len(rep['cases'])} case(s), {len(rep['failed'])} failed, {time.perf_counter() - t0:.1f} s; "
              f"wrote {out / 'benchmarks.md'} and {out / 'benchmarks.json'}")
        for c in rep["cases"]:
            if "results" in c:
                cells = ", ".join(f"{rep['labels'][k]} {c['results'][k]['mae']:.2f}" for k in keys if k in c["results"])
                print(f"  {c['case']}: noisy {c['results']['noisy']['mae']:.2f}, {cells}")
    for f in rep["failed"]:
        print(f"meshlab-rnn: error: case {f['case']} failed: {f['error']}", file=sys.stderr)
    return 1 if rep["failed"] else 0
