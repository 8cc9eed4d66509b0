"""Shipped models, read as package data with :mod:`importlib.resources`.

``default``: the per-face mixture of an organic and a CAD specialist, trained on white and
spatially correlated noise, virtual depth scans through a sensor calibrated on a real Kinect
scan, and that scan's training region (never on benchmark objects); the model for every kind of
input, depth-camera scans included. ``scan``: the earlier scan-noise model, deprecated (it loses
to ``default`` on every validation group, docs/ablation.md): loading it logs a warning. See
``docs/models.md`` for how each was produced.
"""

from __future__ import annotations

import importlib.resources as resources
import logging
from pathlib import Path

log = logging.getLogger(__name__)

__all__ = ["available_models", "load_model", "model_path", "load_any"]

DEFAULT = "default"

#: Shipped models kept for one release so that existing scripts keep working, with the warning
#: their loading logs.
DEPRECATED = {
    "scan": "model 'scan' is deprecated and goes in the next release: 'default' beats it on depth-camera "
            "scans too (docs/ablation.md); use the default model (no --model)",
}


def available_models() -> list[str]:
    """Names of the models shipped in the package."""
    root = resources.files(__name__)
    return sorted(p.name[:-4] for p in root.iterdir() if p.name.endswith(".npz"))


def model_path(name: str):
    """The package resource of a shipped model (a Traversable)."""
    return resources.files(__name__).joinpath(f"{name}.npz")


def load_model(name_or_path=None):
    """Load a shipped model by name, or a model file by path.

    Parameters
    ----------
    name_or_path : str, os.PathLike, CascadeDenoiser or None
        None for the default model; a shipped model's name (see
        :func:`available_models`); or the path of a ``.npz`` model file. An
        already loaded model is returned as is.

    Returns
    -------
    CascadeDenoiser or RoutedDenoiser
        Whichever the file holds; both have ``denoise`` and ``predict_normals``.

    Raises
    ------
    ModelError
        If the name is unknown or the file is missing, corrupt or incompatible.
    """
    from ..cascade import CascadeDenoiser
    from ..routing import RoutedDenoiser
    from .files import ModelError

    if isinstance(name_or_path, (CascadeDenoiser, RoutedDenoiser)):
        return name_or_path
    if name_or_path is None:
        name_or_path = DEFAULT
    if isinstance(name_or_path, str) and name_or_path in available_models():
        if name_or_path in DEPRECATED:
            log.warning(DEPRECATED[name_or_path])
        with model_path(name_or_path).open("rb") as fh:
            return load_any(fh)
    path = Path(name_or_path)
    if path.suffix != ".npz" and not path.exists() and isinstance(name_or_path, str) and "/" not in name_or_path:
        raise ModelError(f"unknown model {name_or_path!r}; shipped models: {', '.join(available_models()) or 'none'}")
    return load_any(path)


def load_any(path):
    """Load a cascade or a routed model file, whichever it holds.

    Raises
    ------
    ModelError
        If the file is missing, corrupt, truncated or incompatible.
    """
    from ..routing import read_denoiser

    return read_denoiser(path)
