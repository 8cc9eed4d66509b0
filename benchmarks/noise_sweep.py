"""Noise-level sweep on held-out *training-validation* meshes (never a benchmark object).

One organic and one CAD mesh from the validation split of ``benchmarks/validate_routed.py``
(the organic one a training object held out of the shipped model's training, the CAD one
a procedural shape from a seed the shipped model never saw), Gaussian noise along the
normals at levels 0.05 to 0.9, scored by the final-mesh MAE of the learned model next to
PyMeshLab's Taubin smoothing and BNF. Writes ``docs/noise_sweep_validation.{md,json,png}``.

    python benchmarks/noise_sweep.py --data ../shared/data --out docs
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from meshlab_rnn.classical import denoise_bnf
from meshlab_rnn.evaluation import SMOOTHER_DEFAULTS, _smoother, machine_description
from meshlab_rnn.io import load_mesh
from meshlab_rnn.metrics import mean_angular_error
from meshlab_rnn.models import load_model
from meshlab_rnn.noise import gaussian_noise
from meshlab_rnn.synth.shapes import cad_shapes

LEVELS = (0.05, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", default="../shared/data", help="the shared data folder (train/ is read)")
    ap.add_argument("--out", default="docs", help="folder for noise_sweep_validation.{md,json,png}")
    ap.add_argument("--organic", default="rabbit", help="held-out training object (file stem in train/)")
    ap.add_argument("--model", default=None, help="model name or path (default: the shipped default)")
    ap.add_argument("--levels", type=float, nargs="+", default=list(LEVELS))
    args = ap.parse_args(argv)
    train = Path(args.data) / "train"
    if not train.is_dir():
        print(f"noise_sweep: no training data at {train}", file=sys.stderr)
        return 2
    model = load_model(args.model)
    # The validation split's first held-out CAD shape (cad_shapes(30, seed=1234)[24]).
    meshes = {args.organic: load_mesh(train / f"{args.organic}.ply"), "cad-val0": cad_shapes(25, seed=1234, target_faces=6000)[24]}
    name, params = SMOOTHER_DEFAULTS["taubin"]
    methods = {"RNN": lambda V, F: model.denoise(V, F), "Taubin": lambda V, F: _smoother(name, params)(V, F)[0],
               "BNF": lambda V, F: denoise_bnf(V, F)}
    rows = {}
    t0 = time.perf_counter()
    for mname, (V, F) in meshes.items():
        rows[mname] = {}
        for lv in args.levels:
            Vn = gaussian_noise(V, F, level=lv, seed=int(round(lv * 1000)) + 17)
            r = {"noisy": mean_angular_error(Vn, F, V)}
            for k, fn in methods.items():
                r[k] = mean_angular_error(fn(Vn, F), F, V)
            rows[mname][str(lv)] = r
            print(mname, lv, {k: round(v, 2) for k, v in r.items()}, flush=True)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "noise_sweep_validation.json").write_text(json.dumps({"machine": machine_description(), "rows": rows}, indent=1))
    lines = ["# Noise-level sweep on validation meshes (final-mesh MAE, degrees)", "",
             "Held-out training-validation meshes, never a benchmark object: "
             f"`{args.organic}` (a training object left out of the shipped model's training) and `cad-val0` "
             "(a procedural CAD shape from a seed the model never saw). Gaussian noise along the normals, "
             "x mean edge length. Regenerate: `python benchmarks/noise_sweep.py --data ../shared/data --out docs` "
             f"({time.perf_counter() - t0:.0f} s on {machine_description()}).", ""]
    for mname, r in rows.items():
        lines += [f"## {mname}", "", "| level | noisy | RNN | Taubin | BNF | RNN <= both |", "|---|---:|---:|---:|---:|:---:|"]
        for lv, v in r.items():
            ok = v["RNN"] <= min(v["Taubin"], v["BNF"]) + 1e-9
            lines.append(f"| {lv} | {v['noisy']:.2f} | {v['RNN']:.2f} | {v['Taubin']:.2f} | {v['BNF']:.2f} | {'yes' if ok else '**no**'} |")
        lines.append("")
    lines.append("![sweep](images/noise_sweep_validation.png)")
    (out / "noise_sweep_validation.md").write_text("\n".join(lines) + "\n")
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print("noise_sweep: matplotlib missing (pip install \".[eval]\"); no plot written", file=sys.stderr)
        return 0
    fig, axes = plt.subplots(1, len(rows), figsize=(5 * len(rows), 3.6))
    for ax, (mname, r) in zip(np.atleast_1d(axes), rows.items()):
        lv = [float(k) for k in r]
        for k, style in (("RNN", "o-"), ("Taubin", "s--"), ("BNF", "^--")):
            ax.plot(lv, [v[k] for v in r.values()], style, label=k)
        ax.set_title(mname)
        ax.set_xlabel("noise level (x mean edge length)")
        ax.set_ylabel("final-mesh MAE (deg)")
        ax.grid(alpha=0.3)
        ax.legend()
    fig.tight_layout()
    (out / "images").mkdir(exist_ok=True)
    fig.savefig(out / "images" / "noise_sweep_validation.png", dpi=110)
    return 0


if __name__ == "__main__":
    sys.exit(main())
