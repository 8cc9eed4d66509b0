"""Validation split v3 and the per-face gate of the shipped mixture (issue 16). Never the benchmark.

Six groups of equal weight, every mesh generated from training data or procedurally, with seeds and
objects disjoint from the gate's training part (and no benchmark mesh or object anywhere):

* ``poly``: polyhedral CAD (v2's 6 held-out ``cad_shapes``) at Gaussian levels 0.1, 0.3, 0.6;
* ``curved``: mechanical parts from the OpenCascade kernel (:mod:`meshlab_rnn.synth.cad_parts`, seed 2024),
  both triangulations, at 0.1, 0.3;
* ``organic``: v2's held-out objects homer, cheburashka, angel, rabbit and 4 procedural shapes at 0.1, 0.2, 0.3;
* ``scan``: virtual depth scans (:mod:`meshlab_rnn.synth.depth_scan`) of held-out objects and parts, levels 0.2, 0.4;
* ``mixed``: organic blobs cut by planes and drilled (:func:`meshlab_rnn.synth.cad_parts.mixed_object`), 0.1, 0.3;
* ``lowpoly``: 1.5k-4k-face meshes of the groups above at 0.2.

The gate's training part has the same six kinds from other seeds and the training objects.

**Validation v4** (issue 23; ``--part val4``, the gate's ``train4``) adds three groups of real
depth-camera error: ``real`` (the held-out region of the real Kinect cone), ``calibrated`` (virtual
scans through the sensor calibrated on the cone, ``depth_scan.KINECT``, of v3's held-out scan
objects at levels 0.6 and 1.0) and ``correlated`` (10 held-out CAD, organic and mixed objects,
Gaussian noise along the normals at RMS 0.4 mean edges with correlation lengths 0, 2, 4, 8, 16
edges). ``--part pyramid`` is issue 23's square-pyramid check. ``--classical`` scores every
classical filter and the best of them per mesh. The cases are in :mod:`meshlab_rnn.synth.splits`.

    python benchmarks/validate_v3.py fit-gate OUT_GATE.npz [--model default]   # gate on the training part
    python benchmarks/validate_v3.py build OUT_MODEL.npz --gate GATE.npz [--model default]
    python benchmarks/validate_v3.py score MODEL OUT.json [--gate GATE.npz]     # the validation table
    python benchmarks/validate_v3.py score MODEL OUT.json --part val4 --classical  # validation v4
    python benchmarks/validate_v3.py summary OUT.json

Issue 24's first-stage gate (it reads the specialists' first stages; the loss is on the blend of their
final outputs) and its skipping, issue 25 item 7's fit (held out by object, cow/spot/twelve left out)::

    python benchmarks/validate_v3.py fit-gate GATE.npz --part train4 --stage first [--no-face-count] [--seed 0]
    python benchmarks/validate_v3.py score default OUT.json --gate GATE.npz --part val4 --only-mixture --thresholds 0.02 0.05 0.1
    python benchmarks/validate_v3.py skip-work GATE.npz OUT.json --part val4     # later-stage work saved per (t, k)
    python benchmarks/validate_v3.py check-skip GATE.npz OUT.json --threshold T --halo K --cases mixed:  # real runs
    python benchmarks/validate_v3.py build OUT_MODEL.npz --gate GATE.npz --threshold T

Cases are cached under ``build/v3/`` (keyed by name).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
CACHE = HERE.parent / "build" / "v3"
GROUPS = ("poly", "curved", "organic", "scan", "mixed", "lowpoly", "real", "calibrated", "correlated",  # v3, then v4's
          "quads", "cadexport")  # issue 25's users' low-poly set (--part users; synth.splits.users_cases)


from meshlab_rnn.synth.splits import v3_cases as _cases  # noqa: E402 - the split, in one module


def load_cases(part: str) -> list:
    """``[(name, (V_noisy, V_clean, F))]``, generated once and cached in build/v3/."""
    CACHE.mkdir(parents=True, exist_ok=True)
    index = CACHE / f"{part}.npz"
    if index.exists():
        z = np.load(index)
        names = json.loads(str(z["names"]))
        return [(n, (z[f"{i}_n"], z[f"{i}_c"], z[f"{i}_f"])) for i, n in enumerate(names)]
    out = [(name, th()) for name, th in _cases(part)]
    arrays = {"names": np.array(json.dumps([n for n, _ in out]))}
    for i, (n, (Vn, Vc, F)) in enumerate(out):
        arrays.update({f"{i}_n": Vn, f"{i}_c": Vc, f"{i}_f": F})
    np.savez(index, **arrays)
    return out


def specialist_outputs(model, Vn, F):
    """Per case: the context, routing features, both specialists' last stages and the gate features."""
    from meshlab_rnn.geometry import MeshContext, unit_face_normals
    from meshlab_rnn.mixture import gate_features

    ctx = MeshContext(F, Vn.shape[0])
    V = ctx.trust(Vn)
    feats, proba, out = model._specialists(V, ctx)
    X = gate_features(ctx, unit_face_normals(V, ctx.F)[0], out["organic"][1], out["cad"][1], feats)
    return ctx, V, proba, out, X


def model_sha256(model_path) -> str:
    """sha256 of a model file: a shipped model's name or a path (the caches' keys and the records' model)."""
    import hashlib

    from meshlab_rnn.models import available_models
    from meshlab_rnn.models import model_path as shipped

    path = shipped(model_path) if model_path in available_models() else Path(model_path)
    return hashlib.sha256(path.read_bytes()).hexdigest()


def outputs(model_path, part: str) -> list:
    """Both specialists' outputs on every case of ``part``, cached in build/v3/ by the model file's hash.

    Each item: ``name``, the case's arrays, ``proba``, ``out`` ({name: (V_s, N, fidelity)}), ``X``.
    """
    from meshlab_rnn.models import load_model

    path = model_path
    cache = CACHE / f"out_{part}_{model_sha256(path)[:12]}.npz"
    cases = load_cases(part)
    if cache.exists():
        z = np.load(cache, allow_pickle=False)
        meta = json.loads(str(z["meta"]))
        items = []
        for i, (name, arrs) in enumerate(cases):
            out = {e: (z[f"{i}_{e}_V"], z[f"{i}_{e}_N"], meta[i]["fid"][e]) for e in ("organic", "cad")}
            items.append({"name": name, "case": arrs, "proba": meta[i]["proba"], "out": out, "X": z[f"{i}_X"]})
        return items
    model = load_model(path)
    items, arrays, meta = [], {}, []
    t0 = time.perf_counter()
    for i, (name, (Vn, Vc, F)) in enumerate(cases):
        _, _, proba, out, X = specialist_outputs(model, Vn, F)
        items.append({"name": name, "case": (Vn, Vc, F), "proba": proba, "out": out, "X": X})
        for e in ("organic", "cad"):
            arrays[f"{i}_{e}_V"], arrays[f"{i}_{e}_N"] = np.asarray(out[e][0]), out[e][1]
        arrays[f"{i}_X"] = X
        meta.append({"proba": proba, "fid": {e: out[e][2] for e in ("organic", "cad")}})
        print(part, name, F.shape[0], f"{time.perf_counter() - t0:.0f}s", flush=True)
    np.savez(cache, meta=np.array(json.dumps(meta)), **arrays)
    return items


def first_stage_outputs(model_path, part: str) -> list:
    """Both specialists' first-stage normals on every case of ``part``: ``[{"organic": N1, "cad": N1}]``.

    Cached in build/v3/ by the model file's hash, like :func:`outputs`. The first stage reads only the
    input mesh, so these are what a gate that decides before the later stages (issue 24) sees.
    """
    from meshlab_rnn.geometry import MeshContext
    from meshlab_rnn.models import load_model

    cache = CACHE / f"first_{part}_{model_sha256(model_path)[:12]}.npz"
    cases = load_cases(part)
    if cache.exists():
        z = np.load(cache, allow_pickle=False)
        return [{e: z[f"{i}_{e}"] for e in ("organic", "cad")} for i in range(len(cases))]
    model = load_model(model_path)
    items, arrays = [], {}
    t0 = time.perf_counter()
    for i, (name, (Vn, Vc, F)) in enumerate(cases):
        ctx = MeshContext(F, Vn.shape[0])
        V = ctx.trust(Vn)
        item = {e: next(model.experts[e].run_stages(V, ctx, 1))[2] for e in ("organic", "cad")}
        items.append(item)
        for e in ("organic", "cad"):
            arrays[f"{i}_{e}"] = item[e]
        print("first stage", part, name, F.shape[0], f"{time.perf_counter() - t0:.0f}s", flush=True)
    np.savez(cache, **arrays)
    return items


def _face_err(N, G, ok):
    from meshlab_rnn.metrics import normal_angular_errors

    e = normal_angular_errors(N, G)
    return np.where(ok, e, 0.0)


def gate_meshes(model, part: str, *, stage: str = "last", features=None, exclude=()) -> tuple[list, list, list]:
    """The gate's training meshes of ``part``: ``(meshes, groups, names)`` for :meth:`FaceGate.fit`.

    The loss is always on the blend of the specialists' final outputs; the features are computed from
    the outputs of ``stage`` (``"last"``: the cached ones of :func:`outputs`; ``"first"``: those of
    :func:`first_stage_outputs`), per face and per mesh apart (:func:`meshlab_rnn.mixture.gate_inputs`).
    ``groups`` is each mesh's object (:func:`meshlab_rnn.synth.splits.gate_case_objects`); meshes of
    the objects in ``exclude`` are left out.
    """
    from meshlab_rnn.geometry import MeshContext, unit_face_normals
    from meshlab_rnn.mixture import FACE_FEATURES, all_gate_features, gate_inputs
    from meshlab_rnn.synth.splits import gate_case_objects

    objects = gate_case_objects(part)
    names_all = all_gate_features()
    keep = names_all if features is None else tuple(features)
    kf = len(FACE_FEATURES)
    cols = [names_all.index(f) for f in keep]
    first = first_stage_outputs(model, part) if stage == "first" else None
    meshes, groups, names = [], [], []
    for i, it in enumerate(outputs(model, part)):
        if objects[it["name"]] in exclude:
            continue
        Vn, Vc, F = it["case"]
        ctx = MeshContext(F, Vn.shape[0])
        G, ok = unit_face_normals(Vc, ctx.F)
        if stage == "first":
            N0 = unit_face_normals(ctx.trust(Vn), ctx.F)[0]
            X, mesh = gate_inputs(ctx, N0, first[i]["organic"], first[i]["cad"], it["X"][0, 8:], features=keep)
        else:  # the cached broadcast features of the last stages, split
            X = it["X"][:, [c for c in cols if c < kf]]
            mesh = it["X"][0, [c for c in cols if c >= kf]]
        meshes.append({"X": X, "mesh": mesh, "organic": it["out"]["organic"][1], "cad": it["out"]["cad"][1],
                       "truth": G, "valid": ok, "context": ctx})
        groups.append(objects[it["name"]])
        names.append(it["name"])
    return meshes, groups, names


def cmd_fit_gate(args):
    from meshlab_rnn.gate_training import TrainableFaceGate
    from meshlab_rnn.mixture import all_gate_features
    from meshlab_rnn.synth.splits import gate_training_objects_excluded

    t0 = time.perf_counter()
    features = tuple(f for f in all_gate_features() if not (args.no_face_count and f == "log10 face count"))
    exclude = () if args.keep_specialist_objects else gate_training_objects_excluded()
    meshes, groups, names = gate_meshes(args.model, args.part, stage=args.stage, features=features, exclude=exclude)
    gate = TrainableFaceGate(hidden=args.hidden, rounds=args.rounds, random_state=args.seed, features=features,
                             stage=args.stage)
    kinds = [g.split(":")[0] for g in groups]
    weights = [1.0 / kinds.count(k) for k in kinds] if args.balance_kinds else None
    gate.fit(meshes, groups=groups, strata=kinds, mesh_weights=weights)
    record = {**gate.fit_record_, "seconds": round(time.perf_counter() - t0, 1), "part": args.part,
              "stage": args.stage, "seed": args.seed, "hidden": args.hidden,
              "mesh_weights": "every kind the same" if args.balance_kinds else "every mesh the same", "held_out_by": "object, a fifth of each kind's meshes",
              "excluded_objects": list(exclude), "command": "python benchmarks/validate_v3.py " + " ".join(sys.argv[1:])}
    np.savez(args.out, **gate.to_arrays(), rounds=args.rounds, record=json.dumps(record),
             features=json.dumps(list(features)), stage=args.stage, mesh_bias=True)
    print(args.out, record)


def _load_gate(path, threshold=None):
    from meshlab_rnn.mixture import FaceGate, all_gate_features

    z = np.load(path)
    features = tuple(json.loads(str(z["features"]))) if "features" in z.files else all_gate_features()
    stage = str(z["stage"]) if "stage" in z.files else "last"
    params = {"features": None if features == all_gate_features() else features, "stage": stage}
    if threshold is not None:
        params["threshold"] = float(threshold)
    g = FaceGate.from_arrays(z, rounds=int(z["rounds"]), n_features=len(features),
                             mesh_bias=bool(z["mesh_bias"]) if "mesh_bias" in z.files else False, **params)
    return g, json.loads(str(z["record"]))


def cmd_build(args):
    import copy
    import shlex

    from meshlab_rnn.models import load_model

    model = copy.copy(load_model(args.model))
    model.gate, record = _load_gate(args.gate, None if args.skip_gate else args.threshold)
    if args.skip_gate:  # issue 24's hybrid: a first-stage gate decides what runs, the last-stage gate blends
        model.skip_gate, skip_record = _load_gate(args.skip_gate, args.threshold)
        decider = model.skip_gate
        model.skip_gate_record_ = {"command": "python benchmarks/validate_v3.py fit-gate", **skip_record}
    else:
        decider = model.gate
    if args.shared:  # issue 30 item 3: one descriptor per stage for both specialists, the gate blends every stage
        if args.skip_gate or model.gate.stage != "first" or (args.threshold or 0.0) != 0.0:
            sys.exit("validate_v3.py build: --shared needs a first-stage --gate (fit-gate --stage first), no --skip-gate "
                     "and --threshold 0 (every face reads both specialists)")
        model.stages = "shared"
    if args.halo is not None:
        decider.halo = args.halo
    decider.check_options()
    model._check()
    part = record.get("part") or ("train4" if "--part train4" in record.get("command", "") else "train")
    data = {"train": "validate_v3 training part (build/v3/train.npz)",
            "train4": "validation v4's gate training part (build/v3/train4.npz): v3's and issue 23's real Kinect "
                      "cone (gate region), calibrated virtual scans and correlated-noise cases"}[part]
    model.gate_record_ = {"command": "python benchmarks/validate_v3.py fit-gate", **record, "part": part, "data": data}
    info = dict(getattr(model, "training_info_", {}))
    info["gate_command"] = "python benchmarks/validate_v3.py " + shlex.join(sys.argv[1:])
    model.training_info_ = info
    model.save(args.out)
    print(args.out)


def _later_work(model, gate, ctx, V, first, route, thresholds, halos):
    """Faces times later stages each specialist runs, for every (t, k), and what running everything costs."""
    from meshlab_rnn.geometry import unit_face_normals
    from meshlab_rnn.mixture import WHOLE_MESH_FRACTION, dilate_faces

    p = gate.weights_for(ctx, unit_face_normals(V, ctx.F)[0], first["organic"], first["cad"], route)
    later = {e: model.experts[e].stage_plan(V, ctx)[0] - 1 for e in ("organic", "cad")}  # light stop: fewer
    full = sum(later.values()) * ctx.n_faces
    out = {}
    for t in thresholds:
        pc = np.where(p <= t, 0.0, np.where(p >= 1.0 - t, 1.0, p))
        for k in halos:
            work = 0
            for e, need in (("organic", pc < 1.0), ("cad", pc > 0.0)):
                if later[e] == 0 or not need.any():
                    continue
                region = dilate_faces(ctx, need, k)
                work += later[e] * (ctx.n_faces if region.mean() > WHOLE_MESH_FRACTION else int(region.sum()))
            out[f"t{t:g}_k{k}"] = work
    return full, out


def cmd_skip_work(args):
    """The later-stage face work a first-stage gate saves, per (t, k): on a validation part, or a folder of meshes."""
    from meshlab_rnn.geometry import MeshContext
    from meshlab_rnn.models import load_model
    from meshlab_rnn.mesh_features import trusted_route_features as _features

    model = load_model(args.model)
    gate = _load_gate(args.gate)[0]
    rows = {}
    if args.meshes:  # a check only (for example the benchmark's noisy meshes): nothing is tuned on it
        from meshlab_rnn.io import load_mesh

        items = []
        for d in sorted(Path(args.meshes).iterdir()):
            if (d / "noisy.ply").exists():
                V, F = load_mesh(d / "noisy.ply")
                items.append((d.name, V, F, None))
    else:
        first = first_stage_outputs(args.model, args.part)
        items = [(it["name"], it["case"][0], it["case"][2], (first[i], it["X"][0, 8:]))
                 for i, it in enumerate(outputs(args.model, args.part))]
    for name, Vn, F, cached in items:
        ctx = MeshContext(np.asarray(F), np.asarray(Vn).shape[0])
        V = ctx.trust(np.asarray(Vn, dtype=np.float64))
        if cached is None:
            route = _features(V, ctx)
            fs = {e: next(model.experts[e].run_stages(V, ctx, 1))[2] for e in ("organic", "cad")}
        else:
            fs, route = cached
        full, work = _later_work(model, gate, ctx, V, fs, route, args.thresholds, args.halos)
        rows[name] = {"faces": int(ctx.n_faces), "full": full, **work}
        print(name, rows[name], flush=True)
    keys = [k for k in next(iter(rows.values())) if k.startswith("t")]
    total = sum(r["full"] for r in rows.values())
    summary_rows = {k: {"saved_face_weighted": 1.0 - sum(r[k] for r in rows.values()) / max(total, 1),
                        "saved_mean_per_mesh": float(np.mean([1.0 - r[k] / r["full"] for r in rows.values() if r["full"]]))}
                    for k in keys}
    for k, v in summary_rows.items():
        print(k, {a: round(b, 4) for a, b in v.items()})
    Path(args.out).write_text(json.dumps({"rows": rows, "saved": summary_rows}, indent=0))


def cmd_check_skip(args):
    """Real runs of the skipping mixture on chosen cases: its MAE beside the whole-mesh clipped blend's, and times."""
    import copy

    from meshlab_rnn.geometry import MeshContext, unit_face_normals
    from meshlab_rnn.metrics import mean_angular_error
    from meshlab_rnn.mixture import route_reports
    from meshlab_rnn.models import load_model

    base = load_model(args.model)
    gate = _load_gate(args.gate, args.threshold)[0]
    gate.halo = args.halo
    model = copy.copy(base)
    blend = _load_gate(args.blend_gate)[0] if args.blend_gate else None
    model.gate, model.skip_gate = (blend, gate) if blend is not None else (gate, None)
    first = first_stage_outputs(args.model, args.part)
    rows = {}
    for i, it in enumerate(outputs(args.model, args.part)):
        name = it["name"]
        if not any(name.startswith(c) for c in args.cases):
            continue
        Vn, Vc, F = it["case"]
        ctx = MeshContext(F, Vn.shape[0])
        V = ctx.trust(Vn)
        p = gate.clipped(gate.weights_for(ctx, unit_face_normals(V, ctx.F)[0], first[i]["organic"], first[i]["cad"],
                                          it["X"][0, 8:]))
        if blend is not None:
            p = np.where(p <= 0.0, 0.0, np.where(p >= 1.0, 1.0, blend.weights(it["X"], ctx)))
        Va, N, fid, share = model._blend(V, ctx, it["out"], p)
        whole = mean_angular_error(model._final(Va, N, ctx, fid, share), F, Vc)
        t0 = time.perf_counter()
        with route_reports() as routes:
            real = mean_angular_error(model.denoise(Vn, F), F, Vc)
        secs = time.perf_counter() - t0
        rows[name] = {"faces": int(F.shape[0]), "whole_mesh_skip": whole, "sub_mesh": real,
                      "later_stage_faces": routes[-1].get("later_stage_faces"), "seconds": round(secs, 2)}
        print(name, rows[name], flush=True)
    d = [r["sub_mesh"] - r["whole_mesh_skip"] for r in rows.values()]
    print("sub-mesh minus whole-mesh MAE: mean %.4f, max %.4f, min %.4f over %d meshes"
          % (np.mean(d), np.max(d), np.min(d), len(d)))
    Path(args.out).write_text(json.dumps(rows, indent=0))


def _taubin(Vn, F):
    from meshlab_rnn.evaluation import SMOOTHER_DEFAULTS, _smoother

    name, params = SMOOTHER_DEFAULTS["taubin"]
    return _smoother(name, params)(Vn, F)[0]


#: The classical filters of the benchmark (meshlab_rnn.evaluation.build_methods), for "best classical".
CLASSICAL = ("bnf", "gnf", "laplacian", "taubin", "two_step")


def classical_scores(part: str, cases) -> dict:
    """``{case: {method: MAE}}`` of every classical filter, cached in build/v3/ (they need no model)."""
    from meshlab_rnn.evaluation import build_methods
    from meshlab_rnn.metrics import mean_angular_error

    path = CACHE / f"classical_{part}.json"
    book = json.loads(path.read_text()) if path.exists() else {}
    todo = [(n, c) for n, c in cases if n not in book]
    if todo:
        methods = build_methods(list(CLASSICAL))
        for name, (Vn, Vc, F) in todo:
            r = {}
            for m in methods:
                out = m.fn(Vn, F)
                r[m.key] = mean_angular_error(out[0] if isinstance(out, tuple) else out, F, Vc)
            book[name] = r
            print("classical", name, {k: round(v, 2) for k, v in r.items()}, flush=True)
            path.write_text(json.dumps(book, indent=0))  # after every case: an interrupted run keeps its work
    return book


def cmd_score(args):
    from meshlab_rnn.geometry import MeshContext, unit_face_normals
    from meshlab_rnn.metrics import mean_angular_error
    from meshlab_rnn.models import load_model
    from meshlab_rnn.mixture import clip_weights, faces_with_outputs, hybrid_weights
    from meshlab_rnn.vertex_update import solve_reports

    model = load_model(args.model)
    _set_final_update(model, args)
    gate = _load_gate(args.gate)[0] if args.gate else model.gate
    rows = {}
    base = args.base or args.model
    classical = classical_scores(args.part, load_cases(args.part)) if args.classical else {}
    blend_gate = _load_gate(args.blend_gate)[0] if args.blend_gate else None
    if args.gate is None and getattr(model, "skip_gate", None) is not None:
        # the model's own hybrid (issue 24): its first-stage gate decides what runs, its gate blends the rest
        gate, blend_gate = model.skip_gate, model.gate
    first = first_stage_outputs(base, args.part) if gate is not None and gate.stage == "first" else None
    if blend_gate is not None and (first is None or blend_gate.stage != "last"):
        raise SystemExit("--blend-gate needs a first-stage --gate and a last-stage blend gate")
    for i, it in enumerate(outputs(base, args.part)):
        name, (Vn, Vc, F), out = it["name"], it["case"], it["out"]
        t = time.perf_counter()
        ctx = MeshContext(F, Vn.shape[0])
        V = ctx.trust(Vn)
        G, ok = unit_face_normals(Vc, ctx.F)
        eo, ec = _face_err(out["organic"][1], G, ok), _face_err(out["cad"][1], G, ok)
        r = {"noisy": mean_angular_error(Vn, F, Vc), "faces": int(F.shape[0]), "router_cad": it["proba"].get("cad")}
        weights = {} if args.only_mixture else {"organic": np.zeros(len(eo)), "cad": np.ones(len(eo)),
                                                 "face_oracle": (ec < eo).astype(float)}
        if gate is not None:
            if first is not None:  # a first-stage gate reads the first stages' normals; the blend the final ones
                p = gate.weights_for(ctx, unit_face_normals(V, ctx.F)[0], first[i]["organic"], first[i]["cad"],
                                     it["X"][0, 8:])
            else:
                p = gate.weights(it["X"], ctx)
            inner = p
            if blend_gate is not None:  # the first-stage gate decides what runs, the last-stage one blends the rest
                inner = blend_gate.weights(it["X"], ctx)
                stages = {e: model.experts[e].stage_plan(V, ctx)[0] for e in ("organic", "cad")}

            def clip(th):
                pc = clip_weights(p, th)
                if blend_gate is None:
                    return pc
                # as mix does: the blend gate wherever both specialists' outputs exist (run_gated's rule), but where
                # the first-stage gate is sure with its sure="clip" (issue 30 item 6)
                ran = {e: faces_with_outputs(ctx, pc < 1.0 if e == "organic" else pc > 0.0, stages[e], gate.halo)
                       for e in ("organic", "cad")}
                return hybrid_weights(pc, inner, ran["organic"], ran["cad"], sure=getattr(gate, "sure", "blend"))

            weights["mixture"] = clip(gate.threshold)
            for th in args.thresholds:  # the skip at threshold th: a skipped specialist never contributes
                pc = clip(th)
                weights[f"mixture@{th:g}"] = pc
                need = {"organic": int((pc < 1.0).any()), "cad": int((pc > 0.0).any())}
                r[f"skip@{th:g}"] = {"organic_faces": int((pc < 1.0).sum()), "cad_faces": int((pc > 0.0).sum()),
                                     "specialists": need}
        for key, p in weights.items():
            Va, N, fid, share = model._blend(V, ctx, out, p)
            with solve_reports() as solves:
                r[key] = mean_angular_error(model._final(Va, N, ctx, fid, share, original=V), F, Vc)
            if solves and solves[-1].get("self_check") is not None:
                r[f"{key}_self_check"] = solves[-1]["self_check"]
                r[f"{key}_fallback"] = solves[-1]["fallback"]
                if solves[-1].get("smooth_check") is not None:
                    r[f"{key}_smooth_check"] = solves[-1]["smooth_check"]
            if key == "mixture":
                r["share_cad"] = share
        if not args.only_mixture:
            r["routed"] = r["cad"] if it["proba"].get("cad", 0) >= 0.5 else r["organic"]
            r["mesh_oracle"] = min(r["organic"], r["cad"])
        if name in classical:
            r.update(classical[name])
            r["best_classical"] = min(classical[name].values())
        else:
            r["taubin"] = mean_angular_error(_taubin(Vn, F), F, Vc)
        rows[name] = r
        print(name, {k: round(v, 2) if isinstance(v, float) else v for k, v in r.items() if not k.startswith("skip@")},
              f"{time.perf_counter() - t:.1f}s", flush=True)
    Path(args.out).write_text(json.dumps(rows, indent=0))
    means, checks = summary(rows)
    if args.record:
        _record(args, means, checks, model_sha256=model_sha256(args.model))


def _set_final_update(model, args):
    """Score with a modified final update (``--edge-weight``, ``--edge-weight-above``, ``--self-check``, ``--fallback``): every specialist's."""
    experts = getattr(model, "experts", {"model": model})
    for e in experts.values():
        for key in ("edge_weight", "edge_weight_above", "self_check", "fallback"):
            value = getattr(args, key, None)
            if value is not None:
                setattr(e, key, value)
        e.check_params()


def _record(args, means, checks, **extra):
    """Write ``means`` and ``checks`` under ``args.record_as`` into the JSON ``args.record`` (other entries kept)."""
    path = Path(args.record)
    book = json.loads(path.read_text()) if path.exists() else {}
    book[args.record_as] = {**extra, "groups": means, "checks": checks,
                            "command": "python benchmarks/validate_v3.py " + " ".join(sys.argv[1:])}
    path.write_text(json.dumps(book, indent=1) + "\n")


def summary(rows):
    """Print the group table; return ``(group means, checks)`` (every group of equal weight)."""
    first_row = next(iter(rows.values()))
    keys = ["noisy", "taubin", "best_classical", "organic", "cad", "routed", "mixture", "mesh_oracle", "face_oracle"]
    # the thresholded blends' errors; not their self-check ratios or fallbacks (strings), recorded in the rows
    keys = [k for k in keys if k in first_row] + [k for k in first_row if k.startswith("mixture@")
                                                  and isinstance(first_row[k], float) and "_" not in k]
    print("| group | n | " + " | ".join(keys) + " |")
    print("|---|---:|" + "---:|" * len(keys))
    means = {}
    for g in GROUPS:
        sel = [r for n, r in rows.items() if n.split(":")[0] == g]
        if sel:
            means[g] = {"n": len(sel), **{k: float(np.mean([r[k] for r in sel])) for k in keys}}
            print(f"| {g} | {len(sel)} | " + " | ".join(f"{means[g][k]:.2f}" for k in keys) + " |")
    eq = {"n": len(rows), **{k: float(np.mean([m[k] for m in means.values()])) for k in keys}}
    print("| equal weight | " + str(len(rows)) + " | " + " | ".join(f"{eq[k]:.2f}" for k in keys) + " |")
    means["equal weight"] = eq
    checks = {}
    if "mixture" in keys and "mesh_oracle" in keys:
        worst = max(rows.items(), key=lambda kv: kv[1]["mixture"] - kv[1]["mesh_oracle"])
        groups = [m for g, m in means.items() if g != "equal weight"]
        checks = {
            "groups": len(groups), "meshes": len(rows),
            "within_0.2_of_mesh_oracle": sum(m["mixture"] - m["mesh_oracle"] <= 0.2 for m in groups),
            "more_than_1_worse": sum(r["mixture"] - r["mesh_oracle"] > 1.0 for r in rows.values()),
            "worse_than_noisy": sum(r["mixture"] > r["noisy"] for r in rows.values()),
            "largest_loss": worst[1]["mixture"] - worst[1]["mesh_oracle"], "largest_loss_case": worst[0],
        }
        if "best_classical" in keys:
            checks["not_below_best_classical"] = {
                g: sum(r["mixture"] >= r["best_classical"] for n, r in rows.items() if n.split(":")[0] == g)
                for g in means if g != "equal weight"}
        print(checks)
    return means, checks


def cmd_summary(args):
    means, checks = summary(json.loads(Path(args.file).read_text()))
    if args.record:
        _record(args, means, checks)


def main(argv=None):
    import logging

    logging.basicConfig(level=logging.WARNING, format="%(asctime)s %(name)s: %(message)s", stream=sys.stderr)
    logging.getLogger("meshlab_rnn.mixture").setLevel(logging.INFO)  # the gate's training progress
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    p = sub.add_parser("fit-gate")
    p.add_argument("out")
    p.add_argument("--model", default="default")
    p.add_argument("--hidden", type=int, default=16)
    p.add_argument("--rounds", type=int, default=4)
    p.add_argument("--part", default="train", help="the gate's training part: train (v3) or train4 (v4)")
    p.add_argument("--stage", default="last", choices=("last", "first"),
                   help="the specialists' outputs the gate reads: their last stages, or their first (issue 24: "
                        "the mixture then skips later stages where the gate leaves a specialist out)")
    p.add_argument("--no-face-count", action="store_true", help="leave the 'log10 face count' feature out")
    p.add_argument("--keep-specialist-objects", action="store_true",
                   help="keep cow, spot and twelve (they train the specialists) in the gate's data, as before issue 25")
    p.add_argument("--seed", type=int, default=0, help="the gate's initialisation and held-out split")
    p.add_argument("--balance-kinds", action="store_true",
                   help="every kind of object (poly, curved, organic, mixed, lowpoly, cone) weighs the same in the "
                        "loss, not every mesh")
    p.set_defaults(fn=cmd_fit_gate)
    p = sub.add_parser("build")
    p.add_argument("out")
    p.add_argument("--gate", required=True)
    p.add_argument("--model", default="default")
    p.add_argument("--threshold", type=float, default=None,
                   help="a first-stage gate's skip threshold t (weights <= t read as 0, >= 1 - t as 1)")
    p.add_argument("--skip-gate", default=None,
                   help="a first-stage gate (fit-gate --stage first) that decides which later stages run, beside "
                        "the last-stage --gate that blends where both ran; --threshold and --halo are its")
    p.add_argument("--halo", type=int, default=None,
                   help="a first-stage gate's halo k: face rings around a specialist's faces that its later stages run on")
    p.add_argument("--shared", action="store_true",
                   help="the specialists share their stages (issue 30): a first-stage --gate blends every stage, "
                        "and each stage's descriptor is computed once, from the blend")
    p.set_defaults(fn=cmd_build)
    p = sub.add_parser("score")
    p.add_argument("model")
    p.add_argument("out")
    p.add_argument("--gate", default=None, help="score this gate (from fit-gate) instead of the model's own")
    p.add_argument("--base", default=None, help="model whose cached specialist outputs to use (default MODEL)")
    p.add_argument("--record", default=None, help="also write the group means and checks with the model's sha256 "
                                                  "(docs/validation_v3.json, quoted by the docs)")
    p.add_argument("--record-as", default="default", help="the entry of --record (default: default, the shipped model)")
    p.add_argument("--part", default="val", help="val, or val+K for the K-th other set of noise seeds; "
                                                 "val4 (val4+K) for validation v4, pyramid for issue 23's check, "
                                                 "users for issue 25's low-poly set")
    p.add_argument("--blend-gate", default=None,
                   help="with a first-stage --gate: this last-stage gate blends the faces where both specialists "
                        "ran (weights of the first-stage gate strictly between t and 1 - t)")
    p.add_argument("--only-mixture", action="store_true",
                   help="score only the gate's blend (not each specialist, the routed choice or the oracles)")
    p.add_argument("--thresholds", type=float, nargs="*", default=[],
                   help="also score the blend with weights <= t read as 0 and >= 1 - t as 1, for each t "
                        "(with cached final outputs this is exactly the mixture that skips a specialist "
                        "needed nowhere); the faces each specialist is needed on go into the rows")
    p.add_argument("--classical", action="store_true",
                   help="score every classical filter too (BNF, GNF, Laplacian, Taubin, two-step; cached) and "
                        "the best of them per mesh")
    p.add_argument("--edge-weight", type=float, default=None,
                   help="score with this final-update edge weighting (CascadeDenoiser edge_weight; 1: scale-free)")
    p.add_argument("--edge-weight-above", type=float, default=None,
                   help="... only on meshes with at least this share of slivers (edge_weight_above)")
    p.add_argument("--self-check", type=float, default=None,
                   help="score with this final-update self-check threshold (CascadeDenoiser self_check)")
    p.add_argument("--fallback", choices=("input", "smooth"), default=None,
                   help="what a self-check that fires returns (CascadeDenoiser fallback; smooth: the input after "
                        "gentle cotangent smoothing where that meets the predicted normals better)")
    p.set_defaults(fn=cmd_score)
    p = sub.add_parser("skip-work", help="the later-stage work a first-stage gate saves, per threshold and halo")
    p.add_argument("gate")
    p.add_argument("out")
    p.add_argument("--model", default="default")
    p.add_argument("--part", default="val4")
    p.add_argument("--meshes", default=None, help="a folder of CASE/noisy.ply instead of a part (a check only)")
    p.add_argument("--thresholds", type=float, nargs="+", default=[0.0, 0.02, 0.05, 0.1])
    p.add_argument("--halos", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    p.set_defaults(fn=cmd_skip_work)
    p = sub.add_parser("check-skip", help="real runs of the skipping mixture beside the whole-mesh clipped blend")
    p.add_argument("gate")
    p.add_argument("out")
    p.add_argument("--model", default="default")
    p.add_argument("--part", default="val4")
    p.add_argument("--threshold", type=float, required=True)
    p.add_argument("--halo", type=int, default=2)
    p.add_argument("--cases", nargs="+", default=["mixed:"], help="case name prefixes to run")
    p.add_argument("--blend-gate", default=None, help="a last-stage gate that blends where both ran (as score's)")
    p.set_defaults(fn=cmd_check_skip)
    p = sub.add_parser("summary")
    p.add_argument("file")
    p.add_argument("--record", default=None, help="also write the group means and checks into this JSON")
    p.add_argument("--record-as", default="default")
    p.set_defaults(fn=cmd_summary)
    args = ap.parse_args(argv)
    from meshlab_rnn.synth.splits import DATA

    if not DATA.is_dir():
        print(f"validate_v3: no training data at {DATA}", file=sys.stderr)
        return 2
    args.fn(args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
