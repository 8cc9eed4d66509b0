"""Generate a dozen procedural CAD shapes and a few organic ones; print face counts, sharp-edge fractions and times.

    python benchmarks/show_shapes.py [--n 12] [--faces 8000] [--organic 4] [--organic-faces 20000]
                                     [--seed 0] [--png /tmp/shapes.png]

With ``--png`` it also renders a flat-shaded grid of the shapes with
matplotlib (write it outside the repository; images are not committed).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from meshlab_rnn.synth.shapes import SHAPE_KINDS, cad_shape, is_closed_oriented, organic_shape, sharp_edge_fraction


def render(shapes, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    cols = 4
    rows = (len(shapes) + cols - 1) // cols
    fig = plt.figure(figsize=(4 * cols, 4 * rows))
    light = np.array([0.4, -0.5, 0.77])
    for i, (kind, V, F) in enumerate(shapes):
        ax = fig.add_subplot(rows, cols, i + 1, projection="3d")
        tri = V[F]
        n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        shade = 0.25 + 0.75 * np.clip(n @ (light / np.linalg.norm(light)), 0, 1)
        # edges drawn on coarse meshes only: on fine ones they hide the relief
        edges = (0, 0, 0, 0.08) if F.shape[0] <= 10000 else "none"
        pc = Poly3DCollection(tri, facecolors=plt.cm.gray(shade), edgecolors=edges, linewidths=0.2)
        ax.add_collection3d(pc)
        ax.set_xlim(-0.5, 0.5), ax.set_ylim(-0.5, 0.5), ax.set_zlim(-0.5, 0.5)
        ax.set_box_aspect((1, 1, 1))
        ax.set_axis_off()
        ax.set_title(f"{kind} ({F.shape[0]} faces)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    print(f"wrote {path}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=12)
    ap.add_argument("--faces", type=int, default=8000)
    ap.add_argument("--organic", type=int, default=4, help="number of organic shapes")
    ap.add_argument("--organic-faces", type=int, default=20000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--png", default=None, help="optional output image, e.g. /tmp/shapes.png")
    args = ap.parse_args()

    shapes = []
    print(f"{'kind':<16} {'seed':>6} {'faces':>6} {'sharp>60':>9} {'sharp>30':>9} {'closed':>6} {'time s':>7}")
    jobs = [(SHAPE_KINDS[i % len(SHAPE_KINDS)], args.seed + i) for i in range(args.n)]
    jobs += [("organic", args.seed + i) for i in range(args.organic)]
    for kind, seed in jobs:
        t = time.perf_counter()
        if kind == "organic":
            V, F = organic_shape(seed, target_faces=args.organic_faces)
        else:
            V, F = cad_shape(seed=seed, target_faces=args.faces, kind=kind)
        dt = time.perf_counter() - t
        print(
            f"{kind:<16} {seed:>6} {F.shape[0]:>6} {sharp_edge_fraction(V, F, angle=60):>9.4f} "
            f"{sharp_edge_fraction(V, F, angle=30):>9.4f} {str(is_closed_oriented(V, F)):>6} {dt:>7.2f}"
        )
        shapes.append((kind, V, F))
    if args.png:
        render(shapes, args.png)


if __name__ == "__main__":
    main()
