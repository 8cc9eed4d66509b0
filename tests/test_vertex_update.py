"""Eq 13 vertex update: fixed points, flattening, copies."""

import numpy as np
import pytest

from meshlab_rnn import MeshValidationError
from meshlab_rnn.geometry import MeshContext, face_normals
from meshlab_rnn.metrics import normal_angular_errors
from meshlab_rnn.vertex_update import update_vertices

from conftest import box, grid, icosphere, rotation


@pytest.mark.parametrize("mesh", [icosphere(2), box(4), grid(6)], ids=["sphere", "box", "grid"])
@pytest.mark.parametrize("scale", [1.0, 1e3, 1e-3])
def test_clean_mesh_with_own_normals_is_fixed_point(mesh, scale):
    V, F = mesh
    V = (V @ rotation().T) * scale + 0.5 * scale
    out = update_vertices(V, F, face_normals(V, F), iterations=10)
    np.testing.assert_allclose(out, V, rtol=0, atol=1e-12 * scale * 10)


def test_noisy_plane_flattens_with_true_normal():
    V, F = grid(12)
    rng = np.random.default_rng(0)
    Vn = V.copy()
    Vn[:, 2] += 0.02 * rng.standard_normal(len(V))
    target = np.tile([0.0, 0.0, 1.0], (len(F), 1))
    out = update_vertices(Vn, F, target, iterations=50)
    # Eq 13 is a diffusion: high frequencies go first, the residual is a smooth low-frequency bump
    assert np.std(out[:, 2]) < 0.1 * np.std(Vn[:, 2])
    before = normal_angular_errors(face_normals(Vn, F), target).mean()
    after = normal_angular_errors(face_normals(out, F), target).mean()
    assert after < 0.05 * before
    # Eq 13 moves vertices only along the target normals: x, y unchanged
    np.testing.assert_allclose(out[:, :2], Vn[:, :2], atol=1e-15)
    # more iterations flatten more
    out10 = update_vertices(Vn, F, target, iterations=10)
    assert np.std(out[:, 2]) < np.std(out10[:, 2]) < np.std(Vn[:, 2])


def test_zero_iterations_returns_equal_copy():
    V, F = icosphere(1)
    out = update_vertices(V, F, face_normals(V, F), iterations=0)
    np.testing.assert_array_equal(out, V)
    assert out is not V and not np.shares_memory(out, V)
    assert out.dtype == np.float64
    out32 = update_vertices(V.astype(np.float32), F, face_normals(V, F), iterations=0)
    assert out32.dtype == np.float64


def test_inputs_not_mutated():
    V, F = icosphere(2)
    rng = np.random.default_rng(1)
    V = V + 0.01 * rng.standard_normal(V.shape)
    N = face_normals(icosphere(2)[0], F)
    V0, F0, N0 = V.copy(), F.copy(), N.copy()
    ctx = MeshContext.from_mesh(V, F)
    update_vertices(V, F, N, iterations=3, context=ctx)
    np.testing.assert_array_equal(V, V0)
    np.testing.assert_array_equal(F, F0)
    np.testing.assert_array_equal(N, N0)


def test_zero_normals_have_no_effect_and_isolated_vertices_stay():
    V, F = grid(4)
    rng = np.random.default_rng(2)
    V = V + 0.01 * rng.standard_normal(V.shape)
    V = np.vstack([V, [[3.0, 3.0, 3.0]]])  # isolated
    out = update_vertices(V, F, np.zeros((len(F), 3)), iterations=5)
    np.testing.assert_array_equal(out, V)
    out = update_vertices(V, F, np.tile([0.0, 0.0, 1.0], (len(F), 1)), iterations=5)
    np.testing.assert_array_equal(out[-1], V[-1])


def test_degenerate_faces_no_nan():
    V, F = grid(3)
    V = np.vstack([V, [[5.0, 5.0, 0.0], [6.0, 6.0, 0.0], [7.0, 7.0, 0.0]]])
    n = len(V)
    F = np.vstack([F, [[n - 3, n - 2, n - 1]], [[0, 0, 1]]])
    N = face_normals(V, F)
    out = update_vertices(V, F, N, iterations=5)
    assert np.isfinite(out).all()
    np.testing.assert_allclose(out, V, atol=1e-12)


def test_context_and_validation():
    V, F = icosphere(1)
    N = face_normals(V, F)
    ctx = MeshContext.from_mesh(V, F)
    np.testing.assert_array_equal(update_vertices(V, F, N, context=ctx), update_vertices(V, F, N))
    with pytest.raises(MeshValidationError, match="normals"):
        update_vertices(V, F, N[:-1])
    with pytest.raises(MeshValidationError, match="iterations"):
        update_vertices(V, F, N, iterations=-1)
    with pytest.raises(MeshValidationError, match="iterations"):
        update_vertices(V, F, N, iterations=1.5)
    with pytest.raises(MeshValidationError, match="context"):
        update_vertices(*grid(2), np.zeros((8, 3)), context=ctx)
