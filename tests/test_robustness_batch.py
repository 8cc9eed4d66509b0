"""Batch crash safety: SIGKILL partway and ``--resume``; a worker process that dies.

The batch runs in a subprocess whose main script is this file: worker processes
(spawned) import it too, and with ``MRNN_TEST_HOOK`` set it wraps
``meshlab_rnn.jobs.process_file`` (the job every executor runs) there, to make each file slow (so the kill
lands partway) or to make the worker die by a real SIGSEGV on chosen files.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

_HOOK = os.environ.get("MRNN_TEST_HOOK", "")


def _install_hook() -> None:
    import meshlab_rnn.jobs as jobs

    real = jobs.process_file

    def hooked(input_path, output_path, **kw):
        for part in _HOOK.split(","):
            kind, _, arg = part.partition(":")
            if kind == "slow":
                time.sleep(float(arg))
            elif kind == "segfault" and "segfault" in Path(input_path).name:
                os.kill(os.getpid(), signal.SIGSEGV)  # what a crash inside PyMeshLab does
            elif kind == "gate":
                # gate:DIR:N: the files after the first N mark DIR/NAME.started and wait for DIR/go
                # (the test's events, not the clock)
                gate, n = arg.rsplit(":", 1)
                name = Path(input_path).name
                if sorted(p.name for p in Path(input_path).parent.iterdir()).index(name) >= int(n):
                    (Path(gate) / f"{name}.started").touch()
                    deadline = time.monotonic() + 120
                    while not (Path(gate) / "go").exists() and time.monotonic() < deadline:
                        time.sleep(0.02)
        return real(input_path, output_path, **kw)

    jobs.process_file = hooked


if _HOOK:
    _install_hook()

if __name__ == "__main__":
    from meshlab_rnn.cli import main

    sys.exit(main())


import json  # noqa: E402

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from meshlab_rnn.cli import main  # noqa: E402
from meshlab_rnn.io import TEMP_MARK, load_mesh, save_mesh  # noqa: E402
from meshlab_rnn.noise import gaussian_noise  # noqa: E402
from meshlab_rnn.synth.shapes import icosphere  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def _scans(folder: Path, n: int, *, prefix: str = "scan") -> list[Path]:
    V, F = icosphere(2)
    return [save_mesh(folder / f"{prefix}_{i:02d}.ply", gaussian_noise(V, F, level=0.3, seed=i), F) for i in range(n)]


def _default_sigint() -> None:
    # A test runner started in the background (`cmd &` in a script) runs with SIGINT ignored, and a child
    # inherits that: the batch would never see the Ctrl-C these tests send. Give it a terminal's default.
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _batch_proc(args, hook: str):
    env = dict(os.environ, MRNN_TEST_HOOK=hook, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    return subprocess.Popen([sys.executable, __file__, "batch", *map(str, args)], env=env, cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
                            preexec_fn=_default_sigint)


def _outputs(out: Path) -> list[str]:
    return sorted(p.name for p in out.glob("*.ply")) if out.is_dir() else []


def _check_outputs(src: Path, out: Path, names) -> None:
    for name in names:
        V0, F0 = load_mesh(src / name)
        V1, F1 = load_mesh(out / name)
        assert V1.shape == V0.shape and np.isfinite(V1).all()
        np.testing.assert_array_equal(F1, F0)


@pytest.mark.parametrize("victim", ["group", "parent"])
def test_sigkill_partway_then_resume(tmp_path, victim, capsys):
    src, out = tmp_path / "in", tmp_path / "out"
    inputs = _scans(src, 10)
    names = [p.name for p in inputs]
    proc = _batch_proc([src, out, "--method", "bnf", "--jobs", "2", "--tasks-per-worker", "3", "-q"], "slow:0.4")
    try:
        deadline = time.monotonic() + 120
        while len(_outputs(out)) < 3 and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.02)
        assert proc.poll() is None, f"the batch ended before the kill:\n{proc.communicate()[1][-2000:]}"
        os.killpg(proc.pid, signal.SIGKILL) if victim == "group" else proc.kill()
        proc.wait(timeout=60)
        assert proc.returncode == -signal.SIGKILL
        if victim == "parent":
            # orphaned workers finish their file (atomically) and exit once the parent's pipe is gone
            deadline = time.monotonic() + 60
            while time.monotonic() < deadline:
                alive = subprocess.run(["pgrep", "-s", str(proc.pid)], capture_output=True, text=True).stdout.split()
                if not alive:
                    break
                time.sleep(0.1)
    finally:
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    done = _outputs(out)
    assert 3 <= len(done) < len(names), done  # killed partway
    _check_outputs(src, out, done)  # what exists under a final name is complete
    # a writer killed mid-write leaves its temporary file; simulate one from a dead process
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    (out / f".{names[-1]}{TEMP_MARK}{dead.pid}-abc.ply").write_bytes(b"ply\nformat ascii 1.0\n")
    (out / f".{names[-2]}{TEMP_MARK}{dead.pid}-xyz").mkdir()
    mtimes = {n: (out / n).stat().st_mtime_ns for n in done}
    # the killed run wrote its report as it went: what it finished is there, to be carried over
    progress = json.loads((out / "meshlab-rnn-report.json").read_text())
    assert [Path(r["input"]).name for r in progress["files"]] == names
    finished = {Path(r["input"]).name: r for r in progress["files"] if r["status"] == "ok"}
    assert set(finished) <= set(done)

    rc = main(["batch", str(src), str(out), "--method", "bnf", "--jobs", "1", "--resume", "-q"])
    assert rc == 0, capsys.readouterr().err
    report = json.loads((out / "meshlab-rnn-report.json").read_text())
    status = {Path(r["input"]).name: r["status"] for r in report["files"]}
    assert sorted(status) == names
    assert {status[n] for n in done} == {"skipped"}  # no file is done twice
    assert {status[n] for n in names if n not in done} == {"ok"}
    assert {n: (out / n).stat().st_mtime_ns for n in done} == mtimes
    carried = {Path(r["input"]).name: r for r in report["files"]}
    for n, r in finished.items():
        assert (carried[n]["seconds"], carried[n]["faces"]) == (r["seconds"], r["faces"])
    _check_outputs(src, out, names)
    assert sorted(p.name for p in out.iterdir()) == sorted(names + ["meshlab-rnn-report.json"])  # no temp files


def test_a_dying_worker_costs_only_its_file(tmp_path):
    src, out = tmp_path / "in", tmp_path / "out"
    good = [p.name for p in _scans(src, 5)]
    bad = [p.name for p in _scans(src, 2, prefix="0_segfault")]  # first in line: files queue up behind them
    proc = _batch_proc([src, out, "--method", "bnf", "--jobs", "2", "-q"], "segfault")
    try:
        _, err = proc.communicate(timeout=300)
    finally:
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    assert proc.returncode == 1, err
    assert "Traceback" not in err
    err_lines = [ln for ln in err.strip().splitlines() if "error:" in ln]
    assert len(err_lines) == 1 and "2 file(s) failed" in err_lines[0] and "worker process died" in err_lines[0]
    report = json.loads((out / "meshlab-rnn-report.json").read_text())
    by = {Path(r["input"]).name: r for r in report["files"]}
    assert {by[n]["status"] for n in good} == {"ok"}
    for n in bad:
        assert by[n]["status"] == "failed" and "worker process died" in by[n]["error"]
    _check_outputs(src, out, good)
    assert sorted(p.name for p in out.iterdir()) == sorted(good + ["meshlab-rnn-report.json"])


def _read_lines(stream, lines: list, seen, text: str):
    """In a thread: collect ``stream``'s lines; set ``seen`` once one contains ``text``."""
    import threading

    def run():
        for ln in stream:
            lines.append(ln)
            if text in ln:
                seen.set()

    t = threading.Thread(target=run, daemon=True)
    t.start()
    return t


def test_ctrl_c_report_matches_the_folder(tmp_path):
    """Issue 25 defect C: files whose workers finish after Ctrl-C are reported as done, not cancelled.

    Issue 31 items 12 and 14: events, not the clock (a 0.3 s sleep said "both workers are inside a file"):
    the first two files pass, the next ones wait inside the job until the batch has said that it waits for
    them. And Ctrl-C as a terminal sends it, to the whole process group: the workers got it too, so the
    files the batch said it waited for were cancelled after all."""
    import re
    import threading

    src, out, gate = tmp_path / "in", tmp_path / "out", tmp_path / "gate"
    gate.mkdir()
    names = [p.name for p in _scans(src, 8)]
    proc = _batch_proc([src, out, "--method", "bnf", "--jobs", "2"], f"gate:{gate}:2")
    lines, said = [], threading.Event()
    reader = _read_lines(proc.stderr, lines, said, "waiting up to")
    try:
        deadline = time.monotonic() + 120
        # both workers inside a file: the two files after the first two are waiting at the gate
        while (len(_outputs(out)) < 2 or len(list(gate.glob("*.started"))) < 2) and proc.poll() is None:
            assert time.monotonic() < deadline, "".join(lines)[-2000:]
            time.sleep(0.02)
        assert proc.poll() is None, "".join(lines)[-2000:]
        os.killpg(proc.pid, signal.SIGINT)  # Ctrl-C in a terminal: the batch and its workers
        assert said.wait(60), "".join(lines)[-2000:]  # the batch says it waits for them, then they go on
        (gate / "go").touch()
        proc.wait(timeout=120)
        reader.join(timeout=30)
        err = "".join(lines)
        assert proc.returncode == 130, err
        said_n = re.search(r"waiting up to 30 s for the (\d) file\(s\) in progress or queued to the workers", err)
        assert said_n, err
        deadline = time.monotonic() + 30  # any worker still alive would write now
        while subprocess.run(["pgrep", "-s", str(proc.pid)], capture_output=True).stdout and time.monotonic() < deadline:
            time.sleep(0.1)
    finally:
        (gate / "go").touch()
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    report = json.loads((out / "meshlab-rnn-report.json").read_text())
    status = {Path(r["input"]).name: r["status"] for r in report["files"]}
    done = set(_outputs(out))
    started = {p.name[: -len(".started")] for p in gate.glob("*.started")}
    # the files it said it waited for are done: the two at the gate and those queued behind them
    assert done == set(names[:2]) | started and len(started) == int(said_n.group(1)), (status, done, started, err)
    assert {n for n, s in status.items() if s == "ok"} == done, (status, done)
    assert {status[n] for n in names if n not in done} == {"cancelled"}
    assert report["summary"]["interrupted"] is True
    _check_outputs(src, out, sorted(done))
