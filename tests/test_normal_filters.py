"""Bilateral (Eq 3) and guided (Eq 4-5) normal filters on meshes with known answers."""

import math

import numpy as np
import pytest

from meshlab_rnn import MeshValidationError, _jit
from meshlab_rnn.geometry import MeshContext, face_normals, normalize_rows
from meshlab_rnn.metrics import normal_angular_errors
from meshlab_rnn.normal_filters import FilterBank, bilateral_normals, guided_normals

from conftest import box, grid, icosphere, noisy_normals, rotation

FILTERS = [bilateral_normals, guided_normals]
ids = ["bilateral", "guided"]


def _plane_mae(N):
    return normal_angular_errors(N, np.tile([0.0, 0.0, 1.0], (len(N), 1))).mean()


@pytest.mark.parametrize("filt", FILTERS, ids=ids)
def test_noisy_plane_filtered_toward_plane_normal(filt):
    V, F = grid(16)
    N0 = noisy_normals(face_normals(V, F), 0.15, seed=1)
    before = _plane_mae(N0)
    out = filt(V, F, normals=N0, sigma_r=0.5, iterations=20)
    after = _plane_mae(out)
    assert before > 5.0
    assert after < 0.25 * before
    np.testing.assert_allclose(np.linalg.norm(out, axis=1), 1.0, atol=1e-6)


@pytest.mark.parametrize("filt", FILTERS, ids=ids)
def test_noisy_vertices_plane(filt):
    # noise in the geometry itself (normals taken from V)
    V, F = grid(16)
    rng = np.random.default_rng(3)
    Vn = V.copy()
    Vn[:, 2] += 0.01 * rng.standard_normal(len(V))
    before = _plane_mae(face_normals(Vn, F))
    after = _plane_mae(filt(Vn, F, sigma_r=0.5, iterations=20))
    assert after < 0.3 * before


@pytest.mark.parametrize("filt", FILTERS, ids=ids)
def test_tiny_sigma_r_and_zero_iterations_leave_normals(filt):
    V, F = icosphere(2)
    N0 = noisy_normals(face_normals(V, F), 0.1, seed=2)
    np.testing.assert_allclose(filt(V, F, normals=N0, iterations=0), N0, atol=1e-12)
    np.testing.assert_allclose(filt(V, F, normals=N0, sigma_r=1e-4, iterations=5), N0, atol=1e-6)
    # extreme sigmas neither overflow nor produce NaN / zero rows
    with np.errstate(over="raise", invalid="raise", divide="raise"):
        for s in (1e-30, 1e-200):
            np.testing.assert_allclose(filt(V, F, normals=N0, sigma_r=s, iterations=2), N0, atol=1e-6)
        out = filt(V, F, normals=N0, sigma_s=1e200, iterations=2)
    assert np.isfinite(out).all()


def test_tiny_sigma_r_guided_on_geometry():
    V, F = icosphere(2)
    N0 = face_normals(V, F)
    np.testing.assert_allclose(guided_normals(V, F, iterations=0), N0, atol=1e-12)


@pytest.mark.parametrize("filt", FILTERS, ids=ids)
def test_clean_plane_is_fixed_point(filt):
    V, F = grid(8)
    out = filt(V, F)
    np.testing.assert_allclose(out, face_normals(V, F), atol=1e-6)


@pytest.mark.parametrize("filt", FILTERS, ids=ids)
def test_clean_sphere_nearly_fixed(filt):
    V, F = icosphere(3)
    out = filt(V, F, iterations=5)
    err = normal_angular_errors(out, face_normals(V, F))
    assert err.max() < 1.0  # ring-1 smoothing of a 5k-face sphere moves normals by well under a degree


def test_cube_sharp_edges_survive_bilateral():
    # clean cube: faces adjacent across a 90 degree edge get range weight exp(-2/(2*0.35^2)) ~ 3e-4.
    # (The guided filter with the Eq 5 guidance, a Gaussian-weighted mean normal, blurs these edges:
    # the guidance itself is averaged across them. That is a known limitation, not tested as a feature.)
    V, F = box(4)
    out = bilateral_normals(V, F, iterations=10)
    err = normal_angular_errors(out, face_normals(V, F))
    assert err.max() < 2.0


@pytest.mark.parametrize("filt", FILTERS, ids=ids)
def test_rotation_equivariance(filt):
    V, F = icosphere(2)
    rng = np.random.default_rng(5)
    V = V + 0.02 * rng.standard_normal(V.shape)
    R = rotation((0.3, -1.0, 2.0), 1.1)
    a = filt(V, F, iterations=5)
    b = filt(V @ R.T, F, iterations=5)
    np.testing.assert_allclose(b, a @ R.T, atol=2e-5)


@pytest.mark.parametrize("filt", FILTERS, ids=ids)
def test_scale_and_translation_invariance(filt):
    V, F = icosphere(2)
    rng = np.random.default_rng(6)
    V = V + 0.02 * rng.standard_normal(V.shape)
    a = filt(V, F, iterations=5)
    np.testing.assert_allclose(filt(V * 37.5, F, iterations=5), a, atol=2e-5)
    np.testing.assert_allclose(filt(V * 1e-3 + [100.0, -5.0, 2.0], F, iterations=5), a, atol=2e-4)


@pytest.mark.parametrize("filt", FILTERS, ids=ids)
def test_inputs_not_mutated(filt):
    V, F = icosphere(2)
    N = noisy_normals(face_normals(V, F), 0.1)
    ctx = MeshContext.from_mesh(V, F)
    V0, F0, N0 = V.copy(), F.copy(), N.copy()
    out = filt(V, F, normals=N, iterations=3, context=ctx)
    out0 = filt(V, F, normals=N, iterations=0)
    np.testing.assert_array_equal(V, V0)
    np.testing.assert_array_equal(F, F0)
    np.testing.assert_array_equal(N, N0)
    assert not np.shares_memory(out, N) and not np.shares_memory(out0, N)


@pytest.mark.parametrize("filt", FILTERS, ids=ids)
def test_context_reuse_matches(filt):
    V, F = icosphere(2)
    ctx = MeshContext.from_mesh(V, F)
    np.testing.assert_array_equal(filt(V, F, context=ctx, iterations=3), filt(V, F, iterations=3))
    W, G = grid(3)
    with pytest.raises(MeshValidationError, match="context"):
        filt(W, G, context=ctx)


@pytest.mark.parametrize("filt", FILTERS, ids=ids)
def test_ring_and_scale_options(filt):
    V, F = icosphere(2)
    rng = np.random.default_rng(7)
    V = V + 0.03 * rng.standard_normal(V.shape)
    r1 = filt(V, F, iterations=3, ring=1)
    r2 = filt(V, F, iterations=3, ring=2)
    assert not np.allclose(r1, r2)
    from meshlab_rnn.geometry import mean_centroid_distance

    s = mean_centroid_distance(V, F)
    np.testing.assert_allclose(filt(V, F, iterations=3, scale=s), r1, atol=1e-6)


@pytest.mark.parametrize("filt", FILTERS, ids=ids)
@pytest.mark.parametrize(
    "kwargs, name",
    [
        ({"sigma_r": 0}, "sigma_r"),
        ({"sigma_r": -1.0}, "sigma_r"),
        ({"sigma_s": 0.0}, "sigma_s"),
        ({"sigma_s": np.nan}, "sigma_s"),
        ({"iterations": -1}, "iterations"),
        ({"iterations": 2.0}, "iterations"),
        ({"ring": 0}, "ring"),
        ({"scale": -1.0}, "scale"),
        ({"normals": np.zeros((3, 3))}, "normals"),
        ({"normals": np.full((80, 3), np.nan)}, "normals"),
    ],
)
def test_bad_parameters(filt, kwargs, name):
    V, F = icosphere(1)
    with pytest.raises(MeshValidationError, match=name):
        filt(V, F, **kwargs)


@pytest.mark.parametrize("filt", FILTERS, ids=ids)
def test_degenerate_faces_no_nan(filt):
    V, F = grid(4)
    V = np.vstack([V, [[5.0, 5.0, 0.0], [6.0, 6.0, 0.0], [7.0, 7.0, 0.0]]])
    n = len(V)
    F = np.vstack([F, [[n - 3, n - 2, n - 1]], [[0, 0, 1]]])
    out = filt(V, F)
    assert not np.isnan(out).any()
    # the isolated collinear face has no valid neighbour: it stays zero
    np.testing.assert_array_equal(out[-2], 0.0)
    # the repeated-index face sits among valid faces and takes their normal
    np.testing.assert_allclose(out[-1], [0.0, 0.0, 1.0], atol=1e-6)
    np.testing.assert_allclose(out[:-2], np.tile([0.0, 0.0, 1.0], (len(F) - 2, 1)), atol=1e-6)


def test_filter_bank_shared_across_sigmas():
    V, F = icosphere(2)
    ctx = MeshContext.from_mesh(V, F)
    bank = FilterBank(V, ctx)
    N = bank.normals
    a = bank.bilateral(N, sigma_s=1.0, sigma_r=0.35, iterations=3)
    np.testing.assert_allclose(a, bilateral_normals(V, F, iterations=3), atol=1e-12)
    g = bank.guided(N, sigma_s=2.0, sigma_r=0.35, iterations=3)
    np.testing.assert_allclose(g, guided_normals(V, F, sigma_s=2.0, iterations=3), atol=1e-12)
    assert bank.spatial(1.0) is bank.spatial(1.0)
    sm = bank.smooth(N, 1.0)
    np.testing.assert_allclose(np.linalg.norm(sm, axis=1), 1.0, atol=1e-6)


@pytest.mark.parametrize("kind", ["bilateral", "guided"])
def test_zero_iterations_return_a_copy_not_the_callers_array(kind):
    # Issue 19: FilterBank.bilateral(iterations=0) returned the caller's own array (an alias).
    V, F = icosphere(1)
    bank = FilterBank(V, MeshContext(F, len(V)))
    N = face_normals(V, F)
    out = getattr(bank, kind)(N, sigma_s=1.0, sigma_r=0.3, iterations=0)
    assert out is not N and not np.shares_memory(out, N) and out.dtype == np.float64
    np.testing.assert_array_equal(out, N)
    out[:] = 0.0
    assert np.abs(N).max() > 0  # writing the result leaves the input alone


@pytest.mark.parametrize("kind", ["bilateral", "guided"])
def test_chain_is_the_stepwise_filter_and_is_kept_only_when_asked(kind):
    V, F = noisy_normals_mesh()
    ctx = MeshContext.from_mesh(V, F)
    bank = FilterBank(V, ctx)
    step = getattr(bank, kind)
    N, done, expected = bank.unit_normals, 0, []
    for cp in (1, 2, 4):
        N = step(N, sigma_s=1.0, sigma_r=0.3, iterations=cp - done)
        expected.append(N)
        done = cp
    first = bank.chain(kind, (1, 2, 4), sigma_s=1.0, sigma_r=0.3)
    for a, b in zip(first[:-1], expected):
        assert a.dtype == np.float32  # kept in float32: the float64 read-off rounded, what the next pass reads
        np.testing.assert_array_equal(a, b.astype(np.float32))  # the same passes: the same bits
    assert first[-1].dtype == np.float64  # the last one also in float64 (the local frame's default z axis)
    np.testing.assert_array_equal(first[-1], expected[-1])
    assert bank.chain(kind, (1, 2, 4), sigma_s=1.0, sigma_r=0.3) is not first  # not kept by default
    bank.keep_chains = True
    kept = bank.chain(kind, (1, 2, 4), sigma_s=1.0, sigma_r=0.3)
    assert bank.chain(kind, (1, 2, 4), sigma_s=1.0, sigma_r=0.3) is kept
    assert all(not a.flags.writeable for a in kept)
    with pytest.raises(MeshValidationError, match="increasing"):
        bank.chain(kind, (2, 2), sigma_s=1.0, sigma_r=0.3)
    with pytest.raises(MeshValidationError, match="kind"):
        bank.chain("median", (1,), sigma_s=1.0, sigma_r=0.3)


def test_chains_prefetched_side_by_side_equal_the_sequential_ones():
    V, F = noisy_normals_mesh()
    requests = [("guided", (1, 2, 4), 1.0, 0.2), ("guided", (1, 2, 4), 1.0, 0.4), ("bilateral", (1, 3), 1.0, 0.3),
                ("guided", (1, 2, 4), 1.0, 0.2)]  # a repeated request is computed once
    banks = []
    for threads in (1, 2):
        bank = FilterBank(V, MeshContext.from_mesh(V, F))
        bank.prefetch_chains(requests, threads=threads)
        assert bank.keep_chains and len(bank._range_chains) == 3
        banks.append(bank)
    for key, chain in banks[0]._range_chains.items():
        for a, b in zip(chain, banks[1]._range_chains[key]):
            np.testing.assert_array_equal(a, b)


def test_a_pinned_bank_outlives_other_geometries_until_released():
    V, F = icosphere(2)
    ctx = MeshContext.from_mesh(V, F)
    pinned = FilterBank.pin(V, ctx)
    V2 = V * 1.01
    other = FilterBank.for_mesh(V2, ctx)  # replaces the context's one cached bank...
    assert other is not pinned and FilterBank.for_mesh(V2, ctx) is other
    assert FilterBank.for_mesh(V, ctx) is pinned  # ...but not the pinned one
    FilterBank.release(ctx)
    assert FilterBank.for_mesh(V, ctx) is not pinned


def test_column_by_column_product_is_the_matrix_product_to_the_bit():
    import scipy.sparse as sp

    from meshlab_rnn.normal_filters import columnwise_product

    rng = np.random.default_rng(0)
    W = sp.random(300, 300, density=0.05, random_state=1, format="csr", dtype=np.float32)
    X = rng.standard_normal((300, 3)).astype(np.float32)
    np.testing.assert_array_equal(columnwise_product(W, X), W @ X)


def test_thread_share_sets_the_calling_threads_filter_threads_only():
    import threading

    from meshlab_rnn.normal_filters import filter_threads, thread_share

    outer = filter_threads()
    seen = {}
    with thread_share(1):
        assert filter_threads() == 1
        t = threading.Thread(target=lambda: seen.setdefault("other", filter_threads()))
        t.start()
        t.join()
    assert seen["other"] == outer and filter_threads() == outer


def noisy_normals_mesh():
    """A noisy icosphere: filter chains on it differ from pass to pass."""
    V, F = icosphere(3)
    rng = np.random.default_rng(7)
    return V + 0.01 * rng.standard_normal(V.shape), F


def test_row_blocks_build_the_pair_table_only_for_the_range_weights():
    # The compiled filters and the local frames split rows without the ring's pair table (0.5 GB at 1M faces).
    V, F = box(4)
    ctx = MeshContext(F, len(V))
    bank = FilterBank(V, ctx)
    ctx._ring_pairs.clear()
    blocks = bank.pair_blocks(3)
    assert 1 not in ctx._ring_pairs and all(b[4] == b[5] == 0 for b in blocks)
    assert blocks[0][0] == 0 and blocks[-1][1] == ctx.n_faces and blocks[-1][3] == bank.indices.size
    with_pairs = bank.pair_blocks(3, pairs=True)
    assert 1 in ctx._ring_pairs and [b[:4] for b in with_pairs] == [b[:4] for b in blocks]
    assert with_pairs[-1][5] == ctx.ring_pairs(1)[0].size


@pytest.mark.parametrize("compiled", [False, True], ids=["numpy", "numba"])
@pytest.mark.parametrize("kind", ["bilateral", "guided"])
def test_fused_chains_of_several_sigmas_equal_the_sigma_by_sigma_filters(kind, compiled, monkeypatch):
    """Issue 24: one sweep for every sigma (FilterBank.chains) gives each sigma's stepwise result to the bit,
    from the mesh's own normals or from others, the Gaussian (sigma_r = inf) among them, with filter threads too."""
    from meshlab_rnn import normal_filters

    if compiled and _jit.kernels() is None:
        pytest.skip("the compiled kernels are unavailable here")
    monkeypatch.setattr(normal_filters, "_JIT_MIN_NNZ", 0 if compiled else 10**12)
    monkeypatch.setattr(normal_filters, "_JIT_THREAD_MIN_NNZ", 0)
    monkeypatch.setenv("MESHLAB_RNN_THREADS", "2")
    V, F = noisy_normals_mesh()
    bank = FilterBank(V, MeshContext.from_mesh(V, F))
    other = normalize_rows(bank.unit_normals + np.random.default_rng(3).normal(scale=0.2, size=bank.unit_normals.shape))[0]
    sigmas, cps = (0.2, 0.45, math.inf), (1, 2, 5)
    for start in (None, other):
        fused = bank.chains(kind, cps, sigma_s=1.3, sigma_rs=sigmas, normals=start, exact=[(math.inf, 1), (0.2, 2)])
        wide = {(math.inf, 1), (0.2, 2)} | ({(0.2, 5), (0.45, 5)} if start is None else set())
        assert len(fused) == len(sigmas) and all(len(c) == len(cps) for c in fused)
        for sr, chain in zip(sigmas, fused):
            N, done = bank.unit_normals if start is None else start, 0
            for cp, got in zip(cps, chain):
                if math.isinf(sr):
                    N = bank.smooth_steps(N, sigma_s=1.3, iterations=cp - done)
                else:
                    N = getattr(bank, kind)(N, sigma_s=1.3, sigma_r=sr, iterations=cp - done)
                done = cp
                if (sr, cp) in wide:  # asked for in float64 (from the own normals: every last one too)
                    assert got.dtype == np.float64
                    np.testing.assert_array_equal(got, N)
                else:
                    assert got.dtype == np.float32
                    np.testing.assert_array_equal(got, N.astype(np.float32))
                assert not got.flags.writeable
    with pytest.raises(MeshValidationError, match="sigma_r"):
        bank.chains(kind, cps, sigma_s=1.0, sigma_rs=(0.2, -1.0))
