"""Descriptors (Eq 6-7) and their local frames."""

from __future__ import annotations

import math

import numpy as np
import pytest

from conftest import box, icosphere, rotation

from meshlab_rnn.clustering import FaceClusterer
from meshlab_rnn.descriptors import DescriptorConfig, compute_descriptors, to_local, to_world
from meshlab_rnn.noise import gaussian_noise
from meshlab_rnn.validation import MeshValidationError


@pytest.fixture(scope="module")
def noisy_box():
    V, F = box(8)
    return gaussian_noise(V, F, level=0.3, seed=3), F


def test_shape_and_frames(noisy_box):
    V, F = noisy_box
    cfg = DescriptorConfig()
    d = compute_descriptors(V, F, kind="guided", config=cfg)
    assert d.features.shape == (F.shape[0], cfg.n_features) and d.features.dtype == np.float32
    assert np.isfinite(d.features).all()
    R = d.frames
    np.testing.assert_allclose(R @ R.transpose(0, 2, 1), np.broadcast_to(np.eye(3), R.shape), atol=1e-9)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-9)
    v = np.random.default_rng(0).standard_normal((F.shape[0], 3))
    np.testing.assert_allclose(to_world(R, to_local(R, v)), v, atol=1e-12)


@pytest.mark.parametrize("kind", ["guided", "bilateral"])
def test_rotation_invariant_features(noisy_box, kind):
    V, F = noisy_box
    R = rotation((1.0, -0.4, 0.2), 2.0)
    a = compute_descriptors(V, F, kind=kind)
    b = compute_descriptors(V @ R.T, F, kind=kind)
    np.testing.assert_allclose(a.features, b.features, atol=2e-4)
    np.testing.assert_allclose(b.frames, a.frames @ R.T, atol=2e-4)


def test_global_frame_rotates_with_mesh(noisy_box):
    V, F = noisy_box
    cfg = DescriptorConfig(local_frame=False)
    R = rotation()
    a = compute_descriptors(V, F, config=cfg).features.reshape(F.shape[0], -1, 3)
    b = compute_descriptors(V @ R.T, F, config=cfg).features.reshape(F.shape[0], -1, 3)
    np.testing.assert_allclose(b, a @ R.T, atol=2e-4)


def test_clean_sphere_descriptor_is_the_normal():
    V, F = icosphere(3)
    d = compute_descriptors(V, F, kind="bilateral", config=DescriptorConfig(checkpoints=(1,)))
    world = to_world(np.repeat(d.frames, d.features.shape[1] // 3, axis=0), d.features.reshape(-1, 3).astype(float))
    C = V[F].mean(axis=1)
    C /= np.linalg.norm(C, axis=1, keepdims=True)
    ref = np.repeat(C, d.features.shape[1] // 3, axis=0)
    assert np.degrees(np.arccos(np.clip((world * ref).sum(1), -1, 1))).max() < 3.0


def test_config_round_trip_and_validation():
    cfg = DescriptorConfig(sigma_r=(0.3, math.inf), checkpoints=(1, 3))
    assert DescriptorConfig.from_dict(cfg.to_dict()) == cfg
    assert cfg.n_normals == 5 and cfg.n_features == 15
    for bad in (dict(sigma_r=()), dict(sigma_r=(-1.0, math.inf)), dict(checkpoints=(3, 1)), dict(checkpoints=(0,)),
                dict(sigma_s=0.0), dict(sigma_r=(0.3,))):
        with pytest.raises(MeshValidationError):
            DescriptorConfig(**bad)
    V, F = box(3)
    with pytest.raises(MeshValidationError):
        compute_descriptors(V, F, kind="median")
    with pytest.raises(MeshValidationError):
        compute_descriptors(V, F, normals=np.zeros((2, 3)))


def test_clusterer_nearest_centre():
    rng = np.random.default_rng(0)
    X = np.concatenate([rng.normal(0, 0.1, (200, 3)), rng.normal(5, 0.1, (200, 3))])
    c = FaceClusterer(n_clusters=2, random_state=0)
    assert c.fit(X) is c
    lab = c.predict(X)
    assert len(set(lab[:200])) == 1 and len(set(lab[200:])) == 1 and lab[0] != lab[-1]
    c2 = FaceClusterer.from_centers(c.cluster_centers_)
    np.testing.assert_array_equal(c2.predict(X), lab)
    from meshlab_rnn import NotFittedError

    with pytest.raises(NotFittedError):
        FaceClusterer().predict(X)
    with pytest.raises(MeshValidationError):
        FaceClusterer(n_clusters=5).fit(X[:3])
    with pytest.raises(MeshValidationError):
        c.predict(X[:, :2])


def test_taubin_members_match_pymeshlab_taubin():
    """The Taubin members are the face normals of PyMeshLab's own Taubin smoothing (its defaults)."""
    from meshlab_rnn.descriptors import _taubin_normals
    from meshlab_rnn.evaluation import SMOOTHER_DEFAULTS, _smoother
    from meshlab_rnn.geometry import MeshContext, face_normals

    V, F = icosphere(3)
    Vn = gaussian_noise(V, F, level=0.2, seed=4)
    name, params = SMOOTHER_DEFAULTS["taubin"]
    ref = face_normals(_smoother(name, params)(Vn, F)[0], F)
    ours = _taubin_normals(Vn, MeshContext(F, len(Vn)), (params["stepsmoothnum"],))[0]
    np.testing.assert_allclose(ours, ref, atol=1e-6)


def test_taubin_members_and_frame_axes():
    V, F = icosphere(3)
    Vn = gaussian_noise(V, F, level=0.2, seed=4)
    base = DescriptorConfig()
    cfg = DescriptorConfig(taubin=(2, 5), frame_axis="taubin")
    assert cfg.n_normals == base.n_normals + 2
    assert DescriptorConfig.from_dict(cfg.to_dict()) == cfg
    d = compute_descriptors(Vn, F, kind="bilateral", config=cfg)
    assert d.features.shape == (F.shape[0], cfg.n_features) and np.isfinite(d.features).all()
    # in the Taubin frame, the last member (the frame's z axis) is e_z
    last = d.features.reshape(F.shape[0], -1, 3)[:, -1]
    np.testing.assert_allclose(last, np.tile([0, 0, 1], (F.shape[0], 1)), atol=1e-5)
    mild = compute_descriptors(Vn, F, kind="bilateral", config=DescriptorConfig(frame_axis="mild"))
    assert np.isfinite(mild.features).all()
    with pytest.raises(MeshValidationError, match="taubin"):
        DescriptorConfig(frame_axis="taubin")
    with pytest.raises(MeshValidationError, match="taubin"):
        DescriptorConfig(taubin=(5, 2))


def test_local_frames_read_their_spatial_sigma_from_the_configuration():
    # Issue 19: the local frames' neighbourhood weights used a hard-coded sigma_s=1.0.
    from meshlab_rnn.descriptors import _local_frames
    from meshlab_rnn.geometry import MeshContext
    from meshlab_rnn.normal_filters import FilterBank

    V, F = box(5)
    Vn = gaussian_noise(V, F, level=0.3, seed=2)
    ctx = MeshContext(F, len(Vn))
    default = compute_descriptors(Vn, F, context=ctx)
    wide = compute_descriptors(Vn, F, context=ctx, config=DescriptorConfig(frame_sigma_s=3.0))
    assert DescriptorConfig().frame_sigma_s == 1.0
    assert not np.allclose(wide.frames, default.frames)
    # the z axes (the feature member) are the same; only the x axes' neighbourhood weights changed
    np.testing.assert_array_equal(wide.frames[:, 2], default.frames[:, 2])
    bank = FilterBank.for_mesh(Vn, ctx)
    z = default.frames[:, 2]
    smooth = bank.gaussian(1)
    ref = _local_frames(bank, z, smooth, bank.unit_normals, sigma_s=3.0)
    np.testing.assert_array_equal(wide.frames, ref)
    # the setting round-trips through a model card; a card written before it existed reads 1.0
    cfg = DescriptorConfig(frame_sigma_s=3.0)
    assert DescriptorConfig.from_dict(cfg.to_dict()) == cfg
    old = {k: v for k, v in DescriptorConfig().to_dict().items() if k != "frame_sigma_s"}
    assert DescriptorConfig.from_dict(old).frame_sigma_s == 1.0
    with pytest.raises(MeshValidationError, match="frame_sigma_s"):
        DescriptorConfig(frame_sigma_s=0)


def test_shipped_models_keep_the_frame_sigma_they_were_trained_with():
    from meshlab_rnn.models import load_model

    for name in ("default", "scan"):
        for expert in load_model(name).experts.values():
            assert expert.descriptor_config_.frame_sigma_s == 1.0


def test_local_frames_by_sub_blocks_and_threads_give_the_same_bits(monkeypatch):
    # The frames are computed row by row: any split into thread blocks and sub-blocks gives the same values.
    from meshlab_rnn import descriptors
    from meshlab_rnn.geometry import MeshContext
    from meshlab_rnn.normal_filters import FilterBank

    V, F = box(6)
    Vn = gaussian_noise(V, F, level=0.3, seed=5)
    ctx = MeshContext(F, len(Vn))
    bank = FilterBank.for_mesh(Vn, ctx)
    z, smooth = bank.gaussian(2), bank.gaussian(1)
    monkeypatch.setenv("MESHLAB_RNN_THREADS", "1")
    ref = descriptors._local_frames(bank, z, smooth, bank.unit_normals)
    monkeypatch.setattr(descriptors, "_FRAME_THREAD_MIN_NNZ", 0)
    monkeypatch.setenv("MESHLAB_RNN_THREADS", "3")
    for rows in (1, 7, 100):
        monkeypatch.setattr(descriptors, "_FRAME_ROWS", rows)
        np.testing.assert_array_equal(descriptors._local_frames(bank, z, smooth, bank.unit_normals), ref)
    # orthonormal, right-handed frames whose z axis is the given one
    np.testing.assert_allclose(ref @ ref.transpose(0, 2, 1), np.broadcast_to(np.eye(3), ref.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(ref), 1.0, atol=1e-12)
    np.testing.assert_array_equal(ref[:, 2], z)
