"""The optimised inference paths compute what the plain formulas say (issue 9: pure speed-ups)."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest
import scipy.sparse as sp

from conftest import box, icosphere

from meshlab_rnn.descriptors import _local_frames, to_local
from meshlab_rnn.geometry import MeshContext, face_centroids, face_normals, normalize_rows
from meshlab_rnn.noise import gaussian_noise
from meshlab_rnn.normal_filters import FilterBank


def _kernels_or_fail():
    """The compiled kernels; a test that needs them skips only where numba is absent or disabled.

    numba is a required dependency: where it is installed and enabled, a failed
    compile fails the test instead of passing as "numba is not installed".
    """
    import importlib.util

    from meshlab_rnn import _jit

    k = _jit.kernels()
    if k is not None:
        return k
    if importlib.util.find_spec("numba") is None:
        pytest.skip("numba is not installed: only the numpy path exists")
    if not _jit.jit_enabled():
        pytest.skip("MESHLAB_RNN_JIT disables the compiled kernels")
    pytest.fail("numba is installed but the compiled filter kernels are unavailable: the compile failed "
                "(see the warning of meshlab_rnn._jit)")


def _count_kernel_calls(k, monkeypatch) -> list:
    calls = []
    for name in ("range_pass", "spatial_pass"):
        real = getattr(k, name)
        monkeypatch.setattr(k, name, lambda *a, _real=real, _name=name, **kw: calls.append(_name) or _real(*a, **kw))
    return calls


@pytest.fixture(scope="module")
def noisy():
    V, F = box(7)
    return gaussian_noise(V, F, level=0.3, seed=5), F


def _reference_weights(V, F, S, sigma_s, sigma_r, ctx):
    """Dense float64 Eq 3 weights A_j exp(-|c_i-c_j|^2/2 sigma_s^2 h^2) exp(-|s_i-s_j|^2/2 sigma_r^2) on the 1-ring."""
    indptr, indices = ctx.face_ring(1)
    rows = MeshContext.rows_of(indptr)
    C = face_centroids(V, F)
    A = 0.5 * np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1)
    pairs = ctx.edge_adjacent_pairs
    h = np.linalg.norm(C[pairs[:, 0]] - C[pairs[:, 1]], axis=1).mean()
    w = (A[indices] / A.mean()) * np.exp(-((C[rows] - C[indices]) ** 2).sum(1) / (2 * sigma_s**2 * h**2))
    if sigma_r is not None:
        w = w * np.exp(-((S[rows] - S[indices]) ** 2).sum(1) / (2 * sigma_r**2))
    return sp.csr_matrix((w, indices, indptr), shape=(len(F), len(F)))


def test_ring_pairs_spread_a_symmetric_value_to_both_entries(noisy):
    V, F = noisy
    ctx = MeshContext(F, len(V))
    indptr, indices = ctx.face_ring(1)
    rows = MeshContext.rows_of(indptr)
    i, j, pos = ctx.ring_pairs(1)
    assert (i < j).all() and i.size * 2 + len(F) == indices.size
    ext = np.append(i * 100_000 + j, -1)  # a value that names its pair; the last slot is the diagonal's
    lo, hi = np.minimum(rows, indices), np.maximum(rows, indices)
    np.testing.assert_array_equal(ext[pos], np.where(rows == indices, -1, lo * 100_000 + hi))


@pytest.mark.parametrize("kind", ["bilateral", "guided", "smooth"])
@pytest.mark.parametrize("jit", ["1", "0"])
def test_float32_filters_match_the_float64_formula(noisy, kind, jit, monkeypatch):
    import meshlab_rnn.normal_filters as nf

    calls = _count_kernel_calls(_kernels_or_fail(), monkeypatch)
    monkeypatch.setenv("MESHLAB_RNN_JIT", jit)  # the compiled kernels and the numpy path
    monkeypatch.setattr(nf, "_JIT_MIN_NNZ", 0)
    V, F = noisy
    ctx = MeshContext(F, len(V))
    bank = FilterBank(V, ctx)
    N = face_normals(V, F)
    ref = N
    for _ in range(4):
        if kind == "smooth":
            W = _reference_weights(V, F, None, 1.0, None, ctx)
        elif kind == "bilateral":
            W = _reference_weights(V, F, ref, 1.0, 0.3, ctx)
        else:
            G = normalize_rows(_reference_weights(V, F, None, 1.0, None, ctx) @ ref)[0]
            W = _reference_weights(V, F, G, 1.0, 0.3, ctx)
        ref = normalize_rows(W @ ref)[0]
    if kind == "smooth":
        out = bank.smooth_steps(N, sigma_s=1.0, iterations=4)
    else:
        out = getattr(bank, kind)(N, sigma_s=1.0, sigma_r=0.3, iterations=4)
    assert out.dtype == np.float64
    np.testing.assert_allclose(out, ref, atol=2e-6)
    np.testing.assert_allclose(np.linalg.norm(out, axis=1), 1.0, atol=1e-12)
    # [jit=1] ran the compiled passes (one per iteration and filter), [jit=0] never did
    assert (len(calls) >= 4) if jit == "1" else calls == []


def test_filter_does_not_modify_float32_input(noisy):
    V, F = noisy
    bank = FilterBank(V, MeshContext(F, len(V)))
    N = face_normals(V, F).astype(np.float32)
    before = N.copy()
    bank.bilateral(N, sigma_s=1.0, sigma_r=0.3, iterations=2)
    bank.smooth_steps(N, sigma_s=1.0, iterations=2)
    np.testing.assert_array_equal(N, before)


def _reference_frames(bank, z, smooth, raw):
    """The frames as first written: full 3x3 voting tensor and full 3x3x3 third-moment tensor."""
    m = z.shape[0]
    W = sp.csr_matrix((bank.spatial(1.0).astype(np.float64), bank.indices, bank.indptr), shape=(m, m))
    T = np.asarray(W @ (smooth[:, :, None] * smooth[:, None, :]).reshape(m, 9)).reshape(m, 3, 3)
    e = np.linalg.eigh(T)[1][:, :, 1]
    x = normalize_rows(e - np.einsum("ij,ij->i", e, z)[:, None] * z)[0]
    R3 = (raw[:, :, None, None] * raw[:, None, :, None] * raw[:, None, None, :]).reshape(m, 27)
    skew = np.einsum("mabc,ma,mb,mc->m", np.asarray(W @ R3).reshape(m, 3, 3, 3), x, x, x)
    x *= np.where(skew < 0, -1.0, 1.0)[:, None]
    return np.stack([x, np.cross(z, x), z], axis=1), skew


def test_symmetric_moment_frames_match_full_tensors(noisy):
    V, F = noisy
    bank = FilterBank(V, MeshContext(F, len(V)))
    raw = bank.normals
    smooth = bank.smooth_steps(raw, sigma_s=1.0, iterations=2)
    z = bank.bilateral(raw, sigma_s=1.0, sigma_r=0.4, iterations=4)
    ref, skew = _reference_frames(bank, z, smooth, raw)
    out = _local_frames(bank, z, smooth, raw)
    clear = np.abs(skew) > 1e-9  # a zero skewness is a tie either way
    assert clear.mean() > 0.9
    np.testing.assert_allclose(out[clear], ref[clear], atol=1e-9)


def test_to_local_matches_einsum():
    rng = np.random.default_rng(0)
    frames = np.linalg.qr(rng.normal(size=(50, 3, 3)))[0]
    D = rng.normal(size=(50, 7, 3))
    np.testing.assert_allclose(to_local(frames, D), np.einsum("mij,mkj->mki", frames, D), atol=1e-14)


def test_sphere_filters_keep_clean_normals():
    V, F = icosphere(3)
    bank = FilterBank(V, MeshContext(F, len(V)))
    N = face_normals(V, F)
    np.testing.assert_allclose(bank.bilateral(N, sigma_s=1.0, sigma_r=0.2, iterations=3), N, atol=2e-2)


@pytest.mark.parametrize("pin, expected", [(True, "1"), (False, "2")])
def test_batch_workers_pin_blas_threads(pin, expected):
    code = ("import logging; from threadpoolctl import threadpool_info; import numpy; "
            f"from meshlab_rnn.batch import _quiet_worker_init; _quiet_worker_init(logging.WARNING, {pin}); "
            "print(max(i['num_threads'] for i in threadpool_info()))")
    env = {k: v for k, v in os.environ.items() if k in ("PATH", "PYTHONPATH", "HOME")}
    env.update(OMP_NUM_THREADS="2", OPENBLAS_NUM_THREADS="2")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, env=env)
    assert out.stdout.strip() == expected


@pytest.mark.parametrize("kind", ["bilateral", "guided", "smooth"])
def test_threaded_face_blocks_give_identical_results(noisy, kind, monkeypatch):
    import meshlab_rnn.normal_filters as nf

    V, F = noisy
    N = face_normals(V, F)

    def run():
        bank = FilterBank(V, MeshContext(F, len(V)))
        if kind == "smooth":
            return bank.smooth_steps(N, sigma_s=1.0, iterations=3)
        return getattr(bank, kind)(N, sigma_s=1.0, sigma_r=0.3, iterations=3)

    monkeypatch.setenv("MESHLAB_RNN_JIT", "0")  # the numpy path's face blocks
    monkeypatch.setenv("MESHLAB_RNN_THREADS", "1")
    one = run()
    monkeypatch.setattr(nf, "_THREAD_MIN_NNZ", 0)
    monkeypatch.setenv("MESHLAB_RNN_THREADS", "3")
    assert nf.filter_threads() == 3
    np.testing.assert_array_equal(run(), one)


@pytest.mark.parametrize("threads", ["1", "2"])
def test_general_pattern_path_matches_the_pair_path(noisy, threads, monkeypatch):
    import meshlab_rnn.normal_filters as nf

    V, F = noisy
    N = face_normals(V, F)
    monkeypatch.setenv("MESHLAB_RNN_JIT", "0")  # the numpy path's pair weights
    monkeypatch.setattr(nf, "_THREAD_MIN_NNZ", 0)
    monkeypatch.setenv("MESHLAB_RNN_THREADS", threads)
    pairs = FilterBank(V, MeshContext(F, len(V))).bilateral(N, sigma_s=1.0, sigma_r=0.3, iterations=3)
    monkeypatch.setattr(MeshContext, "ring_pairs", lambda self, k=1: None)  # as for a non-symmetric neighbourhood
    general = FilterBank(V, MeshContext(F, len(V))).bilateral(N, sigma_s=1.0, sigma_r=0.3, iterations=3)
    np.testing.assert_allclose(general, pairs, atol=1e-6)


# --- compiled kernels, shared banks, the block solver (issue 9, second round) --------------------


def _filtered(V, F, kind, N):
    bank = FilterBank(V, MeshContext(F, len(V)))
    if kind == "smooth":
        return bank.smooth_steps(N, sigma_s=1.0, iterations=3)
    return getattr(bank, kind)(N, sigma_s=1.0, sigma_r=0.3, iterations=3)


@pytest.mark.parametrize("kind", ["bilateral", "guided", "smooth"])
@pytest.mark.parametrize("threads", ["1", "2"])
def test_compiled_filters_match_the_numpy_path(noisy, kind, threads, monkeypatch):
    from meshlab_rnn import _jit
    import meshlab_rnn.normal_filters as nf

    calls = _count_kernel_calls(_kernels_or_fail(), monkeypatch)
    V, F = noisy
    N = face_normals(V, F)
    monkeypatch.setattr(nf, "_JIT_THREAD_MIN_NNZ", 0)
    monkeypatch.setattr(nf, "_JIT_MIN_NNZ", 0)
    monkeypatch.setenv("MESHLAB_RNN_THREADS", threads)
    compiled = _filtered(V, F, kind, N)
    assert calls, "the compiled path did not run"
    monkeypatch.setenv("MESHLAB_RNN_JIT", "0")
    assert _jit.kernels() is None
    np.testing.assert_allclose(compiled, _filtered(V, F, kind, N), atol=1e-6)


def test_compiled_filter_gives_zero_for_a_face_without_weight(monkeypatch):
    from meshlab_rnn import _jit

    k = _kernels_or_fail()
    indptr = np.array([0, 1, 2], np.int32)
    indices = np.array([0, 1], np.int32)
    ws = np.array([1.0, 0.0], np.float32)  # face 1 has no weight at all
    X = np.array([[0, 0, 2], [0, 3, 0]], np.float32)
    out = np.full_like(X, np.nan)
    k.spatial_pass(indptr, indices, ws, X, out, threads=1)
    np.testing.assert_array_equal(out, [[0, 0, 1], [0, 0, 0]])
    k.range_pass(indptr, indices, ws, X, X, np.float32(-1.0), out, threads=1)
    np.testing.assert_array_equal(out, [[0, 0, 1], [0, 0, 0]])


@pytest.mark.parametrize("failure", [ImportError("no numba"), RuntimeError("compile failed")])
def test_kernels_fall_back_to_numpy(failure, monkeypatch, caplog):
    from meshlab_rnn import _jit

    def broken():
        raise failure

    monkeypatch.setattr(_jit, "_state", {})
    monkeypatch.setattr(_jit, "_build", broken)
    with caplog.at_level("WARNING", logger="meshlab_rnn._jit"):
        assert _jit.kernels() is None
    # A missing numba is normal (an optional speed-up); a failed compile is worth a warning.
    assert ("compile failed" in caplog.text) == isinstance(failure, RuntimeError)


def test_a_failed_compile_fails_the_fast_path_tests(monkeypatch):
    # Issue 19: a broken build passed as "numba is not installed" (numba is a required dependency).
    from meshlab_rnn import _jit

    def broken():
        raise RuntimeError("compile failed")

    monkeypatch.setenv("MESHLAB_RNN_JIT", "1")
    monkeypatch.setattr(_jit, "_state", {})
    monkeypatch.setattr(_jit, "_build", broken)
    with pytest.raises(pytest.fail.Exception, match="the compile failed"):
        _kernels_or_fail()


def test_gaussian_chain_is_the_descriptors_sigma_inf_member(noisy):
    from meshlab_rnn.descriptors import DescriptorConfig, compute_descriptors

    V, F = noisy
    ctx = MeshContext(F, len(V))
    bank = FilterBank.for_mesh(V, ctx)
    N = bank.unit_normals
    # The chain read at powers of two equals the filter run checkpoint by checkpoint.
    ref, done = N, 0
    for cp in (1, 2, 4, 8, 16):
        ref = bank.smooth_steps(ref, sigma_s=1.0, iterations=cp - done)
        done = cp
        np.testing.assert_array_equal(bank.gaussian(cp), ref)
    np.testing.assert_array_equal(bank.gaussian(12), bank.smooth_steps(bank.gaussian(8), sigma_s=1.0, iterations=4))
    assert bank.gaussian(0) is N and not bank.gaussian(4).flags.writeable
    # The descriptor built on a fresh context (own bank, own loop) equals the one sharing the chain.
    cfg = DescriptorConfig(local_frame=False)
    shared = compute_descriptors(V, F, context=ctx, config=cfg).features
    fresh = compute_descriptors(V, F, config=cfg).features
    np.testing.assert_array_equal(shared, fresh)


def test_filter_bank_is_shared_only_for_the_same_vertices(noisy):
    V, F = noisy
    ctx = MeshContext(F, len(V))
    bank = FilterBank.for_mesh(V, ctx)
    assert FilterBank.for_mesh(V.copy(), ctx) is bank  # same values, another array
    assert FilterBank.for_mesh(V, ctx, scale=bank.scale) is bank
    assert FilterBank.for_mesh(V, ctx, scale=2 * bank.scale) is not bank
    assert FilterBank.for_mesh(V, ctx).scale == bank.scale  # an explicit scale's bank never serves the default
    moved = V.copy()
    moved[0, 0] += 1e-9
    other = FilterBank.for_mesh(moved, ctx)
    assert other is not bank and FilterBank.for_mesh(moved, ctx) is other
    V_before = V.copy()
    moved[:] = 0.0  # the cache holds its own copy: changing the caller's array cannot fake a hit
    assert FilterBank.for_mesh(2 * V, ctx) is not other
    np.testing.assert_array_equal(V, V_before)


def test_block_solver_matches_a_dense_least_squares_solve():
    from meshlab_rnn.vertex_update import solve_vertices

    V, F = icosphere(2)
    rng = np.random.default_rng(3)
    Vn = V + 0.02 * rng.standard_normal(V.shape)
    N = face_normals(V, F)
    fid = 0.05
    # Dense normal equations of sum_k sum_(i,j in f_k) (n_k . (v_i - v_j))^2 + fid sum_i |F_i| |v_i - Vn_i|^2.
    n = len(V)
    rows = []
    for k, f in enumerate(F):
        for a, b in ((0, 1), (1, 2), (2, 0)):
            r = np.zeros(3 * n)
            r[3 * f[a] : 3 * f[a] + 3] = N[k]
            r[3 * f[b] : 3 * f[b] + 3] = -N[k]
            rows.append(r)
    A = np.array(rows)
    w = fid * np.repeat(np.bincount(F.ravel(), minlength=n), 3)
    x = np.linalg.solve(A.T @ A + np.diag(w), w * Vn.ravel()).reshape(n, 3)
    np.testing.assert_allclose(solve_vertices(Vn, F, N, fidelity=fid, tol=1e-12), x, atol=1e-8)


def test_edge_weighted_solve_matches_a_dense_least_squares_solve():
    """Issue 25: sum_k sum_e w_e (n_k . (v_i - v_j))^2 + fid sum_i s_i |v_i - Vn_i|^2, w_e = (|e| / median)^-2
    of the anchor, s_i half the sum of the weights of vertex i's edge terms."""
    from meshlab_rnn.vertex_update import solve_vertices

    V, F = icosphere(2)
    rng = np.random.default_rng(4)
    V = V * np.array([3.0, 1.0, 0.3])  # stretched: the edge lengths differ
    Vn = V + 0.02 * rng.standard_normal(V.shape)
    N = face_normals(V, F)
    fid = 0.05
    n = len(V)
    L2 = [np.sum((Vn[f[b]] - Vn[f[a]]) ** 2) for f in F for a, b in ((0, 1), (1, 2), (2, 0))]
    med = np.median(L2)
    rows, stiff = [], np.zeros(n)
    for k, f in enumerate(F):
        for a, b in ((0, 1), (1, 2), (2, 0)):
            we = med / np.sum((Vn[f[b]] - Vn[f[a]]) ** 2)
            r = np.zeros(3 * n)
            r[3 * f[a] : 3 * f[a] + 3] = np.sqrt(we) * N[k]
            r[3 * f[b] : 3 * f[b] + 3] = -np.sqrt(we) * N[k]
            rows.append(r)
            stiff[[f[a], f[b]]] += 0.5 * we
    A = np.array(rows)
    w = fid * np.repeat(stiff, 3)
    x = np.linalg.solve(A.T @ A + np.diag(w), w * Vn.ravel()).reshape(n, 3)
    np.testing.assert_allclose(solve_vertices(Vn, F, N, fidelity=fid, edge_weight=1.0, tol=1e-12), x, atol=1e-8)


def test_vertex_block_corners_put_each_corner_pair_in_its_slot():
    F = np.array([[0, 1, 2], [0, 2, 3]])
    ctx = MeshContext(F, 5)
    indptr, indices, _, assembly = ctx.vertex_blocks
    pairs = [(i, int(j)) for i in range(5) for j in indices[indptr[i] : indptr[i + 1]]]
    C = ctx.vertex_block_corners
    assert C.shape == (len(pairs), 18)
    c = np.arange(1.0, 19.0)  # the value of face k, corners p, q at 9 k + 3 p + q
    got = dict(zip(pairs, C @ c))
    expect = {pr: 0.0 for pr in pairs}
    for k, f in enumerate(F):
        for p in range(3):
            for q in range(3):
                expect[(int(f[p]), int(f[q]))] += c[9 * k + 3 * p + q]
    assert got == expect
    # the per-face assembly is the corner one with 2 on the diagonal pairs and -1 off it
    per_pair = np.where(np.eye(3, dtype=bool).ravel(), 2.0, -1.0)
    w = np.array([1.0, 10.0])
    np.testing.assert_array_equal(C @ np.kron(w, per_pair), assembly @ w)


def test_vertex_blocks_pattern():
    F = np.array([[0, 1, 2], [0, 2, 3]])
    ctx = MeshContext(F, 5)  # vertex 4 has no face
    indptr, indices, diag, assembly = ctx.vertex_blocks
    pairs = [(i, int(j)) for i in range(5) for j in indices[indptr[i] : indptr[i + 1]]]
    assert set(pairs) == {(i, i) for i in range(5)} | {(a, b) for f in F for a in f for b in f if a != b}
    assert len(pairs) == len(set(pairs)) and [int(indices[d]) for d in diag] == list(range(5))
    # assembly @ w: 2 w_k on each corner's diagonal, -w_k on each ordered corner pair of face k.
    w = np.array([1.0, 10.0])
    got = dict(zip(pairs, assembly @ w))
    expect = {pr: 0.0 for pr in pairs}
    for k, f in enumerate(F):
        for a in f:
            for b in f:
                expect[(a, b)] += 2 * w[k] if a == b else -w[k]
    assert got == expect


def test_denoise_validates_the_vertices_once_per_array(noisy, monkeypatch):
    import meshlab_rnn.geometry as geo
    from meshlab_rnn.models import load_model

    V, F = noisy
    model = load_model()
    # the input, each stage's mesh of every specialist that runs, and the mixture's blended anchor mesh
    experts = list(model.experts.values()) if model.gate is not None else [model.experts[model.route(V, F)[0]]]
    n_meshes = 1 + sum(e.n_stages - 1 if e.stage_vertex_iterations else 0 for e in experts) + (model.gate is not None)
    seen = []
    real = geo.check_vertices
    monkeypatch.setattr(geo, "check_vertices", lambda X, **kw: seen.append(1) or real(X, **kw))
    out = model.denoise(V, F)
    # once per vertex array (check_mesh validates the input's V and F at the entry), not once per function
    assert 1 <= len(seen) <= n_meshes
    assert out.flags.writeable and not np.shares_memory(out, V)


def test_trusted_view_is_read_only_and_checked_once():
    V, F = box(3)
    ctx = MeshContext(F, len(V))
    T = ctx.trust(V)
    assert not T.flags.writeable and ctx.check_vertices(T) is T and ctx.trust(T) is T
    assert ctx.check_vertices(V) is not T  # the caller's own (writable) array is still checked
    from meshlab_rnn.validation import MeshValidationError

    bad = V.copy()
    bad[0, 0] = np.nan
    with pytest.raises(MeshValidationError):
        ctx.trust(bad)


_LAYER_SCRIPT = r"""
import sys, threading
import numba
import numpy as np
before = numba.config.THREADING_LAYER
from meshlab_rnn import _jit
import meshlab_rnn._filter_kernels  # noqa: F401
assert numba.config.THREADING_LAYER == before, (before, numba.config.THREADING_LAYER)
k = _jit.kernels()
assert k is not None
layer = numba.threading_layer()
serial = not isinstance(k._guard, type(__import__("contextlib").nullcontext()))
indptr = np.arange(0, 2001, 2, dtype=np.int32)
indices = np.repeat(np.arange(1000, dtype=np.int32), 2)
ws = np.ones(2000, np.float32)
X = np.tile(np.float32([0, 0, 2]), (1000, 1))
errors = []
def work():
    for _ in range(20):
        out = np.zeros_like(X)
        k.spatial_pass(indptr, indices, ws, X, out, threads=2)
        if not np.array_equal(out, np.tile(np.float32([0, 0, 1]), (1000, 1))):
            errors.append("wrong")
ts = [threading.Thread(target=work) for _ in range(4)]
[t.start() for t in ts]
[t.join() for t in ts]
print(before, layer, serial, len(errors))
"""


@pytest.mark.parametrize("layer", [None, "workqueue"])
def test_importing_the_kernels_leaves_numbas_threading_layer_alone(layer):
    # Issue 19: _filter_kernels set numba.config.THREADING_LAYER = "threadsafe" for the whole process.
    _kernels_or_fail()
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_THREADING_LAYER"}
    if layer:
        env["NUMBA_THREADING_LAYER"] = layer
    r = subprocess.run([sys.executable, "-c", _LAYER_SCRIPT], capture_output=True, text=True, env=env, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    before, used, serial, errors = r.stdout.split()
    assert before == (layer or "default") and errors == "0"
    # the one layer that is not thread-safe is used one call at a time; the others run concurrently
    assert serial == str(used == "workqueue")
    if layer:
        assert used == "workqueue"


def test_only_numbas_tbb_notice_is_hidden(monkeypatch):
    # Issue 19: _jit suppressed every warning around the import and the first compile.
    import warnings

    from meshlab_rnn import _jit

    _kernels_or_fail()

    def smoke(k):
        warnings.warn("The TBB threading layer requires TBB version 2021 update 6 or later", UserWarning)
        # numba 0.68 writes it in ANSI bold (issue 24: that form reached every user's terminal)
        warnings.warn("\x1b[1mThe TBB threading layer requires TBB version 2021 update 6 or later\x1b[0m", UserWarning)
        warnings.warn("something the user should see", UserWarning)

    monkeypatch.setattr(_jit, "_state", {})
    monkeypatch.setattr(_jit, "_smoke", smoke)
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        assert _jit.kernels() is not None
    assert [str(w.message) for w in seen] == ["something the user should see"]


def test_output_is_bit_identical_for_any_blas_and_filter_thread_count(monkeypatch):
    # Issue 19: the output moved with the BLAS thread count (3e-14 here, on 2 cores), so a local
    # `--jobs 1` run and a cluster worker (one BLAS thread) differed in the last bits.
    from threadpoolctl import threadpool_info, threadpool_limits

    from meshlab_rnn.models import load_model

    model = load_model()
    V, F = icosphere(5)  # 20k faces: large enough for BLAS to split its products over threads
    Vn = gaussian_noise(V, F, level=0.3, seed=1)
    outs = []
    for blas, filters in ((1, "1"), (2, "2"), (None, "1")):
        monkeypatch.setenv("MESHLAB_RNN_THREADS", filters)
        if blas is None:
            outs.append(model.denoise(Vn, F))
            continue
        with threadpool_limits(limits=blas, user_api="blas"):
            before = [i["num_threads"] for i in threadpool_info()]
            outs.append(model.denoise(Vn, F))
            assert [i["num_threads"] for i in threadpool_info()] == before  # the caller's setting is restored
    for out in outs[1:]:
        np.testing.assert_array_equal(out, outs[0])


def test_numba_on_and_off_agree_to_float32_rounding(monkeypatch):
    # The guarantee across MESHLAB_RNN_JIT is float32 rounding of the filters, not identical bits
    # (docs/cluster.md): exp may differ in the last bit between numba and numpy.
    from meshlab_rnn.models import load_model

    _kernels_or_fail()
    import meshlab_rnn.normal_filters as nf

    monkeypatch.setattr(nf, "_JIT_MIN_NNZ", 0)
    model = load_model()
    V, F = icosphere(3)
    Vn = gaussian_noise(V, F, level=0.3, seed=1)
    on = model.denoise(Vn, F)
    monkeypatch.setenv("MESHLAB_RNN_JIT", "0")
    off = model.denoise(Vn, F)
    diag = np.linalg.norm(np.ptp(Vn, axis=0))
    assert np.abs(on - off).max() <= 1e-7 * diag
