"""Helpers shared by the example scripts (not part of the meshlab-rnn package)."""

from __future__ import annotations

import pymeshlab

from meshlab_rnn import meshset_filters as mf


def demo_meshset(*, noise_level: float = 0.3, seed: int = 0, shape: str = "torus") -> pymeshlab.MeshSet:
    """A MeshSet with a generated clean mesh (id 0, 'clean') and a noisy copy (id 1, 'noisy', current)."""
    ms = pymeshlab.MeshSet()
    if shape == "torus":
        ms.create_torus(hradius=1.0, vradius=0.4, hsubdiv=64, vsubdiv=32)
    elif shape == "sphere":
        ms.create_sphere(subdiv=4)
    else:
        raise ValueError(f"unknown shape {shape!r}")
    ms.current_mesh().set_label("clean")
    ms.add_mesh(ms.current_mesh(), "noisy")
    mf.apply_coord_gaussian_noise(ms, level=noise_level, seed=seed)
    return ms
