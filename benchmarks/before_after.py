#!/usr/bin/env python
"""Before/after check of a speed change: the same model on every bench case, old code vs new code.

A benchmark, not a test: it prints a table. ``--old`` is a checkout of the code before the
change (for example ``git worktree add /tmp/old <commit>``). For each case, the old and the
new code denoise the noisy mesh in fresh subprocesses, alternately (``--repeats`` times each,
median CPU and wall seconds), and the table gives the final-mesh MAE (Eq 14, degrees) of
both, their difference, the largest vertex difference relative to the bounding box, and the
CPU speed-up::

    git worktree add /tmp/old e763238
    python benchmarks/before_after.py --old /tmp/old --data ../shared/data

Both sides load the same model file (``--model``, default the new code's shipped default),
so only the code differs.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

CHILD = r"""
import json, sys, time
import numpy as np
import meshlab_rnn
assert meshlab_rnn.__file__.startswith(sys.argv[4]), (meshlab_rnn.__file__, sys.argv[4])
from meshlab_rnn.io import load_mesh
from meshlab_rnn.models import load_model
V, F = load_mesh(sys.argv[1])
model = load_model(sys.argv[3])
c0, t0 = time.process_time(), time.perf_counter()
X = model.denoise(V, F)
c1, t1 = time.process_time(), time.perf_counter()
np.save(sys.argv[2], X)
print(json.dumps({"cpu": c1 - c0, "wall": t1 - t0}))
"""


def _run(code_root: Path, noisy: Path, out: Path, model: str) -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(code_root)
    # Run outside both trees: ``python -c`` puts the working directory first on sys.path.
    res = subprocess.run([sys.executable, "-c", CHILD, str(noisy), str(out), model, str(code_root.resolve())], env=env, check=True,
                         capture_output=True, text=True, cwd=out.parent)
    return json.loads(res.stdout.strip().splitlines()[-1])


def _mae(V, F, gt) -> float:
    from meshlab_rnn.geometry import unit_face_normals

    N = unit_face_normals(V, F)[0]
    return float(np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", N, gt), -1, 1))).mean())


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="benchmarks/before_after.py", description=__doc__.split("\n\n")[0])
    p.add_argument("--old", required=True, type=Path, help="checkout of the code before the change")
    p.add_argument("--data", default=str(ROOT.parent / "shared" / "data"), help="folder with manifest.json")
    p.add_argument("--cases", default="", help="comma-separated bench case names (default: all)")
    p.add_argument("--model", default=str(ROOT / "meshlab_rnn" / "models" / "default.npz"), help="model file both sides load")
    p.add_argument("--repeats", type=int, default=1, help="runs per side and case (median)")
    p.add_argument("--json", type=Path, help="also write the rows to this JSON file")
    args = p.parse_args(argv)
    sys.path.insert(0, str(ROOT))
    from meshlab_rnn.geometry import unit_face_normals
    from meshlab_rnn.io import load_mesh

    data = Path(args.data).resolve()  # the children run in a scratch folder
    model = str(Path(args.model).resolve()) if Path(args.model).exists() else args.model
    cases = json.loads((data / "manifest.json").read_text())["bench"]
    if args.cases:
        wanted = args.cases.split(",")
        cases = [c for c in cases if c["case"] in wanted]
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for c in cases:
            noisy, clean = data / c["noisy"], data / c["clean"]
            runs = {"old": [], "new": []}
            for _ in range(args.repeats):
                for side, root in (("old", args.old.resolve()), ("new", ROOT)):
                    runs[side].append(_run(root, noisy, Path(tmp) / f"{side}.npy", model))
            V, F = load_mesh(noisy)
            gt = unit_face_normals(load_mesh(clean)[0], F)[0]
            Xo, Xn = np.load(Path(tmp) / "old.npy"), np.load(Path(tmp) / "new.npy")
            bbox = float(np.ptp(V, axis=0).max())
            row = {"case": c["case"], "faces": int(F.shape[0]), "mae_old": _mae(Xo, F, gt), "mae_new": _mae(Xn, F, gt),
                   "max_dv_bbox": float(np.abs(Xo - Xn).max() / bbox),
                   "cpu_old": statistics.median(r["cpu"] for r in runs["old"]),
                   "cpu_new": statistics.median(r["cpu"] for r in runs["new"]),
                   "wall_old": statistics.median(r["wall"] for r in runs["old"]),
                   "wall_new": statistics.median(r["wall"] for r in runs["new"])}
            rows.append(row)
            print(json.dumps(row), file=sys.stderr, flush=True)
    print("| case | faces | MAE before | MAE after | change | max \\|dV\\| / bbox | CPU s before | CPU s after "
          "| CPU speed-up | wall s before | wall s after |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['case']} | {r['faces']:,} | {r['mae_old']:.4f} | {r['mae_new']:.4f} | "
              f"{r['mae_new'] - r['mae_old']:+.5f} | {r['max_dv_bbox']:.1e} | {r['cpu_old']:.2f} | {r['cpu_new']:.2f} | "
              f"{r['cpu_old'] / r['cpu_new']:.2f} | {r['wall_old']:.2f} | {r['wall_new']:.2f} |")
    co, cn = sum(r["cpu_old"] for r in rows), sum(r["cpu_new"] for r in rows)
    print(f"| **all {len(rows)}** | | | | max \\|change\\| {max(abs(r['mae_new'] - r['mae_old']) for r in rows):.1e} deg "
          f"| | {co:.1f} | {cn:.1f} | **{co / cn:.2f}** | | |")
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
