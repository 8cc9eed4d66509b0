"""Every branch of the validator raises MeshValidationError naming the argument and its shape."""

import numpy as np
import pytest

from meshlab_rnn import MeshValidationError
from meshlab_rnn.validation import (
    check_face_vectors,
    check_faces,
    check_int,
    check_mesh,
    check_nonnegative,
    check_positive,
    check_vertices,
)

from conftest import tetrahedron


def test_error_is_a_value_error():
    assert issubclass(MeshValidationError, ValueError)


def test_valid_mesh_passes_and_converts():
    V, F = tetrahedron()
    V2, F2 = check_mesh(V.astype(np.float32), F.astype(np.int32))
    assert V2.dtype == np.float64 and F2.dtype == np.int64
    np.testing.assert_array_equal(V2, V)
    np.testing.assert_array_equal(F2, F)
    # integer vertex coordinates are real numbers too
    assert check_vertices(np.ones((2, 3), dtype=np.int32)).dtype == np.float64
    # lists are accepted
    check_mesh(V.tolist(), F.tolist())


@pytest.mark.parametrize(
    "V, fragment",
    [
        (np.zeros(3), "shape (3,)"),
        (np.zeros((4, 2)), "shape (4, 2)"),
        (np.zeros((2, 3, 1)), "shape (2, 3, 1)"),
        (np.zeros((0, 3)), "shape (0, 3)"),
        (np.zeros((4, 3), dtype=bool), "dtype bool"),
        (np.zeros((4, 3), dtype=complex), "dtype complex128"),
        (np.zeros((4, 3), dtype=object), "dtype object"),
        (np.array([[0.0, 0, 0], [np.nan, 0, 0], [0, 0, 0], [0, 0, 0]]), "NaN or inf"),
        (np.array([[0.0, 0, 0], [0, np.inf, 0], [0, 0, -np.inf], [0, 0, 0]]), "2 row(s)"),
    ],
)
def test_bad_vertices(V, fragment):
    with pytest.raises(MeshValidationError) as exc:
        check_vertices(V, name="Vx")
    msg = str(exc.value)
    assert "Vx" in msg
    assert fragment in msg
    assert f"shape {tuple(np.shape(V))}" in msg


def test_empty_vertices_message():
    with pytest.raises(MeshValidationError, match="empty"):
        check_vertices(np.zeros((0, 3)))


@pytest.mark.parametrize(
    "F, fragment",
    [
        (np.array([0, 1, 2]), "shape (3,)"),
        (np.zeros((2, 4), dtype=np.int64), "shape (2, 4)"),
        (np.zeros((0, 3), dtype=np.int64), "empty"),
        (np.zeros((2, 3)), "integer indices"),  # float faces
        (np.zeros((2, 3), dtype=bool), "dtype bool"),
        (np.zeros((2, 3), dtype=complex), "dtype complex128"),
        (np.zeros((2, 3), dtype=object), "dtype object"),
        (np.array([[0, 1, -1]]), "negative index (-1)"),
        (np.array([[0, 1, 4]]), "vertex 4 but V has only 4 vertices"),
    ],
)
def test_bad_faces(F, fragment):
    with pytest.raises(MeshValidationError) as exc:
        check_faces(F, 4, name="Fx")
    msg = str(exc.value)
    assert "Fx" in msg
    assert fragment in msg
    assert f"shape {tuple(np.shape(F))}" in msg


def test_check_mesh_names_both_arguments():
    V, F = tetrahedron()
    with pytest.raises(MeshValidationError, match="V_ref"):
        check_mesh(V[:, :2], F, v_name="V_ref")
    with pytest.raises(MeshValidationError, match="F_ref"):
        check_mesh(V, F + 10, f_name="F_ref")
    # index == len(V) is out of range
    with pytest.raises(MeshValidationError, match="refers to vertex 4"):
        check_mesh(V, np.array([[0, 1, 4]]))


@pytest.mark.parametrize(
    "N, fragment",
    [
        (np.zeros(12), "shape (12,)"),
        (np.zeros((3, 3)), "shape (3, 3)"),
        (np.zeros((4, 2)), "shape (4, 2)"),
        (np.zeros((4, 3), dtype=bool), "real numbers"),
        (np.zeros((4, 3), dtype=complex), "real numbers"),
        (np.zeros((4, 3), dtype=object), "real numbers"),
        (np.full((4, 3), np.nan), "NaN or inf"),
        (np.full((4, 3), np.inf), "NaN or inf"),
    ],
)
def test_bad_face_vectors(N, fragment):
    with pytest.raises(MeshValidationError) as exc:
        check_face_vectors(N, 4, name="Nx")
    msg = str(exc.value)
    assert "Nx" in msg and fragment in msg
    assert "(4, 3)" in msg  # names the expected shape
    assert f"shape {tuple(np.shape(N))}" in msg


def test_face_vectors_pass():
    out = check_face_vectors(np.ones((4, 3), dtype=np.float32), 4)
    assert out.dtype == np.float64 and out.shape == (4, 3)


@pytest.mark.parametrize("bad", [0, 0.0, -1, -1e-9, np.nan, np.inf, -np.inf, True, False, "1", None, 1j])
def test_check_positive_rejects(bad):
    with pytest.raises(MeshValidationError, match="sig"):
        check_positive(bad, "sig")


@pytest.mark.parametrize("bad", [-1, -1e-9, np.nan, np.inf, True, False, "0", None])
def test_check_nonnegative_rejects(bad):
    with pytest.raises(MeshValidationError, match="lvl"):
        check_nonnegative(bad, "lvl")


def test_real_checks_accept():
    assert check_positive(2, "x") == 2.0
    assert isinstance(check_positive(np.float32(0.5), "x"), float)
    assert check_nonnegative(0, "x") == 0.0
    assert check_nonnegative(np.int64(3), "x") == 3.0


@pytest.mark.parametrize("bad", [1.0, 1.5, True, False, "2", None, np.float64(2.0)])
def test_check_int_rejects_non_integers(bad):
    with pytest.raises(MeshValidationError, match="iters must be an integer"):
        check_int(bad, "iters")


def test_check_int_minimum():
    assert check_int(0, "k") == 0
    assert check_int(np.int32(5), "k", minimum=5) == 5
    with pytest.raises(MeshValidationError, match="k must be >= 0, got -1"):
        check_int(-1, "k")
    with pytest.raises(MeshValidationError, match="k must be >= 1, got 0"):
        check_int(0, "k", minimum=1)


def test_validation_does_not_mutate():
    V, F = tetrahedron()
    V32, F32 = V.astype(np.float32), F.astype(np.int32)
    v0, f0 = V32.copy(), F32.copy()
    check_mesh(V32, F32)
    np.testing.assert_array_equal(V32, v0)
    np.testing.assert_array_equal(F32, f0)


def test_results_do_not_depend_on_memory_layout():
    """PyMeshLab hands out Fortran-ordered matrices; the core normalises to C order."""
    from conftest import icosphere

    from meshlab_rnn.normal_filters import bilateral_normals
    from meshlab_rnn.noise import gaussian_noise
    from meshlab_rnn.validation import check_mesh

    V, F = icosphere(2)
    Vn = gaussian_noise(V, F, level=0.3, seed=0)
    Vf, Ff = np.asfortranarray(Vn), np.asfortranarray(F)
    a, b = check_mesh(Vf, Ff)
    assert a.flags["C_CONTIGUOUS"] and b.flags["C_CONTIGUOUS"]
    np.testing.assert_array_equal(bilateral_normals(Vf, Ff), bilateral_normals(Vn, F))


@pytest.mark.parametrize(
    "X, kw, match",
    [
        (np.zeros(6), {}, r"shape \(N, d\)"),
        (np.zeros((0, 6)), {}, r"shape \(N, d\)"),
        (np.zeros((2, 5)), {"multiple_of": 3}, "multiple of 3"),
        (np.zeros((2, 6), dtype=bool), {}, "real numbers"),
        (np.zeros((2, 6)), {"n_features": 9}, "6 features, expected 9"),
        (np.array([[0.0, np.inf, 0, 0, 0, 0]]), {}, "NaN or inf"),
    ],
)
def test_check_features_branches(X, kw, match):
    from meshlab_rnn.validation import check_features

    with pytest.raises(MeshValidationError, match=match):
        check_features(X, name="D", **kw)


def test_check_features_accepts_and_converts():
    from meshlab_rnn.validation import check_features

    X = np.asfortranarray(np.arange(12, dtype=np.int32).reshape(2, 6))
    out = check_features(X, multiple_of=3, n_features=6)
    assert out.dtype == np.float64 and out.flags["C_CONTIGUOUS"]
    np.testing.assert_array_equal(out, X)
