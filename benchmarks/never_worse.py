"""Issue 25's never-worse table: two ``validate_v3.py score`` results side by side, per group.

    python benchmarks/validate_v3.py score default BEFORE.json --part val
    python benchmarks/validate_v3.py score default AFTER.json --part val --edge-weight 1 --edge-weight-above 0.1 --self-check 0.6
    python benchmarks/never_worse.py BEFORE.json AFTER.json

    # issue 25's gentler fallback: before = the self-check's "input" fallback, after = "smooth"
    python benchmarks/validate_v3.py score default SMOOTH.json --part users --edge-weight 1 --edge-weight-above 0.1 --self-check 0.6 --fallback smooth

Per group: the noisy input, the mixture before and after, the per-mesh oracle (min of the two
specialists, under the *after* update) and the meshes worse than their noisy input, before and after;
then the self-check's fallbacks and the meshes still worse than the input.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np


def table(before: dict, after: dict) -> list[str]:
    """Markdown lines of the table (every group of equal weight in the last row)."""
    groups = list(dict.fromkeys(n.split(":")[0] for n in after))
    lines = ["| group | n | noisy | before | after | mesh oracle (after) | after - oracle | worse than noisy: before | after |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    rows = []
    for g in groups:
        names = [n for n in after if n.split(":")[0] == g]
        r = {k: float(np.mean([src[n][col] for n in names]))
             for k, src, col in (("noisy", after, "noisy"), ("before", before, "mixture"), ("after", after, "mixture"),
                                 ("oracle", after, "mesh_oracle"))}
        r["wb"] = sum(before[n]["mixture"] > before[n]["noisy"] for n in names)
        r["wa"] = sum(after[n]["mixture"] > after[n]["noisy"] for n in names)
        rows.append(r)
        lines.append(f"| {g} | {len(names)} | {r['noisy']:.2f} | {r['before']:.2f} | {r['after']:.2f} | {r['oracle']:.2f} "
                     f"| {r['after'] - r['oracle']:+.2f} | {r['wb']} | {r['wa']} |")
    eq = {k: float(np.mean([r[k] for r in rows])) for k in ("noisy", "before", "after", "oracle")}
    lines.append(f"| equal weight | {len(after)} | {eq['noisy']:.2f} | {eq['before']:.2f} | {eq['after']:.2f} | {eq['oracle']:.2f} "
                 f"| {eq['after'] - eq['oracle']:+.2f} | {sum(r['wb'] for r in rows)} | {sum(r['wa'] for r in rows)} |")
    falls = [n for n in after if after[n].get("mixture_fallback")]
    smooth = [n for n in falls if after[n]["mixture_fallback"] == "smooth"]
    lines.append("")
    lines.append(f"fallbacks ({len(falls)}, {len(smooth)} smoothed): " + ", ".join(
        f"{n} (ratio {after[n]['mixture_self_check']:.2f}, before {before[n]['mixture']:.2f}, noisy {after[n]['noisy']:.2f}"
        + (f", smoothed {after[n]['mixture']:.2f} at ratio {after[n]['mixture_smooth_check']:.2f}" if n in smooth else "")
        + (f", smoothing refused at ratio {after[n]['mixture_smooth_check']:.2f}"
           if n not in smooth and after[n].get("mixture_smooth_check") is not None else "") + ")"
        for n in falls))
    worse = [n for n in after if after[n]["mixture"] > after[n]["noisy"]]
    lines.append(f"still worse than noisy ({len(worse)}): " + ", ".join(
        f"{n} ({after[n]['mixture']:.2f} > {after[n]['noisy']:.2f}, ratio {after[n].get('mixture_self_check', float('nan')):.2f})"
        for n in worse))
    return lines


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("before")
    ap.add_argument("after")
    args = ap.parse_args(argv)
    before, after = (json.loads(Path(p).read_text()) for p in (args.before, args.after))
    missing = sorted(set(after) - set(before))
    if missing:
        print(f"never_worse: {len(missing)} case(s) of {args.after} are not in {args.before}: {missing[:3]}", file=sys.stderr)
        return 2
    print("\n".join(table(before, after)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
