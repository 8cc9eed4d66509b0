"""Mean angular error (Eq 14) and Hausdorff distances (Eq 15-16)."""

import numpy as np
import pytest

from meshlab_rnn import MeshValidationError
from meshlab_rnn.metrics import (
    angular_error_summary,
    angular_errors,
    mean_angular_error,
    normal_angular_errors,
    surface_hausdorff,
    vertex_hausdorff,
)

from conftest import grid, icosphere, rotation


def test_mae_of_mesh_with_itself_is_zero(sphere):
    V, F = sphere
    assert mean_angular_error(V, F, V) == pytest.approx(0.0, abs=1e-6)
    assert mean_angular_error(V, F, V.copy(), F.copy()) == pytest.approx(0.0, abs=1e-6)


def test_known_rotation_of_one_face():
    # One isolated triangle in z=0 tilted by a known angle about the x axis.
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [5, 5, 0], [6, 5, 0], [5, 6, 0]], dtype=float)
    F = np.array([[0, 1, 2], [3, 4, 5]])
    theta = np.radians(30.0)
    W = V.copy()
    W[2] = [0, np.cos(theta), np.sin(theta)]
    errs = angular_errors(W, F, V)
    np.testing.assert_allclose(errs, [30.0, 0.0], atol=1e-9)
    assert mean_angular_error(W, F, V) == pytest.approx(15.0)


def test_rigid_rotation_angle():
    V, F = icosphere(1)
    R = rotation((0, 0, 1), np.radians(10.0))
    # rotating a sphere about z: each face normal rotates; the angle depends on its latitude
    N = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    N /= np.linalg.norm(N, axis=1, keepdims=True)
    expected = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", N, N @ R.T), -1, 1)))
    np.testing.assert_allclose(angular_errors(V @ R.T, F, V), expected, atol=1e-6)


def test_normal_angular_errors_known_angles():
    a = np.array([[1.0, 0, 0], [1, 0, 0], [1, 0, 0], [2, 0, 0], [0, 0, 0]])
    b = np.array([[1.0, 0, 0], [0, 1, 0], [-1, 0, 0], [1, 1, 0], [1, 0, 0]])
    np.testing.assert_allclose(normal_angular_errors(a, b), [0, 90, 180, 45, 90], atol=1e-6)


def test_mismatched_connectivity_raises(sphere):
    V, F = sphere
    with pytest.raises(MeshValidationError, match="F_ref"):
        mean_angular_error(V, F, V, F[::-1])
    with pytest.raises(MeshValidationError, match="F_ref"):
        mean_angular_error(V, F, V, F[:-1])
    with pytest.raises(MeshValidationError, match="V_ref"):
        mean_angular_error(V, F, V[:-1])
    with pytest.raises(MeshValidationError, match="N"):
        normal_angular_errors(np.zeros((3, 3)), np.zeros((4, 3)))
    with pytest.raises(MeshValidationError, match="N_ref"):
        normal_angular_errors(np.zeros((3, 3)), np.zeros(3))


def test_vertex_hausdorff_translation_and_self():
    V, _ = icosphere(2)
    t = np.array([0.0, 0.0, 0.03])  # smaller than half the vertex spacing: the nearest vertex is the copy
    assert vertex_hausdorff(V, V) == 0.0
    assert vertex_hausdorff(V + t, V) == pytest.approx(0.03, rel=1e-12)
    # different point counts are fine, and it is symmetric
    W = V[:10]
    assert vertex_hausdorff(W, V) == pytest.approx(vertex_hausdorff(V, W))
    assert vertex_hausdorff(W, V) > 0
    with pytest.raises(MeshValidationError, match="V_ref"):
        vertex_hausdorff(V, V[:, :2])


def test_surface_hausdorff_self_and_translation():
    V, F = icosphere(3)
    assert surface_hausdorff(V, F, V, F) == pytest.approx(0.0, abs=1e-9)
    # a sphere shifted by t along x: the farthest point is |t| away
    assert surface_hausdorff(V + [0.1, 0, 0], F, V, F) == pytest.approx(0.1, rel=1e-4)
    W, G = grid(8)
    # far beyond half the bbox diagonal: must not be silently dropped by PyMeshLab's maxdist
    assert surface_hausdorff(W + [0, 0, 5.0], G, W, G) == pytest.approx(5.0, rel=1e-5)
    assert surface_hausdorff(W, G, W, G, samples=500) == pytest.approx(0.0, abs=1e-9)


def test_surface_hausdorff_validates():
    V, F = icosphere(1)
    with pytest.raises(MeshValidationError, match="F_ref"):
        surface_hausdorff(V, F, V, F + 1000)


def test_metrics_do_not_mutate(sphere):
    V, F = sphere
    W = V + 0.01
    copies = [a.copy() for a in (V, F, W)]
    mean_angular_error(W, F, V, F)
    vertex_hausdorff(W, V)
    surface_hausdorff(W, F, V, F, samples=2000)
    for a, b in zip((V, F, W), copies):
        np.testing.assert_array_equal(a, b)


def test_degenerate_faces_no_nan():
    V, F = grid(3)
    V = np.vstack([V, [[5.0, 5.0, 0.0], [6.0, 6.0, 0.0], [7.0, 7.0, 0.0]]])
    n = len(V)
    F = np.vstack([F, [[n - 3, n - 2, n - 1]]])
    errs = angular_errors(V, F, V)
    # the collinear last face has no reference normal: undefined (NaN), left out of the summaries
    np.testing.assert_array_equal(np.isnan(errs), np.arange(len(F)) == len(F) - 1)
    np.testing.assert_allclose(errs[:-1], 0.0, atol=1e-6)
    assert angular_error_summary(V, F, V) == {"mean": 0.0, "median": 0.0, "max": 0.0, "faces": len(F) - 1,
                                              "degenerate_faces": 1}
    assert np.isfinite(mean_angular_error(V + 0.01, F, V))
    assert np.isfinite(surface_hausdorff(V, F, V, F, samples=500))


def test_icosphere_with_a_collapsed_edge_scores_exactly_zero_against_itself():
    # Issue 19: the two faces of a collapsed edge scored 90 degrees each, 0.14 deg for the mesh.
    V, F = icosphere(3)
    V = V.copy()
    a, b = F[0, :2]
    V[b] = V[a]
    collapsed = ((F == a) | (F == b)).sum(axis=1) == 2
    assert collapsed.sum() == 2
    assert mean_angular_error(V, F, V) == 0.0
    s = angular_error_summary(V, F, V)
    assert (s["mean"], s["max"], s["faces"], s["degenerate_faces"]) == (0.0, 0.0, len(F) - 2, 2)
    # Against the intact sphere, the collapsed faces are scored: they have lost their normal (90 deg).
    V0, _ = icosphere(3)
    e = angular_errors(V, F, V0)
    np.testing.assert_array_equal(e[collapsed], 90.0)
    assert np.isfinite(e).all()


def test_a_reference_without_any_normal_is_refused():
    V = np.array([[0.0, 0, 0], [1, 0, 0], [2, 0, 0]])
    with pytest.raises(MeshValidationError, match="no face with a normal"):
        mean_angular_error(V, [[0, 1, 2]], V)

