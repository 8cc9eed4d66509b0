#!/usr/bin/env python
"""Issue 30 item 1: each descriptor member's reach and cost, measured before anything is trained on it.

    python benchmarks/reach.py                 # icosphere(6), 81,920 faces, and a 14k-face box
    python benchmarks/reach.py --json build/reach.json

A member is one filtered normal of the descriptor, from the noisy face normals:

* ``explicit K`` (``sigma_r``): the descriptor's own one-ring filter iterated ``K`` times
  (``FilterBank.smooth_steps`` for ``sigma_r = inf``, ``FilterBank.bilateral`` otherwise), the compiled
  float32 kernels every model runs;
* ``implicit t`` (``sigma_r``): one solve of screened diffusion (:func:`meshlab_rnn.diffusion.implicit_diffusion`);
* ``coarseL K`` (``sigma_r``): the explicit 16 member of the same ``sigma_r`` corrected by ``K`` passes on the
  faces' ``L``-th level of aggregates (:func:`meshlab_rnn.coarse.coarse_filter`), the aggregates guided by the
  bilateral member at ``sigma_r = 0.2`` after 16 passes (what a descriptor computes anyway; its cost is not
  counted, the 16 passes of the corrected member and the aggregation are).

**Reach**: on a smooth surface (the icosphere) with Gaussian noise along the normals correlated
over ``L`` mean edges (``noise.gaussian_noise(correlation_length=L)``, L = 0, 2, 4, 8, 16, 32;
RMS 0.3 mean edges), the share of the noisy normals' mean angular error that the member removes;
the member's reach is the largest ``L`` at which it removes at least half. **Features**: on a box
with sharp edges and white noise at 0.2, the member's MAE (a member that smooths across the edges
scores badly there, whatever its reach). **Cost**: seconds of the member alone on the icosphere,
the median of ``--repeats`` runs, and per face.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
import time
from pathlib import Path


LENGTHS = (0, 2, 4, 8, 16, 32)
MEMBERS = ([("explicit", k, math.inf) for k in (16, 64, 256)] + [("explicit", k, 0.4) for k in (16, 64)]
           + [("implicit", t, math.inf) for t in (8, 32, 128, 512, 2048)] + [("implicit", t, 0.4) for t in (32, 128, 512)]
           + [(f"coarse{lv}", k, sr) for lv, k in ((1, 16), (1, 64), (2, 4), (2, 16)) for sr in (math.inf, 0.4)])
#: The coarse members' guide, per bank (computed once, outside their timing).
_GUIDES: dict = {}


def member(bank, N, kind, k, sr, info=None, V=None):
    from meshlab_rnn.coarse import coarse_filter, coarse_levels
    from meshlab_rnn.diffusion import implicit_diffusion

    if kind == "implicit":
        return implicit_diffusion(bank, N, t=float(k), sigma_r=sr, info=info)
    if kind.startswith("coarse"):
        if id(bank) not in _GUIDES:
            _GUIDES[id(bank)] = bank.bilateral(N, sigma_s=1.0, sigma_r=0.2, iterations=16)
        level = int(kind[len("coarse"):])
        levels = coarse_levels(bank, V, _GUIDES[id(bank)], levels=level)
        if info is not None:
            info["faces_per_aggregate"] = len(N) / levels[-1].n_aggregates
        return coarse_filter(bank, member(bank, N, "explicit", 16, sr), levels[-1], sigma_r=sr, passes=k)
    if math.isinf(sr):
        return bank.smooth_steps(N, sigma_s=1.0, iterations=k)
    return bank.bilateral(N, sigma_s=1.0, sigma_r=sr, iterations=k)


def mae(N, Nc) -> float:
    """The mean angular error of face normals ``N`` against ``Nc`` (degrees, Eq 14 on normals)."""
    from meshlab_rnn.metrics import normal_angular_errors

    return float(normal_angular_errors(N, Nc).mean())


def main(argv=None) -> int:
    from meshlab_rnn.geometry import MeshContext, face_normals
    from meshlab_rnn.noise import gaussian_noise
    from meshlab_rnn.normal_filters import FilterBank
    from meshlab_rnn.synth.primitives import box, icosphere

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--subdivisions", type=int, default=6, help="icosphere level (6: 81,920 faces)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", type=Path)
    args = ap.parse_args(argv)

    V, F = icosphere(args.subdivisions)
    Nc = face_normals(V, F)
    ctx = MeshContext(F, V.shape[0])
    Vb, Fb = box(target_faces=14_000)
    Nb = face_normals(Vb, Fb)
    Vbn = gaussian_noise(Vb, Fb, level=0.2, seed=7)
    bank_box = FilterBank(Vbn, MeshContext(Fb, Vb.shape[0]))
    noisy = {}
    banks, verts = {}, {}
    for L in LENGTHS:
        verts[L] = gaussian_noise(V, F, level=0.3, seed=11, correlation_length=L)
        banks[L] = FilterBank(verts[L], ctx)
        noisy[L] = mae(banks[L].unit_normals, Nc)
    rows = []
    for kind, k, sr in MEMBERS:
        removed = {}
        for L in LENGTHS:
            b = banks[L]
            removed[L] = 1.0 - mae(member(b, b.unit_normals, kind, k, sr, V=verts[L]), Nc) / noisy[L]
        reach = max([L for L in LENGTHS if removed[L] >= 0.5], default=None)
        secs, info = [], {}
        b = banks[4]
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            member(b, b.unit_normals, kind, k, sr, info, V=verts[4])
            secs.append(time.perf_counter() - t0)
        s = statistics.median(secs)
        box_mae = mae(member(bank_box, bank_box.unit_normals, kind, k, sr, V=Vbn), Nb)
        rows.append({"member": f"{kind} {k:g}", "sigma_r": "inf" if math.isinf(sr) else sr, "removed": removed,
                     "reach_edges": reach, "box_mae": box_mae, "seconds": s, "us_per_face": 1e6 * s / len(F),
                     "cg_iterations": info.get("iterations"), "faces_per_aggregate": info.get("faces_per_aggregate")})
        print(f"{kind} {k:g} sr={sr}: reach {reach}, box {box_mae:.2f}, {s:.3f} s", file=sys.stderr, flush=True)

    print(f"icosphere({args.subdivisions}): {len(F):,} faces; noisy MAE per correlation length: "
          + ", ".join(f"L={L} {noisy[L]:.2f}" for L in LENGTHS)
          + f"; box {len(Fb):,} faces, noisy {mae(bank_box.unit_normals, Nb):.2f}\n")
    print("| member | sigma_r | " + " | ".join(f"removed at L={L}" for L in LENGTHS)
          + " | reach (edges) | box MAE | seconds | us / face | CG iterations | faces / aggregate |")
    print("|---|---|" + "---:|" * (len(LENGTHS) + 6))
    for r in rows:
        print(f"| {r['member']} | {r['sigma_r']} | " + " | ".join(f"{100 * r['removed'][L]:.0f}%" for L in LENGTHS)
              + f" | {r['reach_edges'] if r['reach_edges'] is not None else '-'} | {r['box_mae']:.2f} | {r['seconds']:.3f}"
              f" | {r['us_per_face']:.2f} | {r['cg_iterations'] or ''}"
              f" | {'' if r['faces_per_aggregate'] is None else format(r['faces_per_aggregate'], '.1f')} |")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"faces": len(F), "noisy": noisy, "rows": rows}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
