"""Issue 31 item 5: low-poly models that the default made worse than their noisy input, and the check that stops it.

    # the default without the new check, on the part the check is chosen on, then the choice
    python benchmarks/lowpoly_guard.py collect lowpoly2-tune build/lp/tune_off.json --no-detail-check
    python benchmarks/lowpoly_guard.py choose build/lp/tune_off.json
    # before and after on what is reported: the held-out low-poly set, the users' set, validation v4
    python benchmarks/lowpoly_guard.py collect lowpoly2 build/lp/report_off.json --no-detail-check
    python benchmarks/lowpoly_guard.py collect lowpoly2 build/lp/report_on.json
    python benchmarks/lowpoly_guard.py table build/lp/report_off.json build/lp/report_on.json

``collect`` denoises every case of a part (``synth.splits.v3_cases``: ``lowpoly2-tune``, ``lowpoly2``,
``users``, ``val4``...) with a model as a user's call does, and records per case the noisy input's and
the result's MAE against the clean mesh, the MAE of the blends ``X + a (Y - X)`` of input and result
(:data:`BLENDS`), the ground-truth-free statistics the check reads
(:func:`meshlab_rnn.vertex_update.residual_detail`, the self-check's ratio and fallback) and what the
check did. ``choose`` searches :data:`GRID` on such a file for the rule with the fewest meshes worse
than their input, then the lowest equal-weight group mean (the blend MAE interpolated between the
scored ``a``), and prints it: the constants of ``vertex_update`` (``DETAIL_*``) came from it on
``lowpoly2-tune``. ``table`` prints two collections side by side, per group.
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
import time
from pathlib import Path

import numpy as np

#: The blends of the input and the result scored per case: ``X + a (Y - X)``.
BLENDS = (0.25, 0.5, 0.75)
#: ``choose``'s search: slope, correlation dead zone, RMS floor (mean edges), face cap, and the floor of ``a``.
GRID = {"slope": (2.0, 3.0, 4.0, 5.0, 6.0, 8.0), "rho": (0.0, 0.05, 0.08, 0.1), "rms": (0.0, 0.1, 0.12, 0.14, 0.16),
        "faces": (1500, 2500, 3500), "floor": (0.1, 0.25)}


def case_row(model, Vn, Vc, F) -> dict:
    from meshlab_rnn.metrics import mean_angular_error
    from meshlab_rnn.vertex_update import residual_detail, solve_reports

    t = time.perf_counter()
    with solve_reports() as reps:
        Vd = model.denoise(Vn, F)
    seconds = time.perf_counter() - t
    rep = reps[-1] if reps else {}
    row = {"faces": int(len(F)), "noisy": mean_angular_error(Vn, F, Vc), "result": mean_angular_error(Vd, F, Vc),
           "self_check": rep.get("self_check"), "fallback": rep.get("fallback"),
           "detail_blend": rep.get("detail_blend"), "seconds": round(seconds, 3)}
    row.update(residual_detail(Vn, Vd, F))
    for a in BLENDS:
        row[f"blend{a:g}"] = mean_angular_error(Vn + a * (Vd - Vn), F, Vc)
    return row


def cmd_collect(args) -> int:
    from meshlab_rnn.models import load_model
    from meshlab_rnn.routing import with_inference_params
    from meshlab_rnn.synth.splits import v3_cases

    model = load_model(args.model)
    if args.no_detail_check:
        model = with_inference_params(model, detail_check=False)
    rows = {}
    for name, thunk in v3_cases(args.part):
        if args.group and name.split(":")[0] not in args.group:
            continue
        Vn, Vc, F = thunk()
        rows[name] = r = case_row(model, Vn, Vc, F)
        print(f"{name:36s} {r['faces']:5d} noisy {r['noisy']:6.2f} result {r['result']:6.2f}"
              f"{'  WORSE' if r['result'] > r['noisy'] else ''}  rho {r['residual_rho']:5.2f} rms {r['residual_rms']:.3f}"
              f"  check {r['self_check'] or 0:.2f} {r['fallback'] or ''} {'' if r['detail_blend'] is None else 'blend %.2f' % r['detail_blend']}",
              flush=True)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps({"part": args.part, "model": args.model, "detail_check": not args.no_detail_check,
                                          "rows": rows}, indent=1))
    print(f"{sum(r['result'] > r['noisy'] for r in rows.values())} of {len(rows)} worse than their noisy input")
    return 0


def _blend_mae(r: dict, a: float) -> float:
    xs = (0.0, *BLENDS, 1.0)
    return float(np.interp(a, xs, [r["noisy"], *(r[f"blend{b:g}"] for b in BLENDS), r["result"]]))


def rule_share(r: dict, *, slope, rho, rms, faces, floor) -> float:
    """The share ``a`` of the result that a rule keeps on a case (1: the rule does not act)."""
    if r["faces"] > faces or r["fallback"] or r["residual_rms"] <= rms or r["residual_rho"] <= rho:
        return 1.0
    return max(floor, 1.0 - slope * (r["residual_rho"] - rho))


def score(rows: dict, share) -> dict:
    """Meshes worse than their input, the equal-weight group mean and the group means under ``share(row)``."""
    after = {n: _blend_mae(r, share(r)) for n, r in rows.items()}
    groups = sorted({n.split(":")[0] for n in rows})
    means = {g: float(np.mean([after[n] for n in rows if n.split(":")[0] == g])) for g in groups}
    return {"worse": sum(after[n] > r["noisy"] for n, r in rows.items()), "equal_weight": float(np.mean(list(means.values()))),
            "groups": means, "acted": sum(share(r) < 1.0 for r in rows.values())}


def cmd_choose(args) -> int:
    rows = json.loads(Path(args.collected).read_text())["rows"]
    none = score(rows, lambda r: 1.0)
    print(f"no check: {none['worse']} worse, equal weight {none['equal_weight']:.3f}")
    results = []
    for values in itertools.product(*GRID.values()):
        rule = dict(zip(GRID, values))
        s = score(rows, lambda r, rule=rule: rule_share(r, **rule))
        results.append((s["worse"], s["equal_weight"], rule, s))
    results.sort(key=lambda t: (t[0], t[1]))
    for worse, eq, rule, s in results[:args.top]:
        print(f"{worse:3d} worse  equal weight {eq:.3f}  acts on {s['acted']:3d}  {rule}  "
              + " ".join(f"{g} {v:.2f}" for g, v in s["groups"].items()))
    return 0


def cmd_table(args) -> int:
    before = json.loads(Path(args.before).read_text())["rows"]
    after = json.loads(Path(args.after).read_text())["rows"]
    groups = list(dict.fromkeys(n.split(":")[0] for n in after))
    print("| group | meshes | noisy | before | after | worse than noisy: before | after | blended |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|")
    tot = {"b": [], "a": [], "n": [], "wb": 0, "wa": 0, "k": 0}
    for g in groups:
        names = [n for n in after if n.split(":")[0] == g]
        n_, b_, a_ = (float(np.mean([src[n][k] for n in names])) for src, k in ((after, "noisy"), (before, "result"), (after, "result")))
        wb = sum(before[n]["result"] > before[n]["noisy"] for n in names)
        wa = sum(after[n]["result"] > after[n]["noisy"] for n in names)
        k = sum(after[n]["detail_blend"] is not None for n in names)
        tot["n"].append(n_), tot["b"].append(b_), tot["a"].append(a_)
        tot["wb"] += wb
        tot["wa"] += wa
        tot["k"] += k
        print(f"| {g} | {len(names)} | {n_:.2f} | {b_:.2f} | {a_:.2f} | {wb} | {wa} | {k} |")
    print(f"| equal weight | {len(after)} | {np.mean(tot['n']):.2f} | {np.mean(tot['b']):.2f} | {np.mean(tot['a']):.2f} "
          f"| {tot['wb']} | {tot['wa']} | {tot['k']} |")
    worse = [f"{n} ({after[n]['result']:.2f} > {after[n]['noisy']:.2f})" for n in after if after[n]["result"] > after[n]["noisy"]]
    print(f"\nstill worse than noisy ({len(worse)}): " + ", ".join(worse))
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    p = sub.add_parser("collect", help="denoise a part's cases and record what the check reads")
    p.add_argument("part")
    p.add_argument("out")
    p.add_argument("--model", default="default")
    p.add_argument("--group", nargs="*", default=None, help="only these groups of the part")
    p.add_argument("--no-detail-check", action="store_true", help="the model without the low-poly detail check")
    p.set_defaults(fn=cmd_collect)
    p = sub.add_parser("choose", help="the rule with the fewest meshes worse than their input, on a collection")
    p.add_argument("collected")
    p.add_argument("--top", type=int, default=8)
    p.set_defaults(fn=cmd_choose)
    p = sub.add_parser("table", help="two collections side by side, per group")
    p.add_argument("before")
    p.add_argument("after")
    p.set_defaults(fn=cmd_table)
    args = ap.parse_args(argv)
    return args.fn(args)


if __name__ == "__main__":
    sys.exit(main())
