"""The chaos batch (benchmarks/chaos.py) at 60 files, and the defects its 1,000-file run found.

The local half: broken files of every kind, a killed worker, the whole batch killed with
SIGKILL, ``--resume`` onto a disk that fills up (a tmpfs as root, else a write limit), space
freed, ``--resume`` to the end; the Dask half (skipped without dask): a LocalCluster, a killed
worker, a file corrupted during the run, outputs equal to the local batch's. Every check of
the script must hold: nothing lost.
"""

from __future__ import annotations

import errno
import importlib.util
import json
import os
from pathlib import Path

import numpy as np
import pytest

from meshlab_rnn import io as mio
from meshlab_rnn.cli import main
from meshlab_rnn.io import MeshIOError, save_mesh
from meshlab_rnn.synth.primitives import icosphere

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def chaos():
    spec = importlib.util.spec_from_file_location("chaos", ROOT / "benchmarks" / "chaos.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def chaos_local(chaos, tmp_path_factory):
    work = tmp_path_factory.mktemp("chaos")
    expected = chaos.make_folder(work / "in", 59)  # and the folder x.ply: 60 entries
    return work, expected, chaos.run_local(work, work / "in", expected, jobs=2, timeout=120)


def test_chaos_batch_loses_nothing(chaos_local):
    work, expected, res = chaos_local
    assert res["final"]["problems"] == []
    assert res["run2"] is not None and res["run2"]["problems"] == []
    assert res["files"] == 59 and res["final"]["rows"] == 59
    faults = " | ".join(res["faults"])
    # issue 31 item 12: the kills wait on events (a gate holds a file in a worker), not on output counts
    assert "worker killed" in faults and "batch SIGKILLed" in faults and "inside" in faults, faults
    # a tmpfs that mounts but does not remount falls back to the write limit, and says so
    assert ("disk full: tmpfs (mounted, and remount checked)" in faults
            or "RLIMIT_FSIZE write limit (no tmpfs: " in faults
            or "RLIMIT_FSIZE write limit (tmpfs mounted, but its remount to " in faults), faults
    # issue 31 item 1: the user's own hidden files beside the outputs are all there, unchanged
    assert res["final"]["user_files"] == 2 * sum(1 for st, _ in expected.values() if st == "ok")
    assert res["final"]["user_files_removed"] == 0
    good = sum(1 for st, _ in expected.values() if st == "ok")
    c = res["final"]["counts"]
    assert c.get("ok", 0) + c.get("skipped", 0) == good
    assert c["failed"] == len(expected) - good  # every broken file, each with its reason (checked above)
    if "tmpfs" in faults:  # the disk really filled: some files failed for it, then succeeded
        assert res["run2"]["counts"].get("failed", 0) > c["failed"], res["run2"]


def test_chaos_on_dask_loses_nothing_and_matches_local(chaos, chaos_local):
    pytest.importorskip("distributed", reason="the dask extra (dask[distributed]) is not installed")
    work, expected, _ = chaos_local
    res = chaos.run_dask(work, work / "in", expected, work / "out_local", workers=2, timeout=180)
    assert res["final"]["problems"] == []
    faults = " | ".join(res["faults"])
    assert "worker killed" in faults and "corrupted" in faults, faults
    assert res["final"]["user_files"] > 0 and res["final"]["user_files_removed"] == 0  # issue 31 item 1
    assert res["equal_to_local"] >= sum(1 for st, _ in expected.values() if st == "ok") - 1


def test_a_tmpfs_that_does_not_remount_falls_back_to_the_write_limit(chaos, tmp_path, monkeypatch):
    """Issue 31 item 12: on some machines a tmpfs mounts but ``mount -o remount,size=...`` exits 32; the run
    then failed at its first resize (tests/test_chaos.py errored). Now the remount is tried right after
    mounting, and where it fails the tmpfs is unmounted and the write limit used, saying why."""
    import subprocess
    import types

    calls = []

    def run(cmd, **kw):
        calls.append(cmd)
        return types.SimpleNamespace(returncode=32 if "remount" in " ".join(cmd) else 0, stdout=b"", stderr=b"")

    monkeypatch.setattr(subprocess, "run", run)
    monkeypatch.setattr(os, "geteuid", lambda: 0)
    monkeypatch.setattr(os.path, "ismount", lambda p: False)
    res = chaos._mount(tmp_path / "out", 1 << 20)
    assert res == (False, "a tmpfs mounts here but mount -o remount,size=... exits 32")
    assert [c[0] for c in calls] == ["mount", "mount", "umount"] and calls[-1][-1] == str(tmp_path / "out")


def test_a_tmpfs_that_will_not_shrink_falls_back_to_the_write_limit(chaos, tmp_path, monkeypatch):
    """CI (stop 37): the tmpfs mounted and remounted at its size, then refused to shrink for the
    disk-full run (exit 32) and both chaos tests errored. The shrink now asks the tmpfs what it
    holds (whole pages, not the sum of file sizes), and where it is refused all the same the run
    keeps the tmpfs and limits the writes instead, saying so."""
    import subprocess
    import types

    sizes = []

    def run(cmd, **kw):
        sizes.append(int(cmd[2].split("size=")[1]))
        return types.SimpleNamespace(returncode=rc, stdout=b"", stderr=b"")

    monkeypatch.setattr(subprocess, "run", run)
    monkeypatch.setattr(os, "statvfs", lambda p: types.SimpleNamespace(f_blocks=100, f_bfree=40, f_frsize=4096))
    rc = 0
    assert chaos._fill_disk(tmp_path, margin=1000, fsize=5) == (True, None, "disk full: tmpfs (mounted, and remount checked)")
    assert sizes == [60 * 4096 + 1000]  # the pages in use, plus the margin
    rc = 32
    assert chaos._fill_disk(tmp_path, margin=1000, fsize=5) == (
        False, 5, f"disk full: RLIMIT_FSIZE write limit (tmpfs mounted, but its remount to {60 * 4096 + 1000} bytes exits 32)")


# --------------------------------------------------------------------------------------
# Found by the 1,000-file run
# --------------------------------------------------------------------------------------


def test_a_write_cut_short_never_becomes_the_output(tmp_path, monkeypatch):
    """On a full disk PyMeshLab's writer can report success for a cut file (a failed final flush);
    the rename put the truncated file in place as a finished output (found: 1 of 59 in the chaos run)."""
    import pymeshlab

    V, F = icosphere(3)
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(V, F))
    real = mio._write

    def short_write(ms, tmp, path):
        real(ms, tmp, path)
        data = Path(tmp).read_bytes()
        Path(tmp).write_bytes(data[: len(data) - 4096])  # the last buffer never reached the disk

    monkeypatch.setattr(mio, "_write", short_write)
    for ext in ("ply", "obj", "off"):
        with pytest.raises(MeshIOError, match="does not read back|reads back with"):
            mio.save_meshset_current(ms, tmp_path / f"a.{ext}", precision="float32" if ext == "ply" else None)
    assert sorted(os.listdir(tmp_path)) == []  # no output, no temporary


def test_a_full_disk_is_named_in_the_error(tmp_path, monkeypatch):
    import pymeshlab

    V, F = icosphere(1)
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(V, F))

    def fails(ms, tmp, path):
        raise MeshIOError(f"cannot write mesh {path}: Error encountered while exportering file: Output Stream Error")

    monkeypatch.setattr(mio, "_write", fails)
    monkeypatch.setattr(mio, "DISK_FULL_BYTES", 1 << 62)  # every disk is "full"
    with pytest.raises(MeshIOError, match=r"Output Stream Error \(No space left on device: \d+ bytes free in"):
        mio.save_meshset_current(ms, tmp_path / "a.ply")
    monkeypatch.setattr(mio, "DISK_FULL_BYTES", 0)
    with pytest.raises(MeshIOError) as e:
        mio.save_meshset_current(ms, tmp_path / "a.ply")
    assert "No space left" not in str(e.value)


def test_a_report_the_full_disk_cannot_hold_goes_to_the_temporary_folder(tmp_path, monkeypatch, capsys):
    """Before: the batch ended with 'error: [Errno 28] No space left on device' (exit 2) and the run's
    report (every failure's reason) was lost; the stale progress report stayed in its place."""
    import tempfile

    import meshlab_rnn.batch as batch

    V, F = icosphere(2)
    src = tmp_path / "in"
    src.mkdir()
    for i in range(2):
        save_mesh(src / f"s{i}.ply", V, F)
    (src / "bad.ply").write_bytes(b"garbage")
    out = tmp_path / "out"
    real = batch.write_report

    def full_disk(report, path):
        if Path(path).parent == out:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real(report, path)

    monkeypatch.setattr(batch, "write_report", full_disk)
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path / "tmp"))
    (tmp_path / "tmp").mkdir()
    rc = main(["batch", str(src), str(out), "--method", "bnf", "-j", "0", "-q"])
    err = capsys.readouterr().err
    assert rc == 1
    moved = list((tmp_path / "tmp").glob("meshlab-rnn-report.*.json"))
    assert len(moved) == 1, err
    assert f"cannot write the batch report {out / 'meshlab-rnn-report.json'}: No space left on device; it is in {moved[0]}" in err
    rows = {Path(r["input"]).name: r for r in json.loads(moved[0].read_text())["files"]}
    assert rows["bad.ply"]["status"] == "failed" and rows["bad.ply"]["error"]
    assert [rows[f"s{i}.ply"]["status"] for i in range(2)] == ["ok", "ok"]
    assert np.isfinite(json.loads(moved[0].read_text())["summary"]["seconds"])
