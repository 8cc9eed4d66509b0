"""Chain the method's stages with PyMeshLab's own filters, and score every variant.

    python plugin_scripts/chain_stages.py                          # a generated noisy torus
    python plugin_scripts/chain_stages.py --clean c.ply --noisy n.ply

Each variant runs on its own copy of the noisy mesh (a new layer of one MeshSet):

* ``full filter``: ``apply_coord_rnn_denoising`` in one call;
* ``RNN normals + vertex update``: ``compute_normal_rnn_per_face`` then
  ``apply_coord_vertex_update_per_face_normals`` (the same mesh as the full filter, to the bit);
* ``PyMeshLab normals + vertex update``: ten passes of PyMeshLab's ``apply_normal_smoothing_per_face``
  give the normals, this package's converged, self-checked update moves the vertices;
* ``PyMeshLab normals + Eq 13``: the same normals, the paper's Eq 13 steps instead;
* ``RNN on a region + PyMeshLab border``: a region is selected with PyMeshLab
  (``compute_selection_by_condition_per_vertex``), only its faces get the RNN's normals and
  only its vertices move, then PyMeshLab's Laplacian smooths the region's border ring
  (``apply_selection_dilatation`` / ``erosion``) so that the seam does not show.

It prints the mean angular error (degrees) of each against the clean mesh. Nothing is written.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import pymeshlab

import meshlab_rnn


#: Passes of PyMeshLab's face-normal smoothing (one pass barely changes strong noise).
PYMESHLAB_NORMAL_PASSES = 10


def _full(ms, model):
    ms.apply_coord_rnn_denoising(model=model)


def _rnn_chain(ms, model):
    ms.compute_normal_rnn_per_face(model=model)
    out = ms.apply_coord_vertex_update_per_face_normals(model=model)
    if not out["resumed"]:  # it resumes the cascade, so that the mesh is the full filter's
        raise RuntimeError("the vertex update did not resume the cascade's normals")


def _pymeshlab_normals(ms, model, method=None, iterations=None):
    for _ in range(PYMESHLAB_NORMAL_PASSES):  # PyMeshLab's own normal smoothing (unit normals; no options)
        ms.apply_normal_smoothing_per_face()
    ms.apply_coord_vertex_update_per_face_normals(model=model, method=method, iterations=iterations)


def _region(ms, model):
    # Faces whose centroid lies left of the mesh's centre: selected by PyMeshLab, denoised by this package
    # (only their normals change, only their vertices move).
    centre = float(ms.current_mesh().bounding_box().center()[0])
    x = "(x0 + x1 + x2) / 3"
    ms.compute_selection_by_condition_per_face(condselect=f"{x} < {centre!r}")
    ms.compute_normal_rnn_per_face(model=model, selected=True)
    ms.apply_coord_vertex_update_per_face_normals(model=model, selected=True)
    # The seam: a band of faces across the region's border, smoothed by PyMeshLab (selection only).
    band = 2.0 * float(ms.get_geometric_measures()["avg_edge_length"])
    ms.compute_selection_by_condition_per_face(condselect=f"abs({x} - {centre!r}) < {band!r}")
    ms.apply_coord_laplacian_smoothing(stepsmoothnum=2, selected=True)
    ms.set_selection_none()


def _variants(model):
    return {
        "full filter": lambda ms: _full(ms, model),
        "RNN normals + vertex update": lambda ms: _rnn_chain(ms, model),
        "PyMeshLab normals + vertex update": lambda ms: _pymeshlab_normals(ms, model),
        "PyMeshLab normals + Eq 13": lambda ms: _pymeshlab_normals(ms, model, method="eq13", iterations=20),
        "RNN on a region + PyMeshLab border": lambda ms: _region(ms, model),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--clean", help="clean mesh (default: a generated torus)")
    ap.add_argument("--noisy", help="noisy mesh with the clean mesh's connectivity (default: add noise)")
    ap.add_argument("--noise-level", type=float, default=0.3, help="noise added when --noisy is not given")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--model", default=None, help="model name or path (default: the shipped default model)")
    args = ap.parse_args(argv)

    meshlab_rnn.register_pymeshlab_filters()
    from _common import clean_and_noisy

    ms = clean_and_noisy(args.clean, args.noisy, noise_level=args.noise_level, seed=args.seed)
    clean_id, noisy_id = 0, ms.current_mesh_id()

    rows = [("noisy input", noisy_id)]
    for name, run in _variants(args.model).items():
        ms.add_mesh(ms.mesh(noisy_id), name)  # a copy of the noisy mesh as a new, current layer
        ms.set_selection_none()
        run(ms)
        rows.append((name, ms.current_mesh_id()))
    print(f"{'variant':36s} {'MAE (deg)':>10s}")
    for name, mid in rows:
        ms.set_current_mesh(mid)
        print(f"{name:36s} {ms.get_mean_angular_error(reference_mesh=clean_id)['mean']:10.3f}")
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    try:
        sys.exit(main())
    except (ValueError, OSError, pymeshlab.PyMeshLabException) as exc:
        sys.exit(f"chain_stages: error: {exc}")
