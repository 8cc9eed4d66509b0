"""Property-based tests (hypothesis): random surfaces, noise, rotations, scales, translations.

Bounded for CI: small meshes (at most 320 faces), 20 examples per property, derandomized (the same
examples on every run), no deadline. Tolerances are relative to the bounding-box
diagonal: equivariance within 1e-5 of it on noisy meshes (the learned cascade is
exact up to float rounding, ~1e-7 measured; BNF/GNF ~1e-8).
"""

from __future__ import annotations

import numpy as np
import pytest

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from model_fixtures import tiny_cascade, tiny_model_path  # noqa: E402,F401

from meshlab_rnn import meshset_filters as mf  # noqa: E402
from meshlab_rnn.classical import denoise_bnf, denoise_gnf  # noqa: E402
from meshlab_rnn.io import meshset_from_arrays  # noqa: E402
from meshlab_rnn.metrics import angular_error_summary, mean_angular_error, surface_hausdorff, vertex_hausdorff  # noqa: E402
from meshlab_rnn.noise import gaussian_noise  # noqa: E402
from meshlab_rnn.synth.shapes import icosphere  # noqa: E402

from conftest import box, grid  # noqa: E402

SETTINGS = settings(max_examples=20, deadline=None, derandomize=True, database=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
EQUIVARIANCE_TOL = 1e-5  # x bounding-box diagonal


def _height_field(seed: int):
    V, F = grid(5)
    rng = np.random.default_rng(seed)
    V = V.copy()
    V[:, 2] = 0.15 * np.sin(3 * V[:, 0] + rng.uniform(0, 6)) * np.cos(2 * V[:, 1])
    return V, F


@st.composite
def surfaces(draw):
    """A small triangulated surface: closed, open, with sharp edges, several components, irregular."""
    kind = draw(st.sampled_from(["sphere", "box", "height_field", "two_spheres", "jittered_sphere"]))
    seed = draw(st.integers(0, 2**16))
    if kind == "sphere":
        V, F = icosphere(draw(st.integers(1, 2)))
    elif kind == "box":
        V, F = box(draw(st.integers(2, 3)))
        V = V * np.array(draw(st.tuples(*[st.floats(0.3, 2.0)] * 3)))
    elif kind == "height_field":
        V, F = _height_field(seed)
    elif kind == "two_spheres":
        V, F = icosphere(1)
        V, F = np.vstack([V, V * 0.5 + [2.5, 0, 0]]), np.vstack([F, F + len(V)])
    else:  # irregular vertex positions on the sphere
        V, F = icosphere(1)
        V = V + np.random.default_rng(seed).normal(scale=0.03, size=V.shape)
    return np.asarray(V, float), np.asarray(F, np.int64), seed


@st.composite
def noisy_surfaces(draw, min_level: float = 0.0):
    V, F, seed = draw(surfaces())
    level = draw(st.floats(min_level, 0.6))
    Vn = gaussian_noise(V, F, level=level, seed=seed) if level > 0 else V
    return Vn, F


@st.composite
def similarities(draw):
    """A random rotation (unit quaternion), a log-uniform scale and a translation."""
    q = np.array(draw(st.tuples(*[st.floats(-1, 1)] * 4)))
    if np.linalg.norm(q) < 1e-3:
        q = np.array([1.0, 0, 0, 0])
    from scipy.spatial.transform import Rotation

    R = Rotation.from_quat(q / np.linalg.norm(q)).as_matrix()
    s = 10.0 ** draw(st.floats(-4, 4))
    t = np.array(draw(st.tuples(*[st.floats(-1e3, 1e3)] * 3)))
    return R, s, t


def _diag(V):
    return float(np.linalg.norm(np.ptp(V, axis=0)))


METHODS = {
    "rnn": lambda model: (lambda V, F: model.denoise(V, F)),
    "bnf": lambda model: denoise_bnf,
    "gnf": lambda model: denoise_gnf,
}


@pytest.mark.parametrize("method", sorted(METHODS))
@SETTINGS
@given(mesh=noisy_surfaces())
def test_output_is_finite_with_the_input_topology_and_order(method, mesh, tiny_cascade):  # noqa: F811
    V, F = mesh
    ms = meshset_from_arrays((V, F))
    if method == "rnn":
        res = mf.apply_coord_rnn_denoising(ms, tiny_cascade)
    elif method == "bnf":
        res = mf.apply_coord_bilateral_normal_denoising(ms)
    else:
        res = mf.apply_coord_guided_normal_denoising(ms)
    m = ms.current_mesh()
    W = m.vertex_matrix()
    assert np.isfinite(W).all() and W.shape == V.shape
    np.testing.assert_array_equal(m.face_matrix(), F)  # topology kept
    assert np.isfinite(res["max_displacement"])
    # vertex order kept: each vertex moves by a fraction of the mesh size, not to another vertex's place
    assert np.linalg.norm(W - V, axis=1).max() < 0.5 * _diag(V)


@pytest.mark.parametrize("method", sorted(METHODS))
@SETTINGS
@given(mesh=noisy_surfaces(min_level=0.05), sim=similarities())
def test_rotation_scale_translation_equivariance(method, mesh, sim, tiny_cascade):  # noqa: F811
    """Noisy meshes: on an exactly symmetric noise-free mesh (an icosphere) the local frames of the
    descriptors are ambiguous (repeated eigenvalues), and the learned cascade differs by ~0.3% of
    the diagonal between orientations; BNF/GNF stay exact there too."""
    V, F = mesh
    R, s, t = sim
    fn = METHODS[method](tiny_cascade)
    a = np.asarray(fn(V, F))
    b = np.asarray(fn(s * V @ R.T + t, F))
    back = ((b - t) / s) @ R
    assert np.abs(back - a).max() <= EQUIVARIANCE_TOL * _diag(V)


@SETTINGS
@given(mesh=noisy_surfaces(), sim=similarities(), degenerate=st.integers(0, 3))
def test_no_nan_reaches_an_output_even_with_degenerate_faces(mesh, sim, degenerate, tiny_cascade):  # noqa: F811
    V, F = mesh
    R, s, t = sim
    V = s * V @ R.T + t
    V = V.copy()
    # collapse a few edges in place: zero-area faces, repeated positions
    for k in range(degenerate):
        a, b = F[(7 * k) % len(F), :2]
        V[b] = V[a]
    for fn in (lambda ms: mf.apply_coord_rnn_denoising(ms, tiny_cascade),
               mf.apply_coord_bilateral_normal_denoising, mf.apply_coord_guided_normal_denoising):
        ms = meshset_from_arrays((V, F))
        try:
            fn(ms)
        except ValueError as exc:  # refused cleanly is allowed; a NaN mesh is not
            assert "NaN" in str(exc) or "extent" in str(exc)
            np.testing.assert_array_equal(ms.current_mesh().vertex_matrix(), V)
            continue
        assert np.isfinite(ms.current_mesh().vertex_matrix()).all()


@SETTINGS
@given(mesh=noisy_surfaces(), sim=similarities(), stray=st.integers(0, 3), degenerate=st.integers(0, 3))
def test_a_mesh_against_itself_scores_zero(mesh, sim, stray, degenerate):
    V, F = mesh
    R, s, t = sim
    V = s * V @ R.T + t
    V = V.copy()
    for k in range(degenerate):  # collapsed edges: zero-area faces have no normal and are left out
        a, b = F[(7 * k) % len(F), :2]
        V[b] = V[a]
    if stray:  # unreferenced vertices do not belong to the surface
        V = np.vstack([V, V[:stray] + s])
    assert mean_angular_error(V, F, V, F) == 0.0
    summary = angular_error_summary(V, F, V, F)
    assert summary["max"] == 0.0 and summary["faces"] + summary["degenerate_faces"] == len(F)
    assert (summary["degenerate_faces"] > 0) == (degenerate > 0)
    assert vertex_hausdorff(V, V) == 0.0
    assert surface_hausdorff(V, F, V, F, samples=2000) == 0.0


@SETTINGS
@given(surfaces(), st.floats(0.0, 1.0), st.sampled_from([None, 0.3, 1.0]), st.booleans())
def test_edge_weighted_solve_never_gives_nan_and_keeps_the_vertices(surface, edge_weight, self_check, random_normals):
    """Issue 25: the scale-free solve and its self-check, with consistent or random target normals."""
    from meshlab_rnn.geometry import face_normals
    from meshlab_rnn.vertex_update import solve_vertices

    V, F, seed = surface
    Vn = gaussian_noise(V, F, level=0.3, seed=seed)
    rng = np.random.default_rng(seed)
    N = rng.normal(size=F.shape) if random_normals else face_normals(V, F)
    N /= np.linalg.norm(N, axis=1, keepdims=True)
    X, info = solve_vertices(Vn, F, N, fidelity=0.01, edge_weight=edge_weight, self_check=self_check, return_info=True)
    assert X.shape == Vn.shape and np.isfinite(X).all()
    if info["fallback"] == "input":
        np.testing.assert_array_equal(X, Vn)
        assert info["self_check"] > self_check
    elif self_check is not None:
        assert info["self_check"] <= self_check
