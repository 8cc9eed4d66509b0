"""A tiny trained cascade shared by the tests (trains in a few seconds).

Import the fixtures into a test module with
``from model_fixtures import tiny_cascade, tiny_model_path  # noqa: F401``
(``tiny_model_path`` needs ``tiny_cascade`` in the module namespace too).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from conftest import box, icosphere

TINY_PARAMS = dict(
    n_stages=2,
    n_clusters=2,
    max_epochs=8,
    patience=2,
    batch_size=512,
    descriptor=dict(sigma_r=(0.3, math.inf), checkpoints=(1, 2, 4)),
    max_faces_per_mesh=3000,
    random_state=0,
)


def tiny_training_pairs():
    """Noisy/clean pairs of a cube and a sphere at two noise levels."""
    from meshlab_rnn.noise import gaussian_noise

    pairs = []
    for V, F in (box(8), icosphere(3)):
        for level, seed in ((0.2, 1), (0.4, 2)):
            pairs.append((gaussian_noise(V, F, level=level, seed=seed), V, F))
    return pairs


def train_tiny_model():
    pytest.importorskip("torch")
    from meshlab_rnn.cascade import CascadeDenoiser

    return CascadeDenoiser(**TINY_PARAMS).fit(tiny_training_pairs())


@pytest.fixture(scope="session")
def tiny_cascade():
    """A fitted 2-stage, 2-cluster CascadeDenoiser, trained once per test session."""
    return train_tiny_model()


@pytest.fixture(scope="session")
def second_specialist():
    """A second tiny specialist: ``tiny_cascade``'s descriptor and stages, another seed and the solve (fidelity 0.05)."""
    pytest.importorskip("torch")
    from meshlab_rnn.cascade import CascadeDenoiser

    return CascadeDenoiser(**{**TINY_PARAMS, "random_state": 3, "vertex_update": "solve",
                              "fidelity": 0.05}).fit(tiny_training_pairs())


@pytest.fixture(scope="session")
def tiny_router():
    """A router fitted on two boxes (CAD) and two icospheres (organic)."""
    from meshlab_rnn.routing import MeshRouter, route_features

    X = [route_features(*box(8)), route_features(*box(10))] + [route_features(*icosphere(s)) for s in (2, 3)]
    return MeshRouter().fit(X, ["cad", "cad", "organic", "organic"])


@pytest.fixture(scope="session")
def tiny_model_path(tiny_cascade, tmp_path_factory):
    """The tiny model saved as an .npz file."""
    return tiny_cascade.save(tmp_path_factory.mktemp("model") / "tiny.npz")


def unseen_shape(seed: int = 5, level: float = 0.3):
    """A box of other proportions, with noise, that the tiny model never saw: (V_noisy, V_clean, F)."""
    from meshlab_rnn.noise import gaussian_noise

    V, F = box(10)
    V = V * np.array([1.0, 0.6, 0.4])
    return gaussian_noise(V, F, level=level, seed=seed), V, F
