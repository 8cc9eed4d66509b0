"""The benchmark's report: its Markdown tables and page, and its figures and pictures.

:func:`meshlab_rnn.evaluation.evaluate` runs the cases and scores them; this module lays the
report dict it builds out as ``benchmarks.md`` (tables like the paper's Tables 1-3, the lead
table) and draws ``images/*.png`` (the grouped bars of the paper's Figures 9-10, the noise
sweep, the error histogram, the pictures of Figures 3-8). matplotlib is imported only inside
the functions that draw. Every name here is importable from :mod:`meshlab_rnn.evaluation` too.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

__all__ = [
    "FIGURE_CASES",
    "lead_table",
    "metric_table",
    "format_cell",
    "seconds_pair",
    "rnn_keys",
    "classical_keys",
    "best_result",
    "bar_series",
    "markdown_report",
    "pyplot",
    "key_colors",
    "plot_bars",
    "plot_sweep",
    "plot_histogram",
    "render_comparison",
]


#: The paper's visual comparisons (Figures 3-8) that a bench case reproduces.
FIGURE_CASES = {
    "nicolo_n1": "Figure 3", "bunny_hi_n3": "Figure 4", "trim-star_n5": "Figure 5",
    "pyramid_kinect": "Figure 7", "fandisk_n9": "Figure 8",
}

#: Picture views chosen by eye for objects whose automatic view shows a dull side (by case-name
#: prefix; pictures only, no effect on any number).
RENDER_VIEWS = {"fandisk": {"view": (0.36, 0.75, -0.80), "up": (0.0, 1.0, 0.0)}}

PAPER_METHODS = ("BNF", "GNF", "L0", "CNR", "RFD", "DNF", "GCN", "OURS")
DASH = "—"


# --------------------------------------------------------------------------------------
# Markdown
# --------------------------------------------------------------------------------------


def format_cell(v, kind: str) -> str:
    """One table cell: a dash for a missing or non-finite value, else ``v`` formatted by ``kind``.

    ``kind`` ``"mae"`` gives 3 decimals, ``"seconds"`` 2, anything else 4 significant digits.
    """
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return DASH
    if kind == "mae":
        return f"{v:.3f}"
    if kind == "seconds":
        return f"{v:.2f}"
    return f"{v:#.4g}"


def metric_table(report: dict, metric: str, paper_key: str | None, *, normals: bool = False, targets: bool = False,
                 means: bool = False) -> str:
    """One Markdown table of ``metric``: rows = cases, columns = noisy, our methods, peers, paper's columns.

    Parameters
    ----------
    report : dict
        The benchmark report (:func:`meshlab_rnn.evaluation.evaluate`).
    metric : str
        A key of each method's results (``"mae"``, ``"vertex_hausdorff"``, ...; ``"seconds"``
        drops the noisy and the published columns).
    paper_key : str or None
        The key of the paper's columns in each case's ``paper`` (None: no paper columns).
    normals, targets, means : bool
        Add each RNN model's normals and oracle columns, the first RNN model's target column,
        and the CAD and organic mean rows (MAE).

    Returns
    -------
    str
        A Markdown table; **bold** marks the best method of each row.
    """
    labels = report["labels"]
    ours = [k for k in report["method_keys"]]
    peers = report["peer_keys"]
    rnn_like = [k for k in ours if k.startswith("rnn")]
    has_paper = paper_key is not None and any(c.get("paper") for c in report["cases"])
    cols: list[tuple[str, str, str]] = []  # (header, source, key)
    if metric != "seconds":
        cols.append(("noisy", "ours", "noisy"))
    for k in ours:
        if normals and k in rnn_like:
            cols.append((f"{labels[k]} normals", "normals", k))
        cols.append((labels[k], "ours", k))
        if normals and k in rnn_like:
            cols.append((f"{labels[k]} oracle", "oracle", k))
        if targets and rnn_like and k == rnn_like[0]:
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
            txt = format_cell(v, metric)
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
                    cells.append(format_cell(gm[g].get(k), "mae"))
                elif s in ("normals", "oracle"):
                    cells.append(format_cell(gm.get(f"{g}_{s}", {}).get(k), "mae"))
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
    rnn, classical, peers = rnn_keys(report), classical_keys(report), report["peer_keys"]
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
        bk, bv = best_result(res, classical)
        pk, pv = best_result(res, peers)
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
               seconds_pair(res.get(first, {}).get("seconds") if first else None,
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
               seconds_pair(*(None if not v or any(x is None for x in v) else float(np.mean(v))
                              for v in (g["sec_rnn"], g["sec_taubin"])))]
        lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines)


def seconds_pair(a, b) -> str:
    """``"a / b"`` seconds with the ratio, for the lead table; a dash for what was not run."""
    if a is None and b is None:
        return DASH
    txt = " / ".join(DASH if v is None else f"{v:.2f}" for v in (a, b))
    return txt + (f" ({a / b:.0f}x)" if a is not None and b else "")


def markdown_report(report: dict, *, command: str | None = None) -> str:
    """The benchmark report as Markdown (tables laid out like the paper's Tables 1-3, figures embedded)."""
    L = _opening(report, command)
    L += _what_is_compared(report)
    L += _full_tables(report)
    L += _figures(report)
    L += _method_parameters(report)
    return "\n".join(L)


def _opening(report: dict, command: str | None) -> list[str]:
    """The page's title, how to regenerate it, and the lead table with its note (Markdown lines)."""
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
             + ", ".join(report["labels"][k] for k in classical_keys(report))
             + "; an oracle pick per case, named in brackets). *paper's Ours*: the paper's Table 1 for the case's "
             "`paper_row`, on the paper's own copy of the mesh. *peer*: the best published output shipped with "
             "the case. *target*: the RNN's MAE target, met when the final mesh's MAE is at or below it. "
             "**Bold**: the best of the row. Every method, metric and the paper's other columns: "
             "[Full tables](#full-tables) below.")
    L.append("")
    return L


def _what_is_compared(report: dict) -> list[str]:
    """The methods compared, how, the data set's caveats and the failed cases (Markdown lines)."""
    L = []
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
    return L


def _full_tables(report: dict) -> list[str]:
    """Tables 1-3 (MAE, Hausdorff, seconds) with the RNN targets met (Markdown lines)."""
    L = []
    L.append("## Full tables")
    L.append("")
    L.append("### Table 1: mean angular error (degrees, Eq 14)")
    L.append("")
    L.append(metric_table(report, "mae", "mae", normals=True, targets=True, means=True))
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
    L.append(metric_table(report, "vertex_hausdorff", "hausdorff"))
    L.append("")
    L.append("#### Table 2b: surface-sampled Hausdorff (PyMeshLab `get_hausdorff_distance`, both ways)")
    L.append("")
    L.append(metric_table(report, "surface_hausdorff", None))
    L.append("")
    L.append("### Table 3: seconds")
    L.append("")
    L.append("Ours on this machine; the paper's on its own machine (Table 3).")
    L.append("")
    L.append(metric_table(report, "seconds", "seconds"))
    L.append("")
    return L


def _figures(report: dict) -> list[str]:
    """The figures and pictures of ``report["images"]``, if any (Markdown lines)."""
    L = []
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
    return L


def _method_parameters(report: dict) -> list[str]:
    """Every method's parameters, as JSON (Markdown lines)."""
    L = []
    L.append("## Method parameters")
    L.append("")
    L.append("```json")
    L.append(json.dumps({k: report["params"][k] for k in report["method_keys"]}, indent=1, default=str))
    L.append("```")
    L.append("")
    return L


# --------------------------------------------------------------------------------------
# Figures
# --------------------------------------------------------------------------------------


def pyplot():
    """``matplotlib.pyplot`` on the headless Agg backend (unless a backend was chosen already)."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


def key_colors(keys):
    """``{key: RGBA}``: one colour of matplotlib's ``tab10`` per key, in order (cycled after ten)."""
    plt = pyplot()
    cmap = plt.get_cmap("tab10")
    return {k: cmap(i % 10) for i, k in enumerate(keys)}


def rnn_keys(report: dict) -> list[str]:
    """The learned methods of the report, in its order (by ``kinds``; without it by an ``rnn`` key prefix)."""
    kinds = report.get("kinds") or {}
    return [k for k in report["method_keys"] if kinds.get(k, "rnn" if k.startswith("rnn") else "classical") == "rnn"]


def classical_keys(report: dict) -> list[str]:
    """Every non-learned method of the report (whatever the method list holds)."""
    rnn = set(rnn_keys(report))
    return [k for k in report["method_keys"] if k not in rnn]


def best_result(results: dict, keys, metric: str = "mae") -> tuple[str | None, float | None]:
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
               [scale(c, best_result(c["results"], classical_keys(report), metric)[1]) for c in cases])]
    for k in rnn_keys(report):
        series.append((f"ours: {labels[k]}", "ours", [scale(c, c["results"].get(k, {}).get(metric)) for c in cases]))
    if metric == "mae":
        series.append(("paper's Ours", "paper", [((c.get("paper") or {}).get("mae") or {}).get("OURS") for c in cases]))
    series.append(("published peer", "peer",
                   [scale(c, best_result(c["results"], report["peer_keys"], metric)[1]) for c in cases]))
    return [s for s in series if s[1] in ("classical", "ours") or any(v is not None for v in s[2])]


def plot_bars(report: dict, metric: str, path: Path, *, relative: bool = False) -> Path:
    """Grouped bars (cf. the paper's Figures 9-10): a CAD and an organic panel, few series.

    Per case: the best classical method (its name above the bar), each RNN
    model, the paper's Ours (MAE only) and the best published peer output,
    from :func:`bar_series`.
    """
    plt = pyplot()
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
    best_names = [best_result(c["results"], classical_keys(report), metric)[0] for c in cases]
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
    plt = pyplot()
    keys = [k for k in sweep["mae"] if k != "noisy"]
    colors = key_colors(keys)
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
    plt = pyplot()
    keys = [k for k in errors if k != "noisy"]
    colors = key_colors(keys)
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

    plt = pyplot()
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
        from .render import camera_basis

        r, u, _ = camera_basis(view, up)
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
