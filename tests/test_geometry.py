"""Known answers for the geometric core and the cached topology of MeshContext."""

import numpy as np
import pytest

from meshlab_rnn import MeshValidationError
from meshlab_rnn.geometry import (
    MeshContext,
    face_areas,
    face_centroids,
    face_normals,
    mean_centroid_distance,
    mean_edge_length,
    normalize_rows,
    vertex_normals,
)

from conftest import box, grid, icosphere, tetrahedron


def test_icosphere_face_normals_are_normalised_centroids(sphere):
    V, F = sphere
    N = face_normals(V, F)
    C = face_centroids(V, F)
    np.testing.assert_allclose(np.linalg.norm(N, axis=1), 1.0, atol=1e-12)
    cos = np.einsum("ij,ij->i", N, C / np.linalg.norm(C, axis=1, keepdims=True))
    assert cos.min() > 0.999


def test_icosphere_vertex_normals_are_positions(sphere):
    V, F = sphere
    Nv = vertex_normals(V, F)
    np.testing.assert_allclose(np.einsum("ij,ij->i", Nv, V), 1.0, atol=1e-3)


def test_icosahedron_face_normals_exact():
    V, F = icosphere(0)
    C = face_centroids(V, F)
    np.testing.assert_allclose(face_normals(V, F), C / np.linalg.norm(C, axis=1, keepdims=True), atol=1e-12)


def test_sphere_area_converges_to_4pi():
    V, F = icosphere(4)
    assert face_areas(V, F).sum() == pytest.approx(4 * np.pi, rel=2e-3)
    V, F = icosphere(4, radius=3.0)
    assert face_areas(V, F).sum() == pytest.approx(36 * np.pi, rel=2e-3)


def test_grid_known_answers():
    n, size = 5, 2.0
    V, F = grid(n, size)
    h = size / n
    assert face_areas(V, F).sum() == pytest.approx(size**2)
    np.testing.assert_allclose(face_areas(V, F), h * h / 2)
    np.testing.assert_allclose(face_normals(V, F), np.tile([0.0, 0.0, 1.0], (F.shape[0], 1)), atol=1e-15)
    np.testing.assert_allclose(vertex_normals(V, F), np.tile([0.0, 0.0, 1.0], (V.shape[0], 1)), atol=1e-15)
    # unique edges: 2 n (n+1) axis-aligned of length h, n^2 diagonals of length h sqrt 2
    n_axis, n_diag = 2 * n * (n + 1), n * n
    expected = (n_axis * h + n_diag * h * np.sqrt(2)) / (n_axis + n_diag)
    assert mean_edge_length(V, F) == pytest.approx(expected, rel=1e-12)


def test_mean_centroid_distance_grid():
    # in a grid every triangle pair sharing an edge has centroids h*sqrt(2)/3 apart... except the
    # diagonal pairs: compute by brute force
    V, F = grid(4)
    C = face_centroids(V, F)
    d = []
    for i in range(len(F)):
        for j in range(i + 1, len(F)):
            if len(set(F[i]) & set(F[j])) == 2:
                d.append(np.linalg.norm(C[i] - C[j]))
    assert mean_centroid_distance(V, F) == pytest.approx(np.mean(d), rel=1e-12)


def test_cube_normals_axis_aligned(cube):
    V, F = cube
    N = face_normals(V, F)
    assert np.allclose(np.abs(N).max(axis=1), 1.0)
    assert face_areas(V, F).sum() == pytest.approx(6.0)
    # outward
    assert (np.einsum("ij,ij->i", N, face_centroids(V, F) - 0.5) > 0).all()


def test_normalize_rows_zero_rows():
    X = np.array([[3.0, 4.0, 0.0], [0.0, 0.0, 0.0]])
    U, valid = normalize_rows(X)
    np.testing.assert_allclose(U, [[0.6, 0.8, 0.0], [0, 0, 0]])
    np.testing.assert_array_equal(valid, [True, False])
    assert U is not X


# --- degenerate faces -------------------------------------------------------


def _with_degenerate():
    V, F = grid(3)
    V = np.vstack([V, [[5.0, 5.0, 0.0], [6.0, 6.0, 0.0], [7.0, 7.0, 0.0]]])
    n = len(V)
    F = np.vstack([F, [[n - 3, n - 2, n - 1]], [[0, 0, 1]], [[2, 2, 2]]])  # collinear, repeated index, point
    return V, F


def test_degenerate_faces_zero_normal_and_invalid():
    V, F = _with_degenerate()
    N, valid = face_normals(V, F, return_valid=True)
    assert not np.isnan(N).any()
    np.testing.assert_array_equal(valid[-3:], False)
    assert valid[:-3].all()
    np.testing.assert_array_equal(N[-3:], 0.0)
    np.testing.assert_allclose(face_areas(V, F)[-3:], 0.0, atol=1e-15)
    Nv = vertex_normals(V, F)
    assert not np.isnan(Nv).any()
    # the vertices used only by the collinear face have no normal
    np.testing.assert_array_equal(Nv[-3:], 0.0)
    assert np.isfinite(mean_edge_length(V, F))
    assert np.isfinite(mean_centroid_distance(V, F))


def test_isolated_vertex_zero_normal():
    V, F = tetrahedron()
    V = np.vstack([V, [[9.0, 9.0, 9.0]]])
    Nv = vertex_normals(V, F)
    np.testing.assert_array_equal(Nv[-1], 0.0)


# --- no mutation ------------------------------------------------------------


@pytest.mark.parametrize(
    "fn",
    [face_normals, face_areas, face_centroids, vertex_normals, mean_edge_length, mean_centroid_distance,
     MeshContext.from_mesh],
)
def test_inputs_not_mutated(fn, sphere):
    V, F = sphere
    V0, F0 = V.copy(), F.copy()
    fn(V, F)
    np.testing.assert_array_equal(V, V0)
    np.testing.assert_array_equal(F, F0)


@pytest.mark.parametrize("fn", [face_normals, face_areas, vertex_normals])
def test_invalid_input_raises(fn):
    V, F = tetrahedron()
    with pytest.raises(MeshValidationError, match="V"):
        fn(V[:, :2], F)
    with pytest.raises(MeshValidationError, match="F"):
        fn(V, F + 4)


# --- MeshContext ------------------------------------------------------------


def test_context_does_not_alias_faces():
    V, F = tetrahedron()
    ctx = MeshContext(F, len(V))
    assert not np.shares_memory(ctx.F, F)
    F[0, 0] = 3
    assert ctx.F[0, 0] == 0
    with pytest.raises(ValueError):
        ctx.F[0, 0] = 1  # read-only


def test_context_rejects_bad_arguments():
    V, F = tetrahedron()
    with pytest.raises(MeshValidationError, match="n_vertices"):
        MeshContext(F, 0)
    with pytest.raises(MeshValidationError, match="F"):
        MeshContext(F, 3)
    ctx = MeshContext(F, 4)
    with pytest.raises(MeshValidationError, match="k"):
        ctx.face_ring(0)
    with pytest.raises(MeshValidationError, match="radius"):
        ctx.radius_neighbourhood(V, 0.0)
    with pytest.raises(MeshValidationError, match="expects 4"):
        ctx.check_vertices(np.zeros((5, 3)))


def _ring_lists(ctx, k):
    indptr, indices = ctx.face_ring(k)
    return [set(indices[indptr[i]:indptr[i + 1]].tolist()) for i in range(ctx.n_faces)]


def test_face_ring1_brute_force():
    V, F = grid(3)
    ctx = MeshContext.from_mesh(V, F)
    rings = _ring_lists(ctx, 1)
    for i in range(len(F)):
        expected = {j for j in range(len(F)) if set(F[i]) & set(F[j])}
        assert rings[i] == expected
        assert i in rings[i]
    indptr, indices = ctx.face_ring(1)
    assert indptr.dtype == np.int64 and indices.dtype == np.int64
    assert indptr[0] == 0 and indptr[-1] == len(indices)
    # sorted within rows
    for i in range(len(F)):
        row = indices[indptr[i]:indptr[i + 1]]
        assert (np.diff(row) > 0).all()


def test_face_ring2_brute_force_and_superset():
    V, F = grid(4)
    ctx = MeshContext.from_mesh(V, F)
    r1, r2 = _ring_lists(ctx, 1), _ring_lists(ctx, 2)
    for i in range(len(F)):
        assert r1[i] <= r2[i]
        expected = set().union(*(r1[j] for j in r1[i]))
        assert r2[i] == expected
    assert sum(map(len, r2)) > sum(map(len, r1))
    # cached
    assert ctx.face_ring(2)[1] is ctx.face_ring(2)[1]


def test_edge_adjacent_pairs_tetrahedron():
    V, F = tetrahedron()
    ctx = MeshContext.from_mesh(V, F)
    pairs = {tuple(p) for p in ctx.edge_adjacent_pairs.tolist()}
    assert pairs == {(i, j) for i in range(4) for j in range(i + 1, 4)}
    assert len(ctx.edges) == 6
    np.testing.assert_array_equal(ctx.vertex_face_count, [3, 3, 3, 3])
    # every face of a tetrahedron touches every other
    assert all(r == {0, 1, 2, 3} for r in _ring_lists(ctx, 1))


def test_edge_adjacent_pairs_brute_force(cube):
    V, F = cube
    ctx = MeshContext.from_mesh(V, F)
    got = {tuple(p) for p in ctx.edge_adjacent_pairs.tolist()}
    expected = {(i, j) for i in range(len(F)) for j in range(i + 1, len(F)) if len(set(F[i]) & set(F[j])) == 2}
    assert got == expected
    assert len(got) == len(ctx.edges)  # closed manifold: one pair per edge


def test_face_vertex_incidence():
    V, F = tetrahedron()
    A = MeshContext.from_mesh(V, F).face_vertex.toarray()
    expected = np.zeros((4, 4))
    for i, f in enumerate(F):
        expected[i, f] = 1
    np.testing.assert_array_equal(A, expected)


@pytest.mark.parametrize("radius", [0.05, 0.15, 0.4])
def test_radius_neighbourhood_brute_force(radius):
    V, F = icosphere(2)
    ctx = MeshContext.from_mesh(V, F)
    indptr, indices = ctx.radius_neighbourhood(V, radius)
    C = face_centroids(V, F)
    D = np.linalg.norm(C[:, None] - C[None], axis=2)
    for i in range(len(F)):
        expected = set(np.flatnonzero(D[i] <= radius).tolist()) | {i}
        assert set(indices[indptr[i]:indptr[i + 1]].tolist()) == expected


def test_radius_neighbourhood_coincident_centroids():
    # a duplicated face has the same centroid: it is a neighbour at distance 0
    V, F = tetrahedron()
    F = np.vstack([F, F[:1]])
    ctx = MeshContext.from_mesh(V, F)
    indptr, indices = ctx.radius_neighbourhood(V, 0.1)
    assert set(indices[indptr[0]:indptr[1]].tolist()) == {0, 4}
    assert set(indices[indptr[4]:indptr[5]].tolist()) == {0, 4}


def test_ensure_accepts_matching_and_rejects_other_faces():
    V, F = grid(3)
    ctx = MeshContext.from_mesh(V, F)
    assert MeshContext.ensure(V, F, ctx) is ctx
    assert MeshContext.ensure(V * 2 + 1, F.astype(np.int32), ctx) is ctx  # vertices may move
    with pytest.raises(MeshValidationError, match="context was built for faces"):
        MeshContext.ensure(V, F[::-1], ctx)
    with pytest.raises(MeshValidationError, match="context was built for faces"):
        MeshContext.ensure(V, F[:-1], ctx)
    with pytest.raises(MeshValidationError, match="expects"):
        MeshContext.ensure(V[:-1], F, ctx)
    with pytest.raises(MeshValidationError, match="MeshContext"):
        MeshContext.ensure(V, F, "not a context")
    new = MeshContext.ensure(V, F, None)
    assert isinstance(new, MeshContext) and new is not ctx


def test_mean_centroid_distance_with_context_and_other_faces():
    V, F = grid(3)
    ctx = MeshContext.from_mesh(V, F)
    assert mean_centroid_distance(V, F, context=ctx) == mean_centroid_distance(V, F)
    W, G = tetrahedron()
    with pytest.raises(MeshValidationError):
        mean_centroid_distance(W, G, context=ctx)


def test_rows_of():
    np.testing.assert_array_equal(MeshContext.rows_of(np.array([0, 2, 2, 5])), [0, 0, 2, 2, 2])


def test_box_helper_is_closed():
    V, F = box(3)
    ctx = MeshContext.from_mesh(V, F)
    # Euler characteristic of a sphere
    assert len(V) - len(ctx.edges) + len(F) == 2


def test_edge_adjacent_pairs_non_manifold_and_repeated_index():
    # three faces on the edge (0, 1), plus a degenerate face with a repeated index
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1]], dtype=float)
    F = np.array([[0, 1, 2], [1, 0, 3], [0, 1, 4], [2, 2, 0]])
    ctx = MeshContext.from_mesh(V, F)
    got = {tuple(p) for p in ctx.edge_adjacent_pairs.tolist()}
    assert got == {(0, 1), (0, 2), (1, 2), (0, 3)}
    assert ctx.edge_adjacent_pairs.dtype == np.int64


def test_edge_adjacent_pairs_none():
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], dtype=float)
    ctx = MeshContext.from_mesh(V, np.array([[0, 1, 2]]))
    assert ctx.edge_adjacent_pairs.shape == (0, 2)
    assert mean_centroid_distance(V, np.array([[0, 1, 2]])) == pytest.approx(mean_edge_length(V, np.array([[0, 1, 2]])))


def test_local_order_is_a_permutation_that_brings_a_shuffled_mesh_together():
    from meshlab_rnn.geometry import local_order

    V, F = icosphere(4)
    rng = np.random.default_rng(0)
    vp, fp = rng.permutation(len(V)), rng.permutation(len(F))  # scatter vertices and faces
    rank = np.empty_like(vp)
    rank[vp] = np.arange(len(vp))
    Fs = rank[F[fp]]
    vo, fo = local_order(Fs, len(V))
    assert sorted(vo) == list(range(len(V))) and sorted(fo) == list(range(len(F)))
    new_rank = np.empty_like(vo)
    new_rank[vo] = np.arange(len(vo))
    F_local = new_rank[Fs[fo]]

    def spread(F_):  # mean index distance of faces that share an edge, as a fraction of the face count
        pairs = MeshContext(F_, len(V)).edge_adjacent_pairs
        return np.abs(pairs[:, 0] - pairs[:, 1]).mean() / len(F_)

    assert spread(Fs) > 0.2 and spread(F_local) < 0.05


def test_in_local_order_runs_on_the_renumbered_mesh_and_answers_in_the_callers_order(monkeypatch):
    from meshlab_rnn import pipeline
    from meshlab_rnn.geometry import face_normals as fn

    V, F = icosphere(3)
    rng = np.random.default_rng(1)
    V = V + 0.01 * rng.standard_normal(V.shape)
    F = F[rng.permutation(len(F))]
    seen = []

    def run(V2, ctx2):  # a known answer that follows the numbering: shift every vertex, the faces' normals
        seen.append(ctx2)
        return V2 + 1.0, fn(V2, ctx2.F)

    monkeypatch.setattr(pipeline, "LOCAL_ORDER_MIN_FACES", 10**9)
    V_a, N_a = pipeline.in_local_order(V, F, None, run)
    assert seen[-1].F is not F and np.array_equal(seen[-1].F, F)  # small: as it is
    monkeypatch.setattr(pipeline, "LOCAL_ORDER_MIN_FACES", 10)
    V_b, N_b = pipeline.in_local_order(V, F, None, run)
    assert not np.array_equal(seen[-1].F, F)  # renumbered...
    np.testing.assert_array_equal(V_b, V + 1.0)  # ...and put back
    np.testing.assert_allclose(N_b, fn(V, F), atol=1e-15)
    V_c, _ = pipeline.in_local_order(V, seen[-1].F, seen[-1], run)  # already local: not renumbered again
    assert seen[-1] is seen[-2]
