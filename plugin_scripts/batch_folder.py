"""Denoise a folder of scans with a pool of worker processes, then print the summary.

    python plugin_scripts/batch_folder.py                          # demo, in a new temporary folder
    python plugin_scripts/batch_folder.py scans/ denoised/ --jobs 4 --recursive --model default

The demo generates its scans, references and outputs in a new temporary
folder (or under --demo-dir) and prints where they went.

The same as ``meshlab-rnn batch``, from Python: ``meshlab_rnn.batch.run_batch``
returns a report (per file status, error, faces, vertices, seconds, MAE with
a reference folder) that ``write_report`` saves as JSON or CSV.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import pymeshlab

from meshlab_rnn.batch import REPORT_NAME, run_batch, write_report


def _make_demo(root: Path, n: int, seed: int) -> tuple[Path, Path]:
    from _common import demo_meshset

    from meshlab_rnn.io import save_meshset_current

    src, ref = root / "in", root / "reference"
    for i in range(n):
        ms = demo_meshset(seed=seed + i, shape="torus" if i % 2 == 0 else "sphere")
        save_meshset_current(ms, src / f"scan_{i:02d}.ply", overwrite=True)
        ms.set_current_mesh(0)
        save_meshset_current(ms, ref / f"scan_{i:02d}.ply", overwrite=True)
    return src, ref


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("in_dir", nargs="?", help="folder of scans (default: generate a demo folder)")
    ap.add_argument("out_dir", nargs="?", help="output folder (default: IN_DIR_denoised; demo: DEMO_DIR/out)")
    ap.add_argument("--demo-dir", help="folder for the demo's files (default: a new temporary folder)")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--recursive", action="store_true")
    ap.add_argument("--resume", action="store_true")
    ap.add_argument("--method", choices=("rnn", "bnf", "gnf"), default="rnn")
    ap.add_argument("--model", default=None, help="model name or path (default: the shipped default model)")
    ap.add_argument("--reference-dir", help="clean meshes with the same names (adds MAE)")
    ap.add_argument("--demo-files", type=int, default=3, help="meshes generated for the demo")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)

    ref = args.reference_dir
    if args.in_dir is None:
        root = Path(args.demo_dir) if args.demo_dir else Path(tempfile.mkdtemp(prefix="meshlab-rnn-batch-demo-"))
        src, ref = _make_demo(root, args.demo_files, args.seed)
        out = Path(args.out_dir) if args.out_dir else root / "out"
        print(f"demo scans in {src.resolve()}, outputs in {out.resolve()}")
    else:
        src, out = Path(args.in_dir), Path(args.out_dir or (Path(args.in_dir).name + "_denoised"))

    def show(rec):
        extra = f" MAE {rec.mae:.3f} deg (input {rec.mae_input:.3f})" if rec.mae is not None else ""
        print(f"  {rec.status:8s} {rec.input}" + (f": {rec.error}" if rec.error else "") + extra)

    report = run_batch(src, out, jobs=args.jobs, recursive=args.recursive, resume=args.resume,
                       method=args.method, model=args.model, reference_dir=ref, callback=show)
    path = write_report(report, out / REPORT_NAME)
    s = report.summary()
    print(f"{s['total']} file(s): {s['ok']} ok, {s['failed']} failed, {s['skipped']} skipped in {s['seconds']:.1f} s")
    print(f"report: {path}")
    return 0 if report.ok else 1


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    try:
        sys.exit(main())
    except (ValueError, OSError, pymeshlab.PyMeshLabException) as exc:
        sys.exit(f"batch_folder: error: {exc}")
