"""Spatially correlated noise (issue 23): white at length 0, correlated as documented, RMS kept."""

import numpy as np
import pytest

from meshlab_rnn import MeshValidationError
from meshlab_rnn.geometry import mean_edge_length, vertex_normals
from meshlab_rnn.noise import correlated_field, gaussian_noise

from conftest import icosphere


def _neighbour_correlation(V, F, x, d):
    """Correlation of ``x`` between vertex pairs about ``d`` mean edges apart (within 10%)."""
    from scipy.spatial import cKDTree

    h = mean_edge_length(V, F)
    pairs = cKDTree(V).query_pairs(1.1 * d * h, output_type="ndarray")
    dist = np.linalg.norm(V[pairs[:, 0]] - V[pairs[:, 1]], axis=1)
    pairs = pairs[dist > 0.9 * d * h]
    return float(np.corrcoef(x[pairs[:, 0]], x[pairs[:, 1]])[0, 1])


@pytest.fixture(scope="module")
def sheet():
    return icosphere(5)  # 10,242 nearly regular vertices


def test_length_zero_is_the_white_noise_bit_for_bit():
    V, F = icosphere(3)
    white = gaussian_noise(V, F, level=0.3, seed=5)
    np.testing.assert_array_equal(gaussian_noise(V, F, level=0.3, seed=5, correlation_length=0.0), white)
    # the same draws as before correlation existed: the normal times one standard normal per vertex
    rng = np.random.default_rng(5)
    expected = V + vertex_normals(V, F) * (0.3 * mean_edge_length(V, F) * rng.standard_normal(V.shape[0]))[:, None]
    np.testing.assert_allclose(white, expected, atol=1e-12)


@pytest.mark.parametrize("length", [2.0, 4.0])
def test_correlation_follows_the_squared_exponential_law(sheet, length):
    V, F = sheet
    x = correlated_field(V, F, length=length, seed=1)
    for d in (1.0, 2.0):
        expected = np.exp(-d * d / (2 * length * length))
        assert _neighbour_correlation(V, F, x, d) == pytest.approx(expected, abs=0.12)
    # far beyond the length the field decorrelates
    assert abs(_neighbour_correlation(V, F, x, 4 * length)) < 0.15


def test_white_field_is_uncorrelated_and_longer_lengths_correlate_more(sheet):
    V, F = sheet
    r = [_neighbour_correlation(V, F, correlated_field(V, F, length=L, seed=2), 2.0) for L in (0.0, 1.0, 3.0, 6.0)]
    assert abs(r[0]) < 0.05
    assert r[0] < r[1] < r[2] < r[3]


@pytest.mark.parametrize("length", [0.0, 3.0])
def test_rms_displacement_is_the_level_at_every_length(length):
    V, F = icosphere(4)
    out = gaussian_noise(V, F, level=0.4, seed=3, correlation_length=length)
    along = np.einsum("ij,ij->i", out - V, vertex_normals(V, F))
    assert np.sqrt(np.mean(along**2)) / mean_edge_length(V, F) == pytest.approx(0.4, rel=1e-9 if length else 0.05)
    np.testing.assert_allclose(out - V - along[:, None] * vertex_normals(V, F), 0.0, atol=1e-12)


def test_white_share_lowers_the_neighbour_correlation(sheet):
    V, F = sheet
    pure = _neighbour_correlation(V, F, correlated_field(V, F, length=4.0, seed=4), 1.0)
    mixed = _neighbour_correlation(V, F, correlated_field(V, F, length=4.0, seed=4, white_share=0.5), 1.0)
    assert mixed == pytest.approx(0.5 * pure, abs=0.08)


def test_seeded_and_input_unchanged():
    V, F = icosphere(3)
    V0 = V.copy()
    a = gaussian_noise(V, F, level=0.2, seed=9, correlation_length=2.5, white_share=0.2)
    np.testing.assert_array_equal(a, gaussian_noise(V, F, level=0.2, seed=9, correlation_length=2.5, white_share=0.2))
    assert not np.allclose(a, gaussian_noise(V, F, level=0.2, seed=10, correlation_length=2.5, white_share=0.2))
    np.testing.assert_array_equal(V, V0)
    assert np.isfinite(a).all()


@pytest.mark.parametrize("kwargs, name", [
    ({"correlation_length": -1.0}, "correlation_length"),
    ({"correlation_length": 2.0, "white_share": 1.5}, "white_share"),
    ({"white_share": 0.3}, "white_share"),
])
def test_bad_correlation_arguments(kwargs, name):
    V, F = icosphere(1)
    with pytest.raises(MeshValidationError, match=name):
        gaussian_noise(V, F, **kwargs)


def test_cli_noise_correlation_length_writes_the_library_s_noise(tmp_path, capsys):
    from meshlab_rnn.cli import main
    from meshlab_rnn.io import load_mesh, save_mesh

    V, F = icosphere(3)
    save_mesh(tmp_path / "c.ply", V, F)
    args = ["noise", str(tmp_path / "c.ply"), str(tmp_path / "n.ply"), "--level", "0.3", "--seed", "4",
            "--correlation-length", "3", "--float64"]
    assert main(args) == 0
    got, F2 = load_mesh(tmp_path / "n.ply")
    C, _ = load_mesh(tmp_path / "c.ply")  # the file's own precision, as the command read it
    np.testing.assert_array_equal(F2, F)
    np.testing.assert_allclose(got, gaussian_noise(C, F, level=0.3, seed=4, correlation_length=3.0), atol=1e-9)
    # refused with a kind that has no correlation length: one line, exit 2, nothing written
    assert main(["noise", str(tmp_path / "c.ply"), str(tmp_path / "i.ply"), "--level", "0.3", "--kind", "impulsive",
                 "--correlation-length", "3"]) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1
    assert not (tmp_path / "i.ply").exists()


def test_filter_correlation_length_changes_the_noise():
    import pymeshlab

    from meshlab_rnn import meshset_filters as mf
    from meshlab_rnn.io import meshset_from_arrays

    V, F = icosphere(3)
    out = {}
    for length in (0.0, 4.0):
        ms = meshset_from_arrays((V, F))
        mf.apply_coord_gaussian_noise(ms, level=0.3, seed=2, correlation_length=length)
        out[length] = np.asarray(ms.current_mesh().vertex_matrix())
    assert isinstance(ms, pymeshlab.MeshSet)
    r = [_neighbour_correlation(V, F, np.linalg.norm(out[L] - V, axis=1) * np.sign(np.einsum("ij,ij->i", out[L] - V, V)), 1.0)
         for L in (0.0, 4.0)]
    assert abs(r[0]) < 0.1 and r[1] > 0.8


def test_training_pairs_with_correlated_noise_are_correlated_and_seeded():
    from meshlab_rnn.training import synthesize_pairs

    V, F = icosphere(4)
    pairs = synthesize_pairs([(V, F)], levels=(0.3, 0.6), seeds=(0, 1), noise="correlated", random_state=3)
    again = synthesize_pairs([(V, F)], levels=(0.3, 0.6), seeds=(0, 1), noise="correlated", random_state=3)
    assert len(pairs) == 4
    N = vertex_normals(V, F)
    h = mean_edge_length(V, F)
    for (Vn, Vc, Fp), (Vn2, _, _), level in zip(pairs, again, (0.3, 0.3, 0.6, 0.6)):
        np.testing.assert_array_equal(Vn, Vn2)
        assert Vc is V and Fp is F
        along = np.einsum("ij,ij->i", Vn - V, N)
        assert np.sqrt(np.mean(along**2)) / h == pytest.approx(level, rel=1e-9)
        # every copy is correlated (the shortest drawn length is one edge, the white share at most 0.3)
        assert _neighbour_correlation(V, F, along, 1.0) > 0.25


@pytest.mark.parametrize("length", [0.0, 8.0])
def test_unreferenced_vertices_stay_out_of_the_field_and_its_rms(length):
    """Issue 31 item 6: 200 free vertices kept their white value while the surface was averaged,
    and the RMS was taken over all: the surface got 0.071 of the asked level at length 8."""
    V, F = icosphere(3)
    n = V.shape[0]
    free = np.random.default_rng(1).normal(size=(200, 3)) * 3.0
    V2 = np.vstack([V, free])
    x = correlated_field(V2, F, length=length, seed=3)
    np.testing.assert_array_equal(x[n:], 0.0)
    if length > 0:  # exactly 1 over the surface's vertices; the same field as without the free ones
        assert np.sqrt(np.mean(x[:n] ** 2)) == pytest.approx(1.0, abs=1e-12)
        np.testing.assert_allclose(x[:n], correlated_field(V, F, length=length, seed=3), atol=1e-12)
    noisy = gaussian_noise(V2, F, level=0.2, seed=3, correlation_length=length)
    np.testing.assert_array_equal(noisy[n:], V2[n:])  # a free vertex is not moved
    rms = np.sqrt(np.mean(np.sum((noisy[:n] - V) ** 2, axis=1))) / (0.2 * mean_edge_length(V, F))
    assert rms == pytest.approx(1.0, abs=1e-9 if length > 0 else 0.1)
