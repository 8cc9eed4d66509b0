"""The process-wide cache of loaded models that the filters, the batch and the CLI share (the edge's).

A model named by path is loaded once per modification time of its file; the shipped ones once.
"""

from __future__ import annotations

import os
import threading
from pathlib import Path

__all__ = ["resolve_model"]


_model_cache: dict = {}
_model_lock = threading.Lock()


def _loader():
    """``meshlab_rnn.models.load_model``; without the models package, a loader for model files only."""
    try:
        from .models import load_model

        return load_model
    except ImportError:
        from .cascade import CascadeDenoiser

        def load_model(model):
            if model is None or not (Path(model).suffix or os.sep in str(model)):
                raise ValueError(f"no shipped model {model or 'default'!r} in this installation; pass a model file")
            return CascadeDenoiser.load(model)

        return load_model


def resolve_model(model=None):
    """Return a loaded model for ``model``: None (the shipped default), a name, a path or a model.

    Loaded models are cached per process (a path by its modification time).

    Raises
    ------
    ValueError
        If the name is unknown or the file is not a model (``meshlab_rnn.cascade.ModelError``).
    OSError
        If the file cannot be read.
    """
    if model is not None and not isinstance(model, (str, os.PathLike)):
        if not hasattr(model, "denoise") or not hasattr(model, "predict_normals"):
            raise TypeError(f"model must be None, a name, a path or a loaded model, got {type(model).__name__}")
        return model
    load_model = _loader()
    if model is None:
        key = (None,)
    else:
        p = Path(model)
        key = (str(p.resolve()), p.stat().st_mtime_ns) if p.is_file() else (str(model),)
    with _model_lock:
        if key not in _model_cache:
            _model_cache[key] = load_model(None if model is None else str(model))
        return _model_cache[key]
