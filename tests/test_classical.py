"""BNF / GNF baselines lower the error of noisy meshes."""

import numpy as np
import pytest

from meshlab_rnn import MeshValidationError
from meshlab_rnn.classical import denoise_bnf, denoise_gnf
from meshlab_rnn.geometry import MeshContext
from meshlab_rnn.metrics import mean_angular_error
from meshlab_rnn.noise import gaussian_noise

from conftest import box, icosphere

DENOISERS = [denoise_bnf, denoise_gnf]
ids = ["bnf", "gnf"]


@pytest.fixture(scope="module")
def noisy_box():
    V, F = box(12)
    return V, F, gaussian_noise(V, F, level=0.2, seed=11)


@pytest.fixture(scope="module")
def noisy_sphere():
    V, F = icosphere(3)
    return V, F, gaussian_noise(V, F, level=0.2, seed=12)


@pytest.mark.parametrize("fn, factor", [(denoise_bnf, 0.2), (denoise_gnf, 0.9)], ids=ids)
def test_box_mae_drops(fn, factor, noisy_box):
    # GNF's Eq 5 guidance blurs the cube's sharp edges, so on a coarse box it gains much less than BNF
    V, F, Vn = noisy_box
    before = mean_angular_error(Vn, F, V)
    after = mean_angular_error(fn(Vn, F), F, V)
    assert after < factor * before


@pytest.mark.parametrize("fn", DENOISERS, ids=ids)
def test_sphere_mae_drops(fn, noisy_sphere):
    V, F, Vn = noisy_sphere
    before = mean_angular_error(Vn, F, V)
    after = mean_angular_error(fn(Vn, F), F, V)
    assert after < 0.5 * before


def test_bnf_keeps_box_edges_better_than_gnf(noisy_box):
    # documents the Eq 5 guidance (a Gaussian-weighted mean normal) blurring sharp CAD edges
    V, F, Vn = noisy_box
    assert mean_angular_error(denoise_bnf(Vn, F), F, V) < mean_angular_error(denoise_gnf(Vn, F), F, V)


@pytest.mark.parametrize("fn", DENOISERS, ids=ids)
def test_zero_iterations_identity_and_no_mutation(fn, noisy_sphere):
    V, F, Vn = noisy_sphere
    Vc, Fc = Vn.copy(), F.copy()
    out = fn(Vn, F, normal_iterations=0, vertex_iterations=0)
    np.testing.assert_array_equal(out, Vn)
    assert not np.shares_memory(out, Vn)
    ctx = MeshContext.from_mesh(Vn, F)
    np.testing.assert_array_equal(fn(Vn, F, context=ctx, normal_iterations=2, vertex_iterations=2),
                                  fn(Vn, F, normal_iterations=2, vertex_iterations=2))
    np.testing.assert_array_equal(Vn, Vc)
    np.testing.assert_array_equal(F, Fc)


@pytest.mark.parametrize("fn", DENOISERS, ids=ids)
def test_clean_mesh_nearly_unchanged(fn):
    V, F = icosphere(2)
    out = fn(V, F)
    assert mean_angular_error(out, F, V) < 1.0
    assert np.abs(np.linalg.norm(out, axis=1) - 1).max() < 0.02


@pytest.mark.parametrize("fn", DENOISERS, ids=ids)
@pytest.mark.parametrize("kwargs", [{"sigma_r": 0}, {"sigma_s": -1}, {"normal_iterations": -1},
                                    {"vertex_iterations": 0.5}, {"ring": 0}])
def test_bad_parameters(fn, kwargs):
    V, F = icosphere(1)
    with pytest.raises(MeshValidationError):
        fn(V, F, **kwargs)


@pytest.mark.parametrize("fn", DENOISERS, ids=ids)
def test_degenerate_faces_no_nan(fn):
    V, F = icosphere(2)
    n = len(V)
    V = np.vstack([V, [[5.0, 5.0, 0.0], [6.0, 6.0, 0.0], [7.0, 7.0, 0.0]]])
    F = np.vstack([F, [[n, n + 1, n + 2]], [[0, 0, 1]]])
    out = fn(V, F)
    assert np.isfinite(out).all()
