"""The moved modules' old names: each warns with a DeprecationWarning and re-exports the new module's names."""

from __future__ import annotations

import importlib
import sys

import pytest

from meshlab_rnn._moved import MOVED_MODULES


@pytest.mark.parametrize("old", sorted(MOVED_MODULES))
def test_old_module_name_warns_and_reexports_the_new_one(old):
    sys.modules.pop(f"meshlab_rnn.{old}", None)
    with pytest.warns(DeprecationWarning, match=f"meshlab_rnn.{old} is deprecated"):
        shim = importlib.import_module(f"meshlab_rnn.{old}")
    new = importlib.import_module(f"meshlab_rnn.{MOVED_MODULES[old]}")
    assert shim.__all__ == list(new.__all__) and shim.__all__
    for name in new.__all__:
        assert getattr(shim, name) is getattr(new, name)


def test_load_any_from_routing_warns_and_reads_what_models_load_any_reads():
    # routing reads model files itself (read_denoiser), so that it imports nothing of models/ (issue 32)
    from meshlab_rnn import routing
    from meshlab_rnn.models import load_any, model_path

    with pytest.warns(DeprecationWarning, match="moved to meshlab_rnn.models.load_any"):
        old = routing.load_any
    assert old is routing.read_denoiser
    with model_path("default").open("rb") as a, model_path("default").open("rb") as b:
        assert old(a).model_card() == load_any(b).model_card()
