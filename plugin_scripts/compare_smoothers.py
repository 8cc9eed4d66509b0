"""Compare denoisers on one noisy mesh: RNN, BNF, GNF and PyMeshLab's Laplacian, Taubin, two-step.

    python plugin_scripts/compare_smoothers.py                     # a generated noisy torus
    python plugin_scripts/compare_smoothers.py --clean c.ply --noisy n.ply --save-dir results/

Each method runs on its own copy of the noisy mesh, as a new layer of one
MeshSet. The table gives the mean angular error (degrees) and the vertex and
surface Hausdorff distances (relative to the bounding-box diagonal) against
the clean mesh, and the seconds taken. A method that fails (PyMeshLab's
two-step filter refuses some meshes) is reported in its row; the others
still run. With --save-dir, each result is saved with its per-face angular
error as quality and colour (open it in MeshLab); nothing is written
otherwise.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import pymeshlab

import meshlab_rnn
from meshlab_rnn.io import save_meshset_current


def _methods(model):
    return {
        "RNN (meshlab-rnn)": lambda ms: ms.apply_coord_rnn_denoising(model=model),
        "BNF": lambda ms: ms.apply_coord_bilateral_normal_denoising(),
        "GNF": lambda ms: ms.apply_coord_guided_normal_denoising(),
        "Laplacian (PyMeshLab)": lambda ms: ms.apply_coord_laplacian_smoothing(stepsmoothnum=3, selected=False),
        "Taubin (PyMeshLab)": lambda ms: ms.apply_coord_taubin_smoothing(stepsmoothnum=10, selected=False),
        "two-step (PyMeshLab)": lambda ms: ms.apply_coord_two_steps_smoothing(selected=False),
    }


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split()) or type(exc).__name__


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--clean", help="clean mesh (default: a generated torus)")
    ap.add_argument("--noisy", help="noisy mesh with the clean mesh's connectivity (default: add noise)")
    ap.add_argument("--noise-level", type=float, default=0.3, help="noise added when --noisy is not given")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--model", default=None, help="model name or path (default: the shipped default model)")
    ap.add_argument("--skip-rnn", action="store_true", help="leave out the learned denoiser")
    ap.add_argument("--save-dir", help="save every result (error as face quality/colour) here")
    args = ap.parse_args(argv)

    meshlab_rnn.register_pymeshlab_filters()
    from _common import clean_and_noisy

    ms = clean_and_noisy(args.clean, args.noisy, noise_level=args.noise_level, seed=args.seed)
    clean_id, noisy_id = 0, ms.current_mesh_id()

    rows = [("noisy input", ms.current_mesh_id(), 0.0, None)]
    methods = _methods(args.model)
    if args.skip_rnn:
        methods.pop("RNN (meshlab-rnn)")
    for name, apply in methods.items():
        ms.add_mesh(ms.mesh(noisy_id), name)  # a copy of the noisy mesh as a new, current layer
        ms.set_selection_none()  # PyMeshLab's smoothers can act on a stale selection only
        t0 = time.perf_counter()
        try:
            apply(ms)
            rows.append((name, ms.current_mesh_id(), time.perf_counter() - t0, None))
        except (ValueError, OSError, pymeshlab.PyMeshLabException) as exc:  # one failing method, not the table
            rows.append((name, ms.current_mesh_id(), time.perf_counter() - t0, _one_line(exc)))

    print(f"{'method':24s} {'MAE (deg)':>10s} {'Hv/diag':>10s} {'Hs/diag':>10s} {'seconds':>8s}")
    for name, mid, secs, error in rows:
        if error:
            print(f"{name:24s} failed: {error}")
            continue
        ms.set_current_mesh(mid)
        try:
            mae = ms.get_mean_angular_error(reference_mesh=clean_id)["mean"]
            h = ms.get_symmetric_hausdorff_distance(reference_mesh=clean_id)
        except (ValueError, pymeshlab.PyMeshLabException) as exc:
            print(f"{name:24s} failed: cannot score the result: {_one_line(exc)}")
            continue
        d = h["diag_mesh"]
        print(f"{name:24s} {mae:10.3f} {h['vertex_hausdorff'] / d:10.5f} {h['surface_hausdorff'] / d:10.5f} {secs:8.2f}")
        if args.save_dir:
            ms.compute_scalar_angular_error_per_face(reference_mesh=clean_id, max_angle=30.0)
            safe = "".join(c if c.isalnum() else "_" for c in name.split(" (")[0].lower())
            save_meshset_current(ms, Path(args.save_dir) / f"{safe}.ply", overwrite=True)
    if args.save_dir:
        print(f"results saved in {Path(args.save_dir).resolve()}")
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    try:
        sys.exit(main())
    except (ValueError, OSError, pymeshlab.PyMeshLabException) as exc:
        sys.exit(f"compare_smoothers: error: {exc}")
