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


# --- the converged least-squares update (solve_vertices) ---------------------------------

from meshlab_rnn.vertex_update import solve_vertices  # noqa: E402


@pytest.mark.parametrize("mesh", [icosphere(2), box(4), grid(6)], ids=["sphere", "box", "grid"])
@pytest.mark.parametrize("scale", [1.0, 1e4, 1e-4])
def test_solve_clean_mesh_with_own_normals_is_fixed_point(mesh, scale):
    V, F = mesh
    V = (V @ rotation().T) * scale + 0.5 * scale
    out = solve_vertices(V, F, face_normals(V, F), fidelity=0.01)
    np.testing.assert_allclose(out, V, rtol=0, atol=1e-9 * scale)


def test_solve_converges_where_eq13_stops_early():
    """With the true normals, the converged fit removes far more noise than 40 Eq 13 steps."""
    from meshlab_rnn.noise import gaussian_noise
    from meshlab_rnn.metrics import mean_angular_error

    V, F = box(10)
    Vn = gaussian_noise(V, F, level=0.4, seed=3)
    N = face_normals(V, F)
    eq13 = mean_angular_error(update_vertices(Vn, F, N, iterations=40), F, V)
    solved = mean_angular_error(solve_vertices(Vn, F, N, fidelity=0.002), F, V)
    assert solved < 0.5 * eq13
    # a larger fidelity weight stays closer to the input
    loose = solve_vertices(Vn, F, N, fidelity=1.0)
    tight = solve_vertices(Vn, F, N, fidelity=0.001)
    assert np.abs(loose - Vn).mean() < np.abs(tight - Vn).mean()


def test_solve_flat_plane_and_invariances():
    V, F = grid(12)
    rng = np.random.default_rng(0)
    Vn = V.copy()
    Vn[:, 2] += 0.02 * rng.standard_normal(len(V))
    target = np.tile([0.0, 0.0, 1.0], (len(F), 1))
    out = solve_vertices(Vn, F, target, fidelity=1e-4)
    assert np.std(out[:, 2]) < 0.05 * np.std(Vn[:, 2])
    # rotation, scale and translation equivariance
    R = rotation()
    out2 = solve_vertices((Vn @ R.T) * 7.0 + 3.0, F, target @ R.T, fidelity=1e-4)
    np.testing.assert_allclose(out2, (out @ R.T) * 7.0 + 3.0, atol=1e-6)


def test_solve_robust_downweights_a_wrong_normal():
    V, F = grid(12)
    target = np.tile([0.0, 0.0, 1.0], (len(F), 1))
    bad = len(F) // 2 + 6
    target[bad] = [0.6, 0.0, 0.8]  # one wrong target normal
    plain = solve_vertices(V, F, target, fidelity=0.01)
    robust = solve_vertices(V, F, target, fidelity=0.01, robust=3)
    assert np.abs(robust[:, 2]).max() < np.abs(plain[:, 2]).max()


def test_solve_does_not_mutate_and_rejects_bad_input():
    V, F = icosphere(1)
    N = face_normals(V, F)
    V0, N0 = V.copy(), N.copy()
    out = solve_vertices(V, F, np.zeros_like(N))  # zero normals: only the fidelity term is left
    np.testing.assert_allclose(out, V, atol=1e-12)
    np.testing.assert_array_equal(V, V0)
    np.testing.assert_array_equal(N, N0)
    with pytest.raises(MeshValidationError, match="fidelity"):
        solve_vertices(V, F, N, fidelity=0)
    with pytest.raises(MeshValidationError, match="normals"):
        solve_vertices(V, F, N[:-1])
    with pytest.raises(MeshValidationError, match="robust"):
        solve_vertices(V, F, N, robust=-1)


def test_solve_unreferenced_vertex_stays_put():
    V, F = icosphere(1)
    V = np.vstack([V, [[5.0, 5.0, 5.0]]])
    out = solve_vertices(V, F, face_normals(V, F))
    np.testing.assert_array_equal(out[-1], V[-1])
    assert np.isfinite(out).all()


def test_solve_reports_convergence_and_the_iteration_cap(caplog):
    # Issue 19: CG's convergence flag was discarded.
    from meshlab_rnn.noise import gaussian_noise
    from meshlab_rnn.vertex_update import solve_reports

    V, F = icosphere(3)
    Vn = gaussian_noise(V, F, level=0.3, seed=1)
    target = face_normals(V, F)
    X, info = solve_vertices(Vn, F, target, return_info=True)
    assert info["converged"] and info["fallback"] is None and 1 < info["iterations"] < 500
    assert info["relative_residual"] <= info["tol"] == 1e-7
    np.testing.assert_array_equal(X, solve_vertices(Vn, F, target))  # the info does not change the result
    with caplog.at_level("WARNING", logger="meshlab_rnn.vertex_update"), solve_reports() as seen:
        X2, capped = solve_vertices(Vn, F, target, max_iterations=2, return_info=True)
    assert not capped["converged"] and capped["iterations"] == 2 and capped["relative_residual"] > 1e-7
    assert seen == [capped]
    assert "did not converge in 2 conjugate-gradient iterations" in caplog.text
    assert np.abs(X2 - X).max() > 1e-6  # the cap changed the result: it is not a no-op


def test_solve_says_when_it_falls_back_to_the_input(monkeypatch, caplog):
    # Issue 19: a non-finite result quietly returned the unchanged input.
    import meshlab_rnn.vertex_update as vu

    def broken_cg(A, b, x0=None, **kw):
        return np.full_like(b, np.nan), 0

    monkeypatch.setattr(vu, "cg", broken_cg)
    V, F = icosphere(1)
    with caplog.at_level("WARNING", logger="meshlab_rnn.vertex_update"):
        X, info = solve_vertices(V + 0.01, F, face_normals(V, F), return_info=True)
    np.testing.assert_array_equal(X, V + 0.01)
    assert info["fallback"] == "input" and info["converged"] is False
    assert "returning the input positions unchanged" in caplog.text
