"""Helpers shared by the example scripts (not part of the meshlab-rnn package)."""

from __future__ import annotations

import tempfile
from pathlib import Path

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


def output_path(given: str | None, default_name: str, script: str) -> Path:
    """The output file: the one given, or ``default_name`` in a new temporary folder (nothing lands in the cwd)."""
    if given:
        return Path(given)
    return Path(tempfile.mkdtemp(prefix=f"meshlab-rnn-{script}-")) / default_name


def check_output(path: Path, *, overwrite: bool) -> None:
    """Refuse an existing output before any work is done."""
    if path.exists() and not overwrite:
        raise FileExistsError(f"{path} exists; pass --overwrite to replace it")
    if path.exists() and path.is_dir():
        raise IsADirectoryError(f"output {path} is a folder")


def clean_and_noisy(clean: str | None, noisy: str | None, *, noise_level: float, seed: int) -> pymeshlab.MeshSet:
    """A MeshSet with the clean mesh (id 0) and a noisy one (current): the files given, or generated ones.

    ``noisy`` None adds Gaussian noise of ``noise_level`` to a copy of the clean mesh; ``clean`` None
    gives :func:`demo_meshset`'s torus.
    """
    from meshlab_rnn.io import load_meshset

    if not clean:
        return demo_meshset(noise_level=noise_level, seed=seed)
    ms = load_meshset(clean)  # refuses NaN/Inf vertices, which PyMeshLab would drop silently
    ms.current_mesh().set_label("clean")
    if noisy:
        # keep the loaded MeshSet alive: its mesh is a reference into it, and add_mesh
        # would otherwise copy from a freed MeshSet (an empty mesh)
        noisy_ms = load_meshset(noisy)
        ms.add_mesh(noisy_ms.current_mesh(), "noisy")
    else:
        ms.add_mesh(ms.current_mesh(), "noisy")
        mf.apply_coord_gaussian_noise(ms, level=noise_level, seed=seed)
    return ms

