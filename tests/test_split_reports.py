"""What the training-data generators leave out is counted through :mod:`meshlab_rnn.synth.splits` (issue 25, review 5)."""

import numpy as np
import pytest

from meshlab_rnn.synth import depth_scan, splits
from meshlab_rnn.validation import MeshValidationError


def _box():
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
    F = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    return V, F


@pytest.fixture
def two_objects(monkeypatch):
    V, F = _box()
    monkeypatch.setattr(splits, "real_split", lambda: ([("a", V, F), ("b", V, F)], []))
    monkeypatch.setattr(splits, "organic_train", lambda n=12: [])
    monkeypatch.setattr("meshlab_rnn.routing.geometric_label", lambda V, F: "organic")
    return V, F


def test_scan_train_counts_every_scan_it_leaves_out(two_objects, monkeypatch):
    calls = []

    def refuse_the_first_object(V, F, *, seed, level, target_faces, **sensor):
        calls.append(sensor)
        if len(calls) <= 2 * depth_scan.VIEWPOINT_ATTEMPTS:  # both of object a's levels, every viewpoint
            raise MeshValidationError("the viewpoint sees too little")
        return V + 0.01, V, F

    monkeypatch.setattr(depth_scan, "virtual_scan", refuse_the_first_object)
    report = {}
    out = splits.scan_train("organic", levels=(0.2, 0.4), report=report)
    assert len(out) == 2  # object b at both levels
    assert report["objects"] == 2
    assert report["scans"]["dropped"] == [(0, 0.2), (0, 0.4)]
    assert report["scans"]["rejected_viewpoints"] == 2 * depth_scan.VIEWPOINT_ATTEMPTS
    assert report["sensor_dropped"] == 0


def test_scan_train_counts_calibrated_sensor_scans_left_out(two_objects, monkeypatch):
    def sensor_always_refuses(V, F, *, seed, level, target_faces, **sensor):
        if sensor:  # the randomised calibrated sensors (sensor="kinect") pass their parameters
            raise MeshValidationError("the viewpoint sees too little")
        return V + 0.01, V, F

    monkeypatch.setattr(depth_scan, "virtual_scan", sensor_always_refuses)
    report = {}
    out = splits.scan_train("organic", levels=(0.2,), sensor="kinect", report=report)
    assert len(out) == 2  # the default sensor's scans only
    assert report["sensor_dropped"] == 2 * 2  # two objects, levels 0.5 and 0.9
    assert report["scans"]["dropped"] == []
