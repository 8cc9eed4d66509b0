"""Surface distance statistics between two meshes (mean, RMS, maximum), as PyMeshLab's ``get_hausdorff_distance``.

:func:`meshlab_rnn.metrics.surface_hausdorff` samples ten points per vertex
and reports only the maximum; at 270k faces that takes most of ``evaluate``'s
time. :func:`surface_distances` samples a fixed number of points on each
surface (area-weighted, PyMeshLab's face sampling), measures the distance of
each to the other surface (PyMeshLab's grid-accelerated point-to-triangle
query), in both directions, and reports mean, RMS and maximum, absolute and
as a percentage of the reference's bounding-box diagonal. Its cost grows with
``samples``, not with the mesh: the mean and RMS settle within 1% at a few
thousand samples; the maximum of a sample is a lower bound of the true one
that tightens as ``samples`` grows.
"""

from __future__ import annotations

import numpy as np

from .validation import check_mesh

__all__ = ["DEFAULT_SAMPLES", "surface_distances"]

DEFAULT_SAMPLES = 20_000
"""Vertex samples and face samples per direction by default (about 0.65 s CPU per direction at 270k faces)."""


def _referenced(V: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    used, F_new = np.unique(F, return_inverse=True)
    if used.size == V.shape[0]:
        return V, F
    return V[used], F_new.reshape(F.shape).astype(np.int64)


def surface_distances(V, F, V_ref, F_ref, *, samples: int = DEFAULT_SAMPLES) -> dict:
    """Symmetric surface distance statistics of a mesh against a reference.

    Parameters
    ----------
    V : array_like, shape (n, 3)
    F : array_like, shape (m, 3), int
        The mesh to score.
    V_ref : array_like, shape (k, 3)
    F_ref : array_like, shape (l, 3), int
        The reference mesh; its bounding-box diagonal scales the percentages.
    samples : int
        Vertices and face points sampled on each surface (each, per direction).

    Returns
    -------
    dict
        ``mean``, ``rms``, ``max`` over the samples of both directions, and the same
        as ``mean_pct``, ``rms_pct``, ``max_pct`` (percent of ``diag``); ``diag``;
        ``samples`` (in all); ``forward`` and ``backward``: the statistics of each
        direction (mesh to reference, reference to mesh).

    Raises
    ------
    MeshValidationError
        If either mesh is invalid.
    ValueError
        If ``samples`` < 1.
    """
    import pymeshlab

    from .io import meshset_from_arrays

    if int(samples) < 1:
        raise ValueError(f"samples must be >= 1, got {samples}")
    V, F = _referenced(*check_mesh(V, F))
    V_ref, F_ref = _referenced(*check_mesh(V_ref, F_ref, v_name="V_ref", f_name="F_ref"))
    diag = float(np.linalg.norm(np.ptp(V_ref, axis=0)))
    span = float(np.linalg.norm(np.ptp(np.vstack([V, V_ref]), axis=0)))
    ms = meshset_from_arrays((V, F), (V_ref, F_ref))
    # maxdist defaults to 5% of the diagonal and silently drops farther samples
    maxdist = pymeshlab.PureValue(2.0 * span + 1e-12)
    dirs = {}
    for name, a, b in (("forward", 0, 1), ("backward", 1, 0)):
        # vertex samples (where noise peaks: the maximum) and area-weighted face samples, as PyMeshLab's filter
        r = ms.get_hausdorff_distance(sampledmesh=a, targetmesh=b, samplevert=True, sampleface=True,
                                      samplenum=int(samples), maxdist=maxdist)
        dirs[name] = {"mean": float(r["mean"]), "rms": float(r["RMS"]), "max": float(r["max"]),
                      "samples": int(r["n_samples"])}
    n = sum(d["samples"] for d in dirs.values())
    mean = sum(d["mean"] * d["samples"] for d in dirs.values()) / n
    rms = float(np.sqrt(sum(d["rms"] ** 2 * d["samples"] for d in dirs.values()) / n))
    out = {"mean": float(mean), "rms": rms, "max": max(d["max"] for d in dirs.values())}
    # PyMeshLab's samples carry float32 rounding: a mesh against itself is 0, not 1e-8
    floor = max(1e-12 * span, 4.0 * np.finfo(np.float32).eps * float(np.abs(np.vstack([V, V_ref])).max()))
    out = {k: (0.0 if v <= floor else v) for k, v in out.items()}
    out.update({f"{k}_pct": (100.0 * v / diag if diag > 0 else 0.0) for k, v in list(out.items())})
    out.update(diag=diag, samples=n, **dirs)
    return out
