"""The PyMeshLab-facing filters: in-place writes keep the layer, ids are checked, registration."""

from __future__ import annotations

import numpy as np
import pymeshlab
import pytest

from model_fixtures import tiny_cascade, tiny_model_path  # noqa: F401

from meshlab_rnn import meshset_filters as mf
from meshlab_rnn.geometry import face_normals
from meshlab_rnn.metrics import angular_errors, mean_angular_error, vertex_hausdorff
from meshlab_rnn.noise import gaussian_noise
from meshlab_rnn.synth.shapes import icosphere


@pytest.fixture(scope="module")
def tiny_model(tiny_model_path):  # noqa: F811
    """Path of the session's tiny trained model (tests/model_fixtures.py), as a string."""
    return str(tiny_model_path)


def _noisy_meshset(label="noisy", seed=0, subdiv=2):
    V, F = icosphere(subdiv)
    Vn = gaussian_noise(V, F, level=0.3, seed=seed)
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(V, F.astype(np.int32)), "clean")
    ms.add_mesh(pymeshlab.Mesh(Vn, F.astype(np.int32)), label)
    return ms, V, Vn, F


def test_full_chain_in_one_meshset(tiny_model, tmp_path):
    # a mesh file with duplicated vertices, as scans often have
    V, F = icosphere(2)
    Vn = gaussian_noise(V, F, level=0.3, seed=3)
    Vdup = np.vstack([Vn, Vn[:5]])
    src = tmp_path / "scan.ply"
    m = pymeshlab.MeshSet()
    m.add_mesh(pymeshlab.Mesh(Vdup, F.astype(np.int32)))
    m.save_current_mesh(str(src))

    ms = pymeshlab.MeshSet()
    ms.load_new_mesh(str(src))
    ms.meshing_remove_duplicate_vertices()
    ms.meshing_remove_unreferenced_vertices()
    ms.meshing_repair_non_manifold_edges()
    cur = ms.current_mesh()
    label, mid = cur.label(), ms.current_mesh_id()
    F_before = cur.face_matrix().copy()
    nv, nf = cur.vertex_number(), cur.face_number()
    assert nv == V.shape[0]
    res = mf.apply_coord_rnn_denoising(ms, tiny_model)
    assert res["moved_vertices"] > 0
    ms.apply_coord_taubin_smoothing(stepsmoothnum=2)
    out = tmp_path / "out.ply"
    ms.save_current_mesh(str(out))

    cur = ms.current_mesh()
    assert ms.mesh_number() == 1
    assert ms.current_mesh_id() == mid and cur.id() == mid
    assert cur.label() == label
    assert (cur.vertex_number(), cur.face_number()) == (nv, nf)
    np.testing.assert_array_equal(cur.face_matrix(), F_before)
    assert np.isfinite(cur.vertex_matrix()).all()
    back = pymeshlab.MeshSet()
    back.load_new_mesh(str(out))
    assert back.current_mesh().face_number() == nf


def test_rnn_writes_exactly_the_model_output_and_keeps_attributes(tiny_model):
    from meshlab_rnn.models import load_model

    ms, V, Vn, F = _noisy_meshset()
    ms.compute_color_random_per_face()
    ms.compute_selection_by_condition_per_face(condselect="fi < 7")
    colours = ms.current_mesh().face_color_matrix().copy()
    expected = load_model(str(tiny_model)).denoise(Vn, F)
    mf.apply_coord_rnn_denoising(ms, str(tiny_model))
    cur = ms.current_mesh()
    np.testing.assert_array_equal(cur.vertex_matrix(), expected)  # exact, double precision
    np.testing.assert_array_equal(cur.face_color_matrix(), colours)
    assert cur.selected_face_number() == 7
    assert cur.label() == "noisy" and cur.id() == 1 and ms.mesh_number() == 2
    # face normals follow the new geometry
    np.testing.assert_allclose(cur.face_normal_matrix(), face_normals(expected, F), atol=1e-9)
    # the other mesh is untouched
    np.testing.assert_array_equal(ms.mesh(0).vertex_matrix(), V)


def test_rnn_accepts_a_loaded_model_and_repeated_calls(tiny_model):
    from meshlab_rnn.cascade import CascadeDenoiser

    model = CascadeDenoiser.load(tiny_model)
    ms, V, Vn, F = _noisy_meshset()
    for _ in range(3):  # fresh helper attribute names each time
        mf.apply_coord_rnn_denoising(ms, model, vertex_iterations=2)
    assert np.isfinite(ms.current_mesh().vertex_matrix()).all()


def test_compute_normal_rnn_per_face_sets_normals_only(tiny_model):
    from meshlab_rnn.cascade import CascadeDenoiser

    model = CascadeDenoiser.load(tiny_model)
    ms, V, Vn, F = _noisy_meshset()
    res = mf.compute_normal_rnn_per_face(ms, model)
    cur = ms.current_mesh()
    np.testing.assert_array_equal(cur.vertex_matrix(), Vn)
    np.testing.assert_allclose(cur.face_normal_matrix(), model.predict_normals(Vn, F), atol=1e-12)
    assert res["changed_faces"] == F.shape[0]


def test_compute_normal_rnn_per_face_selected(tiny_model):
    from meshlab_rnn.cascade import CascadeDenoiser

    model = CascadeDenoiser.load(tiny_model)
    ms, V, Vn, F = _noisy_meshset()
    old = ms.current_mesh().face_normal_matrix().copy()
    ms.compute_selection_by_condition_per_face(condselect="fi < 40")
    mf.compute_normal_rnn_per_face(ms, model, selected=True)
    new = ms.current_mesh().face_normal_matrix()
    np.testing.assert_array_equal(new[40:], old[40:])
    assert not np.allclose(new[:40], old[:40])


@pytest.mark.parametrize(
    "call",
    [
        lambda ms: mf.apply_coord_gaussian_noise(ms, level=0.3, seed=1, selected=True),
        lambda ms: mf.apply_coord_impulsive_noise(ms, level=0.5, fraction=0.5, seed=1, selected=True),
        lambda ms: mf.apply_coord_bilateral_normal_denoising(ms, selected=True),
        lambda ms: mf.apply_coord_guided_normal_denoising(ms, selected=True),
    ],
    ids=["gaussian", "impulsive", "bnf", "gnf"],
)
def test_selected_only_moves_vertices_of_selected_faces(call):
    ms, V, Vn, F = _noisy_meshset()
    ms.compute_selection_by_condition_per_face(condselect="fi < 60")
    allowed = np.zeros(len(Vn), bool)
    allowed[F[:60].ravel()] = True
    call(ms)
    W = ms.current_mesh().vertex_matrix()
    np.testing.assert_array_equal(W[~allowed], Vn[~allowed])
    assert np.any(W[allowed] != Vn[allowed])


def test_rnn_selected(tiny_model):
    ms, V, Vn, F = _noisy_meshset()
    ms.compute_selection_by_condition_per_face(condselect="fi < 60")
    allowed = np.zeros(len(Vn), bool)
    allowed[F[:60].ravel()] = True
    res = mf.apply_coord_rnn_denoising(ms, tiny_model, selected=True)
    W = ms.current_mesh().vertex_matrix()
    np.testing.assert_array_equal(W[~allowed], Vn[~allowed])
    assert 0 < res["moved_vertices"] <= allowed.sum()


def test_selected_without_selection_moves_nothing():
    ms, V, Vn, F = _noisy_meshset()
    res = mf.apply_coord_gaussian_noise(ms, level=0.3, seed=1, selected=True)
    assert res["moved_vertices"] == 0
    np.testing.assert_array_equal(ms.current_mesh().vertex_matrix(), Vn)


def test_noise_is_seeded_and_accepts_pymeshlab_lengths():
    from meshlab_rnn.geometry import mean_edge_length

    a, _, Vn, F = _noisy_meshset()
    b, _, _, _ = _noisy_meshset()
    mel = mean_edge_length(Vn, F)
    mf.apply_coord_gaussian_noise(a, level=0.1, seed=7)
    mf.apply_coord_gaussian_noise(b, level=pymeshlab.PureValue(0.1 * mel), seed=7)
    np.testing.assert_allclose(a.current_mesh().vertex_matrix(), b.current_mesh().vertex_matrix(), atol=1e-12)
    np.testing.assert_allclose(a.current_mesh().vertex_matrix(), gaussian_noise(Vn, F, level=0.1, seed=7), atol=1e-12)
    c, _, _, _ = _noisy_meshset()
    res = mf.apply_coord_gaussian_noise(c, level=pymeshlab.PercentageValue(1.0), seed=7)
    assert res["moved_vertices"] == len(Vn)


def test_metric_filters():
    ms, V, Vn, F = _noisy_meshset()
    r = mf.get_mean_angular_error(ms, reference_mesh=0)
    e = angular_errors(Vn, F, V)
    assert r["mean"] == pytest.approx(e.mean()) and r["max"] == pytest.approx(e.max())
    assert r["median"] == pytest.approx(np.median(e)) and r["faces"] == len(F)
    assert mf.get_mean_angular_error(ms, reference_mesh=1)["mean"] < 1e-6
    h = mf.get_symmetric_hausdorff_distance(ms, reference_mesh=0)
    assert h["vertex_hausdorff"] > 0 and h["surface_hausdorff"] > 0 and h["diag_mesh"] > 0
    assert "surface_hausdorff" not in mf.get_symmetric_hausdorff_distance(ms, reference_mesh=0, sampled=False)
    assert ms.current_mesh_id() == 1  # metrics do not change the current mesh


def test_angular_error_per_face_as_quality_and_colour():
    ms, V, Vn, F = _noisy_meshset()
    res = mf.compute_scalar_angular_error_per_face(ms, reference_mesh=0)
    cur = ms.current_mesh()
    assert cur.has_face_scalar()
    np.testing.assert_allclose(cur.face_scalar_array(), angular_errors(Vn, F, V), atol=1e-9)
    assert cur.has_face_color()
    assert res["max_angle"] == pytest.approx(res["max"])
    col = cur.face_color_matrix()
    assert len(np.unique(col.round(3), axis=0)) > 3  # a ramp, not one colour
    # again, on the same mesh (helper attribute names must not clash)
    mf.compute_scalar_angular_error_per_face(ms, reference_mesh=0, colorize=False, max_angle=10)


def test_bad_mesh_ids_raise_value_error_not_segfault():
    ms, V, Vn, F = _noisy_meshset()
    for bad in (5, -1, 2):
        with pytest.raises(ValueError, match="not a mesh of this MeshSet"):
            mf.get_mean_angular_error(ms, reference_mesh=bad)
    with pytest.raises(ValueError, match="integer mesh id"):
        mf.get_symmetric_hausdorff_distance(ms, reference_mesh="0")
    ms.set_current_mesh(0)
    ms.delete_current_mesh()
    with pytest.raises(ValueError, match="reference_mesh=0"):
        mf.get_mean_angular_error(ms, reference_mesh=0)


def test_different_connectivity_is_a_clear_error():
    ms, V, Vn, F = _noisy_meshset()
    ms.create_torus()
    with pytest.raises(ValueError, match="same connectivity"):
        mf.get_mean_angular_error(ms, reference_mesh=0)
    # Hausdorff does not need it
    assert mf.get_symmetric_hausdorff_distance(ms, reference_mesh=0, sampled=False)["vertex_hausdorff"] > 0


@pytest.mark.parametrize("name", sorted(mf.FILTERS))
def test_empty_meshset_raises(name):
    kw = {"reference_mesh": 0} if "reference_mesh" in mf.FILTERS[name].__code__.co_varnames else {}
    with pytest.raises(ValueError, match="empty"):
        mf.FILTERS[name](pymeshlab.MeshSet(), **kw)


def test_point_cloud_raises():
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(np.random.default_rng(0).random((10, 3))))
    with pytest.raises(ValueError, match="no triangles"):
        mf.apply_coord_bilateral_normal_denoising(ms)


def test_not_a_meshset_raises():
    with pytest.raises(TypeError):
        mf.apply_coord_gaussian_noise("mesh.ply")


def test_unknown_model_is_a_value_error():
    ms, *_ = _noisy_meshset()
    with pytest.raises(ValueError):
        mf.apply_coord_rnn_denoising(ms, "no-such-model")
    with pytest.raises((ValueError, OSError)):
        mf.apply_coord_rnn_denoising(ms, "/nonexistent/model.npz")


def test_noncompact_mesh_is_compacted():
    ms, V, Vn, F = _noisy_meshset()
    ms.compute_selection_by_condition_per_face(condselect="fi < 10")
    ms.meshing_remove_selected_faces()
    ms.meshing_remove_unreferenced_vertices()
    res = mf.apply_coord_gaussian_noise(ms, level=0.1, seed=0)
    assert res["moved_vertices"] == ms.current_mesh().vertex_number()


@pytest.fixture
def registered():
    mf.register()
    yield
    mf.unregister()


def test_register_dispatches_by_name_and_keeps_pymeshlab_filters(registered):
    original_taubin = pymeshlab.MeshSet.apply_coord_taubin_smoothing
    ms, V, Vn, F = _noisy_meshset()
    r = ms.apply_filter("get_mean_angular_error", reference_mesh=0)
    assert r["mean"] > 1
    ms.apply_filter("apply_coord_bilateral_normal_denoising", normal_iterations=5, vertex_iterations=5)
    after = ms.apply_coord_guided_normal_denoising(normal_iterations=5)
    assert after["moved_vertices"] > 0
    assert ms.get_mean_angular_error(reference_mesh=0)["mean"] < r["mean"]
    # PyMeshLab's own filters, by name and as methods
    before = ms.current_mesh().vertex_matrix().copy()
    ms.apply_filter("apply_coord_taubin_smoothing", stepsmoothnum=2)
    ms.apply_coord_laplacian_smoothing(stepsmoothnum=1)
    assert not np.array_equal(before, ms.current_mesh().vertex_matrix())
    assert ms.get_geometric_measures()["surface_area"] > 0
    assert pymeshlab.MeshSet.apply_coord_taubin_smoothing is original_taubin
    with pytest.raises(pymeshlab.PyMeshLabException):
        ms.apply_filter("no_such_filter_anywhere")


def test_register_is_idempotent_and_unregister_restores():
    original = pymeshlab.MeshSet.apply_filter
    assert not mf.is_registered()
    names = mf.register()
    wrapped = pymeshlab.MeshSet.apply_filter
    assert mf.register() == names
    assert pymeshlab.MeshSet.apply_filter is wrapped
    assert set(names) == set(mf.FILTERS)
    assert hasattr(pymeshlab.MeshSet, "apply_coord_rnn_denoising")
    mf.unregister()
    mf.unregister()
    assert pymeshlab.MeshSet.apply_filter is original
    assert not hasattr(pymeshlab.MeshSet, "apply_coord_rnn_denoising")
    ms, *_ = _noisy_meshset()
    with pytest.raises(pymeshlab.PyMeshLabException):
        ms.apply_filter("apply_coord_rnn_denoising")
    ms.apply_coord_taubin_smoothing(stepsmoothnum=1)


def test_package_level_registration_export():
    import meshlab_rnn

    assert meshlab_rnn.register_pymeshlab_filters is mf.register


def test_load_meshset_keeps_the_working_directory(tmp_path, monkeypatch):
    import os

    from meshlab_rnn.io import MeshIOError

    sub = tmp_path / "sub"
    sub.mkdir()
    (sub / "bad.ply").write_text("not a mesh\n")
    monkeypatch.chdir(tmp_path)
    with pytest.raises(MeshIOError):
        mf.load_meshset("sub/bad.ply")
    assert os.getcwd() == str(tmp_path)


def test_copies_of_filtered_meshes_survive_pymeshlab_function_filters(tmp_path):
    """PyMeshLab segfaults in per-vertex function filters on a copy of a mesh with vertex custom
    attributes; our filters must not leave any. Run in a subprocess so a crash fails one test."""
    import subprocess
    import sys
    import textwrap

    code = textwrap.dedent(
        """
        import pymeshlab
        from meshlab_rnn import meshset_filters as mf
        ms = pymeshlab.MeshSet()
        ms.create_sphere(subdiv=2)
        mf.apply_coord_gaussian_noise(ms, level=0.2, seed=0)
        mf.compute_scalar_angular_error_per_face(ms, reference_mesh=0)
        ms.add_mesh(ms.current_mesh(), "copy")
        mf.apply_coord_bilateral_normal_denoising(ms, normal_iterations=2, vertex_iterations=2)
        ms.compute_coord_by_function(x="x", y="y", z="z")
        ms.compute_scalar_by_function_per_vertex(q="x")
        print("survived", ms.mesh_number())
        """
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "survived 2" in r.stdout


def test_vertex_writes_keep_mesh_count_and_current_id():
    ms, V, Vn, F = _noisy_meshset()
    ms.set_current_mesh(0)
    mf.apply_coord_gaussian_noise(ms, level=0.1, seed=0)
    assert ms.mesh_number() == 2 and ms.current_mesh_id() == 0
    assert ms.mesh_id_exists(1) and ms.mesh(1).label() == "noisy"
    np.testing.assert_array_equal(ms.mesh(1).vertex_matrix(), Vn)


def test_get_filters_leave_the_meshset_as_it_was(monkeypatch):
    # Issue 19: _ensure_compact compacted (renumbered) the current and the reference mesh in get_* filters.
    ms, V, Vn, F = _noisy_meshset()  # current: the noisy mesh; 0 is the clean one
    cid, n = ms.current_mesh_id(), ms.mesh_number()
    before = {i: (ms.mesh(i).label(), np.array(ms.mesh(i).vertex_matrix())) for i in _ids(ms)}
    compacted = []
    real_compact = pymeshlab.Mesh.compact
    # pretend every mesh holds deleted elements; record which meshes get compacted
    monkeypatch.setattr(pymeshlab.Mesh, "is_compact", lambda self: False)
    monkeypatch.setattr(pymeshlab.Mesh, "compact", lambda self: compacted.append(self.label()) or real_compact(self))
    mae = mf.get_mean_angular_error(ms, reference_mesh=0)
    h = mf.get_symmetric_hausdorff_distance(ms, reference_mesh=0, sampled=False)
    assert set(compacted) == {"mrnn_readonly_copy"}  # only scratch copies, never the caller's meshes
    assert mae["mean"] == pytest.approx(mean_angular_error(Vn, F, V), abs=1e-9)
    assert h["vertex_hausdorff"] == pytest.approx(vertex_hausdorff(Vn, V), abs=1e-12)
    assert (ms.current_mesh_id(), ms.mesh_number()) == (cid, n)
    for i, (label, Vi) in before.items():
        assert ms.mesh(i).label() == label
        np.testing.assert_array_equal(ms.mesh(i).vertex_matrix(), Vi)
    # a filter that writes the current mesh compacts it (documented), and leaves the reference alone
    compacted.clear()
    mf.compute_scalar_angular_error_per_face(ms, reference_mesh=0, colorize=False)
    assert "noisy" in compacted and "clean" not in compacted and "mrnn_readonly_copy" in compacted


def _ids(ms):
    return [i for i in range(ms.mesh_number() + 8) if ms.mesh_id_exists(i)]
