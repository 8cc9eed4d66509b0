#!/usr/bin/env python
"""Scaling of the learned denoiser from ~10k to ~1M faces: time and peak memory per size.

A benchmark, not a test: it prints figures. The meshes are bench cases' noisy meshes,
midpoint-subdivided by PyMeshLab (each level has 4x the faces). Every size runs in a fresh
subprocess that loads the mesh, denoises it with the model and saves the result, the work
of ``meshlab-rnn apply``; the subprocess reports its wall time, CPU time and peak resident
memory (``resource.getrusage``, so the peak of that process alone). A least-squares fit
of log(time) on log(faces) gives the growth exponent::

    python benchmarks/scaling.py --data ../shared/data
    python benchmarks/scaling.py --data ../shared/data --series fandisk_n2:0-3,bunny_hi_n3:0-2 \\
        --plot docs/images/scaling.png --json scaling.json

``--train`` also times training the default model (``benchmarks/train_models.sh default``
into a temporary folder, about half an hour on 2 cores); without it the training table shows
the wall time recorded in the shipped model's card.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

DEFAULT_SERIES = "fandisk_n2:0-3,bunny_hi_n3:0-2"

CHILD = r"""
import json, resource, sys, time
t0 = time.perf_counter(); c0 = time.process_time()
from meshlab_rnn import meshset_filters as mf
from meshlab_rnn.io import load_meshset, save_meshset_current
model = mf.resolve_model(sys.argv[3] or None)
base_rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
t1 = time.perf_counter(); c1 = time.process_time()
ms = load_meshset(sys.argv[1])
faces = ms.current_mesh().face_number()
mf.apply_coord_rnn_denoising(ms, model)
save_meshset_current(ms, sys.argv[2], overwrite=True)
t2 = time.perf_counter(); c2 = time.process_time()
print(json.dumps({"faces": faces, "seconds": t2 - t1, "cpu_seconds": c2 - c1, "startup_seconds": t1 - t0,
                  "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
                  "startup_rss_mb": base_rss / 1024}))
"""


def parse_series(text: str) -> list[tuple[str, int]]:
    """``"case:0-3,case2:1"`` -> [(case, level), ...]."""
    out = []
    for item in text.split(","):
        case, _, levels = item.partition(":")
        lo, _, hi = (levels or "0").partition("-")
        out += [(case, k) for k in range(int(lo), int(hi or lo) + 1)]
    return out


def subdivided(src: Path, level: int, dst: Path) -> Path:
    """Write ``src`` midpoint-subdivided ``level`` times (every edge split) to ``dst``."""
    import pymeshlab

    ms = pymeshlab.MeshSet()
    ms.load_new_mesh(str(src))
    if level:
        ms.meshing_surface_subdivision_midpoint(iterations=level, threshold=pymeshlab.PercentageValue(0.0))
    ms.save_current_mesh(str(dst))
    return dst


def run_size(mesh: Path, model: str | None) -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT)] + ([env["PYTHONPATH"]] if env.get("PYTHONPATH") else []))
    with tempfile.TemporaryDirectory() as tmp:
        out = subprocess.run([sys.executable, "-c", CHILD, str(mesh), str(Path(tmp) / "out.ply"), model or ""],
                             check=True, env=env, capture_output=True, text=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def growth_exponent(faces, seconds) -> float:
    """Slope of the least-squares line through (log faces, log seconds)."""
    import numpy as np

    return float(np.polyfit(np.log(faces), np.log(seconds), 1)[0])


def train_run() -> dict:
    """Time ``benchmarks/train_models.sh default`` into a scratch folder (never the shipped models).

    Returns the wall time and the peak RSS of the largest process (``RUSAGE_CHILDREN``): the
    script trains its two specialists side by side, so the machine needs about twice that.
    """
    with tempfile.TemporaryDirectory() as tmp:
        t = time.perf_counter()
        before = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
        subprocess.run(["bash", str(ROOT / "benchmarks" / "train_models.sh"), "default", str(Path(tmp) / "work"),
                        str(Path(tmp) / "models")], check=True, cwd=ROOT)
        peak = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
        return {"source": "measured here (benchmarks/train_models.sh default)", "wall_seconds": time.perf_counter() - t,
                "peak_rss_mb": peak / 1024 if peak > before else None}


def recorded_training(model: str | None) -> dict:
    from meshlab_rnn import meshset_filters as mf

    card = mf.resolve_model(model).model_card()
    info = card.get("training_info", {})
    # A routed model's card has one training record per specialist; a plain cascade has one.
    recs = [e.get("training", {}) for e in card.get("experts", {}).values()] or [card.get("training", {})]
    return {"source": "recorded in the model card (not rerun)", "wall_seconds": info.get("wall_seconds"),
            "fit_seconds": sum(r.get("fit_seconds") or 0 for r in recs) or None, "peak_rss_mb": None,
            "n_pairs": sum(r.get("n_pairs") or 0 for r in recs) or None,
            "n_faces": sum(r.get("n_faces") or 0 for r in recs) or None, "machine": info.get("machine")}


def plot(rows: list[dict], exponent: float, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(9, 3.6))
    for case in dict.fromkeys(r["case"] for r in rows):
        rs = [r for r in rows if r["case"] == case]
        ax[0].loglog([r["faces"] for r in rs], [r["seconds"] for r in rs], "o-", label=case)
        ax[1].loglog([r["faces"] for r in rs], [r["peak_rss_mb"] for r in rs], "o-", label=case)
    f = [r["faces"] for r in rows]
    lo, hi = min(f), max(f)
    s0 = min(rows, key=lambda r: r["faces"])["seconds"]
    ax[0].loglog([lo, hi], [s0, s0 * (hi / lo) ** exponent], "k:", label=f"fit: faces^{exponent:.2f}")
    ax[0].set(xlabel="faces", ylabel="seconds (load, denoise, save)", title="time")
    ax[1].set(xlabel="faces", ylabel="peak RSS (MB)", title="memory")
    for a in ax:
        a.grid(True, which="both", alpha=0.3)
        a.legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)


def markdown(rows, exponent, training, machine) -> str:
    lines = [f"Machine: {machine}.", "",
             "| mesh | subdivisions | faces | seconds | CPU seconds | peak RSS (MB) | process start + model (s, MB) |",
             "|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['case']} | {r['level']} | {r['faces']:,} | {r['seconds']:.2f} | {r['cpu_seconds']:.2f} | "
                     f"{r['peak_rss_mb']:.0f} | {r['startup_seconds']:.2f}, {r['startup_rss_mb']:.0f} |")
    lines += ["", f"Growth exponent (least squares of log seconds on log faces, all sizes): **{exponent:.2f}**"]
    for case in dict.fromkeys(r["case"] for r in rows):
        sub = [r for r in rows if r["case"] == case]
        if len(sub) > 1:
            e = growth_exponent([r["faces"] for r in sub], [r["seconds"] for r in sub])
            lines.append(f"- {case} alone: {e:.2f}")
    lines.append("")
    t = training
    peak = "not recorded" if t.get("peak_rss_mb") is None else f"{t['peak_rss_mb']:.0f} MB"
    wall = "-" if t.get("wall_seconds") is None else f"{t['wall_seconds']:.1f} s"
    lines += ["| training the default model | wall time | peak memory | source |", "|---|---|---|---|",
              f"| {t.get('n_pairs') or '-'} pairs, {t.get('n_faces') or '-':,} faces | {wall} | {peak} | {t['source']} |"]
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="benchmarks/scaling.py", description=__doc__.split("\n\n")[0])
    p.add_argument("--data", default=str(ROOT.parent / "shared" / "data"), help="folder with manifest.json")
    p.add_argument("--series", default=DEFAULT_SERIES,
                   help=f"bench cases and subdivision levels, e.g. {DEFAULT_SERIES!r} (default)")
    p.add_argument("--model", default=None, help="model name or file (default: the shipped default model)")
    p.add_argument("--plot", help="write the log-log plot (PNG) here")
    p.add_argument("--json", help="also write the results to this JSON file")
    p.add_argument("--train", action="store_true", help="also time training the default model (minutes)")
    args = p.parse_args(argv)
    data = Path(args.data)
    manifest = data / "manifest.json"
    if not manifest.is_file():
        print(f"scaling.py: error: no manifest.json in {data}", file=sys.stderr)
        return 2
    cases = {c["case"]: c for c in json.loads(manifest.read_text())["bench"]}
    series = parse_series(args.series)
    unknown = sorted({c for c, _ in series} - set(cases))
    if unknown:
        print(f"scaling.py: error: unknown case(s): {', '.join(unknown)}", file=sys.stderr)
        return 2
    from meshlab_rnn.evaluation import machine_description

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for case, level in series:
            mesh = subdivided(data / cases[case]["noisy"], level, Path(tmp) / f"{case}_{level}.ply")
            r = {"case": case, "level": level, **run_size(mesh, args.model)}
            print(f"{case} x{level}: {r['faces']} faces, {r['seconds']:.2f} s, {r['peak_rss_mb']:.0f} MB",
                  file=sys.stderr, flush=True)
            rows.append(r)
            mesh.unlink()
    exponent = growth_exponent([r["faces"] for r in rows], [r["seconds"] for r in rows]) if len(rows) > 1 else math.nan
    training = train_run() if args.train else recorded_training(args.model)
    machine = machine_description()
    print(markdown(rows, exponent, training, machine))
    if args.plot:
        plot(rows, exponent, Path(args.plot))
    if args.json:
        Path(args.json).write_text(json.dumps({"machine": machine, "rows": rows, "growth_exponent": exponent,
                                               "training": training}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
