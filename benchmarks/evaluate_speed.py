"""Wall time of ``meshlab-rnn evaluate`` on a generated mesh of ~270k faces (issue 17, target under 3 s).

    python benchmarks/evaluate_speed.py [--faces 270000] [--repeat 3] [--old]

Writes a clean box of about FACES faces and a noisy copy (Gaussian, 0.3 x the
mean edge length) to a temporary folder, then times the whole command,
loading both files included, in this process. ``--old`` also times the
previous surface Hausdorff (10 samples per vertex, maximum only) for
comparison. Prints one line per run and the best, wall and CPU time (the
command is single-threaded, so on a busy machine its CPU time is what an idle
machine's wall time would be). Run it with ``OMP_NUM_THREADS=1``.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import tempfile
import time
from pathlib import Path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--faces", type=int, default=270_000)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--samples", type=int, default=None, help="evaluate's --samples (default: its own)")
    ap.add_argument("--old", action="store_true", help="also time metrics.surface_hausdorff (the previous evaluate)")
    args = ap.parse_args()

    from meshlab_rnn.cli import main as cli
    from meshlab_rnn.io import save_mesh
    from meshlab_rnn.noise import gaussian_noise
    from meshlab_rnn.synth.shapes import box

    V, F = box((1.0, 0.7, 0.5), target_faces=args.faces)
    d = Path(tempfile.mkdtemp(prefix="mrnn-eval-speed-"))
    clean = save_mesh(d / "clean.ply", V, F)
    noisy = save_mesh(d / "noisy.ply", gaussian_noise(V, F, level=0.3, seed=0), F)
    print(f"mesh: {F.shape[0]:,} faces, {V.shape[0]:,} vertices ({d})")
    times, cpu = [], []
    for i in range(args.repeat):
        buf = io.StringIO()
        t0, c0 = time.perf_counter(), time.process_time()
        extra = [] if args.samples is None else ["--samples", str(args.samples)]
        with contextlib.redirect_stdout(buf):
            rc = cli(["evaluate", str(clean), str(noisy), "--json", *extra])
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
        res = json.loads(buf.getvalue())
        print(f"run {i + 1}: {times[-1]:.2f} s wall, {cpu[-1]:.2f} s CPU (rc {rc}); MAE {res['mae']:.3f} deg, surface mean "
              f"{res['surface_mean_pct']:.4f}% / RMS {res['surface_rms_pct']:.4f}% / max "
              f"{res['surface_hausdorff_pct']:.4f}% of the diagonal, {res['surface_samples']:,} samples")
    print(f"evaluate at {F.shape[0]:,} faces: best {min(times):.2f} s wall, {min(cpu):.2f} s CPU (target < 3 s; "
          f"on a shared machine the CPU time is the better guide to an idle machine's wall time)")
    if args.old:
        from meshlab_rnn.io import load_mesh
        from meshlab_rnn.metrics import surface_hausdorff

        Vc, Fc = load_mesh(clean)
        Vn, Fn = load_mesh(noisy)
        t0 = time.perf_counter()
        h = surface_hausdorff(Vn, Fn, Vc, Fc)
        print(f"previous surface Hausdorff alone: {time.perf_counter() - t0:.2f} s (max {h:.6g})")


if __name__ == "__main__":
    main()
