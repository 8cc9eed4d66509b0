"""Training shapes from the CAD kernel, mixed objects, virtual depth scans and geometric labels."""

import numpy as np
import pytest

from meshlab_rnn import MeshValidationError
from meshlab_rnn.synth.shapes import is_closed_oriented

from conftest import box, icosphere


@pytest.mark.parametrize("kind", ["plate", "shaft", "pulley", "knob", "boss_block", "freeform", "blend", "bracket"])
def test_mechanical_parts_are_closed_oriented_and_deterministic(kind):
    pytest.importorskip("build123d")
    from meshlab_rnn.synth.cad_parts import mechanical_part
    from meshlab_rnn.synth.shapes import sharp_edge_fraction

    tri = "cad" if kind in ("plate", "knob") else "isotropic"
    # seed 11 builds every kind (mechanical_parts moves on past a seed the remesher cannot handle, but
    # this test names its seed, so a RuntimeError here is a failure, not a skip)
    V, F = mechanical_part(seed=11, kind=kind, target_faces=1500, triangulation=tri)
    assert is_closed_oriented(V, F)
    lo, hi = V.min(axis=0), V.max(axis=0)
    np.testing.assert_allclose(np.linalg.norm(hi - lo), 1.0, rtol=1e-9)
    np.testing.assert_allclose((lo + hi) / 2, 0.0, atol=1e-9)
    assert 0.4 * 1500 <= F.shape[0] <= 2.5 * 1500
    V2, F2 = mechanical_part(seed=11, kind=kind, target_faces=1500, triangulation=tri)
    np.testing.assert_array_equal(F, F2)
    np.testing.assert_allclose(V, V2)
    if kind in ("plate", "boss_block", "blend"):  # machined parts keep real creases
        assert sharp_edge_fraction(V, F) > 0.005


def test_mechanical_parts_cover_kinds_and_reject_bad_arguments():
    pytest.importorskip("build123d")
    from meshlab_rnn.synth.cad_parts import mechanical_part, mechanical_parts

    parts = mechanical_parts(2, seed=3, target_faces=[1200, 2000], triangulations=("cad",))
    assert len(parts) == 2 and all(is_closed_oriented(V, F) for V, F in parts)
    with pytest.raises(MeshValidationError, match="kind"):
        mechanical_part(seed=1, kind="teapot")
    with pytest.raises(MeshValidationError, match="triangulation"):
        mechanical_part(seed=1, triangulation="quads")


def test_mixed_object_is_a_closed_blob_with_cuts():
    pytest.importorskip("manifold3d")
    from meshlab_rnn.synth.cad_parts import mixed_object
    from meshlab_rnn.geometry import MeshContext, face_normals

    V, F = mixed_object(seed=4, target_faces=3000)
    assert is_closed_oriented(V, F)
    N = face_normals(V, F)
    pairs = MeshContext(F, V.shape[0]).edge_adjacent_pairs
    a = np.degrees(np.arccos(np.clip((N[pairs[:, 0]] * N[pairs[:, 1]]).sum(1), -1, 1)))
    assert (a > 40).sum() >= 10  # the planar cuts meet the blob at creases


def test_virtual_scan_is_an_open_grid_with_exact_hits():
    pytest.importorskip("trimesh")
    from meshlab_rnn.synth.depth_scan import virtual_scan
    from meshlab_rnn.geometry import MeshContext
    from meshlab_rnn.metrics import mean_angular_error

    V, F = icosphere(4)
    Vn0, Vc, Fs = virtual_scan(V, F, seed=2, level=0.0, target_faces=3000)
    np.testing.assert_allclose(Vn0, Vc, atol=1e-12)  # level 0: the exact ray hits
    np.testing.assert_allclose(np.linalg.norm(Vc, axis=1), 1.0, atol=2e-3)  # on the sphere (a 256-face-ring icosphere)
    ctx = MeshContext(Fs, Vc.shape[0])
    assert ctx.edges.shape[0] > ctx.edge_adjacent_pairs.shape[0]  # an open surface: boundary edges
    assert 1000 < Fs.shape[0] < 6000
    errs = [mean_angular_error(virtual_scan(V, F, seed=2, level=lv, target_faces=3000)[0], Fs, Vc) for lv in (0.1, 0.4)]
    assert 0 < errs[0] < errs[1]
    Vn, Vc2, Fs2 = virtual_scan(V, F, seed=2, level=0.4, target_faces=3000)
    np.testing.assert_array_equal(Fs2, Fs)
    np.testing.assert_allclose(Vc2, Vc)
    assert np.isfinite(Vn).all()
    # noise runs along the camera rays: without the lateral jitter and the flying pixels every
    # displacement lies on the ray through its hit, so all their lines meet in one point, the camera
    # (1.2-1.8 bounding-box diagonals from the centre), and not along the sphere's normal
    Vn, Vc3, _ = virtual_scan(V, F, seed=2, level=0.4, target_faces=3000, lateral_jitter=0.0, flying_pixels=0.0)
    d = Vn - Vc3
    moved = np.linalg.norm(d, axis=1) > 1e-9
    assert moved.mean() > 0.99
    u, p = d[moved] / np.linalg.norm(d[moved], axis=1, keepdims=True), Vc3[moved]
    A = np.eye(3)[None] - u[:, :, None] * u[:, None, :]  # projections off each line
    cam = np.linalg.solve(A.sum(0), (A @ p[:, :, None]).sum(0))[:, 0]  # the point nearest to all lines
    assert np.linalg.norm(np.cross(p - cam, u), axis=1).max() < 1e-8  # on every line (radius 1)
    diag = np.linalg.norm(V.max(0) - V.min(0))
    assert 1.2 * diag - 1e-6 < np.linalg.norm(cam) < 1.8 * diag + 1e-6
    along_normal = np.abs((u * p / np.linalg.norm(p, axis=1, keepdims=True)).sum(1))
    assert np.degrees(np.arccos(np.clip(along_normal, 0, 1))).mean() > 20  # 45 deg here: not the normal


def test_geometric_label_reads_geometry_not_the_source():
    from meshlab_rnn.routing import geometric_label

    assert geometric_label(*box(8)) == "cad"
    assert geometric_label(*icosphere(3)) == "organic"  # smooth everywhere: no crease


def test_geometric_label_of_the_training_meshes(shared_dir):
    from meshlab_rnn.io import load_mesh
    from meshlab_rnn.routing import geometric_label

    train = shared_dir / "data" / "train"
    labels = {n: geometric_label(*load_mesh(train / f"{n}.ply")) for n in ("twelve", "beetle-alt", "homer", "cow", "rabbit")}
    assert labels == {"twelve": "cad", "beetle-alt": "cad", "homer": "organic", "cow": "organic", "rabbit": "organic"}


def test_virtual_scans_count_and_report_the_scans_they_leave_out(caplog):
    """Issue 25 review 5: a mesh no viewpoint sees enough of was dropped without a word."""
    pytest.importorskip("trimesh")
    import logging

    from meshlab_rnn.synth import depth_scan
    from meshlab_rnn.synth.depth_scan import VIEWPOINT_ATTEMPTS, virtual_scans

    V, F = icosphere(3)
    tiny = (V * 1e-3, F)  # a second mesh, which the patched scanner below refuses
    good = virtual_scans([(V, F), tiny], levels=(0.2,), seed=3, target_faces=2000)
    assert len(good) == 2
    real = depth_scan.virtual_scan
    calls = []

    def blind_for_the_second(V_, F_, **kw):
        calls.append(kw["seed"])
        if V_ is tiny[0]:
            raise depth_scan.MeshValidationError("the viewpoint sees too little of the object")
        return real(V_, F_, **kw)

    report = {}
    with caplog.at_level(logging.WARNING, logger="meshlab_rnn.synth.depth_scan"):
        import unittest.mock as um

        with um.patch.object(depth_scan, "virtual_scan", blind_for_the_second):
            out = virtual_scans([(V, F), tiny], levels=(0.2, 0.4), seed=3, target_faces=2000, report=report)
    assert len(out) == 2 and len(calls) == 2 + 2 * VIEWPOINT_ATTEMPTS
    assert report == {"dropped": [(1, 0.2), (1, 0.4)], "rejected_viewpoints": 2 * VIEWPOINT_ATTEMPTS}
    assert "2 scan(s) left out" in caplog.text and "mesh 1 at level 0.2" in caplog.text
    for a, b in zip(out, good[:1] + [real(V, F, seed=calls[1], level=0.4, target_faces=2000)]):
        np.testing.assert_array_equal(a[0], b[0])  # the scans kept are the ones made without a report


def test_mechanical_parts_count_the_features_the_kernel_refused(caplog):
    """Issue 25 review 5: cad_parts._try swallowed every OpenCascade error at debug level."""
    pytest.importorskip("build123d")
    import logging

    from meshlab_rnn.synth import cad_parts

    real = cad_parts._BUILDERS["plate"]

    def with_a_refused_fillet(bd, rng):
        part = real(bd, rng)

        def refuse(p):
            raise ValueError("StdFail_NotDone: BRep_API: command not done")

        return cad_parts._try(refuse, part)

    V0, F0 = cad_parts.mechanical_part(seed=11, kind="plate", target_faces=1500, triangulation="cad")
    report = {}
    import unittest.mock as um

    with um.patch.dict(cad_parts._BUILDERS, {"plate": with_a_refused_fillet}):
        V, F = cad_parts.mechanical_part(seed=11, kind="plate", target_faces=1500, triangulation="cad", report=report)
        with caplog.at_level(logging.WARNING, logger="meshlab_rnn.synth.cad_parts"):
            cad_parts.mechanical_part(seed=11, kind="plate", target_faces=1500, triangulation="cad")
    np.testing.assert_array_equal(V, V0)  # the same part: the refused feature leaves it as it was
    assert report["skipped_features"][-1] == "ValueError: StdFail_NotDone: BRep_API: command not done"
    versions = cad_parts.kernel_versions()
    assert set(versions) == {"build123d", "OCP"} and all(versions.values())
    assert "feature(s) refused by the CAD kernel" in caplog.text and f"build123d {versions['build123d']}" in caplog.text
