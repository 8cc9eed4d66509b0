"""Model selection on validation split v2 (issue 8): CAD and organic weighed equally, never the benchmark.

Split (all from ``../shared/data/train`` and procedural shapes; no benchmark mesh or object):

* **training part:** the 9 clean training meshes other than the held-out objects, 12 procedural
  organic shapes (``organic_shapes(12, seed=500, target_faces=[8000, 20000, 50000])``) and 24
  procedural CAD shapes (``cad_shapes(30, seed=1234, target_faces=6000)[:24]``), Gaussian noise
  along the normals at 0.1, 0.2, 0.3, 0.5, 0.7;
* **validation part:** the held-out objects ``homer``, ``cheburashka`` (small, smooth) and ``angel``,
  ``rabbit`` (48k/74k-face detailed range scans) plus 4 procedural organic shapes of another seed
  (``organic_shapes(4, seed=900, target_faces=[20000, 60000])``) at levels 0.1, 0.2, 0.3 (organic: 24
  meshes), and the 6 remaining CAD shapes at 0.1, 0.3, 0.6 (CAD: 18 meshes). Means are reported per
  group and as the mean of the two group means (equal weight).

Subcommands:

    python benchmarks/validate_routed.py train OUT.npz {organic,cad,mixed} [--params JSON] [--organic-shapes N]
    python benchmarks/validate_routed.py score MODEL.npz OUT.json     # per stage, per final vertex update
    python benchmarks/validate_routed.py baselines OUT.json            # BNF, Laplacian, Taubin
    python benchmarks/validate_routed.py router OUT.json               # router features and accuracy
    python benchmarks/validate_routed.py shipped docs/validation_shipped.json  # the figures the docs quote
    python benchmarks/validate_routed.py summary A.json [B.json ...]   # group means
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
from meshlab_rnn.synth.splits import (  # noqa: E402,F401 - the split, shared with validate_v3.py and the tests
    DATA, VAL_OBJECTS, LEVELS, ORG_LEVELS, CAD_LEVELS, SCAN_LEVELS, GATE_SCAN_OBJECTS,
    all_val, cad_split, mechanical_train, organic_train, organic_val, real_split, scan_train, training_part, val_pairs,
    CAD_KEYS, ORGANIC_KEYS,
)


def _labelled(part: dict) -> list:
    """Router training data: a training mesh labelled by its clean geometry, a generated one by its kind.

    Not by where a real mesh comes from: ``twelve`` and ``beetle-alt`` are CAD-like
    (:func:`meshlab_rnn.routing.geometric_label`). A generated part is a CAD part by
    construction, also where its coarse tessellation of a curved face looks organic.
    """
    from meshlab_rnn.routing import geometric_label

    real = [(p, geometric_label(p[1], p[2])) for k in ("real", "corr_real") for p in part.get(k, [])]
    return real + [(p, "organic") for k in ORGANIC_KEYS for p in part.get(k, [])] \
        + [(p, "cad") for k in CAD_KEYS for p in part.get(k, [])]


def _real_for(kind, real_pairs) -> list:
    """The training meshes a specialist learns from: every one for CAD, the organic-looking ones for organic."""
    from meshlab_rnn.routing import geometric_label

    if kind != "organic":
        return list(real_pairs)
    return [p for p in real_pairs if geometric_label(p[1], p[2]) == "organic"]


def cmd_train(args):
    from meshlab_rnn.cascade import CascadeDenoiser

    groups = {"cad": ("cad",), "organic": ("organic",), "mixed": ("cad", "organic")}[args.kind]
    part = training_part(groups, levels=args.levels, noise=args.noise, organic_shapes=args.organic_shapes,
                         mechanical=args.mechanical, scans=args.scans, correlated_levels=args.correlated_levels,
                         cone=args.cone, sensor=args.sensor, report=(data_report := {}))
    real = part["real"] + part.get("corr_real", [])
    # issue 16's order first (a "mixed" fit sees its pairs in the order it was made with), then issue 23's
    keys = ("cad", "organic", "scan_cad", "scan_organic", "corr_cad", "corr_organic", "cone")
    assert set(keys) == set(CAD_KEYS + ORGANIC_KEYS)
    pairs = _real_for(args.kind, real) + [p for k in keys for p in part.get(k, [])]
    t = time.perf_counter()
    params = {"descriptor": {"frame_axis": "feature"}, **json.loads(args.params)}
    model = CascadeDenoiser(random_state=0, **params).fit(pairs)
    # what the generators left out (kernel refusals, unseen viewpoints) and the kernel's versions,
    # so that the model's data can be told apart from another version's
    model.training_info_ = {**getattr(model, "training_info_", {}), "data_report": data_report}
    model.save(args.out)
    print(args.out, args.kind, params, len(pairs), "pairs", round(time.perf_counter() - t, 1), "s", flush=True)


FINALS = ("eq13", "solve0.01", "solve0.03", "solve0.1")


def _final(key, V, F, N, ctx):
    from meshlab_rnn.vertex_update import solve_vertices, update_vertices

    if key == "eq13":
        return update_vertices(V, F, N, iterations=40, context=ctx)
    return solve_vertices(V, F, N, fidelity=float(key[5:]), context=ctx)


def _stagewise(model, V, F):
    from meshlab_rnn.geometry import MeshContext

    ctx = MeshContext(F, V.shape[0])
    for s, V_s, Np in model.run_stages(V, ctx, len(model.stages_)):
        yield s, V_s, Np, ctx


def cmd_score(args):
    from meshlab_rnn.geometry import MeshContext, face_normals
    from meshlab_rnn.metrics import mean_angular_error, normal_angular_errors
    from meshlab_rnn.models import load_model
    from meshlab_rnn.routing import RoutedDenoiser

    model = load_model(args.model)
    rows = {}
    for (Vn, Vc, F), name in all_val(args.noise):
        t = time.perf_counter()
        G = face_normals(Vc, F)
        r = {"noisy": mean_angular_error(Vn, F, Vc), "normals": [], "mesh": {k: [] for k in FINALS}}
        m = model
        if isinstance(model, RoutedDenoiser):
            expert, proba = model.route(Vn, F)
            m = model.experts[expert]
            r["route"] = {"expert": expert, "proba": proba}
            r["shipped"] = mean_angular_error(model.denoise(Vn, F), F, Vc)
        for s, V_s, Np, ctx in _stagewise(m, Vn, F):
            r["normals"].append(float(normal_angular_errors(Np, G).mean()))
            for k in FINALS:
                r["mesh"][k].append(mean_angular_error(_final(k, V_s, F, Np, ctx), F, Vc))
        ctx = MeshContext(F, Vn.shape[0])
        r["oracle"] = {k: mean_angular_error(_final(k, Vn, F, G, ctx), F, Vc) for k in FINALS}
        rows[name] = r
        print(name, round(r["noisy"], 2), [round(x, 2) for x in r["normals"]],
              {k: [round(x, 2) for x in v] for k, v in r["mesh"].items()}, f"{time.perf_counter() - t:.1f}s", flush=True)
    Path(args.out).write_text(json.dumps(rows))


def cmd_baselines(args):
    from meshlab_rnn.classical import denoise_bnf
    from meshlab_rnn.evaluation import SMOOTHER_DEFAULTS, _smoother
    from meshlab_rnn.metrics import mean_angular_error

    fns = {"bnf": lambda V, F: denoise_bnf(V, F)}
    for k in ("laplacian", "taubin"):
        name, params = SMOOTHER_DEFAULTS[k]
        fns[k] = (lambda f: lambda V, F: f(V, F)[0])(_smoother(name, params))
    rows = {}
    for (Vn, Vc, F), name in all_val(args.noise):
        rows[name] = {"noisy": mean_angular_error(Vn, F, Vc), **{k: mean_angular_error(fn(Vn, F), F, Vc) for k, fn in fns.items()}}
        print(name, {k: round(v, 2) for k, v in rows[name].items()}, flush=True)
    Path(args.out).write_text(json.dumps(rows))


def _model_sha256(name: str) -> str:
    import hashlib

    from meshlab_rnn.models import model_path

    return hashlib.sha256(model_path(name).read_bytes()).hexdigest()


def cmd_shipped(args):
    """The shipped models' final-mesh MAE on the validation meshes, with Taubin's, as quoted in the docs.

    Writes ``{model: {"noise": ..., "rows": {mesh: {"noisy", "shipped", "taubin"}}}}``;
    ``benchmarks/doc_figures.py`` renders the README's and docs/ablation.md's figures from it.
    """
    from meshlab_rnn.evaluation import SMOOTHER_DEFAULTS, _smoother
    from meshlab_rnn.metrics import mean_angular_error
    from meshlab_rnn.models import load_model

    name, params = SMOOTHER_DEFAULTS["taubin"]
    taubin = _smoother(name, params)
    out = {}
    for spec in args.models:
        model_name, _, noise = spec.partition(":")
        model = load_model(None if model_name == "default" else model_name)
        rows = {}
        for (Vn, Vc, F), mesh in all_val(noise or "gaussian"):
            rows[mesh] = {"noisy": mean_angular_error(Vn, F, Vc), "shipped": mean_angular_error(model.denoise(Vn, F), F, Vc),
                          "taubin": mean_angular_error(taubin(Vn, F)[0], F, Vc)}
            print(model_name, mesh, {k: round(v, 2) for k, v in rows[mesh].items()}, flush=True)
        out[model_name] = {"noise": noise or "gaussian", "model_sha256": _model_sha256(model_name), "rows": rows,
                           "means": group_means(rows, lambda r: r["shipped"]),
                           "taubin_means": group_means(rows, lambda r: r["taubin"])}
    Path(args.out).write_text(json.dumps(out, indent=1) + "\n")


def cmd_router(args):
    from meshlab_rnn.routing import fit_router

    router, _ = fit_router(_labelled(training_part(("cad", "organic"), levels=LEVELS)))
    rows = {}
    for (Vn, _, F), name in all_val():
        rows[name] = router.predict_proba(Vn, F)
    acc = np.mean([max(p, key=p.get) == ("cad" if n.startswith("cad") else "organic") for n, p in rows.items()])
    print("router validation accuracy", acc)
    Path(args.out).write_text(json.dumps(rows))


def cmd_build(args):
    """Combine two specialists trained by ``train`` with a router fitted on the same training part."""
    import platform
    from datetime import datetime, timezone

    from meshlab_rnn.cascade import CascadeDenoiser
    from meshlab_rnn.routing import RoutedDenoiser, fit_router
    from meshlab_rnn.training import CORRELATION_LENGTHS, WHITE_SHARES

    t0 = time.perf_counter()
    experts = {}
    for name, path, params in (("organic", args.organic, args.organic_params), ("cad", args.cad, args.cad_params)):
        m = CascadeDenoiser.load(path)
        m.set_params(**json.loads(params))  # inference-only settings chosen on validation
        m.check_params()
        experts[name] = m
    tr, _ = real_split()
    # The router also sees noise beyond the specialists' levels: it must not send a very noisy
    # CAD part to the organic specialist (measured on validation meshes at 0.8-1.0).
    part = training_part(("cad", "organic"), levels=args.router_levels or args.levels, noise=args.noise,
                         organic_shapes=args.organic_shapes, mechanical=args.mechanical, scans=args.scans,
                         correlated_levels=args.correlated_levels, cone=args.cone, sensor=args.sensor)
    router, record = fit_router(_labelled(part))
    model = RoutedDenoiser(experts=experts, router=router)
    model.router_record_ = record
    fit = {k: m.training_record_.get("fit_seconds") for k, m in experts.items()}
    model.training_info_ = {
        "command": "python benchmarks/validate_routed.py " + shlex.join(sys.argv[1:]),
        "recipe": "benchmarks/train_models.sh",
        "seed": 0,
        "noise": args.noise,
        "levels": list(args.levels),
        "router_levels": list(args.router_levels or args.levels),
        "data": {
            "clean_meshes": [n for n, _, _ in tr],
            "held_out_for_validation": list(VAL_OBJECTS),
            "organic_shapes": {"n": args.organic_shapes, "seed": 500, "faces": [8000, 20000, 50000]},
            "cad_shapes": {"n": 24, "seed": 1234, "faces": 6000, "first": 24},
            "mechanical_parts": {"n": args.mechanical, "seed": 1000, "faces": [3000, 6000, 12000]},
            "virtual_scans": (args.sensor or "v3") if args.scans else False,
            "correlated_noise": {"levels": list(args.correlated_levels), "lengths_edges": list(CORRELATION_LENGTHS),
                                 "white_shares": list(WHITE_SHARES)} if args.correlated_levels else None,
            "real_scans": ["cone_kinect (specialists' region, benchmarks/real_scans.py)"] if args.cone else [],
            "labels": "training meshes by geometry (meshlab_rnn.routing.geometric_label), generated shapes by kind",
            # which features the kernel refuses (so which parts a seed gives) depends on its version
            "cad_kernel": _cad_kernel_versions() if args.mechanical else None,
        },
        "specialist_fit_seconds": fit,
        "router_seconds": round(time.perf_counter() - t0, 1),
        "wall_seconds": round(sum(v or 0 for v in fit.values()) + time.perf_counter() - t0, 1),
        "built_utc": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "machine": f"{platform.machine()} python {platform.python_version()}",
    }
    model.save(args.out)
    print(args.out, model.router_record_, model.training_info_["wall_seconds"], "s")


def _cad_kernel_versions():
    from meshlab_rnn.synth.cad_parts import kernel_versions

    try:
        return kernel_versions()
    except ImportError:
        return None


def group_means(rows: dict, value) -> dict:
    out = {}
    for grp in ("cad", "org"):
        vals = [value(v) for k, v in rows.items() if k.startswith(grp)]
        if vals:
            out[grp] = float(np.mean(vals))
    if len(out) == 2:
        out["equal_weight"] = (out["cad"] + out["org"]) / 2
    return out


def cmd_summary(args):
    for path in args.files:
        rows = json.loads(Path(path).read_text())
        print("==", path)
        v = next(iter(rows.values()))
        if "mesh" not in v:
            for k in v:
                print(f"  {k:10s}", {g: round(x, 3) for g, x in group_means(rows, lambda r: r[k]).items()})
            continue
        n = len(v["normals"])
        print("  normals by stage", [{g: round(x, 2) for g, x in group_means(rows, lambda r: r["normals"][s]).items()} for s in range(n)])
        for k in v["mesh"]:
            print(f"  {k:10s} mesh by stage", [{g: round(x, 2) for g, x in group_means(rows, lambda r: r["mesh"][k][s]).items()} for s in range(n)],
                  "oracle", {g: round(x, 2) for g, x in group_means(rows, lambda r: r["oracle"][k]).items()})
        if "shipped" in v:
            print("  shipped", {g: round(x, 3) for g, x in group_means(rows, lambda r: r["shipped"]).items()})


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    p = sub.add_parser("train")
    p.add_argument("out")
    p.add_argument("kind", choices=("organic", "cad", "mixed"))
    p.add_argument("--params", default="{}")
    p.add_argument("--organic-shapes", type=int, default=12)
    p.add_argument("--noise", default="gaussian", choices=("gaussian", "scan"))
    p.add_argument("--levels", type=float, nargs="+", default=list(LEVELS))
    p.add_argument("--mechanical", type=int, default=0, help="kernel-made mechanical parts for the CAD specialist")
    p.add_argument("--scans", action="store_true", help="add virtual depth scans of the specialist's kind of object")
    p.add_argument("--correlated-levels", type=float, nargs="*", default=[],
                   help="also copies with spatially correlated noise at these levels (issue 23)")
    p.add_argument("--cone", action="store_true", help="the real Kinect cone's specialists' region (CAD group)")
    p.add_argument("--sensor", default=None, choices=("kinect",),
                   help="with --scans: randomised sensors around the one calibrated on the real cone (issue 23)")
    p.set_defaults(fn=cmd_train)
    p = sub.add_parser("build")
    p.add_argument("out")
    p.add_argument("--organic", required=True, help="organic specialist (from train)")
    p.add_argument("--cad", required=True, help="CAD specialist (from train)")
    p.add_argument("--organic-params", default="{}", help="inference settings of the organic specialist (JSON)")
    p.add_argument("--cad-params", default="{}", help="inference settings of the CAD specialist (JSON)")
    p.add_argument("--organic-shapes", type=int, default=12)
    p.add_argument("--noise", default="gaussian", choices=("gaussian", "scan"))
    p.add_argument("--levels", type=float, nargs="+", default=list(LEVELS))
    p.add_argument("--router-levels", type=float, nargs="+", default=None,
                   help="noise levels of the router's training meshes (default: --levels)")
    p.add_argument("--mechanical", type=int, default=0, help="kernel-made mechanical parts in the router's data")
    p.add_argument("--scans", action="store_true", help="virtual depth scans in the router's data")
    p.add_argument("--correlated-levels", type=float, nargs="*", default=[],
                   help="also copies with spatially correlated noise at these levels (issue 23)")
    p.add_argument("--cone", action="store_true", help="the real Kinect cone's specialists' region (CAD group)")
    p.add_argument("--sensor", default=None, choices=("kinect",),
                   help="with --scans: randomised sensors around the one calibrated on the real cone (issue 23)")
    p.set_defaults(fn=cmd_build)
    p = sub.add_parser("score")
    p.add_argument("model")
    p.add_argument("out")
    p.add_argument("--noise", default="gaussian", choices=("gaussian", "scan"))
    p.set_defaults(fn=cmd_score)
    p = sub.add_parser("baselines")
    p.add_argument("out")
    p.add_argument("--noise", default="gaussian", choices=("gaussian", "scan"))
    p.set_defaults(fn=cmd_baselines)
    p = sub.add_parser("shipped", help="the shipped models and Taubin on the validation meshes (the docs' figures)")
    p.add_argument("out", help="JSON to write, e.g. docs/validation_shipped.json")
    p.add_argument("--models", nargs="+", default=["default:gaussian", "scan:scan"], metavar="NAME:NOISE")
    p.set_defaults(fn=cmd_shipped)
    p = sub.add_parser("router")
    p.add_argument("out")
    p.set_defaults(fn=cmd_router)
    p = sub.add_parser("summary")
    p.add_argument("files", nargs="+")
    p.set_defaults(fn=cmd_summary)
    args = ap.parse_args(argv)
    if not DATA.is_dir():
        print(f"validate_routed: no training data at {DATA}", file=sys.stderr)
        return 2
    args.fn(args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
