#!/usr/bin/env python
"""Benchmark the classical baselines (BNF, GNF, GJF) on every bench case of ``shared/data``.

Runs :func:`meshlab_rnn.classical.denoise_bnf` (bilateral normal filtering),
:func:`~meshlab_rnn.classical.denoise_gnf` (Zhang et al. 2015's guided mesh normal
filtering, with the defaults of the authors' GuidedDenoising program) and
:func:`~meshlab_rnn.classical.denoise_gjf` (the paper's Eq 4-5 guided joint filter)
on each case of ``manifest.json``'s ``bench`` list, and prints MAE (Eq 14),
vertex Hausdorff (Eq 15-16), PyMeshLab surface Hausdorff and seconds, next to
the paper's BNF / GNF columns where the case has a ``paper_row`` in the tables.
It also times ``bilateral_normals`` (20 iterations, cold: topology included) on
``nicolo_n1``.

Nothing here is tuned: the parameters are the fixed reference defaults (``PARAMS``).

Usage::

    python benchmarks/classical.py                 # ../shared/data, writes docs/classical.{md,json}
    python benchmarks/classical.py --data DIR --no-write
    python benchmarks/classical.py --jobs 4        # cases in 4 processes
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import os
import statistics
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from meshlab_rnn.evaluation import machine_description  # noqa: E402
from meshlab_rnn.classical import denoise_bnf, denoise_gjf, denoise_gnf  # noqa: E402
from meshlab_rnn.geometry import MeshContext  # noqa: E402
from meshlab_rnn.io import load_mesh  # noqa: E402
from meshlab_rnn.metrics import mean_angular_error, surface_hausdorff, vertex_hausdorff  # noqa: E402
from meshlab_rnn.normal_filters import bilateral_normals  # noqa: E402

_TWO_STEP = {"sigma_s": 1.0, "sigma_r": 0.35, "normal_iterations": 20, "vertex_iterations": 10, "ring": 1}
PARAMS = {
    "BNF": _TWO_STEP,
    # GuidedDenoising's local scheme: Eq 13 after every one of the 20 filter passes.
    "GNF": {"sigma_s": 1.0, "sigma_r": 0.35, "normal_iterations": 20, "vertex_iterations": 10, "radius": 2.0},
    "GJF": _TWO_STEP,
}
METHODS = {"BNF": denoise_bnf, "GNF": denoise_gnf, "GJF": denoise_gjf}
PAPER_COLUMNS = ("BNF", "GNF")  # the paper has no column for the Eq 4-5 filter on its own
# Issue 8's targets for GNF: the paper's GNF column within about 15% (final mesh MAE, degrees).
GNF_TARGETS = {"fandisk_n2": 2.5, "trim-star_n2": 8.0, "nicolo_n1": 6.6, "bunny_hi_n3": 8.2}
DASH = "—"


def _paper(tables: dict, row: str | None) -> dict:
    """The paper's BNF / GNF numbers for an exact row name, or None entries."""
    out = {"row_found": False}
    for key in ("mae_deg", "hausdorff"):
        for m in PAPER_COLUMNS:
            out[f"{key}_{m}"] = None
    for m in PAPER_COLUMNS:
        out[f"seconds_{m}"] = None
    if row is None or row not in tables["mae_deg"]:
        return out
    out["row_found"] = True
    methods = tables["methods"]
    for key in ("mae_deg", "hausdorff"):
        vals = tables[key].get(row)
        if vals is not None:
            for m in PAPER_COLUMNS:
                out[f"{key}_{m}"] = vals[methods.index(m)]
    short = row.split(" (")[0]
    sec = tables["seconds"]
    if short in sec:
        for m in PAPER_COLUMNS:
            out[f"seconds_{m}"] = sec[short][sec["columns"].index(m)]
    return out


def run_case(data: Path, case: dict) -> dict:
    Vc, Fc = load_mesh(data / case["clean"])
    Vn, Fn = load_mesh(data / case["noisy"])
    if not np.array_equal(Fc, Fn):
        raise SystemExit(f"{case['case']}: clean and noisy connectivity differ")
    F = Fn
    res = {
        "case": case["case"],
        "faces": int(F.shape[0]),
        "vertices": int(Vn.shape[0]),
        "noise": case.get("noise"),
        "level": case.get("level"),
        "paper_row": case.get("paper_row"),
        "noisy": {
            "mae": mean_angular_error(Vn, F, Vc),
            "vertex_hausdorff": vertex_hausdorff(Vn, Vc),
            "surface_hausdorff": surface_hausdorff(Vn, F, Vc, F),
        },
    }
    for name, fn in METHODS.items():
        t0, c0 = time.perf_counter(), time.process_time()
        Vd = fn(Vn, F, **PARAMS[name])  # cold: the topology context is built inside
        sec, cpu = time.perf_counter() - t0, time.process_time() - c0
        res[name] = {
            "mae": mean_angular_error(Vd, F, Vc),
            "vertex_hausdorff": vertex_hausdorff(Vd, Vc),
            "surface_hausdorff": surface_hausdorff(Vd, F, Vc, F),
            "seconds": sec,
            # CPU seconds of this process: on a shared machine, wall seconds include waiting for a core.
            "cpu_seconds": cpu,
        }
    return res


def bnf_speed(data: Path, case: dict, repeats: int = 5) -> dict:
    V, F = load_mesh(data / case["noisy"])
    cold, warm = [], []
    for _ in range(repeats):
        t0 = time.perf_counter()
        bilateral_normals(V, F, sigma_s=1.0, sigma_r=0.35, iterations=20)
        cold.append(time.perf_counter() - t0)
    ctx = MeshContext.from_mesh(V, F)
    bilateral_normals(V, F, iterations=1, context=ctx)  # build the cached rings
    for _ in range(repeats):
        t0 = time.perf_counter()
        bilateral_normals(V, F, sigma_s=1.0, sigma_r=0.35, iterations=20, context=ctx)
        warm.append(time.perf_counter() - t0)
    return {
        "case": case["case"],
        "faces": int(F.shape[0]),
        "load_average_1min": os.getloadavg()[0],
        "iterations": 20,
        "repeats": repeats,
        "cold_seconds_median": statistics.median(cold),
        "cold_seconds_min": min(cold),
        "warm_seconds_median": statistics.median(warm),
        "target_seconds": 1.0,
    }


def _f(x, fmt="{:.3f}"):
    return DASH if x is None else fmt.format(x)


def _g(x):
    return DASH if x is None else f"{x:.4g}"


def markdown(results: list[dict], speed: dict | None, meta: dict) -> str:
    L = []
    L.append("# Classical baselines: BNF, GNF and GJF on the bench set")
    L.append("")
    L.append(f"Generated by `python benchmarks/classical.py` on {meta['date']}.  ")
    L.append(f"Machine: {meta['machine']}.")
    L.append("")
    L.append(
        "Methods and parameters (fixed reference defaults, not tuned on any case; sigma_s and the radius "
        "in units of the mean distance between centroids of edge-adjacent faces):"
    )
    L.append("")
    L.append(
        "- **BNF**: bilateral normal filtering (Zheng et al. 2011, paper Eq 3), sigma_s = 1, sigma_r = 0.35, "
        "vertex 1-ring neighbourhood, 20 normal iterations, then 10 vertex iterations (Eq 13)."
    )
    L.append(
        "- **GNF**: guided mesh normal filtering (Zhang et al. 2015, `meshlab_rnn.gnf`) with the defaults "
        "of the authors' GuidedDenoising program: each face's guidance is the area-weighted mean normal of "
        "the most consistent vertex-1-ring patch containing it; joint bilateral filter over the faces within "
        "radius 2, sigma_s = 1 (of the current mesh), sigma_r = 0.35; 20 passes, each followed by 10 vertex "
        "iterations (Eq 13), guidance recomputed from the moved mesh."
    )
    L.append(
        "- **GJF**: the paper's guided joint filter (Eq 4-5), whose guidance is the plain Gaussian-weighted "
        "mean normal (what this table called GNF before); parameters as BNF. The paper has no column for it."
    )
    L.append("")
    L.append(
        "Paper numbers are from `shared/paper/tables.json` (Tables 1-3), matched by the case's exact "
        f"`paper_row`; {DASH} where the case has no row in the tables."
    )
    L.append("")
    L.append("## Mean angular error (degrees, Eq 14)")
    L.append("")
    L.append("| case | faces | noisy | BNF | GNF | GJF | paper BNF | paper GNF |")
    L.append("|---|---:|---:|---:|---:|---:|---:|---:|")
    for r in results:
        p = r["paper"]
        L.append(
            f"| {r['case']} | {r['faces']:,} | {r['noisy']['mae']:.3f} | {r['BNF']['mae']:.3f} | "
            f"{r['GNF']['mae']:.3f} | {r['GJF']['mae']:.3f} | {_f(p['mae_deg_BNF'])} | {_f(p['mae_deg_GNF'])} |"
        )
    L.append("")
    L.append("## GNF against the paper's GNF column")
    L.append("")
    L.append("Targets of issue 8 (the paper's GNF within about 15%), final mesh MAE in degrees:")
    L.append("")
    L.append("| case | GNF | target | paper GNF | met |")
    L.append("|---|---:|---:|---:|---|")
    by_case = {r["case"]: r for r in results}
    for case, target in GNF_TARGETS.items():
        if case not in by_case:
            continue
        r = by_case[case]
        L.append(
            f"| {case} | {r['GNF']['mae']:.3f} | <= {target} | {_f(r['paper']['mae_deg_GNF'])} | "
            f"{'yes' if r['GNF']['mae'] <= target else 'no'} |"
        )
    L.append("")
    L.append("## Hausdorff distance (mesh units)")
    L.append("")
    L.append(
        "`vertex` is Eq 15-16 (symmetric vertex-to-vertex); `surface` is PyMeshLab's "
        "`get_hausdorff_distance`, sampled both ways (vertices + faces, max(10 n, 10000) samples). "
        "The paper's column is its Table 2, on its own copy and scale of each mesh."
    )
    L.append("")
    L.append(
        "| case | noisy vertex | noisy surface | BNF vertex | BNF surface | GNF vertex | GNF surface "
        "| GJF vertex | GJF surface | paper BNF | paper GNF |"
    )
    L.append("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for r in results:
        p = r["paper"]
        L.append(
            f"| {r['case']} | {_g(r['noisy']['vertex_hausdorff'])} | {_g(r['noisy']['surface_hausdorff'])} | "
            f"{_g(r['BNF']['vertex_hausdorff'])} | {_g(r['BNF']['surface_hausdorff'])} | "
            f"{_g(r['GNF']['vertex_hausdorff'])} | {_g(r['GNF']['surface_hausdorff'])} | "
            f"{_g(r['GJF']['vertex_hausdorff'])} | {_g(r['GJF']['surface_hausdorff'])} | "
            f"{_g(p['hausdorff_BNF'])} | {_g(p['hausdorff_GNF'])} |"
        )
    L.append("")
    L.append("## Seconds (whole denoiser, cold: topology built inside)")
    L.append("")
    L.append(
        f"Wall seconds, with the cases run in {meta.get('jobs', 1)} process(es) at once on the shared machine "
        "(waiting for a core included), and GNF's CPU seconds (time.process_time, one thread), which "
        "is what it costs on an idle core."
    )
    L.append("")
    L.append("| case | faces | BNF s | GNF s | GJF s | GNF CPU s | paper BNF s | paper GNF s |")
    L.append("|---|---:|---:|---:|---:|---:|---:|---:|")
    for r in results:
        p = r["paper"]
        L.append(
            f"| {r['case']} | {r['faces']:,} | {r['BNF']['seconds']:.2f} | {r['GNF']['seconds']:.2f} | "
            f"{r['GJF']['seconds']:.2f} | {_f(r['GNF'].get('cpu_seconds'), '{:.2f}')} | "
            f"{_f(p['seconds_BNF'], '{:.2f}')} | {_f(p['seconds_GNF'], '{:.2f}')} |"
        )
    L.append("")
    if "nicolo_n1" in by_case:
        r = by_case["nicolo_n1"]
        L.append(
            f"GNF on nicolo_n1 ({r['faces']:,} faces): **{r['GNF']['cpu_seconds']:.1f} CPU s** "
            f"({r['GNF']['seconds']:.1f} s wall on the shared machine) for the whole denoiser "
            "(20 guidance + filter passes and 200 vertex iterations, numpy/scipy.sparse, one thread); "
            f"the paper's Table 3 gives {_f(r['paper']['seconds_GNF'], '{:.2f}')} s on its own machine."
        )
        L.append("")
    if speed is not None:
        ok = "meets" if speed["cold_seconds_median"] < speed["target_seconds"] else "MISSES"
        L.append("## BNF speed")
        L.append("")
        L.append(
            f"`bilateral_normals` with 20 iterations on {speed['case']} ({speed['faces']:,} faces): "
            f"**{speed['cold_seconds_median']:.2f} s** cold (topology context built inside; median of "
            f"{speed['repeats']}, min {speed['cold_seconds_min']:.2f} s), {speed['warm_seconds_median']:.2f} s "
            f"with a reused `MeshContext`. Target < {speed['target_seconds']:.0f} s on this machine: {ok} it "
            f"(1-minute load average {speed['load_average_1min']:.2f} during the measurement; the 2 cores are "
            "shared, so figures under load are pessimistic). "
            "The paper reports 15.56 s for BNF on Nicolo (Table 3, whole denoiser, its own machine)."
        )
        L.append("")
    L.append("## Where our numbers differ from the paper's, and why")
    L.append("")
    L.append("MAE difference, ours minus the paper's (degrees; negative = ours lower), for the cases with a table row:")
    L.append("")
    for r in results:
        p = r["paper"]
        if p["mae_deg_BNF"] is None:
            continue
        L.append(
            f"- `{r['case']}` ({r['paper_row']}): BNF {r['BNF']['mae'] - p['mae_deg_BNF']:+.2f}, "
            f"GNF {r['GNF']['mae'] - p['mae_deg_GNF']:+.2f}"
        )
    L.append("")
    L.append(
        "- **BNF** is close to (within about a degree of) or below the paper's BNF on the smooth organic "
        "meshes and on fandisk / trim-star at 0.2. It falls behind on `rockerarm_n3` and `pyramid_kinect`, "
        "two cases whose data differ from the paper's (below). At high noise (`fandisk_n6`, `fandisk_n9`, "
        "`trim-star_n5`) the fixed sigma_r = 0.35 takes much of the noise for features and BNF keeps it; "
        "the paper's figures for those cases are not in its tables, so there is nothing to compare with."
    )
    gnf_vs_gjf = [r for r in results if r["GNF"]["mae"] < r["GJF"]["mae"]]
    L.append(
        "- **GNF** is Zhang et al.'s filter with the authors' published defaults. Choosing each face's "
        "guidance from the most consistent patch that contains it keeps a face next to a crease guided by "
        "its own side, so the range weights separate the two sides of sharp edges. It beats the Eq 4-5 "
        f"filter (GJF) on {len(gnf_vs_gjf)} of {len(results)} cases. Like the original it can take the "
        "facets of a coarse, curved tessellation, or strong noise, for features and flatten them into "
        "larger planar pieces; GuidedDenoising's per-mesh parameter choice (which the paper's runs may have "
        "used) is not reproduced here. Its largest gap to the paper is on `rockerarm_n3`, whose "
        "tessellation differs from the paper's (below) and where BNF is behind by a similar margin."
    )
    L.append(
        "- **GJF** (the paper's Eq 4-5 filter) takes its guidance from a mean normal that is itself "
        "averaged across a crease, so its range weights do not separate the two sides: it blurs sharp CAD "
        "edges (fandisk, trim-star), is more robust than BNF to strong noise and is on par with BNF on "
        "organic meshes."
    )
    L.append(
        "- **Not all noisy inputs are the paper's.** The noise of `gargoyle_n2`, `fandisk_n2`, `fandisk_n9` "
        "and `rockerarm_n3` was regenerated for this set with fixed seeds; `rockerarm_n3` is a 10,044-vertex "
        "tessellation (the paper's has 9,413); `pyramid_kinect` is a Kinect scan with 6,627 vertices (the "
        "paper's has 6,915). The other Gaussian cases carry the published noisy meshes "
        "(see `shared/README.md`)."
    )
    L.append(
        "- **Fixed parameters.** The paper's BNF/GNF runs may use per-mesh parameters; here one setting "
        "(above) is used everywhere, and nothing was tuned on the bench cases."
    )
    L.append(
        "- **Hausdorff scale.** Distances are in each mesh's own units; the paper's Table 2 uses its copies "
        "of the meshes, whose scale may differ, so compare Hausdorff columns only within a row's ratios."
    )
    L.append(
        "- **Rows without paper numbers.** `fandisk_n9` and `trim-star_n5` name figures "
        "(`... Figure 8`, `... Figure 5`) that are not rows of the tables; cases without a `paper_row` "
        f"(peer-comparison inputs) have none either: {DASH}."
    )
    L.append(
        "- **Timing.** Our seconds are on the machine above with vectorised numpy/scipy filters; the paper's "
        "Table 3 is on its own hardware and implementation."
    )
    L.append("")
    return "\n".join(L)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", type=Path, default=ROOT.parent / "shared" / "data", help="shared data folder")
    ap.add_argument("--tables", type=Path, default=None, help="paper tables.json (default DATA/../paper/tables.json)")
    ap.add_argument("--out", type=Path, default=ROOT / "docs", help="where classical.md / classical.json go")
    ap.add_argument("--no-write", action="store_true", help="print only")
    ap.add_argument("--jobs", type=int, default=1, help="cases run in this many processes at once (default 1)")
    args = ap.parse_args(argv)

    manifest_path = args.data / "manifest.json"
    if not manifest_path.is_file():
        print(f"no manifest at {manifest_path}; pass --data", file=sys.stderr)
        return 2
    manifest = json.loads(manifest_path.read_text())
    tables_path = args.tables or args.data.parent / "paper" / "tables.json"
    tables = json.loads(tables_path.read_text())

    cols = (
        f"{'case':16s} {'faces':>7s} {'noisy':>7s} {'BNF':>7s} {'GNF':>7s} {'GJF':>7s} {'pBNF':>7s} {'pGNF':>7s} "
        f"{'vH BNF':>9s} {'vH GNF':>9s} {'sH BNF':>9s} {'sH GNF':>9s} {'s BNF':>6s} {'s GNF':>6s}"
    )
    print(cols)
    results = []
    with ProcessPoolExecutor(max(1, args.jobs)) as pool:
        done = pool.map(run_case, [args.data] * len(manifest["bench"]), manifest["bench"])
        for case, r in zip(manifest["bench"], done):
            r["paper"] = _paper(tables, case.get("paper_row"))
            results.append(r)
            p = r["paper"]
            print(
                f"{r['case']:16s} {r['faces']:7d} {r['noisy']['mae']:7.3f} {r['BNF']['mae']:7.3f} {r['GNF']['mae']:7.3f} "
                f"{r['GJF']['mae']:7.3f} {_f(p['mae_deg_BNF']):>7s} {_f(p['mae_deg_GNF']):>7s} "
                f"{r['BNF']['vertex_hausdorff']:9.4g} {r['GNF']['vertex_hausdorff']:9.4g} "
                f"{r['BNF']['surface_hausdorff']:9.4g} {r['GNF']['surface_hausdorff']:9.4g} "
                f"{r['BNF']['seconds']:6.2f} {r['GNF']['seconds']:6.2f}",
                flush=True,
            )

    speed = None
    nicolo = [c for c in manifest["bench"] if c["case"] == "nicolo_n1"]
    if nicolo:
        speed = bnf_speed(args.data, nicolo[0])
        print(
            f"\nBNF speed, bilateral_normals x20 on nicolo_n1 ({speed['faces']} faces): "
            f"cold {speed['cold_seconds_median']:.3f} s (median of {speed['repeats']}), "
            f"warm {speed['warm_seconds_median']:.3f} s; target < 1 s"
        )

    meta = {
        "date": _dt.datetime.now().astimezone().strftime("%Y-%m-%d %H:%M %Z"),
        "machine": machine_description(),
        "parameters": PARAMS | {"sigma_s_meaning": "x mean adjacent-centroid distance", "radius_meaning": "same"},
        "data": str(args.data),
        "jobs": max(1, args.jobs),
    }
    if not args.no_write:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "classical.md").write_text(markdown(results, speed, meta))
        (args.out / "classical.json").write_text(
            json.dumps({"meta": meta, "cases": results, "bnf_speed": speed}, indent=1) + "\n"
        )
        print(f"wrote {args.out / 'classical.md'} and {args.out / 'classical.json'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
