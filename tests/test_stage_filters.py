"""The paper's stages as MeshSet filters that chain (issue 33), and the one call for array users."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from model_fixtures import tiny_cascade, tiny_model_path  # noqa: F401

import meshlab_rnn
from meshlab_rnn import pipeline
from meshlab_rnn import meshset_filters as mf
from meshlab_rnn._meshset import write_face_normals
from meshlab_rnn.geometry import MeshContext, face_normals
from meshlab_rnn.io import meshset_from_arrays
from meshlab_rnn.metrics import mean_angular_error
from meshlab_rnn.models import available_models
from meshlab_rnn.noise import gaussian_noise
from meshlab_rnn.validation import MeshValidationError

from conftest import box, icosphere

STAGE_FILTERS = ("compute_descriptor_rnn_per_face", "compute_normal_rnn_per_face",
                 "apply_coord_vertex_update_per_face_normals")


def _noisy(shape=box, n=8, level=0.3, seed=4):
    V, F = shape(n)
    return V, gaussian_noise(V, F, level=level, seed=seed), F


def _positions(ms):
    return np.array(ms.current_mesh().vertex_matrix(), dtype=np.float64)


def test_the_stage_filters_are_registered_by_name_with_numpydoc_shapes():
    import pymeshlab

    names = mf.register()
    try:
        assert set(STAGE_FILTERS) <= set(names) and set(STAGE_FILTERS) <= set(mf.FILTERS)
        V, Vn, F = _noisy()
        ms = meshset_from_arrays((Vn, F))
        out = ms.compute_descriptor_rnn_per_face()
        assert out["descriptor"].shape[0] == F.shape[0]
        ms.apply_filter("compute_normal_rnn_per_face")
        assert ms.apply_filter("apply_coord_vertex_update_per_face_normals")["resumed"]
        assert isinstance(ms, pymeshlab.MeshSet)
    finally:
        mf.unregister()
    for name in STAGE_FILTERS:
        doc = mf.FILTERS[name].__doc__
        assert all(section in doc for section in ("Parameters", "Returns", "Raises", "(m, 3"))


@pytest.mark.parametrize("model", [None, *[m for m in available_models() if m != "default"]])
def test_normals_then_vertex_update_is_the_full_filter_to_the_bit(model):
    _, Vn, F = _noisy(icosphere, 3)
    full, chain = meshset_from_arrays((Vn, F)), meshset_from_arrays((Vn, F))
    want = mf.apply_coord_rnn_denoising(full, model)
    mf.compute_normal_rnn_per_face(chain, model)
    got = mf.apply_coord_vertex_update_per_face_normals(chain, model)
    np.testing.assert_array_equal(_positions(chain), _positions(full))
    assert got["resumed"] and got["iterations"] == want["vertex_solve"]["iterations"]
    assert got["fallback"] == want["fallback"] and got["method"] == "solve"  # the shipped models solve


def test_the_chain_is_exact_on_a_mesh_run_in_local_order_too(monkeypatch, tiny_model_path):  # noqa: F811
    # A mesh from LOCAL_ORDER_MIN_FACES faces on runs renumbered for locality: lowered here so that
    # a small mesh takes that path, for the routed default and for a single cascade.
    monkeypatch.setattr(pipeline, "LOCAL_ORDER_MIN_FACES", 100)
    _, Vn, F = _noisy(icosphere, 3)
    for model in (None, str(tiny_model_path)):
        full, chain = meshset_from_arrays((Vn, F)), meshset_from_arrays((Vn, F))
        mf.apply_coord_rnn_denoising(full, model)
        mf.compute_normal_rnn_per_face(chain, model)
        assert mf.apply_coord_vertex_update_per_face_normals(chain, model)["resumed"]
        np.testing.assert_array_equal(_positions(chain), _positions(full))


def test_vertex_update_from_a_clean_meshs_own_normals_returns_that_mesh():
    V, F = box(8)
    for self_check in (True, False):
        ms = meshset_from_arrays((V, F))
        out = mf.apply_coord_vertex_update_per_face_normals(ms, self_check=self_check)
        assert not out["resumed"]
        diag = float(np.linalg.norm(np.ptp(V, axis=0)))
        assert np.abs(_positions(ms) - V).max() <= 1e-6 * diag


def test_vertex_update_from_the_true_normals_of_a_noisy_copy_is_within_2_degrees():
    V, Vn, F = _noisy(icosphere, 3, level=0.4)
    ms = meshset_from_arrays((Vn, F))
    noisy_mae = mean_angular_error(Vn, F, V)
    write_face_normals(ms, face_normals(V, F))  # the truth, from "elsewhere"
    out = mf.apply_coord_vertex_update_per_face_normals(ms)
    assert not out["resumed"] and out["converged"] and out["fallback"] is None
    mae = mean_angular_error(_positions(ms), F, V)
    assert noisy_mae > 10 and mae < 2.0, (noisy_mae, mae)
    eq13 = meshset_from_arrays((Vn, F))
    write_face_normals(eq13, face_normals(V, F))
    out = mf.apply_coord_vertex_update_per_face_normals(eq13, method="eq13", iterations=60)
    assert out["iterations"] is None and out["method"] == "eq13"
    assert mean_angular_error(_positions(eq13), F, V) < noisy_mae / 3


def test_vertex_update_after_pymeshlab_smoothing_fits_those_normals_from_the_mesh():
    _, Vn, F = _noisy(icosphere, 3)
    ms = meshset_from_arrays((Vn, F))
    mf.compute_normal_rnn_per_face(ms)
    ms.apply_normal_smoothing_per_face()  # PyMeshLab's own: no longer the cascade's normals
    target = np.array(ms.current_mesh().face_normal_matrix())
    misfit_before = np.degrees(np.arccos(np.clip((face_normals(Vn, F) * target).sum(axis=1), -1, 1))).mean()
    out = mf.apply_coord_vertex_update_per_face_normals(ms)
    assert not out["resumed"] and out["moved_vertices"] > 0 and out["fallback"] is None
    misfit_after = np.degrees(np.arccos(np.clip((face_normals(_positions(ms), F) * target).sum(axis=1), -1, 1))).mean()
    assert misfit_after < 0.5 * misfit_before, (misfit_before, misfit_after)  # the faces now fit PyMeshLab's normals


def test_the_chain_resumes_once_and_only_for_the_model_that_set_the_normals(tiny_model_path):  # noqa: F811
    _, Vn, F = _noisy(icosphere, 3)
    ms = meshset_from_arrays((Vn, F))
    mf.compute_normal_rnn_per_face(ms)
    assert not mf.apply_coord_vertex_update_per_face_normals(ms, str(tiny_model_path))["resumed"]  # another model
    ms = meshset_from_arrays((Vn, F))
    mf.compute_normal_rnn_per_face(ms)
    N = np.array(ms.current_mesh().face_normal_matrix())
    assert mf.apply_coord_vertex_update_per_face_normals(ms)["resumed"]
    again = meshset_from_arrays((Vn, F))
    write_face_normals(again, N)  # the same normals on the same mesh once more: the record served once
    assert not mf.apply_coord_vertex_update_per_face_normals(again)["resumed"]


def test_the_chain_remembers_the_last_meshes_only():
    from meshlab_rnn import stage_filters

    meshes = [meshset_from_arrays((_noisy(icosphere, 2, seed=s)[1], icosphere(2)[1])) for s in range(3)]
    for ms in meshes:
        mf.compute_normal_rnn_per_face(ms)
    assert stage_filters.CHAIN_MEMORY == 2
    assert not mf.apply_coord_vertex_update_per_face_normals(meshes[0])["resumed"]  # forgotten
    assert mf.apply_coord_vertex_update_per_face_normals(meshes[2])["resumed"]


def test_the_chain_is_exact_with_the_light_stop_on_an_eq13_model_and_with_normalize(tiny_cascade):  # noqa: F811
    # the light-noise stop finishes with the solve at its own fidelity, also on a model whose update is Eq 13
    from meshlab_rnn.routing import with_inference_params

    model = with_inference_params(tiny_cascade, light_below=90.0, light_stages=1, light_fidelity=0.2)
    assert model.vertex_update == "eq13"
    _, Vn, F = _noisy()
    for kw in ({}, {"normalize": True}):
        full, chain = meshset_from_arrays((Vn, F)), meshset_from_arrays((Vn, F))
        mf.apply_coord_rnn_denoising(full, model)
        mf.compute_normal_rnn_per_face(chain, model)
        out = mf.apply_coord_vertex_update_per_face_normals(chain, model, **kw)
        assert out["resumed"] and out["method"] == "solve" and out["iterations"] > 0
        np.testing.assert_array_equal(_positions(chain), _positions(full))


def test_the_chain_without_the_self_check_is_the_full_filter_without_it():
    import copy

    from meshlab_rnn.models import load_model

    unchecked = copy.copy(load_model())  # the shipped model with no check at all (with_inference_params skips None)
    unchecked.experts = {k: copy.copy(e).set_params(self_check=None, fallback="input", detail_check=False)
                         for k, e in unchecked.experts.items()}
    V, F = box(8)  # a clean box: the self-check keeps it, an unchecked solve moves it
    full, chain = meshset_from_arrays((V, F)), meshset_from_arrays((V, F))
    want = mf.apply_coord_rnn_denoising(full, unchecked)
    mf.compute_normal_rnn_per_face(chain)
    got = mf.apply_coord_vertex_update_per_face_normals(chain, self_check=False)
    assert got["resumed"] and got["self_check"] is None and got["fallback"] is None
    assert want["vertex_solve"]["self_check"] is None
    np.testing.assert_allclose(_positions(chain), _positions(full), rtol=0, atol=1e-12)


@pytest.mark.parametrize("bad, match", [("nan", "are NaN or inf"), ("zero", "are zero"), ("scaled", "are not unit")])
def test_bad_face_normals_get_the_error_and_nothing_changes(bad, match):
    _, Vn, F = _noisy()
    ms = meshset_from_arrays((Vn, F))
    N = face_normals(Vn, F)
    N[:5] = {"nan": np.nan, "zero": 0.0, "scaled": 0.5 * N[:5]}[bad]
    write_face_normals(ms, N)
    before_V, before_N = _positions(ms), np.array(ms.current_mesh().face_normal_matrix())
    with pytest.raises(MeshValidationError, match=f"face normals: 5 of {F.shape[0]} {match}"):
        mf.apply_coord_vertex_update_per_face_normals(ms)
    np.testing.assert_array_equal(_positions(ms), before_V)
    np.testing.assert_array_equal(np.array(ms.current_mesh().face_normal_matrix()), before_N)
    if bad == "scaled":  # PyMeshLab's compute_normal_per_face leaves such lengths: normalize=True takes them
        out = mf.apply_coord_vertex_update_per_face_normals(ms, normalize=True)
        # normalised, they are the mesh's own normals: the mesh fits them as it is
        assert not out["resumed"] and out["max_displacement"] <= 1e-6 * np.linalg.norm(np.ptp(Vn, axis=0))


def test_vertex_update_options_are_checked():
    _, Vn, F = _noisy()
    ms = meshset_from_arrays((Vn, F))
    for kw, match in [({"method": "magic"}, "method must be one of"), ({"method": "eq13", "fidelity": 0.1}, "no effect"),
                      ({"self_check": -1}, "self_check must be"), ({"iterations": -2}, "iterations")]:
        with pytest.raises(MeshValidationError, match=match):
            mf.apply_coord_vertex_update_per_face_normals(ms, **kw)
    np.testing.assert_array_equal(_positions(ms), Vn)
    import pymeshlab

    with pytest.raises(ValueError, match="empty|no mesh"):
        mf.apply_coord_vertex_update_per_face_normals(pymeshlab.MeshSet())


def test_stages_1_is_the_first_stage_of_the_full_cascade(tiny_cascade):  # noqa: F811
    _, Vn, F = _noisy()
    ms = meshset_from_arrays((Vn, F))
    mf.compute_normal_rnn_per_face(ms, tiny_cascade, stages=1)
    ctx, V = MeshContext.entry(Vn, F, None)
    first = next(tiny_cascade.run_stages(V, ctx, 2))[2]
    np.testing.assert_allclose(np.array(ms.current_mesh().face_normal_matrix()), first, rtol=0, atol=1e-12)
    all_stages = meshset_from_arrays((Vn, F))
    mf.compute_normal_rnn_per_face(all_stages, tiny_cascade)
    assert not np.allclose(np.array(all_stages.current_mesh().face_normal_matrix()), first)
    with pytest.raises(MeshValidationError, match="stages"):
        mf.compute_normal_rnn_per_face(ms, tiny_cascade, stages=0)


def test_the_descriptor_is_what_the_model_sees_and_leaves_the_mesh(tiny_cascade):  # noqa: F811
    _, Vn, F = _noisy()
    ms = meshset_from_arrays((Vn, F))
    N_before = np.array(ms.current_mesh().face_normal_matrix())
    out = mf.compute_descriptor_rnn_per_face(ms, tiny_cascade, stage=2)
    cfg = tiny_cascade.descriptor_config_
    assert out["descriptor"].shape == (F.shape[0], cfg.n_features) and len(out["members"]) == cfg.n_normals
    assert len(out["columns"]) == cfg.n_features and out["columns"][0] == "input x" and out["stage"] == 2
    assert out["frames"].shape == (F.shape[0], 3, 3) and out["frame"] == "local" and out["specialist"] is None
    ctx, V = MeshContext.entry(Vn, F, None)
    np.testing.assert_array_equal(out["descriptor"], tiny_cascade.stage_descriptors(V, ctx, 2).features)
    np.testing.assert_array_equal(_positions(ms), Vn)
    np.testing.assert_array_equal(np.array(ms.current_mesh().face_normal_matrix()), N_before)
    with pytest.raises(MeshValidationError, match="stage must be at most"):
        mf.compute_descriptor_rnn_per_face(ms, tiny_cascade, stage=3)
    with pytest.raises(MeshValidationError, match="single cascade"):
        mf.compute_descriptor_rnn_per_face(ms, tiny_cascade, specialist="cad")


def test_the_descriptor_of_a_rotated_mesh_is_the_descriptor_of_the_mesh():
    _, Vn, F = _noisy()
    angle = 0.7
    c, s = np.cos(angle), np.sin(angle)
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ np.array([[1.0, 0, 0], [0, c, -s], [0, s, c]])
    for specialist in ("cad", "organic"):
        a = mf.compute_descriptor_rnn_per_face(meshset_from_arrays((Vn, F)), specialist=specialist)
        b = mf.compute_descriptor_rnn_per_face(meshset_from_arrays((Vn @ R.T, F)), specialist=specialist)
        assert a["frame"] == "local" and a["specialist"] == specialist
        # every face, to float32 rounding (measured: at most 9e-7)
        np.testing.assert_allclose(b["descriptor"], a["descriptor"], rtol=0, atol=1e-5)


def test_the_descriptor_clusters_with_scikit_learn_as_documented():
    from sklearn.cluster import KMeans

    _, Vn, F = _noisy()
    out = mf.compute_descriptor_rnn_per_face(meshset_from_arrays((Vn, F)))
    labels = KMeans(n_clusters=4, n_init=4, random_state=0).fit_predict(out["descriptor"])
    assert labels.shape == (F.shape[0],) and len(set(labels.tolist())) == 4


def test_denoise_on_arrays_is_the_meshset_filter_and_leaves_its_input():
    _, Vn, F = _noisy(icosphere, 3)
    ms = meshset_from_arrays((Vn, F))
    mf.apply_coord_rnn_denoising(ms, vertex_update="eq13")
    V0 = Vn.copy()
    got = meshlab_rnn.denoise(Vn, F, vertex_update="eq13")
    np.testing.assert_array_equal(got, _positions(ms))
    np.testing.assert_array_equal(Vn, V0)
    with pytest.raises(MeshValidationError, match="not an inference setting"):
        meshlab_rnn.denoise(Vn, F, colour="red")
    with pytest.raises(MeshValidationError, match="F is needed"):
        meshlab_rnn.denoise(Vn)


def test_denoise_on_a_trimesh_returns_a_new_trimesh():
    trimesh = pytest.importorskip("trimesh")
    _, Vn, F = _noisy(icosphere, 3)
    mesh = trimesh.Trimesh(Vn, F, process=False)
    out = meshlab_rnn.denoise(mesh)
    assert type(out) is trimesh.Trimesh and out is not mesh
    np.testing.assert_array_equal(out.vertices, meshlab_rnn.denoise(Vn, F))
    np.testing.assert_array_equal(out.faces, F)
    np.testing.assert_array_equal(mesh.vertices, Vn)
    with pytest.raises(MeshValidationError, match="F must be None"):
        meshlab_rnn.denoise(mesh, F)


class _Vector(np.ndarray):
    """Open3D's Vector3dVector / Vector3iVector, as far as the call uses them: built from an (k, 3) array."""

    def __new__(cls, a):
        return np.asarray(a).copy().view(cls)


class _FakeOpen3DMesh:
    """The attributes of an ``open3d.geometry.TriangleMesh`` the call reads (no open3d needed)."""

    def __init__(self, V, F):
        self.vertices, self.triangles = _Vector(V), _Vector(F)


def test_denoise_on_an_open3d_mesh_returns_a_new_one_without_importing_open3d():
    _, Vn, F = _noisy(icosphere, 3)
    mesh = _FakeOpen3DMesh(Vn, F)
    out = meshlab_rnn.denoise(mesh)
    assert type(out) is _FakeOpen3DMesh and out is not mesh and type(out.vertices) is _Vector
    np.testing.assert_array_equal(np.asarray(out.vertices), meshlab_rnn.denoise(Vn, F))
    np.testing.assert_array_equal(np.asarray(mesh.vertices), Vn)


def test_denoise_imports_neither_trimesh_nor_open3d_unless_given_one():
    import subprocess

    code = ("import sys, numpy as np, meshlab_rnn\n"
            "sys.path.insert(0, 'tests')\n"
            "from conftest import icosphere\n"
            "V, F = icosphere(2)\n"
            "meshlab_rnn.denoise(V * 1.01, F)\n"
            "print(sorted(m for m in ('trimesh', 'open3d') if m in sys.modules))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300,
                       cwd=Path(__file__).resolve().parents[1])
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout.strip().splitlines()[-1] == "[]"


def test_denoise_on_a_real_open3d_mesh():
    o3d = pytest.importorskip("open3d")
    _, Vn, F = _noisy(icosphere, 3)
    mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(Vn), o3d.utility.Vector3iVector(F.astype(np.int32)))
    out = meshlab_rnn.denoise(mesh)
    assert isinstance(out, o3d.geometry.TriangleMesh)
    np.testing.assert_array_equal(np.asarray(out.vertices), meshlab_rnn.denoise(Vn, F))
    np.testing.assert_array_equal(np.asarray(mesh.vertices), Vn)
