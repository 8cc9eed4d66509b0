"""Classical baselines: BNF, GNF (Zhang et al. 2015) and the paper's Eq 4-5 guided joint filter (GJF)."""

import itertools

import numpy as np
import pytest

from meshlab_rnn import MeshValidationError
from meshlab_rnn.classical import denoise_bnf, denoise_gjf, denoise_gnf
from meshlab_rnn.geometry import MeshContext, face_areas, face_centroids, face_normals
from meshlab_rnn.gnf import denoise_guided_mesh, guided_mesh_normals, patch_guidance_normals
from meshlab_rnn.metrics import mean_angular_error
from meshlab_rnn.noise import gaussian_noise
from meshlab_rnn.normal_filters import FilterBank

from conftest import box, grid, icosphere

DENOISERS = [denoise_bnf, denoise_gnf, denoise_gjf]
ids = ["bnf", "gnf", "gjf"]


@pytest.fixture(scope="module")
def noisy_box():
    V, F = box(12)
    return V, F, gaussian_noise(V, F, level=0.2, seed=11)


@pytest.fixture(scope="module")
def noisy_sphere():
    V, F = icosphere(3)
    return V, F, gaussian_noise(V, F, level=0.2, seed=12)


def _degrees(A, B):
    return np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", A, B), -1.0, 1.0)))


def _cube_faces(V, F):
    """Masks on a unit cube: faces touching a cube edge, and the corner faces (all 3 vertices on edges)."""
    on_edge = ((np.isclose(V, 0.0) | np.isclose(V, 1.0)).sum(axis=1) >= 2)[F]
    return on_edge.any(axis=1), on_edge.all(axis=1)


@pytest.mark.parametrize("fn, factor", [(denoise_bnf, 0.2), (denoise_gnf, 0.2), (denoise_gjf, 0.9)], ids=ids)
def test_box_mae_drops(fn, factor, noisy_box):
    # GJF's Eq 5 guidance blurs the cube's sharp edges, so on a coarse box it gains much less than BNF / GNF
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


def test_gnf_and_bnf_keep_box_edges_better_than_gjf(noisy_box):
    # the Eq 5 guidance (a Gaussian-weighted mean normal) blurs sharp CAD edges; the patch guidance does not
    V, F, Vn = noisy_box
    gjf = mean_angular_error(denoise_gjf(Vn, F), F, V)
    assert mean_angular_error(denoise_bnf(Vn, F), F, V) < gjf
    assert mean_angular_error(denoise_gnf(Vn, F), F, V) < 0.2 * gjf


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


@pytest.mark.parametrize("fn, subdivisions, tol", [(denoise_bnf, 2, 1.0), (denoise_gnf, 3, 1.5), (denoise_gjf, 2, 1.0)],
                         ids=ids)
def test_clean_mesh_nearly_unchanged(fn, subdivisions, tol):
    # GNF needs the finer sphere: on icosphere(2) (14-degree dihedrals) its patch guidance takes the
    # facets for features and 20 passes with vertex updates flatten it into larger facets (MAE ~12).
    V, F = icosphere(subdivisions)
    out = fn(V, F)
    assert mean_angular_error(out, F, V) < tol
    assert np.abs(np.linalg.norm(out, axis=1) - 1).max() < 0.02


@pytest.mark.parametrize("fn", DENOISERS, ids=ids)
@pytest.mark.parametrize("kwargs", [{"sigma_r": 0}, {"sigma_s": -1}, {"normal_iterations": -1},
                                    {"vertex_iterations": 0.5}, {"ring": 0}])
def test_bad_parameters(fn, kwargs):
    V, F = icosphere(1)
    with pytest.raises(MeshValidationError):
        fn(V, F, **kwargs)


@pytest.mark.parametrize("kwargs", [{"radius": 0}, {"radius": -1.0}, {"radius": None}])
def test_gnf_bad_neighbourhood(kwargs):
    V, F = icosphere(1)
    with pytest.raises(MeshValidationError, match="radius"):
        denoise_gnf(V, F, **kwargs)


@pytest.mark.parametrize("fn", DENOISERS, ids=ids)
def test_degenerate_faces_no_nan(fn):
    V, F = icosphere(2)
    n = len(V)
    V = np.vstack([V, [[5.0, 5.0, 0.0], [6.0, 6.0, 0.0], [7.0, 7.0, 0.0]]])
    F = np.vstack([F, [[n, n + 1, n + 2]], [[0, 0, 1]]])
    out = fn(V, F)
    assert np.isfinite(out).all()
    G = patch_guidance_normals(V, F)
    assert np.isfinite(G).all()
    np.testing.assert_allclose(np.linalg.norm(G[:-2], axis=1), 1.0)


# --- GNF: the patch-consistent guidance ----------------------------------------------


def _guidance_by_loops(V, F, eps=1e-9):
    """Zhang et al.'s guidance written out face by face (the definition, for tiny meshes)."""
    N, A = face_normals(V, F), face_areas(V, F)
    faces_of = [set() for _ in range(len(V))]
    for f, tri in enumerate(F):
        for v in tri:
            faces_of[v].add(f)
    patch = [sorted(set().union(*(faces_of[v] for v in tri))) for tri in F]
    edge_faces = {}
    for f, (a, b, c) in enumerate(F):
        for e in ((a, b), (b, c), (c, a)):
            edge_faces.setdefault(tuple(sorted(e)), []).append(f)
    H, mean = np.zeros(len(F)), np.zeros((len(F), 3))
    for j, P in enumerate(patch):
        D = max(np.linalg.norm(N[a] - N[b]) for a, b in itertools.product(P, P))
        tv = [np.linalg.norm(N[f] - N[g]) for f, g in (fs for fs in edge_faces.values() if len(fs) == 2)
              if f in P and g in P]
        H[j] = D * max(tv) / (eps + sum(tv))
        s = sum(A[k] * N[k] for k in P)
        mean[j] = s / np.linalg.norm(s)
    G = np.array([mean[min(patch[i], key=lambda j: (H[j], j))] for i in range(len(F))])
    return G, H


def test_guidance_matches_the_definition():
    V, F = box(4)
    Vn = gaussian_noise(V, F, level=0.3, seed=3)
    G, H = patch_guidance_normals(Vn, F, return_consistency=True)
    G_ref, H_ref = _guidance_by_loops(Vn, F)
    np.testing.assert_allclose(H, H_ref, atol=1e-12)
    np.testing.assert_allclose(G, G_ref, atol=1e-12)


def test_clean_cube_guidance_is_the_face_plane():
    # Every face with a vertex off the cube's edges has a candidate patch on its own side
    # (H = 0); only the 3 x 8 corner triangles have all candidates spanning two sides.
    V, F = box(12)
    N = face_normals(V, F)
    _, corner = _cube_faces(V, F)
    assert corner.sum() == 12
    G, H = patch_guidance_normals(V, F, return_consistency=True)
    np.testing.assert_allclose(G[~corner], N[~corner], atol=1e-12)
    assert (H >= 0).all() and H.max() > 0.2  # patches across an edge are inconsistent
    np.testing.assert_allclose(np.linalg.norm(G, axis=1), 1.0)


def test_noisy_cube_guidance_stays_on_its_side_of_the_edge():
    # Next to an edge, the patch guidance follows the face's own side; the Eq 5 mean normal
    # is pulled towards the other side (about 22 degrees), and the noisy normals are ~9.5 off.
    V, F = box(12)
    Vn = gaussian_noise(V, F, level=0.1, seed=11)
    near, corner = _cube_faces(V, F)
    near &= ~corner
    N_true, N_noisy = face_normals(V, F), face_normals(Vn, F)
    guided = _degrees(patch_guidance_normals(Vn, F), N_true)[near]
    eq5 = _degrees(FilterBank(Vn, MeshContext.from_mesh(Vn, F)).smooth(N_noisy, 1.0), N_true)[near]
    assert guided.mean() < 4.0 and guided.max() < 10.0
    assert eq5.mean() > 15.0
    assert guided.mean() < 0.5 * _degrees(N_noisy, N_true)[near].mean()


def test_guidance_options_and_input_normals():
    V, F = icosphere(2)
    Vn = gaussian_noise(V, F, level=0.3, seed=4)
    Vc = Vn.copy()
    N = face_normals(Vn, F)
    ctx = MeshContext.from_mesh(Vn, F)
    G = patch_guidance_normals(Vn, F)
    # normals are normalised first, the cached patches of a context give the same answer
    np.testing.assert_allclose(patch_guidance_normals(Vn, F, 3.0 * N, context=ctx), G, atol=1e-12)
    np.testing.assert_allclose(patch_guidance_normals(Vn, F, N, context=ctx), G, atol=1e-12)
    # the guidance comes from the given normals, not the mesh's: a constant field is its own guidance
    up = np.tile([0.0, 0.0, 2.0], (len(F), 1))
    np.testing.assert_allclose(patch_guidance_normals(Vn, F, up, context=ctx), up / 2.0, atol=1e-12)
    np.testing.assert_array_equal(Vn, Vc)
    with pytest.raises(MeshValidationError, match="normals"):
        patch_guidance_normals(Vn, F, N[:-1])
    with pytest.raises(MeshValidationError, match="eps"):
        patch_guidance_normals(Vn, F, eps=-1.0)


# --- GNF: the filter ------------------------------------------------------------------


def test_clean_plane_normals_unchanged():
    V, F = grid(10)
    N = guided_mesh_normals(V, F, iterations=5)
    np.testing.assert_allclose(N, np.tile([0.0, 0.0, 1.0], (len(F), 1)), atol=1e-12)
    np.testing.assert_allclose(denoise_gnf(V, F), V, atol=1e-12)


def test_clean_cube_filtered_normals_unchanged_away_from_corners():
    V, F = box(12)
    N = face_normals(V, F)
    corner_vertices = (np.isclose(V, 0.0) | np.isclose(V, 1.0)).all(axis=1)
    far = np.linalg.norm(face_centroids(V, F)[:, None] - V[corner_vertices][None], axis=2).min(axis=1) > 0.2
    # one pass: across an edge the guidance differs by sqrt(2), range weight exp(-2 / 2 sigma_r^2) ~ 3e-4
    assert _degrees(guided_mesh_normals(V, F, iterations=1), N)[far].max() < 0.05
    assert _degrees(guided_mesh_normals(V, F, iterations=1, ring=2), N)[far].max() < 0.05
    assert mean_angular_error(denoise_gnf(V, F), F, V) < 1.0


def test_gnf_interleaved_and_two_step_schemes(noisy_box):
    V, F, Vn = noisy_box
    before = mean_angular_error(Vn, F, V)
    interleaved = mean_angular_error(denoise_guided_mesh(Vn, F), F, V)
    two_step = mean_angular_error(denoise_guided_mesh(Vn, F, interleave=False), F, V)
    assert interleaved < 0.15 * before and two_step < 0.2 * before
    N = guided_mesh_normals(Vn, F)
    assert _degrees(N, face_normals(V, F)).mean() < 0.3 * before
    np.testing.assert_array_equal(guided_mesh_normals(Vn, F, iterations=0), face_normals(Vn, F))
    with pytest.raises(MeshValidationError, match="radius"):
        guided_mesh_normals(Vn, F, radius=None)


def test_one_filter_pass_matches_the_definition():
    V, F = box(4)
    Vn = gaussian_noise(V, F, level=0.3, seed=5)
    N, A, C = face_normals(Vn, F), face_areas(Vn, F), face_centroids(Vn, F)
    G, _ = _guidance_by_loops(Vn, F)
    pairs = MeshContext.from_mesh(Vn, F).edge_adjacent_pairs
    h = np.linalg.norm(C[pairs[:, 0]] - C[pairs[:, 1]], axis=1).mean()
    sigma_s, sigma_r = 1.0 * h, 0.35
    ref = np.zeros_like(N)
    for i in range(len(F)):
        for j in range(len(F)):
            d = np.linalg.norm(C[i] - C[j])
            if d <= 2.0 * h:
                ref[i] += A[j] * np.exp(-d**2 / (2 * sigma_s**2) - np.sum((G[i] - G[j]) ** 2) / (2 * sigma_r**2)) * N[j]
    ref /= np.linalg.norm(ref, axis=1, keepdims=True)
    np.testing.assert_allclose(guided_mesh_normals(Vn, F, iterations=1), ref, atol=1e-12)


def test_benchmark_script_on_a_generated_case(tmp_path):
    # benchmarks/classical.py end to end on a generated cube named like a bench case (not the real mesh)
    import json
    import subprocess
    import sys
    from pathlib import Path

    from meshlab_rnn.io import save_mesh

    V, F = box(4)
    data = tmp_path / "data"
    save_mesh(data / "cube" / "clean.ply", V, F)
    save_mesh(data / "cube" / "noisy.ply", gaussian_noise(V, F, level=0.2, seed=1), F)
    row = "Fandisk (Gaussian 0.2)"
    (data / "manifest.json").write_text(json.dumps({"bench": [
        {"case": "fandisk_n2", "clean": "cube/clean.ply", "noisy": "cube/noisy.ply", "paper_row": row}]}))
    methods = ["BNF", "GNF", "L0", "CNR", "RFD", "DNF", "GCN", "OURS"]
    tables = {"methods": methods, "mae_deg": {row: [2.0, 2.2, 5, 1.8, 2, 4, 1.6, 1.7]},
              "hausdorff": {row: [0.8] * 8},
              "seconds": {"columns": ["vertices", "faces", "edges", *methods], "Fandisk": [1, 2, 3] + [1.0] * 8}}
    (tmp_path / "tables.json").write_text(json.dumps(tables))
    script = Path(__file__).resolve().parents[1] / "benchmarks" / "classical.py"
    r = subprocess.run([sys.executable, str(script), "--data", str(data), "--tables", str(tmp_path / "tables.json"),
                        "--out", str(tmp_path / "out")], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    rep = json.loads((tmp_path / "out" / "classical.json").read_text())
    case = rep["cases"][0]
    assert case["noisy"]["mae"] > case["GNF"]["mae"] and case["noisy"]["mae"] > case["BNF"]["mae"]
    assert case["GJF"]["seconds"] > 0
    assert case["paper"]["mae_deg_GNF"] == 2.2 and "mae_deg_GJF" not in case["paper"]
    assert rep["meta"]["parameters"]["GNF"]["radius"] == 2.0
    md = (tmp_path / "out" / "classical.md").read_text()
    met = "yes" if case["GNF"]["mae"] <= 2.5 else "no"
    assert f"| fandisk_n2 | {case['GNF']['mae']:.3f} | <= 2.5 | 2.200 | {met} |" in md
    assert "| case | faces | noisy | BNF | GNF | GJF | paper BNF | paper GNF |" in md


def test_guidance_with_eps_zero_on_a_plane():
    V, F = grid(6)
    G, H = patch_guidance_normals(V, F, eps=0.0, return_consistency=True)
    np.testing.assert_allclose(G, np.tile([0.0, 0.0, 1.0], (len(F), 1)), atol=1e-12)
    assert np.isfinite(H).all()
