"""Denoise one scan with the learned cascade, inside a PyMeshLab MeshSet.

    python plugin_scripts/denoise_scan.py                      # demo: a noisy generated torus
    python plugin_scripts/denoise_scan.py scan.ply -o clean.ply --model default

Without an input, a torus with Gaussian noise is generated and the mean
angular error against the clean torus is printed before and after. Without
-o the result goes to a new temporary folder; the script prints where.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import pymeshlab

import meshlab_rnn
from meshlab_rnn.io import save_meshset_current
from meshlab_rnn.meshset_filters import load_meshset


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("input", nargs="?", help="mesh to denoise (default: a generated noisy torus)")
    ap.add_argument("-o", "--output", help="output mesh (default: denoised_scan.ply in a new temporary folder)")
    ap.add_argument("--model", default=None, help="model name or path (default: the shipped default model)")
    ap.add_argument("--vertex-iterations", type=int, default=None)
    ap.add_argument("--noise-level", type=float, default=0.3, help="demo noise, x mean edge length")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--overwrite", action="store_true")
    args = ap.parse_args(argv)

    from _common import check_output, output_path

    out = output_path(args.output, "denoised_scan.ply", "denoise_scan")
    check_output(out, overwrite=args.overwrite)  # before the work, not after it
    meshlab_rnn.register_pymeshlab_filters()  # ms.apply_coord_rnn_denoising(...) from now on
    if args.input:
        ms = load_meshset(args.input)
        reference = None
    else:
        from _common import demo_meshset

        ms = demo_meshset(noise_level=args.noise_level, seed=args.seed)
        reference = 0
    if reference is not None:
        print(f"MAE before: {ms.get_mean_angular_error(reference_mesh=reference)['mean']:.3f} deg")
    res = ms.apply_coord_rnn_denoising(model=args.model, vertex_iterations=args.vertex_iterations)
    print(f"denoised {ms.current_mesh().label()!r}: {res['moved_vertices']} vertices moved in {res['seconds']:.2f} s")
    if reference is not None:
        print(f"MAE after:  {ms.get_mean_angular_error(reference_mesh=reference)['mean']:.3f} deg")
    out = save_meshset_current(ms, out, overwrite=args.overwrite)
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    try:
        sys.exit(main())
    except (ValueError, OSError, pymeshlab.PyMeshLabException) as exc:
        sys.exit(f"denoise_scan: error: {exc}")
