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
import math
import os
import platform
import re
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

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

#: The paper's visual comparisons (Figures 3-8) that a bench case reproduces.
FIGURE_CASES = {
    "nicolo_n1": "Figure 3", "bunny_hi_n3": "Figure 4", "trim-star_n5": "Figure 5",
    "pyramid_kinect": "Figure 7", "fandisk_n9": "Figure 8",
}

#: Picture views chosen by eye for objects whose automatic view shows a dull side (by case-name
#: prefix; pictures only, no effect on any number).
RENDER_VIEWS = {"fandisk": {"view": (0.36, 0.75, -0.80), "up": (0.0, 1.0, 0.0)}}

PAPER_METHODS = ("BNF", "GNF", "L0", "CNR", "RFD", "DNF", "GCN", "OURS")
METHOD_CHOICES = ("rnn", "bnf", "gnf", "laplacian", "taubin", "two_step")
PEER_LABELS = {"gcn": "GCN", "tgv": "MeshTGV", "nllr": "NLLR"}
SWEEP_LEVELS = tuple(round(0.1 * k, 1) for k in range(1, 10))
MESH_SUFFIXES = (".ply", ".obj", ".off", ".stl")
METRICS = ("mae", "vertex_hausdorff", "surface_hausdorff", "seconds")
DASH = "—"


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
# Markdown
# --------------------------------------------------------------------------------------


def _fmt(v, kind: str) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return DASH
    if kind == "mae":
        return f"{v:.3f}"
    if kind == "seconds":
        return f"{v:.2f}"
    return f"{v:#.4g}"


def _table(report: dict, metric: str, paper_key: str | None, *, normals: bool = False, targets: bool = False,
           means: bool = False) -> str:
    """One Markdown table: rows = cases, columns = noisy, our methods, peers, paper's columns."""
    labels = report["labels"]
    ours = [k for k in report["method_keys"]]
    peers = report["peer_keys"]
    rnn_keys = [k for k in ours if k.startswith("rnn")]
    has_paper = paper_key is not None and any(c.get("paper") for c in report["cases"])
    cols: list[tuple[str, str, str]] = []  # (header, source, key)
    if metric != "seconds":
        cols.append(("noisy", "ours", "noisy"))
    for k in ours:
        if normals and k in rnn_keys:
            cols.append((f"{labels[k]} normals", "normals", k))
        cols.append((labels[k], "ours", k))
        if normals and k in rnn_keys:
            cols.append((f"{labels[k]} oracle", "oracle", k))
        if targets and rnn_keys and k == rnn_keys[0]:
            cols.append((f"{labels[k]} target", "target", k))
    for k in peers if metric != "seconds" else ():  # published outputs have no timing
        cols.append((labels[k], "ours", k))
    if has_paper:
        for m in PAPER_METHODS:
            cols.append((f"paper {m}", "paper", m))
    head = "| case | faces | " + " | ".join(h for h, _, _ in cols) + " |"
    align = "|---|---:|" + "|".join(":---:" if s == "target" else "---:" for _, s, _ in cols) + "|"
    lines = [head, align]
    for c in report["cases"]:
        if "results" not in c:
            lines.append(f"| {c['case']} | {DASH} | " + " | ".join(["failed: " + c.get("error", "")] + [""] * (len(cols) - 1)) + " |")
            continue
        vals = []
        for h, src, k in cols:
            if src == "ours":
                v = c["results"].get(k, {}).get(metric)
            elif src == "normals":
                v = c["results"].get(k, {}).get("mae_normals")
            elif src == "oracle":
                v = c["results"].get(k, {}).get("mae_oracle")
            elif src == "paper":
                v = ((c.get("paper") or {}).get(paper_key) or {}).get(k)
            else:
                v = None
            vals.append(v)
        # best over the methods' outputs (not the noisy input, not the RNN's normals, not the target)
        comp = [v for (h, s, k), v in zip(cols, vals) if v is not None and (s == "paper" or (s == "ours" and k != "noisy"))]
        best = min(comp) if comp else None
        cells = []
        for (h, s, k), v in zip(cols, vals):
            if s == "target":
                t = c.get("target")
                if t is None:
                    cells.append(DASH)
                else:
                    cells.append(f"{t['target']:.2f} {'met' if t['met'] else 'not met'}")
                continue
            txt = _fmt(v, metric)
            if v is not None and best is not None and v == best and (s == "paper" or (s == "ours" and k != "noisy")):
                txt = f"**{txt}**"
            cells.append(txt)
        lines.append(f"| {c['case']} | {c['faces']:,} | " + " | ".join(cells) + " |")
    if means:
        gm = report["group_means"]
        for g, name in (("cad", "CAD mean"), ("organic", "organic mean")):
            n = gm.get(f"n_{g}", 0)
            if not n:
                continue
            cells = []
            for h, s, k in cols:
                if s == "ours":
                    cells.append(_fmt(gm[g].get(k), "mae"))
                elif s in ("normals", "oracle"):
                    cells.append(_fmt(gm.get(f"{g}_{s}", {}).get(k), "mae"))
                else:
                    cells.append("")
            lines.append(f"| *{name}* ({n}) | | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def lead_table(report: dict) -> str:
    """The compact MAE table that opens the page: one row per case, the numbers a reader compares.

    Columns: case, noisy, the best classical method of the case (value and
    name), each RNN model, the paper's Ours, the best published peer output
    (value and name), the RNN target and whether the first RNN model met it,
    and the seconds of the first RNN model against PyMeshLab's Taubin
    smoothing, so that the speed cost is visible up front.
    **Bold**: the best of the row (not the noisy input nor the target). Then
    one mean row per group (CAD, organic) with the targets met.

    Returns
    -------
    str
        A Markdown table.
    """
    labels = report["labels"]
    rnn, classical, peers = _rnn_keys(report), _classical_keys(report), report["peer_keys"]
    first = rnn[0] if rnn else None
    head = ["case", "noisy", "best classical", *(labels[k] for k in rnn), "paper's Ours", "peer (published)",
            "target", f"{labels[first]} vs target" if first else "met",
            f"seconds: {labels[first] if first else 'RNN'} / Taubin"]
    lines = ["| " + " | ".join(head) + " |", "|---|" + "---:|" * (len(head) - 4) + "---:|:---:|---:|"]
    sums: dict = {}
    for c in report["cases"]:
        if "results" not in c:
            lines.append(f"| {c['case']} | failed: {c.get('error', '')} |" + " |" * (len(head) - 2))
            continue
        res = c["results"]
        bk, bv = _best(res, classical)
        pk, pv = _best(res, peers)
        paper = ((c.get("paper") or {}).get("mae") or {}).get("OURS")
        ours = [res.get(k, {}).get("mae") for k in rnn]
        compared = [v for v in (bv, *ours, paper, pv) if v is not None]
        best = min(compared) if compared else None

        def cell(v, name=None):
            if v is None:
                return DASH
            txt = f"{v:.2f}"
            txt = f"**{txt}**" if best is not None and v == best else txt
            return f"{txt} ({name})" if name else txt

        t = c.get("target")
        row = [c["case"], f"{res['noisy']['mae']:.2f}", cell(bv, labels.get(bk)), *(cell(v) for v in ours),
               cell(paper), cell(pv, labels.get(pk, "").replace(" (published)", "") if pk else None),
               f"{t['target']:.2f}" if t else DASH, ("met" if t["met"] else "missed") if t else DASH,
               _seconds_pair(res.get(first, {}).get("seconds") if first else None,
                             res.get("taubin", {}).get("seconds"))]
        lines.append("| " + " | ".join(row) + " |")
        g = sums.setdefault(c.get("group", "organic"), {"n": 0, "noisy": [], "classical": [], "met": 0, "targets": 0,
                                                        **{k: [] for k in rnn}})
        g["n"] += 1
        g.setdefault("sec_rnn", []).append(res.get(first, {}).get("seconds") if first else None)
        g.setdefault("sec_taubin", []).append(res.get("taubin", {}).get("seconds"))
        g["noisy"].append(res["noisy"]["mae"])
        g["classical"].append(bv)
        for k, v in zip(rnn, ours):
            g[k].append(v)
        if t:
            g["targets"] += 1
            g["met"] += bool(t["met"])
    for gname, title in (("cad", "CAD mean"), ("organic", "organic mean")):
        g = sums.get(gname)
        if not g:
            continue

        def mean(vals):
            return DASH if not vals or any(v is None for v in vals) else f"{float(np.mean(vals)):.2f}"

        row = [f"*{title}* ({g['n']})", mean(g["noisy"]), mean(g["classical"]) + " (per-case best)",
               *(mean(g[k]) for k in rnn), "", "", "", f"{g['met']} of {g['targets']} met" if g["targets"] else "",
               _seconds_pair(*(None if not v or any(x is None for x in v) else float(np.mean(v))
                               for v in (g["sec_rnn"], g["sec_taubin"])))]
        lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines)


def _seconds_pair(a, b) -> str:
    """``"a / b"`` seconds with the ratio, for the lead table; a dash for what was not run."""
    if a is None and b is None:
        return DASH
    txt = " / ".join(DASH if v is None else f"{v:.2f}" for v in (a, b))
    return txt + (f" ({a / b:.0f}x)" if a is not None and b else "")


def markdown_report(report: dict, *, command: str | None = None) -> str:
    """The benchmark report as Markdown (tables laid out like the paper's Tables 1-3, figures embedded)."""
    L = []
    L.append("# Benchmarks: the learned cascade against the classical denoisers and the paper")
    L.append("")
    cmd = command or report.get("command") or "python benchmarks/evaluate.py --data ../shared/data --out docs"
    L.append("Regenerate this page, `benchmarks.json` and `images/` (from a clean clone plus `../shared`) with:")
    L.append("")
    L.append("```bash")
    L.append(cmd)
    L.append("```")
    L.append("")
    L.append(f"Generated {report['generated']} on {report['machine']}; "
             f"the whole regeneration took {report['wall_seconds']:.0f} s ({report['wall_seconds'] / 60:.1f} min).")
    L.append("")
    L.append("## In one table: mean angular error (degrees, Eq 14)")
    L.append("")
    L.append(lead_table(report))
    L.append("")
    L.append("*best classical*: the lowest MAE of the non-learned methods on that case ("
             + ", ".join(report["labels"][k] for k in _classical_keys(report))
             + "; an oracle pick per case, named in brackets). *paper's Ours*: the paper's Table 1 for the case's "
             "`paper_row`, on the paper's own copy of the mesh. *peer*: the best published output shipped with "
             "the case. *target*: the RNN's MAE target, met when the final mesh's MAE is at or below it. "
             "**Bold**: the best of the row. Every method, metric and the paper's other columns: "
             "[Full tables](#full-tables) below.")
    L.append("")
    L.append("## What is compared")
    L.append("")
    for k in ["noisy"] + report["method_keys"] + report["peer_keys"]:
        L.append(f"- **{report['labels'][k]}**: {report['descriptions'][k]}")
    L.append("")
    L.append("Nothing is tuned per case: every method runs with the fixed parameters above on every case. "
             "Seconds are wall time of the whole denoiser on this machine (cold: topology built inside; "
             "model loading excluded). *RNN normals* is the MAE of the cascade's last-stage predicted face "
             "normals, before the vertex update; *RNN* is the MAE of the final mesh; *RNN oracle* is the "
             "model's own vertex update fed the ground-truth normals from the noisy mesh, a bound on what the "
             "vertex update can reach. "
             "`paper X` columns are the paper's Tables 1-3, on the paper's own copy of each mesh, next to our "
             "measurements on this data set, where the case has a `paper_row` in `tables.json`. "
             "**Bold**: the best value in the row over all methods (ours, the published peers and the paper's "
             "columns; not the noisy input, the RNN normals nor the oracle). `target`: the RNN's MAE target for the case, "
             "met when the final mesh's MAE is at or below it. Means: CAD = fandisk\\*, trim-star\\*, pyramid; "
             "organic = the rest (a method missing on a case of the group has no mean).")
    L.append("")
    L.append("### Dataset caveats")
    L.append("")
    for line in report.get("caveats", []):
        L.append(f"- {line}")
    L.append("")
    if report.get("failed"):
        L.append("**Failed cases**: " + ", ".join(f"{c['case']} ({c['error']})" for c in report["failed"]))
        L.append("")
    L.append("## Full tables")
    L.append("")
    L.append("### Table 1: mean angular error (degrees, Eq 14)")
    L.append("")
    L.append(_table(report, "mae", "mae", normals=True, targets=True, means=True))
    L.append("")
    t = report.get("targets_summary")
    if t:
        L.append(f"RNN targets met: {t['met']} of {t['total']} "
                 f"({', '.join(t['met_cases']) or 'none'}); not met: {', '.join(t['missed_cases']) or 'none'}.")
        for k in [k for k in report["method_keys"] if k.startswith("rnn")][1:]:
            met = [c["case"] for c in report["cases"] if (c.get("target") or {}).get(f"met_{k}")]
            L.append("")
            L.append(f"{report['labels'][k]} against the same targets: {len(met)} of {t['total']} met "
                     f"({', '.join(met) or 'none'}).")
        L.append("")
    L.append("### Table 2: Hausdorff distance (mesh units)")
    L.append("")
    L.append("Vertex-to-vertex, symmetric (Eq 15-16, the paper's definition); the paper's columns are its Table 2 "
             "on its own copy and scale of each mesh.")
    L.append("")
    L.append(_table(report, "vertex_hausdorff", "hausdorff"))
    L.append("")
    L.append("#### Table 2b: surface-sampled Hausdorff (PyMeshLab `get_hausdorff_distance`, both ways)")
    L.append("")
    L.append(_table(report, "surface_hausdorff", None))
    L.append("")
    L.append("### Table 3: seconds")
    L.append("")
    L.append("Ours on this machine; the paper's on its own machine (Table 3).")
    L.append("")
    L.append(_table(report, "seconds", "seconds"))
    L.append("")
    imgs = report.get("images", {})
    if imgs:
        L.append("## Figures")
        L.append("")
        if "mae_bars" in imgs:
            L.append("### MAE per case (cf. the paper's Figure 9)")
            L.append("")
            L.append("CAD-like and organic cases in two panels; per case the best classical method (named above "
                     "its bar), our models, the paper's Ours where the case has a paper row, and the best "
                     "published peer output where the case ships one. Every method: the full Table 1.")
            L.append("")
            L.append(f"![MAE per case and method]({imgs['mae_bars']})")
            L.append("")
        if "hausdorff_bars" in imgs:
            L.append("### Hausdorff distance per case (cf. the paper's Figure 10)")
            L.append("")
            L.append("Vertex Hausdorff (Eq 15-16) as a percentage of the clean mesh's bounding-box diagonal, so that "
                     "cases of different scale share one axis (the paper instead multiplied three rows by 100).")
            L.append("")
            L.append(f"![Hausdorff per case and method]({imgs['hausdorff_bars']})")
            L.append("")
        if "noise_sweep" in imgs:
            sw = report.get("noise_sweep", {})
            L.append(f"### MAE against noise level ({sw.get('case', '')})")
            L.append("")
            L.append(f"Gaussian noise along the vertex normals, std = level x mean edge length, on the clean mesh of "
                     f"`{sw.get('case', '')}`, levels {sw.get('levels', [None])[0]} to {sw.get('levels', [None])[-1]}, "
                     f"seeds {sw.get('seeds', [None])[0]}..{sw.get('seeds', [None])[-1]} (one per level). Evaluation only.")
            L.append("")
            L.append(f"![MAE against noise level]({imgs['noise_sweep']})")
            L.append("")
        if "error_histogram" in imgs:
            L.append(f"### Per-face angular error ({report.get('histogram_case', '')})")
            L.append("")
            L.append(f"![Histogram of per-face angular error]({imgs['error_histogram']})")
            L.append("")
        renders = imgs.get("renders", {})
        if renders:
            L.append("### Pictures (cf. the paper's Figures 3-8)")
            L.append("")
            L.append("Flat-shaded, headless (`meshlab_rnn.render`, every face drawn). Columns: clean | noisy | "
                     "Laplacian | Taubin (PyMeshLab's smoothers) | BNF | GNF | RNN (| the published peer output, where "
                     "the case ships one), each method where it was run. Rows: the renders; the "
                     "per-face angular error against the clean mesh (degrees, clipped at the colour bar's top); "
                     "close-ups of a detailed region (red box on the clean render) and of a sharp edge (blue box), "
                     "chosen on the clean mesh, where the methods differ most visibly.")
            L.append("")
            for case, path in renders.items():
                fig = FIGURE_CASES.get(case)
                L.append(f"**{case}**" + (f" (the paper's {fig})" if fig else ""))
                L.append("")
                L.append(f"![{case}: clean, noisy, Laplacian, Taubin, BNF, GNF, RNN]({path})")
                L.append("")
    L.append("## Method parameters")
    L.append("")
    L.append("```json")
    L.append(json.dumps({k: report["params"][k] for k in report["method_keys"]}, indent=1, default=str))
    L.append("```")
    L.append("")
    return "\n".join(L)


# --------------------------------------------------------------------------------------
# Figures
# --------------------------------------------------------------------------------------


def _plt():
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


def _colors(keys):
    plt = _plt()
    cmap = plt.get_cmap("tab10")
    return {k: cmap(i % 10) for i, k in enumerate(keys)}


def _rnn_keys(report: dict) -> list[str]:
    kinds = report.get("kinds") or {}
    return [k for k in report["method_keys"] if kinds.get(k, "rnn" if k.startswith("rnn") else "classical") == "rnn"]


def _classical_keys(report: dict) -> list[str]:
    """Every non-learned method of the report (whatever the method list holds)."""
    rnn = set(_rnn_keys(report))
    return [k for k in report["method_keys"] if k not in rnn]


def _best(results: dict, keys, metric: str = "mae") -> tuple[str | None, float | None]:
    """``(key, value)`` of the smallest finite ``metric`` among ``keys`` in ``results``, or ``(None, None)``."""
    vals = [(results.get(k, {}).get(metric), k) for k in keys]
    vals = [(v, k) for v, k in vals if v is not None and math.isfinite(v)]
    if not vals:
        return None, None
    v, k = min(vals)
    return k, v


def bar_series(report: dict, metric: str = "mae", *, relative: bool = False) -> list[tuple[str, str, list]]:
    """The few series of the grouped bar charts: ``[(label, kind, values per case)]``.

    ``kind`` is ``"classical"`` (per case the best of the classical methods),
    ``"ours"`` (each RNN model), ``"paper"`` (the paper's Ours, MAE only) or
    ``"peer"`` (the best published peer output of the case). A value is None
    where a case has no such number; ``relative`` divides by the case's
    bounding-box diagonal (in percent).
    """
    cases = [c for c in report["cases"] if "results" in c]
    labels = report["labels"]

    def scale(c, v):
        return None if v is None else (100.0 * v / c["diag"] if relative else v)

    series = [("best classical", "classical",
               [scale(c, _best(c["results"], _classical_keys(report), metric)[1]) for c in cases])]
    for k in _rnn_keys(report):
        series.append((f"ours: {labels[k]}", "ours", [scale(c, c["results"].get(k, {}).get(metric)) for c in cases]))
    if metric == "mae":
        series.append(("paper's Ours", "paper", [((c.get("paper") or {}).get("mae") or {}).get("OURS") for c in cases]))
    series.append(("published peer", "peer",
                   [scale(c, _best(c["results"], report["peer_keys"], metric)[1]) for c in cases]))
    return [s for s in series if s[1] in ("classical", "ours") or any(v is not None for v in s[2])]


def plot_bars(report: dict, metric: str, path: Path, *, relative: bool = False) -> Path:
    """Grouped bars (cf. the paper's Figures 9-10): a CAD and an organic panel, few series.

    Per case: the best classical method (its name above the bar), each RNN
    model, the paper's Ours (MAE only) and the best published peer output,
    from :func:`bar_series`.
    """
    plt = _plt()
    cases = [c for c in report["cases"] if "results" in c]
    series = bar_series(report, metric, relative=relative)
    colours = {"classical": "0.6", "paper": "black", "peer": "tab:green"}
    ours_colours = iter(["tab:blue", "tab:orange", "tab:purple", "tab:brown"])
    colour_of = [colours.get(kind) or next(ours_colours) for _, kind, _ in series]
    groups = [(g, [j for j, c in enumerate(cases) if c.get("group") == g]) for g in ("cad", "organic")]
    groups = [(g, idx) for g, idx in groups if idx]
    fig, axes = plt.subplots(1, len(groups), figsize=(11, 3.8), dpi=90, squeeze=False,
                             gridspec_kw=dict(width_ratios=[max(len(i), 1) for _, i in groups]))
    width = 0.8 / max(len(series), 1)
    best_names = [_best(c["results"], _classical_keys(report), metric)[0] for c in cases]
    for ax, (g, idx) in zip(axes[0], groups):
        x = np.arange(len(idx))
        for s_i, ((label, kind, vals), col) in enumerate(zip(series, colour_of)):
            v = np.array([np.nan if vals[j] is None else vals[j] for j in idx], dtype=float)
            pos = x - 0.4 + width * (s_i + 0.5)
            ax.bar(pos, v, width, label=label, color=col, hatch="//" if kind == "peer" else None,
                   edgecolor="white" if kind == "peer" else None)
            if kind == "classical":
                for xp, vv, j in zip(pos, v, idx):
                    if np.isfinite(vv) and best_names[j]:
                        ax.text(xp, vv, " " + report["labels"][best_names[j]], rotation=90, ha="center",
                                va="bottom", fontsize=6, color="0.3")
        ax.set_xticks(x)
        ax.set_xticklabels([cases[j]["case"] for j in idx], rotation=30, ha="right", fontsize=8)
        ax.set_title("CAD-like (sharp features)" if g == "cad" else "organic", fontsize=9)
        ax.grid(axis="y", alpha=0.3)
        ax.set_xlim(-0.5, len(idx) - 0.5)
        ax.margins(y=0.15)
    axes[0, 0].set_ylabel("MAE (deg)" if metric == "mae" else ("Hausdorff (% of bbox diagonal)" if relative else metric))
    axes[0, 0].legend(fontsize=7, ncol=len(series), loc="lower left", bbox_to_anchor=(0.0, 1.08), frameon=False)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path


def plot_sweep(sweep: dict, labels: dict, path: Path) -> Path:
    plt = _plt()
    keys = [k for k in sweep["mae"] if k != "noisy"]
    colors = _colors(keys)
    fig, ax = plt.subplots(figsize=(9, 3.4), dpi=90)
    ax.plot(sweep["levels"], sweep["mae"]["noisy"], "k--", label="noisy")
    for k in keys:
        ax.plot(sweep["levels"], sweep["mae"][k], "o-", ms=3, label=labels.get(k, k), color=colors[k])
    ax.set_xlabel("Gaussian noise level (x mean edge length)")
    ax.set_ylabel("MAE (deg)")
    ax.set_title(f"{sweep.get('case', '')}: MAE against noise level", fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=4, frameon=False)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def plot_histogram(errors: dict, labels: dict, case: str, path: Path) -> Path:
    plt = _plt()
    keys = [k for k in errors if k != "noisy"]
    colors = _colors(keys)
    fig, ax = plt.subplots(figsize=(9, 3.2), dpi=90)
    top = max(60.0, float(np.percentile(errors.get("noisy", next(iter(errors.values()))), 99)))
    bins = np.linspace(0, top, 61)
    if "noisy" in errors:
        ax.hist(np.clip(errors["noisy"], 0, top), bins=bins, histtype="step", color="k", ls="--", label="noisy")
    for k in keys:
        ax.hist(np.clip(errors[k], 0, top), bins=bins, histtype="step", lw=1.3, color=colors[k],
                label=f"{labels.get(k, k)} (mean {errors[k].mean():.2f})")
    ax.set_yscale("log")
    ax.set_xlabel("per-face angular error (deg; last bin includes larger)")
    ax.set_ylabel("faces")
    ax.set_title(f"{case}: per-face angular error", fontsize=9)
    ax.legend(fontsize=7, ncol=2, frameon=False)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def render_comparison(V_clean, F, outputs: list[tuple[str, np.ndarray]], path: Path, *, case: str = "",
                      panel: int = 190, vmax: float = 30.0, view=None, up=None, zoom: bool = True) -> Path:
    """Pictures of ``clean | noisy | methods...`` as one PNG: renders, error heat maps and two close-ups.

    Row 1: flat-shaded renders; row 2: per-face angular error against the
    clean mesh (degrees, clipped at ``vmax``); with ``zoom``, rows 3-4: the
    same renders magnified on a detailed region and on a sharp edge of the
    clean mesh (:func:`meshlab_rnn.render.zoom_windows`, one place for every
    column, outlined on the clean render), where the differences between
    methods that a full view hides show.

    ``view``/``up`` as for :func:`meshlab_rnn.render.render_mesh`; default
    :data:`RENDER_VIEWS` for the case's prefix, else :func:`meshlab_rnn.render.auto_view`.

    Raises
    ------
    MeshValidationError
        On invalid arrays.
    """
    from .metrics import angular_errors
    from .render import auto_view, error_colors, picture_bounds, render_mesh, zoom_windows

    plt = _plt()
    if view is None:
        preset = next((v for k, v in RENDER_VIEWS.items() if case.lower().startswith(k)), None)
        if preset is not None:
            view, up = preset["view"], preset["up"]
        else:
            view, up = auto_view(V_clean, F)
    size = (panel, panel)
    bounds = picture_bounds(V_clean, view=view, up=up, size=size)
    windows = zoom_windows(V_clean, F, view=view, up=up, bounds=bounds, size=size) if zoom else {}
    cols = [("clean", V_clean)] + list(outputs)
    n, rows = len(cols), 2 + len(windows)
    fig, axes = plt.subplots(rows, n, figsize=(n * panel / 100 + 0.6, rows * panel / 100 + 0.55), dpi=100,
                             gridspec_kw=dict(wspace=0.02, hspace=0.12))
    axes = np.asarray(axes).reshape(rows, n)
    # Close-ups draw only the faces near their window: a crop of a big mesh stays fast.
    crop_faces = {}
    if windows:
        from .render import _camera

        r, u, _ = _camera(view, up)
        Cx, Cy = V_clean[F].mean(axis=1) @ r, V_clean[F].mean(axis=1) @ u
        for name, (x0, x1, y0, y1) in windows.items():
            pad = 0.5 * (x1 - x0)
            crop_faces[name] = F[(Cx > x0 - pad) & (Cx < x1 + pad) & (Cy > y0 - pad) & (Cy < y1 + pad)]
    for j, (name, V) in enumerate(cols):
        img = render_mesh(V, F, view=view, up=up, size=size, bounds=bounds)
        axes[0, j].imshow(img)
        e = angular_errors(V, F, V_clean)
        axes[0, j].set_title(name if name == "clean" else f"{name} ({np.nanmean(e):.2f}°)", fontsize=8)
        e = np.nan_to_num(e, nan=0.0)  # a face without a reference normal is drawn as error 0
        if name == "clean":
            axes[1, j].axis("off")
        else:
            heat = render_mesh(V, F, face_colors=error_colors(e, vmax=vmax), view=view, up=up, size=size,
                               bounds=bounds, ambient=0.55)
            axes[1, j].imshow(heat)
        for i, (wname, win) in enumerate(windows.items(), start=2):
            Fc = crop_faces[wname]
            crop = (render_mesh(V, Fc, view=view, up=up, size=size, bounds=win) if len(Fc)
                    else np.full((panel, panel, 3), 255, np.uint8))
            axes[i, j].imshow(crop)
            if j == 0:
                axes[i, j].set_ylabel(wname, fontsize=8)
                x0, x1, y0, y1 = win
                bx0, bx1, by0, by1 = bounds
                sx, sy = panel / (bx1 - bx0), panel / (by1 - by0)
                axes[0, 0].add_patch(plt.Rectangle(((x0 - bx0) * sx, panel - (y1 - by0) * sy), (x1 - x0) * sx,
                                                   (y1 - y0) * sy, fill=False, lw=0.8,
                                                   ec="tab:red" if i == 2 else "tab:blue"))
                for sp in axes[i, j].spines.values():
                    sp.set_edgecolor("tab:red" if i == 2 else "tab:blue")
        for i, a in enumerate(axes[:, j]):
            a.set_xticks([])
            a.set_yticks([])
            for sp in a.spines.values():
                sp.set_visible(i >= 2 and j == 0)
    import matplotlib as mpl

    sm = mpl.cm.ScalarMappable(norm=mpl.colors.Normalize(0, vmax), cmap="inferno")
    cax = axes[1, 0].inset_axes([0.42, 0.08, 0.1, 0.84])
    cb = fig.colorbar(sm, cax=cax)
    cb.ax.tick_params(labelsize=7)
    cb.set_label("error (deg)", fontsize=7)
    fig.suptitle(case, fontsize=9, y=0.995)
    fig.subplots_adjust(left=0.03 if windows else 0.01, right=0.99, top=1 - 0.45 / (rows * panel / 100 + 0.55),
                        bottom=0.01)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path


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
    from .meshset_filters import load_arrays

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
    img_dir = out / "images"
    out.mkdir(parents=True, exist_ok=True)
    labels = {"clean": "clean", "noisy": "noisy"}
    descriptions = {"noisy": "the noisy input itself", "clean": "the clean mesh against itself (sanity check: 0)"}
    params = {}
    for m in meth:
        labels[m.key] = m.label
        descriptions[m.key] = m.description + (f", parameters {json.dumps({k: v for k, v in m.params.items() if k != 'params'}, default=str)}"
                                               if m.kind != "rnn" else f", model `{m.params.get('model')}`"
                                               + (f" (sha256 {m.params['sha256'][:12]}…)" if m.params.get("sha256") else ""))
        params[m.key] = m.params
    report: dict = {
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
    keep_for = set(render_cases) | {histogram_case}
    kept: dict = {}
    rnn_keys = [m.key for m in meth if m.kind == "rnn"]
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
        if rnn_keys and case.name in TARGETS:
            mae = results[rnn_keys[0]]["mae"]
            rec["target"] = {"method": rnn_keys[0], "target": TARGETS[case.name], "mae": mae,
                             "met": bool(mae <= TARGETS[case.name])}
            for k in rnn_keys[1:]:
                rec["target"][f"met_{k}"] = bool(results[k]["mae"] <= TARGETS[case.name])
        rec["case_seconds"] = time.perf_counter() - t0
        report["cases"].append(rec)
        if outs:
            kept[case.name] = (Vc, Fc, outs)
    ok = [c for c in report["cases"] if "results" in c]
    all_keys = ["noisy"] + report["method_keys"] + report["peer_keys"]
    gm = group_means(ok, all_keys, "mae")
    for g in ("cad", "organic"):
        for what in ("normals", "oracle"):
            gm[f"{g}_{what}"] = {}
            for k in rnn_keys:
                vals = [c["results"][k].get(f"mae_{what}") for c in ok if c["group"] == g]
                gm[f"{g}_{what}"][k] = float(np.mean(vals)) if vals and None not in vals else None
    report["group_means"] = gm
    report["group_means_hausdorff"] = group_means(ok, all_keys, "vertex_hausdorff")
    tg = [c for c in ok if c.get("target")]
    if tg:
        report["targets_summary"] = {
            "method": rnn_keys[0], "total": len(tg), "met": sum(c["target"]["met"] for c in tg),
            "met_cases": [c["case"] for c in tg if c["target"]["met"]],
            "missed_cases": [c["case"] for c in tg if not c["target"]["met"]],
        }
    # --- figures
    if images and ok:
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
            cols = [(labels[k], outs[k]) for k in ["noisy", "laplacian", "taubin", "bnf", "gnf"] + rnn_keys[:1]
                    + report["peer_keys"] if k in outs]
            log.info("rendering %s", name)
            p = render_comparison(Vc, Fc, cols, img_dir / f"render_{name}.png", case=name, panel=120 if quick else 190)
            imgs["renders"][name] = p.relative_to(out).as_posix()
    report["wall_seconds"] = time.perf_counter() - t_start
    (out / json_name).write_text(json.dumps(report, indent=1, default=_json_default) + "\n")
    (out / markdown_name).write_text(markdown_report(report, command=command))
    return report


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
