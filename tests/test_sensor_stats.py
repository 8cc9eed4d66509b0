"""Sensor statistics (benchmarks/sensor_stats.py) and the calibrated virtual scanner (issue 23).

Known answers on generated data; the real cone's tests skip without ../shared.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from meshlab_rnn.synth.primitives import icosphere
from meshlab_rnn.validation import MeshValidationError

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
import sensor_stats as ss  # noqa: E402

sys.path.pop(0)


def _grid(n=60):
    x, y = np.meshgrid(np.arange(n + 1.0), np.arange(n + 1.0), indexing="ij")
    V = np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], axis=1)
    idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    return V, np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])


def test_camera_centre_is_recovered_from_errors_along_rays():
    rng = np.random.default_rng(0)
    cam = np.array([0.3, -2.0, 5.0])
    X = rng.uniform(-1, 1, (2000, 3))
    ray = (X - cam) / np.linalg.norm(X - cam, axis=1, keepdims=True)
    E = ray * rng.normal(0, 0.01, (2000, 1))
    X_in = X.copy()
    c, r = ss.camera_centre(X, E)
    np.testing.assert_allclose(c, cam, atol=1e-8)
    assert r < 1e-8
    np.testing.assert_array_equal(X, X_in)  # inputs untouched
    with pytest.raises(MeshValidationError):
        ss.camera_centre(X, np.tile([0.0, 0.0, 1.0], (2000, 1)))  # parallel lines: no centre


def test_correlogram_of_white_noise_is_zero_and_of_a_smoothed_field_high():
    V, F = _grid(80)
    rng = np.random.default_rng(1)
    white = rng.standard_normal(V.shape[0])
    rho = ss.correlogram(V, white, 1.0, n_anchors=800)
    assert np.all(np.abs(rho) < 0.06)
    smooth = ss.smooth_field(V, white, 1.0, sigma=3.0)
    rho_s = ss.correlogram(V, smooth, 1.0, n_anchors=800)
    assert rho_s[0] > 0.9 and rho_s[1] > 0.8
    assert np.all(np.diff(rho_s) < 0)  # decays with distance


def test_cone_regions_are_disjoint_with_the_gap():
    V, F = _grid(40)
    Vn = V + 0.01
    reg = ss.cone_regions(V, Vn, F)
    x = V[F].mean(axis=1)[:, 0]
    p60, p70 = np.percentile(x, [60, 70])
    (tn, tc, tf), (vn, vc, vf) = reg["train"], reg["val"]
    for vv_n, vv_c, ff in (reg["train"], reg["val"]):
        assert ff.min() == 0 and ff.max() == vv_c.shape[0] - 1  # compacted
        assert np.unique(ff).size == vv_c.shape[0]
        np.testing.assert_allclose(vv_n - vv_c, 0.01)  # rows still paired
    cx_t, cx_v = tc[tf].mean(axis=1)[:, 0], vc[vf].mean(axis=1)[:, 0]
    assert cx_t.max() < p60 and cx_v.min() >= p70
    assert tf.shape[0] == (x < p60).sum() and vf.shape[0] == (x >= p70).sum()
    # no vertex in both
    assert not set(map(tuple, tc)) & set(map(tuple, vc))
    with pytest.raises(MeshValidationError):
        ss.cone_regions(V, Vn[:-1], F)


def test_stat_distance_is_zero_for_identical_sets_and_positive_otherwise():
    V, F = icosphere(4)
    rng = np.random.default_rng(2)
    Vn = V + 0.01 * rng.standard_normal(V.shape)
    st = ss.error_stats(Vn, V, F, centre=np.array([0.0, 0.0, 5.0]))
    assert ss.stat_distance(st, st) == 0.0
    st2 = dict(st, correlogram=[1.0] * 5)
    assert ss.stat_distance(st, st2) > 0.5


def test_default_virtual_scan_is_bit_for_bit_the_scanner_of_issue_16():
    pytest.importorskip("trimesh")
    import _depth_scan_reference as ref

    from meshlab_rnn.synth.depth_scan import virtual_scan

    V, F = icosphere(3)
    for seed, level in ((0, 0.4), (3, 0.2), (5, 0.0)):
        new = virtual_scan(V, F, seed=seed, level=level, target_faces=1500)
        old = ref.virtual_scan(V, F, seed=seed, level=level, target_faces=1500)
        for a, b in zip(new, old):
            np.testing.assert_array_equal(a, b)


def test_kinect_parameters_are_accepted_and_checked():
    pytest.importorskip("trimesh")
    from meshlab_rnn.synth.depth_scan import KINECT, virtual_scan

    V, F = icosphere(3)
    a = virtual_scan(V, F, seed=1, level=0.5, target_faces=1500, **KINECT)
    b = virtual_scan(V, F, seed=1, level=0.5, target_faces=1500, **KINECT)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)
    with pytest.raises(MeshValidationError):
        virtual_scan(V, F, seed=1, correlated_share=1.5, correlation_length=2.0)
    with pytest.raises(MeshValidationError):
        virtual_scan(V, F, seed=1, correlated_share=0.5)  # no length


@pytest.fixture
def real_train(shared_dir):
    if not (shared_dir / "data" / "scans" / "cone_kinect" / "noisy.ply").is_file():
        pytest.skip("../shared/data/scans/cone_kinect not found")
    return ss.real_stats("train", data=shared_dir / "data")


def test_calibrated_scans_are_closer_to_the_real_cone_than_the_default(real_train):
    pytest.importorskip("trimesh")
    from meshlab_rnn.synth.depth_scan import KINECT, KINECT_LEVEL

    before = ss.stat_distance(real_train, ss.scan_stats({}, level=KINECT_LEVEL, seeds=(0,)))
    after = ss.stat_distance(real_train, ss.scan_stats(KINECT, level=KINECT_LEVEL, seeds=(0,)))
    assert after < 0.5 * before
    assert real_train["correlogram"][0] > 0.9  # the measured error is correlated


def test_virtual_scans_passes_the_sensor_through_and_keeps_its_default():
    pytest.importorskip("trimesh")
    from meshlab_rnn.synth.depth_scan import KINECT, virtual_scan, virtual_scans

    V, F = icosphere(3)
    plain = virtual_scans([(V, F)], levels=(0.3,), target_faces=1500)
    again = virtual_scans([(V, F)], levels=(0.3,), target_faces=1500, sensor=None)
    kin = virtual_scans([(V, F)], levels=(0.3,), target_faces=1500, sensor=KINECT)
    np.testing.assert_array_equal(plain[0][0], again[0][0])
    s = int(np.random.SeedSequence([0, 0, 0]).generate_state(1)[0])
    np.testing.assert_array_equal(kin[0][0], virtual_scan(V, F, seed=s, level=0.3, target_faces=1500, **KINECT)[0])
    assert not np.array_equal(kin[0][0], plain[0][0])


def test_stat_distance_refuses_a_missing_or_non_finite_statistic():
    """Issue 31 item 10: without ``normal_mae`` the distance dropped its term (the docstring says KeyError), and a
    NaN correlogram entry was dropped silently (a distance over fewer terms looks closer)."""
    V, F = icosphere(3)
    rng = np.random.default_rng(2)
    st = ss.error_stats(V + 0.01 * rng.standard_normal(V.shape), V, F, centre=np.array([0.0, 0.0, 5.0]))
    assert np.isfinite(st["correlogram"]).all()
    other = dict(st, normal_mae=2 * st["normal_mae"])
    assert ss.stat_distance(st, other) == pytest.approx(np.log(2.0) ** 2, rel=1e-12)  # the known term alone
    bare = {k: v for k, v in st.items() if k != "normal_mae"}
    with pytest.raises(KeyError, match="normal_mae"):
        ss.stat_distance(bare, st)
    with pytest.raises(KeyError, match="normal_mae"):
        ss.stat_distance(st, bare)
    holed = dict(st, correlogram=list(st["correlogram"][:-1]) + [float("nan")])
    with pytest.raises(MeshValidationError, match="set b has non-finite correlogram at 16 mean edges"):
        ss.stat_distance(st, holed)
    with pytest.raises(MeshValidationError, match="set a has non-finite rms"):
        ss.stat_distance(dict(st, rms=float("nan")), st)
    with pytest.raises(MeshValidationError, match="correlograms of 5 and 4"):
        ss.stat_distance(st, dict(st, correlogram=st["correlogram"][:4]))


def test_the_kinect_comment_quotes_the_recorded_distances():
    """Issue 31 item 11: depth_scan's KINECT comment said 4.53 and 0.089 where docs/sensor.md and its record
    (docs/sensor.json, rendered by this script with these very parameters) say 6.355 and 0.107."""
    import json
    import re

    import meshlab_rnn.synth.depth_scan as ds

    root = Path(__file__).resolve().parents[1]
    record = json.loads((root / "docs" / "sensor.json").read_text())
    assert record["kinect"] == ds.KINECT and record["kinect_level"] == ds.KINECT_LEVEL  # the record is of these values
    text = " ".join(line.strip().lstrip("#:").strip() for line in Path(ds.__file__).read_text().splitlines()
                    if line.startswith("#:"))
    found = re.search(r"face-normal error: ([0-9.]+) with the default sensor, ([0-9.]+) with these", text)
    assert found, "the KINECT comment no longer quotes the distances"
    dist = record["distance_to_real_train"]
    assert (float(found.group(1)), float(found.group(2))) == (round(dist["virtual before"], 3),
                                                              round(dist["virtual after"], 3))
