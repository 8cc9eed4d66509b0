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


# --- issue 25: the scale-free (edge-weighted) solve and its self-check -----------------------

from meshlab_rnn.vertex_update import edge_weights, misfit_ratio, sliver_share  # noqa: E402


def _sliver_plane(widths=(1.0, 0.02) * 6, rows=8):
    """A flat plane z = 0 whose columns alternate 1 and 0.02 wide (a CAD-export strip pattern).

    Returns ``V, F, sliver``: the narrow columns' triangles are slivers (quality 0.035), half the faces.
    """
    xs = np.concatenate([[0.0], np.cumsum(widths)])
    x, y = np.meshgrid(xs, np.arange(rows, dtype=float))
    V = np.c_[x.ravel(), y.ravel(), np.zeros(x.size)]
    nx = xs.size
    F = []
    for j in range(rows - 1):
        for i in range(nx - 1):
            a = j * nx + i
            F += [[a, a + 1, a + nx + 1], [a, a + nx + 1, a + nx]]
    F = np.array(F)
    sliver = np.tile(np.repeat(np.array(widths) < 0.1, 2), rows - 1)
    return V, F, sliver


def _wrong_on_slivers(F, sliver, seed=1, tilt=60.0):
    """Target normals: +z (the truth) on the good faces, tilted ``tilt`` deg in random directions on the slivers."""
    rng = np.random.default_rng(seed)
    N = np.tile([0.0, 0.0, 1.0], (len(F), 1))
    t, az = np.radians(tilt), rng.uniform(0, 2 * np.pi, sliver.sum())
    N[sliver] = np.c_[np.sin(t) * np.cos(az), np.sin(t) * np.sin(az), np.full(sliver.sum(), np.cos(t))]
    return N


def test_sliver_share_and_edge_weights_known_values():
    V, F, sliver = _sliver_plane()
    ctx = MeshContext(F, len(V))
    assert sliver_share(V, ctx) == pytest.approx(sliver.mean()) == pytest.approx(0.5)
    w1 = edge_weights(V, ctx, 1.0)
    L2 = np.einsum("mej,mej->me", V[F[:, [1, 2, 0]]] - V[F], V[F[:, [1, 2, 0]]] - V[F])
    np.testing.assert_allclose(w1 * L2, np.median(L2))  # (|e| / l)^-2: every edge term scale-free
    np.testing.assert_array_equal(edge_weights(V, ctx, 0.0), 1.0)
    half = edge_weights(V, ctx, np.where(sliver, 1.0, 0.0))  # a per-face exponent
    np.testing.assert_allclose(half[sliver], w1[sliver])
    np.testing.assert_array_equal(half[~sliver], 1.0)


def test_edge_weight_zero_is_todays_solve_to_the_bit():
    from meshlab_rnn.noise import gaussian_noise
    from meshlab_rnn.vertex_update import _assemble, _assemble_edges

    V, F = box(6)
    Vn = gaussian_noise(V, F, level=0.3, seed=2)
    N = face_normals(V, F)
    today = solve_vertices(Vn, F, N, fidelity=0.01)
    np.testing.assert_array_equal(solve_vertices(Vn, F, N, fidelity=0.01, edge_weight=0.0), today)
    np.testing.assert_array_equal(solve_vertices(Vn, F, N, fidelity=0.01, edge_weight=np.zeros(len(F))), today)
    # the edge-weighted system with every weight 1 is today's system
    ctx = MeshContext(F, len(V))
    fid = np.full(len(V), 0.3)
    H0, b0 = _assemble(ctx, N, np.ones(len(F)), fid)
    H1, b1 = _assemble_edges(ctx, N, np.ones(len(F)), fid, np.ones((len(F), 3)))
    assert abs(H0 - H1).max() < 1e-15
    np.testing.assert_allclose(b0, b1, atol=1e-15)


def test_scale_free_solve_harms_less_when_sliver_normals_are_wrong():
    """Known answer: the plane is flat; the targets are right on the good faces, 60 deg off on the slivers
    (as the review measured the predicted ones). The squared-length energy lets the slivers' long edges
    pull the plane; the scale-free one moves it far less."""
    V, F, sliver = _sliver_plane()
    N = _wrong_on_slivers(F, sliver)
    up = np.tile([0.0, 0.0, 1.0], (len(F), 1))

    def mae(X):
        return normal_angular_errors(face_normals(X, F), up).mean()

    plain, scale_free = (solve_vertices(V, F, N, fidelity=0.01, edge_weight=w) for w in (0.0, 1.0))
    assert mae(scale_free) < 0.8 * mae(plain)  # measured 41.5 vs 59.8 deg
    assert mae(scale_free) > 1.0  # the wrong targets still move it: the self-check's case


def test_scale_free_solve_is_equivariant_and_keeps_a_clean_mesh():
    V, F, _ = _sliver_plane()
    rng = np.random.default_rng(0)
    Vn = V.copy()
    Vn[:, 2] += 0.01 * rng.standard_normal(len(V))
    N = np.tile([0.0, 0.0, 1.0], (len(F), 1))
    out = solve_vertices(Vn, F, N, fidelity=0.01, edge_weight=1.0)
    assert np.abs(out[:, 2]).max() < np.abs(Vn[:, 2]).max()
    R = rotation()
    out2 = solve_vertices((Vn @ R.T) * 1e3 + 5.0, F, N @ R.T, fidelity=0.01, edge_weight=1.0)
    np.testing.assert_allclose(out2, (out @ R.T) * 1e3 + 5.0, atol=1e-6 * 1e3)
    Vs, Fs = icosphere(2)
    np.testing.assert_allclose(solve_vertices(Vs, Fs, face_normals(Vs, Fs), edge_weight=1.0), Vs, atol=1e-9)


def test_self_check_returns_the_input_when_the_targets_fit_no_surface(caplog):
    from meshlab_rnn.vertex_update import solve_reports

    V, F, sliver = _sliver_plane()
    N = _wrong_on_slivers(F, sliver)
    Vn = V + np.r_[[0.0, 0.0, 1e-3]]  # the input the user gave; the solve is anchored to a copy
    with caplog.at_level("WARNING", logger="meshlab_rnn.vertex_update"), solve_reports() as seen:
        X, info = solve_vertices(Vn + 0.0, F, N, fidelity=0.01, edge_weight=1.0, self_check=0.5,
                                 original=Vn, return_info=True)
    np.testing.assert_array_equal(X, Vn)
    assert info["fallback"] == "input" and info["fallback_reason"] == "self-check"
    assert info["self_check"] > 1.0 and info["self_check_threshold"] == 0.5
    assert seen == [info] and "returning the input positions unchanged" in caplog.text
    # the ratio is the function's: result's misfit over the input's
    plain = solve_vertices(Vn, F, N, fidelity=0.01, edge_weight=1.0)
    assert info["self_check"] == pytest.approx(misfit_ratio(plain, Vn, N, MeshContext(F, len(V))))


def test_self_check_passes_consistent_targets_and_changes_nothing():
    from meshlab_rnn.noise import gaussian_noise

    V, F = box(6)
    Vn = gaussian_noise(V, F, level=0.3, seed=4)
    N = face_normals(V, F)  # the truth: consistent
    X, info = solve_vertices(Vn, F, N, fidelity=0.01, self_check=0.5, return_info=True)
    assert info["fallback"] is None and info["fallback_reason"] is None and info["self_check"] < 0.2
    np.testing.assert_array_equal(X, solve_vertices(Vn, F, N, fidelity=0.01))  # the check changes nothing
    # a larger fidelity keeps more of the input's misfit: a gentler solve is no way out of the check
    ctx = MeshContext(F, len(V))
    assert misfit_ratio(solve_vertices(Vn, F, N, fidelity=0.1), Vn, N, ctx) > info["self_check"]
    # just below the measured ratio, it falls back
    X2, info2 = solve_vertices(Vn, F, N, fidelity=0.01, self_check=0.99 * info["self_check"], return_info=True)
    assert info2["fallback"] == "input"
    np.testing.assert_array_equal(X2, Vn)
    assert misfit_ratio(Vn, Vn, N, ctx) == pytest.approx(1.0) and misfit_ratio(V, V, N, ctx) == 0.0
    with pytest.raises(MeshValidationError, match="self_check"):
        solve_vertices(Vn, F, N, self_check=0.0)
    with pytest.raises(MeshValidationError, match="edge_weight"):
        solve_vertices(Vn, F, N, edge_weight=1.5)
    with pytest.raises(MeshValidationError, match="edge_weight"):
        solve_vertices(Vn, F, N, edge_weight=np.ones(3))


def _cot_reference(V, F):
    """One full cotangent Laplacian step by a loop over faces and angles (the test's own formula)."""
    n = len(V)
    W = np.zeros((n, n))
    for f in F:
        for c in range(3):
            i, j, k = f[c], f[(c + 1) % 3], f[(c + 2) % 3]
            a, b = V[j] - V[i], V[k] - V[i]
            angle = np.arccos(np.dot(a, b) / np.linalg.norm(a) / np.linalg.norm(b))
            W[j, k] += 0.5 / np.tan(angle)
            W[k, j] += 0.5 / np.tan(angle)
    return W  # without an obtuse angle (the case it is used on) nothing is clamped


def test_cotangent_smooth_known_answers():
    from meshlab_rnn.vertex_update import cotangent_smooth

    # a pyramid fan: the apex's four neighbours weigh the same, so half a step takes it to half its height
    h = 0.3
    V = np.array([[0, 0, h], [1, 0, 0], [0, 1, 0], [-1, 0, 0], [0, -1, 0]], dtype=float)
    F = np.array([[0, 1, 2], [0, 2, 3], [0, 3, 4], [0, 4, 1]])
    ctx = MeshContext(F, len(V))
    X = cotangent_smooth(V, ctx, steps=1, step=0.5)
    np.testing.assert_allclose(X[0], [0.0, 0.0, h / 2], atol=1e-15)
    W = _cot_reference(V, F)  # no obtuse angle in this fan
    np.testing.assert_allclose(X, V + 0.5 * (W @ V / W.sum(1)[:, None] - V), rtol=0, atol=1e-14)
    np.testing.assert_array_equal(cotangent_smooth(V, ctx, steps=2, step=0.0), V)
    # a flat sliver plane stays flat and finite, keeps its vertices, and a bump on it shrinks
    Vs, Fs, _ = _sliver_plane()
    cs = MeshContext(Fs, len(Vs))
    Xs = cotangent_smooth(Vs, cs, steps=3)
    assert Xs.shape == Vs.shape and np.isfinite(Xs).all() and np.abs(Xs[:, 2]).max() == 0.0
    bump = Vs.copy()
    bump[len(Vs) // 2 + 3, 2] = 0.5
    Xb = cotangent_smooth(bump, cs, steps=3)
    assert 0 < Xb[:, 2].max() < 0.5 and np.isfinite(Xb).all()
    # a degenerate face (three collinear corners) adds nothing and gives no NaN
    Vd = np.r_[V, [[2.0, 0, 0], [3.0, 0, 0]]]
    Fd = np.r_[F, [[1, 5, 6]]]
    assert np.isfinite(cotangent_smooth(Vd, MeshContext(Fd, len(Vd)), steps=3)).all()


def test_smooth_fallback_where_the_smoothed_input_meets_the_targets_better(caplog):
    from meshlab_rnn.vertex_update import cotangent_smooth, solve_reports

    V, F, sliver = _sliver_plane()
    ctx = MeshContext(F, len(V))
    rng = np.random.default_rng(5)
    Vn = V.copy()
    Vn[:, 2] += 0.05 * rng.standard_normal(len(V))  # noise along z: the truth is the plane, normals +z
    N = _wrong_on_slivers(F, sliver)
    kw = dict(fidelity=0.01, edge_weight=1.0, self_check=0.5, original=Vn, return_info=True)
    X0, info0 = solve_vertices(Vn, F, N, **kw)
    assert info0["fallback"] == "input" and info0["smooth_check"] is None  # today's fallback, to the bit
    np.testing.assert_array_equal(X0, Vn)
    with caplog.at_level("WARNING", logger="meshlab_rnn.vertex_update"), solve_reports() as seen:
        X, info = solve_vertices(Vn, F, N, fallback="smooth", **kw)
    assert seen == [info] and info["fallback_reason"] == "self-check"
    assert info["self_check"] == info0["self_check"] > 0.5
    S = cotangent_smooth(Vn, ctx, steps=5, step=0.5)
    assert info["smooth_check"] == pytest.approx(misfit_ratio(S, Vn, N, ctx))
    assert info["fallback"] == "smooth" and info["smooth_check"] < min(info["self_check"], 1.0)
    np.testing.assert_array_equal(X, S)
    assert X.shape == Vn.shape and np.isfinite(X).all()
    assert np.abs(X[:, 2]).mean() < np.abs(Vn[:, 2]).mean()  # closer to the true plane
    assert "returning it instead" in caplog.text
    # a flat input: smoothing cannot meet the wrong targets better than the input, so the input it is
    Vf = V + np.r_[[0.0, 0.0, 1e-3]]
    Xf, infof = solve_vertices(Vf, F, N, fidelity=0.01, edge_weight=1.0, self_check=0.5, fallback="smooth",
                               return_info=True)
    assert infof["fallback"] == "input" and infof["smooth_check"] >= min(infof["self_check"], 1.0)
    np.testing.assert_array_equal(Xf, Vf)
    # a check that passes never smooths
    Xp, infop = solve_vertices(Vn, F, np.tile([0.0, 0.0, 1.0], (len(F), 1)), fidelity=0.01, self_check=0.9,
                               fallback="smooth", return_info=True)
    assert infop["fallback"] is None and infop["smooth_check"] is None
    with pytest.raises(MeshValidationError, match="fallback"):
        solve_vertices(Vn, F, N, fallback="laplace")
    with pytest.raises(MeshValidationError, match="smooth_step"):
        solve_vertices(Vn, F, N, smooth_step=1.5)


# --- issue 31: tiny and zero-length edges in the edge-weighted solve -----------------------------

def _shrunk_edge_icosphere(ratio, seed=1):
    """Issue 31's case: a noisy icosphere(3) whose edge (F[0,0], F[0,1]) is shrunk to ``ratio`` x the median edge.

    Returns ``Vn, F, N, edge``: the noisy mesh, faces, the clean (equally shrunk) mesh's normals as the
    targets, and the mask of the two faces on the shrunk edge.
    """
    from meshlab_rnn.noise import gaussian_noise

    V, F = icosphere(3)
    a, b = F[0, 0], F[0, 1]
    Vn = gaussian_noise(V, F, level=0.3, seed=seed)
    med = np.median(np.linalg.norm(Vn[F[:, [1, 2, 0]]] - Vn[F], axis=2))
    for P in (V, Vn):
        d = P[a] - P[b]
        P[a] = P[b] + d / np.linalg.norm(d) * ratio * med
    edge = (F == a).any(axis=1) & (F == b).any(axis=1)
    return Vn, F, face_normals(V, F), edge


def test_one_near_zero_edge_keeps_the_edge_weighted_solve():
    """Issue 31 item 2, the shipped settings: an edge of 1e-8 x the median switched the solve off (CG stopped at
    iteration 1 "converged", the self-check fired at ratio 1.8, smooth fallback, MAE 3.5 deg). Known answer: the
    same mesh with the edge at 1e-3 x the median, which the solve handled before the fix too."""
    kw = dict(fidelity=0.01, edge_weight=1.0, self_check=0.6, fallback="smooth", return_info=True)
    results = {}
    for ratio in (1e-3, 1e-8):
        Vn, F, N, edge = _shrunk_edge_icosphere(ratio)
        X, info = solve_vertices(Vn, F, N, **kw)
        assert info["fallback"] is None and info["converged"] and info["self_check"] < 0.05
        assert info["relative_residual"] <= info["tol"]
        err = normal_angular_errors(face_normals(X, F), N)
        results[ratio] = err[~edge].mean(), err.mean()
    # away from the two faces on the shrunk edge (whose normals a 1e-8 edge leaves undefined) the same answer
    assert results[1e-8][0] == pytest.approx(results[1e-3][0], rel=2e-3)  # measured 0.5435 vs 0.5433 deg
    assert results[1e-8][1] < 1.0  # 0.77 deg, the two sliver faces included (26.3 deg noisy, 3.5 before the fix)


def test_edge_weighted_solve_converges_on_the_unweighted_residual():
    """The solve with a 2e-3 x median edge (weight 2.5e5, unclamped before and after the fix: the same system)
    against a direct sparse solve of it: CG's weighted residual, dominated by the heavy rows, stopped it short;
    the unweighted test goes on to the minimiser."""
    import scipy.sparse.linalg as sla

    from meshlab_rnn.vertex_update import _assemble_edges

    Vn, F, N, _ = _shrunk_edge_icosphere(2e-3)
    ctx = MeshContext(F, len(Vn))
    X, info = solve_vertices(Vn, F, N, fidelity=0.01, edge_weight=1.0, return_info=True)
    ew = edge_weights(Vn, ctx, 1.0)
    assert 2e5 < ew.max() < 3e5
    stiff = np.bincount(F.ravel(), weights=(0.5 * (ew + ew[:, [2, 0, 1]])).ravel(), minlength=len(Vn))
    H, _ = _assemble_edges(ctx, N, np.ones(len(F)), 0.01 * stiff, ew)
    direct = sla.spsolve(H.tocsc(), (0.01 * stiff[:, None] * Vn).ravel()).reshape(-1, 3)
    assert np.abs(X - direct).max() < 1e-6 * np.abs(direct - Vn).max()  # 4.8e-9; 5.2e-4 before the fix (51 iterations)
    assert info["converged"] and info["relative_residual"] <= 1e-7


def test_edge_weights_of_tiny_and_zero_length_edges():
    """Known values: an edge of 1e-8 x the median weighs as one of MIN_EDGE_RATIO x the median (1e6, not 1e16);
    a face with a zero-length edge is degenerate and its three edges weigh 1 (it got the shortest positive
    edge's weight, a normal one); every other edge keeps (|e| / l)^-2, bit for bit the formula before the fix."""
    V, F = icosphere(2)
    ctx = MeshContext(F, len(V))

    def squared(P):
        return np.einsum("mej,mej->me", P[F[:, [1, 2, 0]]] - P[F], P[F[:, [1, 2, 0]]] - P[F])

    L2 = squared(V)
    old = (np.maximum(L2, L2[L2 > 0].min()) / np.median(L2[L2 > 0])) ** -1.0  # the formula before issue 31
    np.testing.assert_array_equal(edge_weights(V, ctx, 1.0), old)  # no tiny edge: a no-op, to the bit
    a, b = F[0, 0], F[0, 1]
    on_edge = (F == a).any(axis=1) & (F == b).any(axis=1)
    for ratio, expect in ((1e-8, 1e6), (0.0, 1.0)):  # 1e6 = MIN_EDGE_RATIO^-2
        P = V.copy()
        d = P[a] - P[b]
        P[a] = P[b] + d / np.linalg.norm(d) * ratio * np.sqrt(np.median(L2))
        L2p = squared(P)
        w = edge_weights(P, ctx, 1.0)
        ab = np.isclose(L2p, ratio ** 2 * np.median(L2), rtol=1e-6, atol=0) & on_edge[:, None]
        assert ab.sum() == 2
        np.testing.assert_allclose(w[ab], expect, rtol=1e-6)
        if ratio == 0.0:
            np.testing.assert_array_equal(w[on_edge], 1.0)  # the whole degenerate face
        others = ~((F == a).any(axis=1))  # faces away from the moved vertex keep the median-relative weight
        np.testing.assert_allclose(w[others], np.median(L2p[L2p > 0]) / L2p[others], rtol=1e-12)
        assert np.isfinite(w).all() and w.max() <= 1e6 * (1 + 1e-12)


def test_self_check_of_an_unconverged_solve_does_not_blame_the_normals(caplog):
    """Issue 31 item 2's misleading log: a solve stopped early (here by a cap of 1 iteration) that fails the
    self-check said "the predicted normals fit no nearby surface" though the targets are the truth."""
    from meshlab_rnn.noise import gaussian_noise

    V, F = box(6)
    Vn = gaussian_noise(V, F, level=0.3, seed=4)
    with caplog.at_level("WARNING", logger="meshlab_rnn.vertex_update"):
        X, info = solve_vertices(Vn, F, face_normals(V, F), fidelity=0.01, self_check=0.2, max_iterations=1,
                                 return_info=True)
    assert not info["converged"] and info["fallback"] == "input" and info["self_check"] > 0.2
    np.testing.assert_array_equal(X, Vn)
    assert "fit no nearby surface" not in caplog.text
    assert "stopped before it converged" in caplog.text and "returning the input positions unchanged" in caplog.text


# --- issue 31 item 3: the self-check sees a result that collapsed ------------------------------

def test_misfit_ratio_counts_faces_the_result_made_degenerate():
    """Known answers: a face degenerate in the result (not in the reference) counts pi; one degenerate in the
    reference is left out; a result collapsed to a point has ratio m pi / sum of the reference's angles (it
    was 0.0: every face dropped); no face to compare fails every check (inf; it was 0.0)."""
    from meshlab_rnn.noise import gaussian_noise

    V, F = icosphere(2)
    ctx = MeshContext(F, len(V))
    Vn = gaussian_noise(V, F, level=0.3, seed=3)
    N = face_normals(V, F)
    ref_rad = np.radians(normal_angular_errors(face_normals(Vn, F), N))  # the reference's angles, by metrics
    point = np.zeros_like(Vn) + Vn.mean(axis=0)
    assert misfit_ratio(point, Vn, N, ctx) == pytest.approx(len(F) * np.pi / ref_rad.sum(), rel=1e-9)
    # one vertex moved onto a neighbour: the two faces on that edge collapse, the others keep their angles
    a, b = F[0, 0], F[0, 1]
    X = 0.5 * (V + Vn)  # half-way to the truth: no angle near 0, where arccos loses digits
    X[a] = X[b]
    gone = (F == a).any(axis=1) & (F == b).any(axis=1)
    assert gone.sum() == 2
    res = np.radians(normal_angular_errors(face_normals(X, F), N))
    expect = (res[~gone].sum() + 2 * np.pi) / ref_rad.sum()
    assert misfit_ratio(X, Vn, N, ctx) == pytest.approx(expect, rel=1e-9)
    # degenerate in the reference as well: left out of both sums
    Vr = Vn.copy()
    Vr[a] = Vr[b]
    expect = res[~gone].sum() / np.radians(normal_angular_errors(face_normals(Vr, F), N))[~gone].sum()
    assert misfit_ratio(X, Vr, N, ctx) == pytest.approx(expect, rel=1e-9)
    # no face counts: the check must fail, not pass
    assert misfit_ratio(Vn, Vn, np.zeros_like(N), ctx) == np.inf
    assert misfit_ratio(Vn, point, N, ctx) == np.inf  # a reference without a single normal
    # the reference meets the targets exactly: 0 if the result does too, else no better than it
    Vb, Fb = box(3)  # axis-aligned: its own normals are met to the bit
    cb, Nb = MeshContext(Fb, len(Vb)), face_normals(Vb, Fb)
    assert misfit_ratio(Vb, Vb, Nb, cb) == 0.0
    assert misfit_ratio(gaussian_noise(Vb, Fb, level=0.3, seed=1), Vb, Nb, cb) == np.inf
    # nothing degenerate: the ratio of the two angle sums, as before
    H = 0.5 * (V + Vn)
    assert misfit_ratio(H, Vn, N, ctx) == pytest.approx(
        np.radians(normal_angular_errors(face_normals(H, F), N)).sum() / ref_rad.sum(), rel=1e-9)


def test_a_solve_that_collapses_the_mesh_fails_the_self_check(monkeypatch, caplog):
    """Issue 31 item 3: a solve returning a mesh collapsed to a point passed the self-check (ratio 0.0) and was
    handed out; it must fall back to the input."""
    import meshlab_rnn.vertex_update as vu
    from meshlab_rnn.noise import gaussian_noise

    def collapsing_cg(A, b, x0=None, **kw):
        return np.zeros_like(b), 0  # every vertex at the centroid (the solve's coordinates are centred)

    monkeypatch.setattr(vu, "cg", collapsing_cg)
    V, F = icosphere(2)
    Vn = gaussian_noise(V, F, level=0.3, seed=3)
    with caplog.at_level("WARNING", logger="meshlab_rnn.vertex_update"):
        X, info = solve_vertices(Vn, F, face_normals(V, F), fidelity=0.01, self_check=0.6, return_info=True)
    assert info["fallback"] == "input" and info["fallback_reason"] == "self-check" and info["self_check"] > 1.0
    np.testing.assert_array_equal(X, Vn)
    assert "returning the input positions unchanged" in caplog.text
