"""The real depth-camera scans of ``../shared/data/scans`` and their fixed regions (issue 23).

``cone_kinect`` is a real Kinect scan of a cone with its registered ground truth. One rule splits
it, used by training, the gate and validation alike: on the clean mesh, the faces whose centroid
``x`` is at or above the 70th percentile of the centroids' ``x`` are the **validation** region;
those below the 60th percentile the **training** region; the band between is a gap, since the
sensor's error is correlated over several edges (``docs/sensor.md``). The training region is cut
once more at the median centroid ``y``: the lower half trains the specialists, the upper half the
gate, so that the gate sees the specialists on scan data they were not fitted to.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

SCANS = Path(__file__).resolve().parent.parent.parent / "shared" / "data" / "scans"


def submesh(Vn, Vc, F, keep):
    """The faces ``keep`` (bool, shape (m,)) of a noisy/clean pair, unused vertices dropped: ``(Vn, Vc, F)``."""
    Fk = F[keep]
    used, inv = np.unique(Fk, return_inverse=True)
    return Vn[used], Vc[used], inv.reshape(Fk.shape).astype(np.int64)


def cone_regions(Vn, Vc, F) -> dict:
    """``{"val", "train", "specialists", "gate"}``: each ``(V_noisy, V_clean, F)`` of the rule above."""
    c = Vc[F].mean(axis=1)
    x = c[:, 0]
    lo, hi = np.percentile(x, [60, 70])
    train = x < lo
    y_mid = np.median(c[train, 1])
    return {"val": submesh(Vn, Vc, F, x >= hi), "train": submesh(Vn, Vc, F, train),
            "specialists": submesh(Vn, Vc, F, train & (c[:, 1] < y_mid)),
            "gate": submesh(Vn, Vc, F, train & (c[:, 1] >= y_mid))}


def cone(region: str):
    """One region of ``cone_kinect`` (see :func:`cone_regions`): ``(V_noisy, V_clean, F)``.

    Raises
    ------
    FileNotFoundError
        Without ``../shared/data/scans/cone_kinect``.
    """
    from meshlab_rnn.io import load_mesh

    folder = SCANS / "cone_kinect"
    if not folder.is_dir():
        raise FileNotFoundError(f"no real scan at {folder}")
    Vc, F = load_mesh(folder / "clean.ply")
    Vn, Fn = load_mesh(folder / "noisy.ply")
    if not np.array_equal(F, Fn):
        raise ValueError("cone_kinect: clean and noisy connectivity differ")
    return cone_regions(Vn, Vc, F)[region]
