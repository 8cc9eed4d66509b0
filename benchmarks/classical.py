#!/usr/bin/env python
"""Benchmark the classical baselines (BNF, GNF) on every bench case of ``shared/data``.

Runs :func:`meshlab_rnn.classical.denoise_bnf` and :func:`~meshlab_rnn.classical.denoise_gnf`
with the reference defaults (sigma_r 0.35, 20 normal iterations, 10 vertex
iterations, sigma_s = 1 x the mean adjacent-centroid distance, vertex 1-ring)
on each case of ``manifest.json``'s ``bench`` list, and prints MAE (Eq 14),
vertex Hausdorff (Eq 15-16), PyMeshLab surface Hausdorff and seconds, next to
the paper's BNF / GNF columns where the case has a ``paper_row`` in the tables.
It also times ``bilateral_normals`` (20 iterations, cold: topology included) on
``nicolo_n1``.

Nothing here is tuned: the parameters are the fixed reference defaults.

Usage::

    python benchmarks/classical.py                 # ../shared/data, writes docs/classical.{md,json}
    python benchmarks/classical.py --data DIR --no-write
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from meshlab_rnn.evaluation import machine_description  # noqa: E402
from meshlab_rnn.classical import denoise_bnf, denoise_gnf  # noqa: E402
from meshlab_rnn.geometry import MeshContext  # noqa: E402
from meshlab_rnn.io import load_mesh  # noqa: E402
from meshlab_rnn.metrics import mean_angular_error, surface_hausdorff, vertex_hausdorff  # noqa: E402
from meshlab_rnn.normal_filters import bilateral_normals  # noqa: E402

DEFAULTS = {"sigma_s": 1.0, "sigma_r": 0.35, "normal_iterations": 20, "vertex_iterations": 10, "ring": 1}
METHODS = {"BNF": denoise_bnf, "GNF": denoise_gnf}
DASH = "—"


def _paper(tables: dict, row: str | None) -> dict:
    """The paper's BNF / GNF numbers for an exact row name, or None entries."""
    out = {"row_found": False}
    for key in ("mae_deg", "hausdorff"):
        for m in METHODS:
            out[f"{key}_{m}"] = None
    for m in METHODS:
        out[f"seconds_{m}"] = None
    if row is None or row not in tables["mae_deg"]:
        return out
    out["row_found"] = True
    methods = tables["methods"]
    for key in ("mae_deg", "hausdorff"):
        vals = tables[key].get(row)
        if vals is not None:
            for m in METHODS:
                out[f"{key}_{m}"] = vals[methods.index(m)]
    short = row.split(" (")[0]
    sec = tables["seconds"]
    if short in sec:
        for m in METHODS:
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
        t0 = time.perf_counter()
        Vd = fn(Vn, F, **DEFAULTS)  # cold: the topology context is built inside
        sec = time.perf_counter() - t0
        res[name] = {
            "mae": mean_angular_error(Vd, F, Vc),
            "vertex_hausdorff": vertex_hausdorff(Vd, Vc),
            "surface_hausdorff": surface_hausdorff(Vd, F, Vc, F),
            "seconds": sec,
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
    L.append("# Classical baselines: BNF and GNF on the bench set")
    L.append("")
    L.append(f"Generated by `python benchmarks/classical.py` on {meta['date']}.  ")
    L.append(f"Machine: {meta['machine']}.")
    L.append("")
    L.append(
        "Parameters (the fixed reference defaults, not tuned on any case): sigma_r = 0.35, 20 normal "
        "iterations, 10 vertex iterations (Eq 13), sigma_s = 1 x the mean distance between centroids of "
        "edge-adjacent faces, vertex 1-ring face neighbourhood. Paper numbers are from "
        "`shared/paper/tables.json` (Tables 1-3), matched by the case's exact `paper_row`; "
        f"{DASH} where the case has no row in the tables."
    )
    L.append("")
    L.append("## Mean angular error (degrees, Eq 14)")
    L.append("")
    L.append("| case | faces | noisy | BNF | GNF | paper BNF | paper GNF |")
    L.append("|---|---:|---:|---:|---:|---:|---:|")
    for r in results:
        p = r["paper"]
        L.append(
            f"| {r['case']} | {r['faces']:,} | {r['noisy']['mae']:.3f} | {r['BNF']['mae']:.3f} | "
            f"{r['GNF']['mae']:.3f} | {_f(p['mae_deg_BNF'])} | {_f(p['mae_deg_GNF'])} |"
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
        "| paper BNF | paper GNF |"
    )
    L.append("|---|---:|---:|---:|---:|---:|---:|---:|---:|")
    for r in results:
        p = r["paper"]
        L.append(
            f"| {r['case']} | {_g(r['noisy']['vertex_hausdorff'])} | {_g(r['noisy']['surface_hausdorff'])} | "
            f"{_g(r['BNF']['vertex_hausdorff'])} | {_g(r['BNF']['surface_hausdorff'])} | "
            f"{_g(r['GNF']['vertex_hausdorff'])} | {_g(r['GNF']['surface_hausdorff'])} | "
            f"{_g(p['hausdorff_BNF'])} | {_g(p['hausdorff_GNF'])} |"
        )
    L.append("")
    L.append("## Seconds (whole denoiser, cold: topology built inside)")
    L.append("")
    L.append("| case | faces | BNF s | GNF s | paper BNF s | paper GNF s |")
    L.append("|---|---:|---:|---:|---:|---:|")
    for r in results:
        p = r["paper"]
        L.append(
            f"| {r['case']} | {r['faces']:,} | {r['BNF']['seconds']:.2f} | {r['GNF']['seconds']:.2f} | "
            f"{_f(p['seconds_BNF'], '{:.2f}')} | {_f(p['seconds_GNF'], '{:.2f}')} |"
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
    L.append(
        "- **GNF is not Zhang et al.'s GNF.** Our guided filter uses the paper's Eq 5 guidance, a "
        "Gaussian-weighted mean normal over the 1-ring, not the patch-consistency guidance of Zhang et al. "
        "(the normal of the most consistent patch). A mean normal is itself averaged across a crease, so the "
        "range weights of Eq 4 no longer separate the two sides: GNF blurs sharp CAD edges and is far worse "
        "than BNF on fandisk and trim-star at moderate noise (about 11-12 degrees against the paper's ~2-7), "
        "while the paper's GNF is close to its BNF. The same smoothing makes our GNF more robust than BNF to "
        "strong noise (fandisk_n6/n9, trim-star_n5) and on the organic meshes it is on par with BNF."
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
        "- **Timing.** Our seconds are on the machine above with a vectorised float32 filter; the paper's "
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
    args = ap.parse_args(argv)

    manifest_path = args.data / "manifest.json"
    if not manifest_path.is_file():
        print(f"no manifest at {manifest_path}; pass --data", file=sys.stderr)
        return 2
    manifest = json.loads(manifest_path.read_text())
    tables_path = args.tables or args.data.parent / "paper" / "tables.json"
    tables = json.loads(tables_path.read_text())

    cols = (
        f"{'case':16s} {'faces':>7s} {'noisy':>7s} {'BNF':>7s} {'GNF':>7s} {'pBNF':>7s} {'pGNF':>7s} "
        f"{'vH BNF':>9s} {'vH GNF':>9s} {'sH BNF':>9s} {'sH GNF':>9s} {'s BNF':>6s} {'s GNF':>6s}"
    )
    print(cols)
    results = []
    for case in manifest["bench"]:
        r = run_case(args.data, case)
        r["paper"] = _paper(tables, case.get("paper_row"))
        results.append(r)
        p = r["paper"]
        print(
            f"{r['case']:16s} {r['faces']:7d} {r['noisy']['mae']:7.3f} {r['BNF']['mae']:7.3f} {r['GNF']['mae']:7.3f} "
            f"{_f(p['mae_deg_BNF']):>7s} {_f(p['mae_deg_GNF']):>7s} "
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
        "parameters": DEFAULTS | {"sigma_s_meaning": "x mean adjacent-centroid distance"},
        "data": str(args.data),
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
