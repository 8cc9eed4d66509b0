"""Model selection on a validation split of the *training* data (never the benchmark).

Trains cascades on part of ``../shared/data/train`` plus procedural CAD shapes
and scores them on held-out training objects and held-out CAD shapes at several
noise levels. Each ``--variant`` is a JSON dict of CascadeDenoiser parameters;
results (per validation mesh: predicted-normal MAE and final-mesh MAE) are
printed and appended to a JSON-lines file.

    python benchmarks/validate.py --variant '{}' --variant '{"reading": "scales"}'
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from meshlab_rnn.cascade import CascadeDenoiser
from meshlab_rnn.classical import denoise_bnf
from meshlab_rnn.geometry import face_normals
from meshlab_rnn.io import load_mesh
from meshlab_rnn.metrics import mean_angular_error, normal_angular_errors
from meshlab_rnn.shapes import cad_shapes
from meshlab_rnn.training import subdivide_small, synthesize_pairs

HERE = Path(__file__).resolve().parent
DATA = HERE.parent.parent / "shared" / "data" / "train"
VAL_OBJECTS = ("homer", "twelve", "cheburashka")
VAL_LEVELS = (0.1, 0.3, 0.6)


def build_data(args):
    cache = Path(args.cache)
    if args.subdivide_below:
        cache = cache.with_name(f"{cache.stem}_sub{args.subdivide_below}{cache.suffix}")
    if cache.exists():
        z = np.load(cache, allow_pickle=True)
        return list(z["train"]), list(z["val"]), list(z["val_names"])
    train_meshes, val_meshes, val_names = [], [], []
    for p in sorted(DATA.glob("*.ply")):
        V, F = load_mesh(p)
        (val_meshes if p.stem in VAL_OBJECTS else train_meshes).append((V, F))
        if p.stem in VAL_OBJECTS:
            val_names.append(p.stem)
    t = time.perf_counter()
    cad = cad_shapes(args.cad + args.cad_val, seed=1234, target_faces=args.cad_faces)
    print(f"{len(cad)} CAD shapes in {time.perf_counter() - t:.1f}s", file=sys.stderr)
    if args.subdivide_below:
        train_meshes += subdivide_small(train_meshes, below=args.subdivide_below)
    # Held-out objects, also subdivided once: smooth at the scale of a triangle, like high-resolution scans.
    sub = subdivide_small(val_meshes, below=10**9)
    val_meshes += sub
    val_names += [f"{n}-sub" for n in val_names]
    train_meshes += cad[: args.cad]
    val_meshes += cad[args.cad :]
    val_names += [f"cad{i}" for i in range(args.cad_val)]
    train = synthesize_pairs(train_meshes, levels=args.levels, seeds=(0,), noise=args.noise, random_state=7)
    val = []
    for (V, F), name in zip(val_meshes, val_names):
        for lv in VAL_LEVELS:
            val.append((synthesize_pairs([(V, F)], levels=(lv,), seeds=(99,), noise=args.noise, random_state=11)[0], f"{name}@{lv}"))
    val_pairs = [v[0] for v in val]
    names = [v[1] for v in val]
    arr = np.empty(len(train), dtype=object)
    arr[:] = train
    varr = np.empty(len(val_pairs), dtype=object)
    varr[:] = val_pairs
    np.savez(cache, train=arr, val=varr, val_names=np.array(names))
    return train, val_pairs, names


def score(model, val, names, final_iterations=None):
    rows = {}
    for (Vn, Vc, F), name in zip(val, names):
        Vd, N = model.denoise(Vn, F, return_normals=True, vertex_iterations=final_iterations)
        rows[name] = (
            float(normal_angular_errors(N, face_normals(Vc, F)).mean()),
            mean_angular_error(Vd, F, Vc),
        )
    return rows


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--variant", action="append", default=[])
    ap.add_argument("--cad", type=int, default=24)
    ap.add_argument("--cad-val", type=int, default=6)
    ap.add_argument("--cad-faces", type=int, default=6000)
    ap.add_argument("--levels", type=float, nargs="+", default=[0.1, 0.2, 0.3, 0.5, 0.7])
    ap.add_argument("--noise", default="gaussian")
    ap.add_argument("--cache", default="/tmp/meshlab_rnn_val_cache2.npz")
    ap.add_argument("--subdivide-below", type=int, default=0, help="augment training with subdivided small meshes")
    ap.add_argument("--out", default=str(HERE / "validation_results.jsonl"))
    ap.add_argument("--bnf", action="store_true", help="also score the BNF baseline")
    ap.add_argument("--final-iterations", type=int, nargs="+", default=[],
                    help="also score these vertex-update iterations after the last stage")
    args = ap.parse_args()
    train, val, names = build_data(args)
    print(f"{len(train)} training pairs, {len(val)} validation pairs", file=sys.stderr)
    if args.bnf:
        rows = {n: (np.nan, mean_angular_error(denoise_bnf(Vn, F), F, Vc)) for (Vn, Vc, F), n in zip(val, names)}
        print("BNF", json.dumps({k: round(v[1], 2) for k, v in rows.items()}))
        print(f"BNF mean mesh MAE {np.mean([v[1] for v in rows.values()]):.3f}")
    for v in args.variant or ["{}"]:
        params = json.loads(v)
        t = time.perf_counter()
        model = CascadeDenoiser(random_state=0, **params).fit(train)
        fit_s = time.perf_counter() - t
        rows = score(model, val, names)
        cad = [r[1] for n, r in rows.items() if n.startswith("cad")]
        org = [r[1] for n, r in rows.items() if not n.startswith("cad")]
        res = {
            "variant": params,
            "fit_seconds": round(fit_s, 1),
            "mean_normals": round(float(np.mean([r[0] for r in rows.values()])), 3),
            "mean_mesh": round(float(np.mean([r[1] for r in rows.values()])), 3),
            "cad_mesh": round(float(np.mean(cad)), 3),
            "organic_mesh": round(float(np.mean(org)), 3),
            "stages": [(s["input_mae_deg"], s["output_mae_deg"]) for s in model.training_record_["stages"]],
            "per_mesh": {k: [round(x, 2) for x in r] for k, r in rows.items()},
        }
        print(json.dumps(res))
        for its in args.final_iterations:
            r2 = score(model, val, names, its)
            res[f"mean_mesh_final{its}"] = round(float(np.mean([r[1] for r in r2.values()])), 3)
            res[f"cad_mesh_final{its}"] = round(float(np.mean([r[1] for n, r in r2.items() if n.startswith("cad")])), 3)
            res[f"organic_mesh_final{its}"] = round(float(np.mean([r[1] for n, r in r2.items() if not n.startswith("cad")])), 3)
            print(its, res[f"mean_mesh_final{its}"], res[f"cad_mesh_final{its}"], res[f"organic_mesh_final{its}"], flush=True)
        with open(args.out, "a") as fh:
            fh.write(json.dumps(res) + "\n")


if __name__ == "__main__":
    main()
