"""The default model's denoise validates the caller's V and F once, at its entry, and hands a trusted context down."""

from __future__ import annotations

import importlib
import pkgutil

import numpy as np

import meshlab_rnn
from meshlab_rnn import validation
from meshlab_rnn.models import load_model
from meshlab_rnn.noise import gaussian_noise
from meshlab_rnn.synth.primitives import icosphere


def test_default_denoise_validates_V_and_F_once(monkeypatch):
    V, F = icosphere(3)
    Vn = np.array(gaussian_noise(V, F, level=0.2, seed=1))
    model = load_model()
    expected = model.denoise(Vn, F)
    seen = {"check_vertices": [], "check_faces": []}
    # every module that took the validators by name, and validation itself (check_mesh calls them)
    modules = [validation] + [importlib.import_module(f"meshlab_rnn.{m.name}")
                              for m in pkgutil.iter_modules(meshlab_rnn.__path__[:1]) if not m.name.startswith("_")]
    for name in seen:
        original = getattr(validation, name)

        def counting(A, *args, _original=original, _name=name, **kwargs):
            seen[_name].append(A)
            return _original(A, *args, **kwargs)

        for module in modules:
            if getattr(module, name, None) is original:
                monkeypatch.setattr(module, name, counting)
    out = model.denoise(Vn, F)
    assert np.array_equal(out, expected)  # the same result, counted
    assert sum(A is Vn for A in seen["check_vertices"]) == 1
    assert sum(A is F for A in seen["check_faces"]) == 1
    # nothing validates the input again under another name: every other check is of an array the pipeline made
    assert not any(A is Vn for A in seen["check_faces"]) and not any(A is F for A in seen["check_vertices"])
