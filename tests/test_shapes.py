"""Procedural shapes: plain-numpy primitives and the manifold3d CAD generator."""

from __future__ import annotations

import numpy as np
import pytest

from meshlab_rnn.shapes import (
    SHAPE_KINDS,
    box,
    cad_shape,
    cad_shapes,
    icosphere,
    is_closed_oriented,
    plane_grid,
    sharp_edge_fraction,
)
from meshlab_rnn.validation import MeshValidationError

TARGET = 1500


def edge_face_counts(F):
    E = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
    _, counts = np.unique(E, axis=0, return_counts=True)
    return counts


def signed_volume(V, F):
    return np.einsum("ij,ij->i", V[F[:, 0]], np.cross(V[F[:, 1]], V[F[:, 2]])).sum() / 6.0


def directed_edges_unique(F):
    d = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    return np.unique(d, axis=0).shape[0] == d.shape[0]


def max_dihedral_deg(V, F):
    N = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    N /= np.linalg.norm(N, axis=1, keepdims=True)
    E = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
    face = np.tile(np.arange(F.shape[0]), 3)
    order = np.lexsort((E[:, 1], E[:, 0]))
    E, face = E[order], face[order]
    same = (E[1:] == E[:-1]).all(axis=1)
    cos = np.einsum("ij,ij->i", N[face[:-1][same]], N[face[1:][same]])
    return np.degrees(np.arccos(np.clip(cos, -1, 1))).max()


def assert_closed_outward(V, F):
    assert V.dtype == np.float64 and V.ndim == 2 and V.shape[1] == 3
    assert F.dtype == np.int64 and F.ndim == 2 and F.shape[1] == 3
    assert np.isfinite(V).all()
    assert np.unique(F).size == V.shape[0], "unreferenced vertices"
    assert (edge_face_counts(F) == 2).all(), "an edge is not shared by exactly two faces"
    assert directed_edges_unique(F), "inconsistent orientation"
    assert signed_volume(V, F) > 0, "normals point inward"
    assert is_closed_oriented(V, F)


# --- plain-numpy primitives --------------------------------------------------


@pytest.mark.parametrize("s", [0, 1, 3])
def test_icosphere(s):
    V, F = icosphere(s)
    assert V.shape == (10 * 4**s + 2, 3) and F.shape == (20 * 4**s, 3)
    np.testing.assert_allclose(np.linalg.norm(V, axis=1), 1.0)
    assert_closed_outward(V, F)
    if s == 3:
        assert abs(signed_volume(V, F) - 4 / 3 * np.pi) < 0.05
        assert sharp_edge_fraction(V, F, angle=60) == 0.0


def test_box():
    size = (1.0, 2.0, 0.5)
    V, F = box(size, target_faces=2000)
    assert_closed_outward(V, F)
    assert abs(F.shape[0] - 2000) < 400
    np.testing.assert_allclose(signed_volume(V, F), np.prod(size))
    np.testing.assert_allclose(V.max(0) - V.min(0), size)
    np.testing.assert_allclose((V.max(0) + V.min(0)) / 2, 0.0, atol=1e-12)
    assert max_dihedral_deg(V, F) == pytest.approx(90.0)
    assert sharp_edge_fraction(V, F) > 0


def test_box_rejects_bad_size():
    with pytest.raises(MeshValidationError):
        box((1.0, -1.0, 1.0))
    with pytest.raises(MeshValidationError):
        box((1.0, 1.0))
    with pytest.raises(MeshValidationError):
        box(target_faces=4)


def test_plane_grid():
    V, F = plane_grid(7)
    assert V.shape == (64, 3) and F.shape == (98, 3)
    N = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    assert (N[:, 2] > 0).all()
    np.testing.assert_allclose(np.abs(N[:, 2]).sum() / 2, 1.0)
    assert not is_closed_oriented(V, F)  # open


def test_is_closed_oriented_detects_flips_and_holes():
    V, F = icosphere(1)
    assert is_closed_oriented(V, F)
    assert not is_closed_oriented(V, F[:, ::-1])  # inward
    G = F.copy()
    G[0] = G[0, ::-1]
    assert not is_closed_oriented(V, G)  # one flipped face
    assert not is_closed_oriented(V, F[1:])  # a hole


# --- CAD generator -----------------------------------------------------------


@pytest.fixture(scope="module")
def shapes_by_kind():
    pytest.importorskip("manifold3d")
    return {kind: cad_shape(seed=3, target_faces=TARGET, kind=kind) for kind in SHAPE_KINDS}


@pytest.mark.parametrize("kind", SHAPE_KINDS)
def test_every_kind_is_a_closed_outward_manifold(shapes_by_kind, kind):
    V, F = shapes_by_kind[kind]
    assert_closed_outward(V, F)


@pytest.mark.parametrize("kind", SHAPE_KINDS)
def test_every_kind_has_target_size_and_normalisation(shapes_by_kind, kind):
    V, F = shapes_by_kind[kind]
    assert 0.75 * TARGET <= F.shape[0] <= 1.25 * TARGET
    lo, hi = V.min(0), V.max(0)
    assert np.linalg.norm(hi - lo) == pytest.approx(1.0)
    np.testing.assert_allclose((lo + hi) / 2, 0.0, atol=1e-12)


@pytest.mark.parametrize("kind", SHAPE_KINDS)
def test_every_kind_has_sharp_edges(shapes_by_kind, kind):
    V, F = shapes_by_kind[kind]
    assert max_dihedral_deg(V, F) > 60.0
    assert sharp_edge_fraction(V, F, angle=60.0) > 0.002


def test_triangles_are_near_uniform(shapes_by_kind):
    V, F = shapes_by_kind["holed_block"]
    E = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    L = np.linalg.norm(V[E[:, 0]] - V[E[:, 1]], axis=1)
    assert np.percentile(L, 95) / np.percentile(L, 5) < 4.0


def test_seed_determines_the_shape():
    pytest.importorskip("manifold3d")
    a = cad_shape(seed=11, target_faces=600, kind="boolean")
    b = cad_shape(seed=11, target_faces=600, kind="boolean")
    c = cad_shape(seed=12, target_faces=600, kind="boolean")
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    assert a[0].shape != c[0].shape or not np.allclose(a[0], c[0])


def test_random_kind_and_target_faces():
    pytest.importorskip("manifold3d")
    small = cad_shape(seed=4, target_faces=600)
    large = cad_shape(seed=4, target_faces=2400)
    assert 2.5 < large[1].shape[0] / small[1].shape[0] < 6.0


def test_cad_shapes_is_deterministic_and_covers_kinds():
    pytest.importorskip("manifold3d")
    a = cad_shapes(3, seed=2, target_faces=500)
    b = cad_shapes(3, seed=2, target_faces=500)
    assert len(a) == 3
    for (Va, Fa), (Vb, Fb) in zip(a, b):
        np.testing.assert_array_equal(Va, Vb)
        np.testing.assert_array_equal(Fa, Fb)
    assert len({V.shape[0] for V, _ in a}) > 1
    assert cad_shapes(0, seed=2) == []


def test_cad_shape_rejects_bad_arguments():
    with pytest.raises(MeshValidationError, match="kind"):
        cad_shape(seed=0, kind="fandisk")
    with pytest.raises(MeshValidationError, match="seed"):
        cad_shape(seed=-1)
    with pytest.raises(MeshValidationError, match="seed"):
        cad_shape(seed=1.5)
    with pytest.raises(MeshValidationError, match="target_faces"):
        cad_shape(seed=0, target_faces=10)
    with pytest.raises(TypeError):
        cad_shape(0)  # keyword-only
