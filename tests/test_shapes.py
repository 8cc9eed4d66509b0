"""Procedural shapes: plain-numpy primitives, the manifold3d CAD generator and the organic generator."""

from __future__ import annotations

import numpy as np
import pytest

from meshlab_rnn.synth.shapes import (
    ORGANIC_RESOLUTIONS,
    SHAPE_KINDS,
    _star_certificate,
    box,
    cad_shape,
    cad_shapes,
    icosphere,
    is_closed_oriented,
    organic_shape,
    organic_shapes,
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


# --- organic generator -------------------------------------------------------

ORGANIC_TARGET = 3000
ORGANIC_SEEDS = range(6)


@pytest.fixture(scope="module")
def organic():
    return {seed: organic_shape(seed, target_faces=ORGANIC_TARGET) for seed in ORGANIC_SEEDS}


def pymeshlab_report(V, F):
    """PyMeshLab's topological measures and its count of self-intersecting faces."""
    pytest.importorskip("pymeshlab")
    from meshlab_rnn.io import meshset_from_arrays

    ms = meshset_from_arrays((V, F))
    topo = ms.get_topological_measures()
    ms.compute_selection_by_self_intersections_per_face()
    return topo, ms.current_mesh().selected_face_number()


def triangle_angles_deg(V, F):
    T = V[F]
    ang = []
    for i in range(3):
        a, b = T[:, (i + 1) % 3] - T[:, i], T[:, (i + 2) % 3] - T[:, i]
        cos = np.einsum("ij,ij->i", a, b) / (np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1))
        ang.append(np.degrees(np.arccos(np.clip(cos, -1, 1))))
    return np.stack(ang, axis=1)


def normal_detail_deg(V, F, rings):
    """Mean angle between each vertex normal and its average over ``rings`` rounds of neighbour averaging.

    Zero on a sphere (whatever the scale, the neighbourhood is symmetric
    around the normal); on a surface with bumps of about ``rings`` edges it
    measures how much they bend the normals.
    """
    import scipy.sparse as sp

    tri = V[F]
    fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])  # area-weighted
    N = np.zeros_like(V)
    for k in range(3):
        np.add.at(N, F[:, k], fn)
    N /= np.linalg.norm(N, axis=1, keepdims=True)
    E = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    A = sp.coo_matrix((np.ones(len(E)), (E[:, 0], E[:, 1])), shape=(len(V), len(V))).tocsr()
    A = ((A + A.T) > 0).astype(float) + sp.identity(len(V))
    A = sp.diags(1.0 / np.asarray(A.sum(axis=1)).ravel()) @ A
    M = N
    for _ in range(rings):
        M = A @ M
    M /= np.linalg.norm(M, axis=1, keepdims=True)
    return float(np.degrees(np.arccos(np.clip((M * N).sum(axis=1), -1, 1))).mean())


def sphere_like(target_faces):
    """A plain sphere with an irregular triangulation of about ``target_faces`` faces, for comparison."""
    pymeshlab = pytest.importorskip("pymeshlab")
    from meshlab_rnn.io import meshset_from_arrays

    ms = meshset_from_arrays(icosphere(5))
    # every option given: PyMeshLab's defaults depend on the meshes it saw before
    ms.meshing_isotropic_explicit_remeshing(
        iterations=4, targetlen=pymeshlab.PureValue(np.sqrt(4 * 4 * np.pi / (np.sqrt(3) * target_faces))),
        featuredeg=180.0, checksurfdist=False, reprojectflag=True,
    )
    m = ms.current_mesh()
    return np.array(m.vertex_matrix(), dtype=np.float64), np.array(m.face_matrix(), dtype=np.int64)


@pytest.mark.parametrize("seed", ORGANIC_SEEDS)
def test_organic_is_a_closed_manifold_without_self_intersections(organic, seed):
    V, F = organic[seed]
    assert_closed_outward(V, F)
    topo, crossing = pymeshlab_report(V, F)
    assert topo["is_mesh_two_manifold"] and topo["boundary_edges"] == 0
    assert topo["connected_components_number"] == 1 and topo["genus"] == 0
    assert crossing == 0


@pytest.mark.parametrize("seed", ORGANIC_SEEDS)
def test_organic_has_target_size_normalisation_and_good_triangles(organic, seed):
    V, F = organic[seed]
    assert 0.9 * ORGANIC_TARGET <= F.shape[0] <= 1.1 * ORGANIC_TARGET
    lo, hi = V.min(0), V.max(0)
    assert np.linalg.norm(hi - lo) == pytest.approx(1.0)
    np.testing.assert_allclose((lo + hi) / 2, 0.0, atol=1e-12)
    tri = V[F]
    area = np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1) / 2
    assert area.min() > 0.05 * area.mean()  # no degenerate or sliver faces
    assert triangle_angles_deg(V, F).min() > 10.0
    E = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    L = np.linalg.norm(V[E[:, 0]] - V[E[:, 1]], axis=1)
    assert np.percentile(L, 95) / np.percentile(L, 5) < 3.0  # even, after the lobes stretched the base


def test_organic_triangulation_is_irregular_like_a_scan(organic):
    _, F = organic[0]
    valence = np.bincount(F.ravel())
    assert (valence != 6).mean() > 0.25  # an icosphere grid has valence 6 everywhere but 12 vertices
    assert valence.min() >= 3


def test_organic_seed_determines_the_shape():
    a = organic_shape(7, target_faces=800)
    b = organic_shape(seed=7, target_faces=800)
    c = organic_shape(8, target_faces=800)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    assert a[0].shape != c[0].shape or not np.allclose(a[0], c[0])


def test_organic_face_count_follows_the_target():
    for target in (400, 8000):
        _, F = organic_shape(3, target_faces=target)
        assert 0.9 * target <= F.shape[0] <= 1.1 * target


def dihedral_deg(V, F):
    from meshlab_rnn.geometry import MeshContext, face_normals

    pairs = MeshContext.from_mesh(V, F).edge_adjacent_pairs
    N = face_normals(V, F)
    return np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", N[pairs[:, 0]], N[pairs[:, 1]]), -1, 1)))


def test_organic_has_multiscale_detail_but_no_sharp_edges(organic):
    Vs, Fs = sphere_like(ORGANIC_TARGET)
    sphere_fine, sphere_medium = normal_detail_deg(Vs, Fs, 1), normal_detail_deg(Vs, Fs, 8)
    sphere_p95 = np.percentile(dihedral_deg(Vs, Fs), 95)
    assert sphere_fine < 0.5 and sphere_medium < 1.0
    for V, F in organic.values():
        fine, medium = normal_detail_deg(V, F, 1), normal_detail_deg(V, F, 8)
        # bends at the triangle scale, more at the scale of bumps, far more than a sphere's
        assert fine > 3 * sphere_fine and fine > 1.0
        assert medium > 2 * fine and medium > 4 * sphere_medium
        assert np.percentile(dihedral_deg(V, F), 95) > 2 * sphere_p95
        # moderate creases at most: CAD shapes have over 0.2 % (boxes 5 %) of edges above 60 degrees
        assert sharp_edge_fraction(V, F, angle=60.0) < 0.0005
        assert sharp_edge_fraction(V, F, angle=45.0) < 0.005


def test_organic_fine_detail_follows_the_resolution():
    # the finest octave is a few edge lengths long at every resolution
    for target in (1000, 8000):
        V, F = organic_shape(2, target_faces=target)
        assert normal_detail_deg(V, F, 1) > 1.0


def test_organic_shapes_cycles_resolutions_deterministically():
    a = organic_shapes(3, seed=4, target_faces=(500, 2000))
    b = organic_shapes(3, seed=4, target_faces=[500, 2000])
    assert [round(F.shape[0], -2) for _, F in a] == [500, 2000, 500]
    for (Va, Fa), (Vb, Fb) in zip(a, b):
        np.testing.assert_array_equal(Va, Vb)
        np.testing.assert_array_equal(Fa, Fb)
    assert not np.array_equal(a[0][0], a[2][0])  # own seed per shape
    one = organic_shapes(2, seed=4, target_faces=500)
    assert all(0.9 * 500 <= F.shape[0] <= 1.1 * 500 for _, F in one)
    assert organic_shapes(0, seed=4) == []
    assert max(ORGANIC_RESOLUTIONS) >= 150_000


def test_organic_rejects_bad_arguments():
    with pytest.raises(MeshValidationError, match="seed"):
        organic_shape(-1)
    with pytest.raises(MeshValidationError, match="seed"):
        organic_shape(1.5)
    with pytest.raises(MeshValidationError, match="target_faces"):
        organic_shape(0, target_faces=10)
    with pytest.raises(TypeError):
        organic_shape(0, 1000)  # target_faces is keyword-only
    with pytest.raises(MeshValidationError, match="n"):
        organic_shapes(-1)
    with pytest.raises(MeshValidationError, match="target_faces"):
        organic_shapes(2, target_faces=[])
    with pytest.raises(MeshValidationError, match="target_faces"):
        organic_shapes(2, target_faces=[1000, 5])


def test_star_certificate_accepts_spheres_and_rejects_folds():
    V, F = icosphere(3)
    assert _star_certificate(V, F) is None
    assert _star_certificate(V * (1 + 0.1 * V[:, :1]), F) is None
    bad = V.copy()
    bad[0] *= 0.3  # a vertex pulled deep inside: its faces turn away from the centre
    assert _star_certificate(bad, F) is not None
    assert _star_certificate(V, F[:, ::-1]) is not None  # inward
    assert _star_certificate(V, np.vstack([F, F[:1]])) is not None  # covers part of the sphere twice


def test_cad_shape_does_not_depend_on_earlier_remeshing():
    """PyMeshLab keeps a process's last remeshing options as defaults; cad_shape passes all of its own."""
    pytest.importorskip("manifold3d")
    from meshlab_rnn.synth import shapes

    first = shapes.cad_shape(seed=5, target_faces=1500)
    shapes.organic_shape(3, target_faces=2000)  # remeshes without surface check or reprojection
    again = shapes.cad_shape(seed=5, target_faces=1500)
    np.testing.assert_array_equal(first[0], again[0])
    np.testing.assert_array_equal(first[1], again[1])
