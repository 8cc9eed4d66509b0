"""No silent no-op options and no silent solver failures (issue 19, items 1 and 2).

Every option either changes the result or is refused with a one-line reason;
a vertex solve that stops at its cap or falls back says so in the log, in the
filter's result and in the batch report.
"""

from __future__ import annotations

import numpy as np
import pytest

from conftest import icosphere

from meshlab_rnn import MeshValidationError
from meshlab_rnn.cascade import CascadeDenoiser
from meshlab_rnn.cli import main
from meshlab_rnn.geometry import MeshContext
from meshlab_rnn.models import load_model
from meshlab_rnn.noise import gaussian_noise
from meshlab_rnn.routing import with_inference_params
from meshlab_rnn.vertex_update import solve_reports, solve_vertices


@pytest.fixture(scope="module")
def noisy():
    V, F = icosphere(3)
    return gaussian_noise(V, F, level=0.3, seed=1), F


@pytest.fixture(scope="module")
def shipped():
    return load_model(None)


def test_vertex_iterations_caps_the_solve_of_the_shipped_model(noisy, shipped):
    # Before: 0 and 500 gave bit-identical output under the solve update, with no word.
    Vn, F = noisy
    assert shipped.gate is not None and all(e.vertex_update == "solve" for e in shipped.experts.values())
    ctx = MeshContext(F, len(Vn))
    # the mixture's blended normals and the mesh its final update starts from
    V_s, Np, fid, share = shipped._mix(ctx.trust(Vn), ctx)
    expert = shipped.experts["cad" if share >= 0.5 else "organic"]
    # 0 skips the final update: the mesh the last stage read
    np.testing.assert_array_equal(shipped.denoise(Vn, F, vertex_iterations=0), V_s)
    # n caps the conjugate-gradient iterations of the solve
    three = solve_vertices(V_s, F, Np, fidelity=fid, robust=expert.robust, max_iterations=3)
    np.testing.assert_array_equal(shipped.denoise(Vn, F, vertex_iterations=3), three)
    # the default cap is the solver's own (500); a converged solve does not depend on a larger cap
    default = shipped.denoise(Vn, F)
    np.testing.assert_array_equal(shipped.denoise(Vn, F, vertex_iterations=500), default)
    assert np.abs(default - three).max() > 1e-6 and np.abs(default - V_s).max() > 1e-3


@pytest.mark.parametrize("params, match", [
    ({"fidelity": 0.1}, "fidelity has no effect on this model: the final update is Eq 13"),
    ({"robust": 2}, "robust has no effect"),
    ({"light_fidelity": 0.2}, "light_fidelity has no effect on this model: the light-noise stop is off"),
    ({"light_stages": 2}, "light_stages has no effect"),
])
def test_an_option_the_configuration_ignores_is_refused(params, match):
    eq13 = CascadeDenoiser(vertex_update="eq13", light_below=None)
    with pytest.raises(MeshValidationError, match=match):
        with_inference_params(eq13, **params)
    solve = CascadeDenoiser(vertex_update="solve")
    with pytest.raises(MeshValidationError, match="final_vertex_iterations has no effect"):
        with_inference_params(solve, final_vertex_iterations=10)
    # the same settings are taken where they act
    assert with_inference_params(CascadeDenoiser(vertex_update="solve", light_below=5.0), **params).get_params()[
        next(iter(params))] == next(iter(params.values()))


def test_a_routed_model_refuses_what_no_specialist_uses(shipped):
    with pytest.raises(MeshValidationError, match="final_vertex_iterations has no effect"):
        with_inference_params(shipped, final_vertex_iterations=10)  # both specialists solve
    # the organic specialist has the light-noise stop: its setting is taken
    out = with_inference_params(shipped, light_fidelity=0.2)
    assert out.experts["organic"].light_fidelity == 0.2 and shipped.experts["organic"].light_fidelity != 0.2
    # fidelity with the Eq 13 update, through the filter's own options
    with pytest.raises(MeshValidationError, match="fidelity has no effect"):
        with_inference_params(shipped, vertex_update="eq13", fidelity=0.1)


@pytest.mark.parametrize("flags, name", [
    (["--method", "bnf", "--fidelity", "0.1"], "--fidelity"),
    (["--method", "gnf", "--vertex-update", "solve"], "--vertex-update"),
    (["--method", "bnf", "--model", "scan"], "--model"),
    (["--fidelity", "0.1", "--vertex-update", "eq13"], "fidelity has no effect"),
])
def test_cli_refuses_an_option_the_method_ignores(tmp_path, capsys, flags, name):
    from meshlab_rnn.io import save_mesh

    V, F = icosphere(2)
    src = tmp_path / "in.ply"
    save_mesh(src, V, F)
    rc = main(["apply", str(src), str(tmp_path / "out.ply"), *flags])
    err = capsys.readouterr().err
    assert rc != 0 and name in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1
    assert not (tmp_path / "out.ply").exists()


def test_filter_result_reports_the_solve(noisy, shipped):
    from meshlab_rnn import meshset_filters as mf
    from meshlab_rnn.io import meshset_from_arrays

    Vn, F = noisy
    ms = meshset_from_arrays((Vn, F))
    res = mf.apply_coord_rnn_denoising(ms, shipped)
    assert res["vertex_solve"]["converged"] is True and res["vertex_solve"]["fallback"] is None
    ms = meshset_from_arrays((Vn, F))
    capped = mf.apply_coord_rnn_denoising(ms, shipped, vertex_iterations=2)["vertex_solve"]
    assert (capped["converged"], capped["iterations"], capped["max_iterations"]) == (False, 2, 2)
    expert = shipped.experts[shipped.route(Vn, F)[0]]
    light = expert._is_light(Vn, MeshContext(F, len(Vn)))  # a light mesh is finished by the solve also under eq13
    ms = meshset_from_arrays((Vn, F))
    assert (mf.apply_coord_rnn_denoising(ms, shipped, vertex_update="eq13")["vertex_solve"] is None) == (not light)


def test_batch_report_records_a_solve_that_did_not_converge(tmp_path, noisy):
    from meshlab_rnn.batch import run_batch
    from meshlab_rnn.io import save_mesh

    Vn, F = noisy
    (tmp_path / "in").mkdir()
    save_mesh(tmp_path / "in" / "a.ply", Vn, F)
    rep = run_batch(tmp_path / "in", tmp_path / "out", jobs=0, vertex_iterations=2)
    (rec,) = rep.files
    assert rec.status == "ok" and rec.solve_converged is False
    assert "did not converge in 2 iterations" in rec.warning
    assert rep.summary()["not_converged"] == 1
    rep = run_batch(tmp_path / "in", tmp_path / "out2", jobs=0)
    assert rep.files[0].solve_converged is True and rep.files[0].warning is None
    assert rep.summary()["not_converged"] == 0


def test_solve_reports_nest_and_stay_per_thread():
    import threading

    V, F = icosphere(1)
    N = np.tile([0.0, 0.0, 1.0], (len(F), 1))
    seen_elsewhere = []
    with solve_reports() as outer:
        with solve_reports() as inner:
            solve_vertices(V, F, N, max_iterations=1)
        t = threading.Thread(target=lambda: seen_elsewhere.append(solve_vertices(V, F, N)))
        t.start()
        t.join()
    assert len(inner) == 1 and outer == inner  # the inner block's reports reach the outer one
    assert len(seen_elsewhere) == 1  # another thread's solve is not in this thread's reports


@pytest.mark.parametrize("kwargs, name", [
    (dict(method="bnf", vertex_update="solve"), "vertex_update"),
    (dict(method="bnf", fidelity=0.5), "fidelity"),
    (dict(method="gnf", specialist="cad"), "specialist"),
    (dict(method="rnn", filter_params={"sigma_s": 1.0}), "filter_params"),
    (dict(method="bnf", filter_params={"sigma": 1.0}), "sigma"),
])
def test_python_batch_refuses_an_option_the_method_ignores(tmp_path, kwargs, name):
    """Issue 25 review 2: run_batch and process_file refuse what the CLI refuses, before any work."""
    from meshlab_rnn.batch import process_file, run_batch
    from meshlab_rnn.io import save_mesh

    V, F = icosphere(1)
    (tmp_path / "in").mkdir()
    save_mesh(tmp_path / "in" / "a.ply", V, F)
    with pytest.raises(ValueError, match=name):
        run_batch(tmp_path / "in", tmp_path / "out", jobs=0, **kwargs)
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").iterdir())
    with pytest.raises(ValueError, match=name):
        process_file(tmp_path / "in" / "a.ply", tmp_path / "b.ply", **kwargs)
    assert not (tmp_path / "b.ply").exists()
