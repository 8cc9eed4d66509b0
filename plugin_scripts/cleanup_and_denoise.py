"""A full PyMeshLab chain: load, clean, denoise (learned), light Taubin smoothing, save.

    python plugin_scripts/cleanup_and_denoise.py                    # demo on a generated scan
    python plugin_scripts/cleanup_and_denoise.py scan.obj -o out.ply --model default

Everything happens inside one MeshSet, in the same layer: the denoiser keeps
the mesh's id, label and connectivity, so PyMeshLab filters chain around it.
Without -o the result goes to a new temporary folder; the script prints where.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np
import pymeshlab

import meshlab_rnn
from meshlab_rnn.io import load_meshset, save_meshset_current


def _demo_file(folder: Path, seed: int) -> Path:
    """A noisy sphere saved with duplicated vertices and an unreferenced one, like a raw scan."""
    from _common import demo_meshset

    ms = demo_meshset(seed=seed, shape="sphere")
    m = ms.current_mesh()
    V, F = m.vertex_matrix(), m.face_matrix()
    V2 = np.vstack([V, V[:20], [[5.0, 5.0, 5.0]]])  # 20 duplicates + 1 stray vertex
    F2 = F.copy()
    F2[:20, 0] = np.where(F[:20, 0] < 20, len(V) + F[:20, 0], F[:20, 0])  # some faces use the duplicates
    out = pymeshlab.MeshSet()
    out.add_mesh(pymeshlab.Mesh(V2, F2), "raw_scan")
    path = folder / "raw_scan.ply"
    out.save_current_mesh(str(path))
    return path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("input", nargs="?", help="raw scan (default: a generated one)")
    ap.add_argument("-o", "--output", help="output (default: cleaned_denoised.ply in a new temporary folder)")
    ap.add_argument("--model", default=None, help="model name or path (default: the shipped default model)")
    ap.add_argument("--taubin-steps", type=int, default=3, help="Taubin smoothing steps after denoising")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--overwrite", action="store_true")
    args = ap.parse_args(argv)

    from _common import check_output, output_path

    dst = output_path(args.output, "cleaned_denoised.ply", "cleanup_and_denoise")
    check_output(dst, overwrite=args.overwrite)
    meshlab_rnn.register_pymeshlab_filters()
    with tempfile.TemporaryDirectory() as tmp:
        src = Path(args.input) if args.input else _demo_file(Path(tmp), args.seed)
        ms = load_meshset(src)  # refuses NaN/Inf vertices, which PyMeshLab would drop silently
        m = ms.current_mesh()
        print(f"loaded {m.label()!r}: {m.vertex_number()} vertices, {m.face_number()} faces")
        ms.meshing_remove_duplicate_vertices()
        ms.meshing_remove_unreferenced_vertices()
        ms.meshing_remove_duplicate_faces()
        ms.meshing_repair_non_manifold_edges()
        m = ms.current_mesh()
        print(f"cleaned: {m.vertex_number()} vertices, {m.face_number()} faces")
        res = ms.apply_filter("apply_coord_rnn_denoising", model=args.model)
        print(f"denoised: {res['moved_vertices']} vertices moved (max {res['max_displacement']:.4g}) "
              f"in {res['seconds']:.2f} s")
        if args.taubin_steps > 0:
            ms.set_selection_none()  # PyMeshLab's smoothers can act on a stale selection only
            ms.apply_coord_taubin_smoothing(stepsmoothnum=args.taubin_steps, selected=False)
        m = ms.current_mesh()
        print(f"layers: {ms.mesh_number()}, current id {ms.current_mesh_id()}, label {m.label()!r}")
        out = save_meshset_current(ms, dst, overwrite=args.overwrite)
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    try:
        sys.exit(main())
    except (ValueError, OSError, pymeshlab.PyMeshLabException) as exc:
        sys.exit(f"cleanup_and_denoise: error: {exc}")
