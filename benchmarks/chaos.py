#!/usr/bin/env python
"""A chaos batch: a folder of generated meshes with broken files mixed in, and faults while it runs.

Builds a folder of ``--files`` meshes (default 1,000): noisy icospheres, boxes and open grids of
200-2,000 faces in PLY, OBJ and OFF, a few larger icospheres (20,480 faces), and broken files:
empty, truncated, not a mesh, NaN coordinates, a PLY and an OBJ face naming a vertex that does
not exist, a point cloud, a folder named ``x.ply``, and a file nobody may read (mode 000).

The local run (``meshlab-rnn batch -j 2 --method bnf``, as subprocesses):

1. a worker process is killed (SIGKILL) part-way, then the whole batch (its process group)
   is killed with SIGKILL; both kills wait on events, not on the clock or output counts: a gate in
   the job (``MRNN_CHAOS_GATE``) holds the file that starts at 10% (then 30%) of the folder and
   names the worker holding it, which is killed (then the batch) while it is inside that file;
2. ``--resume`` runs on into an output folder on a small filesystem that fills up (a tmpfs
   of a few MB mounted when this runs as root and may mount and remount it, which is checked
   right after mounting, then shrunk to the pages it holds plus a margin; otherwise, or where it
   will not shrink, a write limit, ``RLIMIT_FSIZE``, set in the batch process and its workers:
   the large outputs exceed it; ``faults`` says which and why);
3. space is freed (the tmpfs grown, or the limit lifted) and ``--resume`` finishes.

After runs 2 and 3 it checks: every input in the report exactly once (the folder ``x.ply`` is
no input: the batch takes files); every ``ok`` / ``skipped`` output complete and valid (loads,
the input's face count, finite); no partial or temporary file in the output folder; every
failure with its reason; at the end every good file ``ok`` and every broken one refused (or
processed with a warning, where docs/robustness.md says so). It prints files/s and the counts.

A user's own hidden files (``.NAME.original.EXT``, ``.NAME.20240101.EXT``) are seeded beside the
outputs before each run; every check counts those removed or changed (``user files removed``,
which must be 0).

Unreadable permissions as root: mode 000 does not stop root (CAP_DAC_OVERRIDE). The batch
processes are then started without CAP_DAC_OVERRIDE and CAP_DAC_READ_SEARCH in their
capability bounding set (still uid 0), so that mode 000 truly denies the read; where that is not
possible the script says the fault could not be injected and expects the file to be processed.

``--dask`` runs the same folder (a copy) on a local Dask cluster of 4 worker processes on
127.0.0.1, kills one worker part-way and corrupts one input file not yet processed during the
run, then checks the same accounting and that every output equals the local batch's, byte for
byte (the corrupted file apart). The classical ``--method bnf`` is used throughout: the faults,
not the model, are the point (the learned path runs the same per-file job, ``meshlab_rnn.jobs``).

Usage::

    python benchmarks/chaos.py                      # 1,000 files, local
    python benchmarks/chaos.py --files 60 --dask    # small, local then Dask
"""

from __future__ import annotations

import argparse
import collections
import ctypes
import hashlib
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

# The broken files and what the batch must do with each: "failed", or "ok" (processed with a warning)
BROKEN = {
    "broken_empty.ply": "failed",
    "broken_truncated.ply": "failed",
    "broken_not_a_mesh.obj": "failed",
    "broken_nan.ply": "failed",
    "broken_bad_index.obj": "ok",  # docs/robustness.md: processed without that face, with a warning
    "broken_bad_index.ply": "failed",
    "broken_point_cloud.ply": "failed",
    "broken_unreadable.ply": "failed",
    "broken_cut.obj": "failed",  # cut off inside its face list (head -c), ending "f 4811//4811 4762//4762 5800//"
}

USER_FILES = (".{stem}.original{ext}", ".{stem}.20240101{ext}")
"""A user's own hidden files beside an output NAME.EXT (issue 31 item 1): no clean-up may remove them."""


def log(msg: str) -> None:
    print(f"chaos: {msg}", flush=True)


# --------------------------------------------------------------------------------------
# The folder
# --------------------------------------------------------------------------------------


def make_folder(folder: Path, n: int, *, seed: int = 0) -> dict:
    """Write ``n`` input files (good and broken) into ``folder``; return ``{name: expected}``.

    ``expected[name]`` is ``("ok", faces)`` for a file to process, ``("failed", None)`` for one to refuse.
    """
    import numpy as np

    from meshlab_rnn.io import save_mesh
    from meshlab_rnn.noise import gaussian_noise
    from meshlab_rnn.synth.primitives import box, icosphere, plane_grid

    folder.mkdir(parents=True)
    rng = np.random.default_rng(seed)
    expected: dict[str, tuple] = {}
    n_large = max(1, n // 300)
    n_good = n - len(BROKEN) - n_large
    ico2, ico3 = icosphere(2), icosphere(3)
    for i in range(n_good):
        kind = i % 4
        if kind == 0:
            V, F = ico2 if i % 8 == 0 else ico3
        elif kind == 1:
            V, F = box(tuple(rng.uniform(0.5, 2.0, 3)), target_faces=int(rng.integers(200, 2000)))
        elif kind == 2:
            V, F = plane_grid(int(rng.integers(10, 31)))
        else:
            V, F = box((1.0, 1.0, 1.0), target_faces=int(rng.integers(200, 2000)))
        ext = ("ply", "ply", "obj", "off")[i % 4 if i % 3 else 0]
        name = f"m{i:04d}.{ext}"
        save_mesh(folder / name, gaussian_noise(V, F, level=0.3, seed=i), F)
        expected[name] = ("ok", int(F.shape[0]))
    V, F = icosphere(5)
    for j in range(n_large):
        save_mesh(folder / f"large{j}.ply", gaussian_noise(V, F, level=0.3, seed=10_000 + j), F)
        expected[f"large{j}.ply"] = ("ok", int(F.shape[0]))

    (folder / "broken_empty.ply").write_bytes(b"")
    full = (folder / "m0000.ply").read_bytes()
    (folder / "broken_truncated.ply").write_bytes(full[: len(full) // 2])
    (folder / "broken_not_a_mesh.obj").write_bytes(bytes(rng.integers(0, 256, 4000, dtype=np.uint8)))
    (folder / "broken_nan.ply").write_text(
        "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
        "element face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\nnan 1 0\n0 0 1\n3 0 1 2\n")
    V, F = icosphere(1)
    obj = "".join(f"v {x} {y} {z}\n" for x, y, z in V) + "".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in F)
    (folder / "broken_bad_index.obj").write_text(obj + f"f 1 2 {len(V) + 50}\n")
    expected["broken_bad_index.obj"] = ("ok", int(F.shape[0]))
    (folder / "broken_bad_index.ply").write_text(
        "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
        "element face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n1 0 0\n0 0 1\n3 0 1 7\n")
    pts = "".join(f"{x} {y} {z}\n" for x, y, z in V)
    (folder / "broken_point_cloud.ply").write_text(
        f"ply\nformat ascii 1.0\nelement vertex {len(V)}\nproperty float x\nproperty float y\nproperty float z\n"
        f"end_header\n{pts}")
    V3, F3 = icosphere(3)
    N3 = V3 / np.linalg.norm(V3, axis=1, keepdims=True)
    obj = ("".join(f"v {x:.6f} {y:.6f} {z:.6f}\n" for x, y, z in V3) + "".join(f"vn {x:.6f} {y:.6f} {z:.6f}\n" for x, y, z in N3)
           + "".join(f"f {a + 1}//{a + 1} {b + 1}//{b + 1} {c + 1}//{c + 1}\n" for a, b, c in F3))
    cut = obj.index("f ", len(obj) * 9 // 10)
    cut = obj.index(" ", obj.index(" ", cut + 2) + 1) + 1  # "f a//a b//b " then the third corner unfinished
    (folder / "broken_cut.obj").write_text(obj[:cut] + obj[cut:].split("/", 1)[0] + "//")
    shutil.copyfile(folder / "m0000.ply", folder / "broken_unreadable.ply")
    os.chmod(folder / "broken_unreadable.ply", 0)
    (folder / "x.ply").mkdir()  # a folder named like a mesh: no input of the batch (it takes files)
    for name, status in BROKEN.items():
        expected.setdefault(name, (status, None))
    return expected


# --------------------------------------------------------------------------------------
# Running the batch under faults
# --------------------------------------------------------------------------------------

PR_CAPBSET_DROP = 24
CAP_DAC_OVERRIDE, CAP_DAC_READ_SEARCH = 1, 2


def _drop_dac() -> None:
    """In the child before exec: no CAP_DAC_OVERRIDE / CAP_DAC_READ_SEARCH, so mode 000 stops root too."""
    libc = ctypes.CDLL(None, use_errno=True)
    for cap in (CAP_DAC_OVERRIDE, CAP_DAC_READ_SEARCH):
        if libc.prctl(PR_CAPBSET_DROP, cap, 0, 0, 0) != 0:
            raise OSError(ctypes.get_errno(), "prctl(PR_CAPBSET_DROP)")


def unreadable_works(folder: Path) -> bool:
    """Whether a batch process started by :func:`start` is denied the mode-000 file."""
    code = f"open({str(folder / 'broken_unreadable.ply')!r}, 'rb')"
    r = subprocess.run([sys.executable, "-c", code], preexec_fn=_preexec(None), capture_output=True)
    return r.returncode != 0 and b"PermissionError" in r.stderr


def _preexec(fsize: int | None):
    def fn():
        os.setsid()  # its own process group: the SIGKILL of "the whole batch" takes its workers too
        if os.geteuid() == 0:
            try:
                _drop_dac()
            except OSError:
                pass  # unreadable_works() tells
        if fsize is not None:
            import resource

            resource.setrlimit(resource.RLIMIT_FSIZE, (fsize, fsize))

    return fn


GATE_ENV = "MRNN_CHAOS_GATE"
"""``DIR:K1:K2``: in the batch's workers, the K1-th and K2-th file to start are held (see :func:`_install_gate`)."""


def _install_gate(spec: str) -> None:
    """Hold chosen files inside the job, so that a kill lands on a worker in the middle of a file.

    Each file that starts takes the next number (a counter under a lock in ``DIR``); the
    ``K1``-th writes ``DIR/hold1`` (its worker's pid) and waits for ``DIR/release1``, the
    ``K2``-th writes ``DIR/hold2`` and waits to be killed. The batch's process and its
    workers run this script as their main module, so they install it on import.
    """
    import fcntl

    import meshlab_rnn.jobs as jobs

    gate, k1, k2 = spec.rsplit(":", 2)
    gate, holds = Path(gate), {int(k1): "1", int(k2): "2"}
    real = jobs.process_file

    def process_file(input_path, output_path, **kw):
        with open(gate / "lock", "a+") as fh:
            fcntl.flock(fh, fcntl.LOCK_EX)
            fh.seek(0)
            n = len(fh.read())
            fh.write(".")  # one character per file started
        which = holds.get(n)
        if which is not None:
            (gate / f"hold{which}.tmp").write_text(f"{os.getpid()} {Path(input_path).name}")
            os.replace(gate / f"hold{which}.tmp", gate / f"hold{which}")
            deadline = time.monotonic() + 600
            while not (gate / f"release{which}").exists() and time.monotonic() < deadline:
                time.sleep(0.01)
        return real(input_path, output_path, **kw)

    jobs.process_file = process_file


if os.environ.get(GATE_ENV):  # the batch's process, and its pool's workers (this script is their main module)
    _install_gate(os.environ[GATE_ENV])


def start(args: list[str], *, fsize: int | None = None, log_path: Path, gate: str | None = None) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""),
               OMP_NUM_THREADS="1")
    env.pop(GATE_ENV, None)
    if gate is not None:
        env[GATE_ENV] = gate
    fh = open(log_path, "ab")
    cmd = [sys.executable, str(Path(__file__).resolve()), "_batch", *args]
    return subprocess.Popen(cmd, stdout=fh, stderr=fh, env=env, preexec_fn=_preexec(fsize), cwd=str(log_path.parent))


def wait_for_hold(proc: subprocess.Popen, gate: Path, which: str, timeout: float) -> tuple[int, str] | None:
    """Wait until the gate holds a file (``(pid, name)`` of its worker); None if the batch ended first."""
    t = time.monotonic() + timeout
    while time.monotonic() < t:
        try:
            pid, name = (gate / f"hold{which}").read_text().split(" ", 1)
            return int(pid), name
        except (OSError, ValueError):
            pass
        if proc.poll() is not None:
            return None
        time.sleep(0.01)
    return None


def outputs_done(out: Path) -> int:
    try:
        return sum(1 for p in out.iterdir() if p.is_file() and not p.name.startswith(".")
                   and p.suffix.lower() in (".ply", ".obj", ".off"))
    except OSError:
        return 0


# --------------------------------------------------------------------------------------
# Checking
# --------------------------------------------------------------------------------------


def seed_user_files(out_dir: Path, expected: dict) -> dict:
    """Write a user's own hidden files (:data:`USER_FILES`) beside every good file's output; ``{path: bytes}``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    seeded = {}
    for name, (st, _) in expected.items():
        if st == "ok":
            stem, ext = os.path.splitext(name)
            for pattern in USER_FILES:
                p = out_dir / pattern.format(stem=stem, ext=ext)
                p.write_bytes(f"the user's own file beside {name}\n".encode())
                seeded[p] = p.read_bytes()
    return seeded


def user_files_removed(seeded: dict) -> list[str]:
    """The seeded user files that are gone or changed."""
    out = []
    for p, data in seeded.items():
        try:
            if p.read_bytes() == data:
                continue
        except OSError:
            pass
        out.append(p.name)
    return out


def check(in_dir: Path, out_dir: Path, report_path: Path, expected: dict, *, final: bool,
          allow_failure=lambda name, error: False, ignore=(), seeded=None) -> dict:
    """The accounting of one run; ``problems`` lists what is wrong (empty: nothing lost).

    ``seeded``: the user's files (:func:`seed_user_files`); each one removed or changed is a problem.
    """
    import numpy as np

    from meshlab_rnn.batch import find_inputs
    from meshlab_rnn.io import load_mesh

    problems = []
    report = json.loads(report_path.read_text())
    rows = collections.Counter(Path(r["input"]).name for r in report["files"])
    inputs = {p.name for p in find_inputs(in_dir)}
    for name in inputs - set(rows):
        problems.append(f"{name}: not in the report")
    for name, k in rows.items():
        if k != 1:
            problems.append(f"{name}: {k} rows in the report")
        if name not in inputs:
            problems.append(f"{name}: in the report but no input")
    if "x.ply" in rows:
        problems.append("the folder x.ply is in the report")
    counts = collections.Counter()
    for r in report["files"]:
        name, st = Path(r["input"]).name, r["status"]
        counts[st] += 1
        want, faces = expected.get(name, ("?", None))
        if st in ("ok", "skipped"):
            if want != "ok" and name not in ignore:
                problems.append(f"{name}: {st}, but it should be refused")
                continue
            try:
                V, F = load_mesh(r["output"])
            except (OSError, ValueError) as exc:
                problems.append(f"{name}: output {r['output']} does not load: {exc}")
                continue
            if faces is not None and name not in ignore and F.shape[0] != faces:
                problems.append(f"{name}: output has {F.shape[0]} faces, input {faces}")
            if not np.isfinite(V).all():
                problems.append(f"{name}: output not finite")
        elif st == "failed":
            if not r.get("error"):
                problems.append(f"{name}: failed without a reason")
            elif want == "ok" and name not in ignore and not allow_failure(name, r["error"]):
                problems.append(f"{name}: a good file failed: {r['error']}")
            if want == "ok" and Path(r["output"]).exists() and r.get("vertices") is None:
                problems.append(f"{name}: failed, yet its output exists")
        else:
            problems.append(f"{name}: {st}")
        if final and want == "ok" and st not in ("ok", "skipped") and name not in ignore:
            problems.append(f"{name}: lost ({st})")
    seeded = seeded or {}
    hidden = [str(p.relative_to(out_dir)) for p in out_dir.rglob(".*") if p not in seeded]
    if hidden:
        problems.append(f"partial or temporary files left: {hidden[:5]}{' ...' if len(hidden) > 5 else ''}")
    removed = user_files_removed(seeded)
    if removed:
        problems.append(f"{len(removed)} of the user's {len(seeded)} own files removed or changed: {removed[:5]}")
    return {"counts": dict(counts), "rows": sum(rows.values()), "problems": problems,
            "user_files": len(seeded), "user_files_removed": len(removed)}


def digests(folder: Path) -> dict:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in folder.iterdir()
            if p.is_file() and not p.name.startswith(".") and p.suffix.lower() in (".ply", ".obj", ".off")}


# --------------------------------------------------------------------------------------
# The local run
# --------------------------------------------------------------------------------------


def _mount(path: Path, size: int) -> tuple[bool, str]:
    """Mount a tmpfs of ``size`` bytes at ``path`` and check that it remounts (the run resizes it).

    Returns
    -------
    (bool, str)
        Whether the tmpfs is mounted, and why not: some machines mount a tmpfs but refuse
        ``mount -o remount,size=...`` (exit 32); the tmpfs is then unmounted again and the run
        fills the disk with the ``RLIMIT_FSIZE`` write limit instead.
    """
    path.mkdir(parents=True, exist_ok=True)
    if os.geteuid() != 0:
        return False, "not root"
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)], capture_output=True)
    if r.returncode != 0:
        return False, f"mount -t tmpfs exits {r.returncode}"
    r = subprocess.run(["mount", "-o", f"remount,size={size}", str(path)], capture_output=True)
    if r.returncode != 0:
        subprocess.run(["umount", str(path)], capture_output=True)
        if os.path.ismount(path):
            subprocess.run(["umount", "-l", str(path)], capture_output=True)
        return False, f"a tmpfs mounts here but mount -o remount,size=... exits {r.returncode}"
    return True, ""


def _remount(path: Path, size: int) -> int:
    """Resize the tmpfs at ``path`` to ``size`` bytes; the exit status of ``mount -o remount``."""
    return subprocess.run(["mount", "-o", f"remount,size={size}", str(path)], capture_output=True).returncode


def _fill_disk(out: Path, *, margin: int, fsize: int) -> tuple[bool, int | None, str]:
    """Make the tmpfs at ``out`` nearly full, or fall back to a write limit of ``fsize`` bytes.

    The tmpfs is shrunk to what it holds (its own count, ``statvfs``: a file takes whole pages,
    so the sum of file sizes is short of it and a remount below the pages in use is refused,
    exit 32) plus ``margin``. Where the remount is refused all the same, the run keeps the roomy
    tmpfs and limits the writes instead.

    Returns
    -------
    (bool, int or None, str)
        Whether the tmpfs was shrunk; the write limit to set (None where it was shrunk); and the
        fault line that says which.
    """
    st = os.statvfs(out)
    size = (st.f_blocks - st.f_bfree) * st.f_frsize + margin
    rc = _remount(out, size)
    if rc == 0:
        return True, None, "disk full: tmpfs (mounted, and remount checked)"
    return False, fsize, (f"disk full: RLIMIT_FSIZE write limit (tmpfs mounted, but its remount to "
                          f"{size} bytes exits {rc})")


def run_local(work: Path, in_dir: Path, expected: dict, *, jobs: int = 2, mount: bool = True,
              timeout: float = 3600) -> dict:
    """Kill a worker, SIGKILL the batch, resume onto a filling disk, free space, resume; check each."""
    out = work / "out"
    report = out / "meshlab-rnn-report.json"
    blog = work / "batch.log"
    faults = []
    n = len(expected)  # x.ply is no input
    good_bytes = sum((in_dir / k).stat().st_size for k, (st, _) in expected.items() if st == "ok")
    small = max((in_dir / k).stat().st_size for k, (st, f) in expected.items()
                if st == "ok" and not k.startswith("large"))
    base = ["batch", str(in_dir), str(out), "--method", "bnf", "-j", str(jobs), "-q"]
    if mount:
        mounted, why = _mount(out, max(good_bytes * 4, 1 << 20))  # roomy for the first run
    else:
        mounted, why = False, "--no-mount"
    faults.append("disk full: tmpfs (mounted, and remount checked)" if mounted
                  else f"disk full: RLIMIT_FSIZE write limit (no tmpfs: {why})")
    if not unreadable_works(in_dir):
        expected["broken_unreadable.ply"] = ("ok", expected["m0000.ply"][1])
        faults.append("unreadable file: CANNOT be injected here (a root without CAP_DAC_OVERRIDE is refused); "
                      "expected to be processed")
    else:
        faults.append("unreadable file: mode 000, batch run without CAP_DAC_OVERRIDE")
    seeded = seed_user_files(out, expected)  # beside every output to be (after the line above: its expectation)
    t0 = time.perf_counter()
    try:
        # run 1: a worker killed inside a file, then the whole batch while a worker is inside one
        gate = work / "gate"
        shutil.rmtree(gate, ignore_errors=True)
        gate.mkdir()
        p = start(base, log_path=blog, gate=f"{gate}:{max(2, n // 10)}:{max(4, n * 3 // 10)}")
        held = wait_for_hold(p, gate, "1", timeout)
        if held:
            os.kill(held[0], signal.SIGKILL)
            faults.append(f"worker killed (pid {held[0]}) inside {held[1]}, at {outputs_done(out)} outputs")
            (gate / "release1").touch()
        held = wait_for_hold(p, gate, "2", timeout)
        if held:
            os.killpg(p.pid, signal.SIGKILL)
            faults.append(f"batch SIGKILLed (process group) while a worker was inside {held[1]}, "
                          f"at {outputs_done(out)} outputs")
        p.wait()
        done1 = outputs_done(out)
        # run 2: --resume onto a disk that fills up. The write limit: the files above it fail; the
        # report (about 600 bytes a row) must still fit. The largest files went first (the pool's
        # order), so few may be left above it: the count says
        limit = max(2 * small // 3, 600 * n + (16 << 10))
        shrunk, fsize = False, limit
        if mounted:
            shrunk, fsize, faults[0] = _fill_disk(out, margin=max(good_bytes // 10, 128 << 10), fsize=limit)
        log2 = work / "batch-diskfull.log"
        rc2 = start(base + ["--resume"], fsize=fsize, log_path=log2).wait()
        full = ("No space left" if shrunk else "File too large")
        # the report cannot be written onto the full disk: the batch says where it put it instead
        moved = re.search(r"cannot write the batch report .*; it is in (\S+) \(free space", log2.read_text())
        report2 = Path(moved.group(1)) if moved else report
        c2 = None
        if report2.is_file() and json.loads(report2.read_text())["summary"]["total"] == n:
            c2 = check(in_dir, out, report2, expected, final=False, seeded=seeded,
                       allow_failure=lambda name, e: full in e or "bytes free" in e)
            failed_full = sum(1 for r in json.loads(report2.read_text())["files"] if full in (r.get("error") or ""))
            faults.append(f"disk full during --resume: {failed_full} file(s) failed with '{full}' (rc {rc2}); "
                          + (f"the report written to {report2} instead" if moved else "the report written"))
            if moved:
                report2.unlink()
        else:
            faults.append(f"disk full during --resume: the report could not be written (rc {rc2})")
        with open(blog, "ab") as fh:
            fh.write(log2.read_bytes())
        # run 3: space freed, --resume to the end
        if shrunk:
            rc = _remount(out, good_bytes * 4 + (8 << 20))
            if rc != 0:
                faults.append(f"space could NOT be freed: growing the tmpfs exits {rc}")
        rc3 = start(base + ["--resume"], log_path=blog).wait()
        seconds = time.perf_counter() - t0
        c3 = check(in_dir, out, report, expected, final=True, seeded=seeded)
        result = {"files": n, "seconds": round(seconds, 1), "files_per_s": round(n / seconds, 2),
                  "faults": faults, "outputs_after_kill": done1, "run2": c2, "final": c3, "rc": [rc2, rc3]}
        if c2 is None:
            result["final"]["problems"].append("the disk-full run left no complete report")
        # the outputs, for the Dask comparison (without the user's files), before the tmpfs goes
        shutil.copytree(out, work / "out_local", ignore=shutil.ignore_patterns(".*"))
        if not mounted:
            shutil.rmtree(out)
        return result
    finally:
        if mounted:
            subprocess.run(["umount", "-l", str(out)], capture_output=True)


# --------------------------------------------------------------------------------------
# The Dask run
# --------------------------------------------------------------------------------------


def _dask_driver(in_dir: str, out_dir: str, corrupt: str, state_path: str, workers: int) -> None:
    """Runs in a child process: a LocalCluster, the batch, a worker killed and a file corrupted part-way."""
    import distributed

    from meshlab_rnn.batch import run_batch, write_report

    state = {"faults": []}
    with distributed.LocalCluster(processes=True, n_workers=workers, threads_per_worker=1, host="127.0.0.1",
                                  dashboard_address=None, death_timeout=60) as lc:
        with distributed.Client(lc, set_as_default=False, timeout=60) as client:
            client.wait_for_workers(workers, timeout=120)
            pids = client.run(os.getpid)
            done = []
            n = sum(1 for p in Path(in_dir).iterdir() if p.is_file())

            def on_result(rec):
                done.append(rec.input)
                # on the results as they come (events), from 10% on until a worker is busy to be killed
                if len(done) >= max(2, n // 10) and not any("killed" in f for f in state["faults"]):
                    busy = [a for a, keys in client.processing().items() if keys]
                    if busy:
                        os.kill(pids[busy[0]], signal.SIGKILL)
                        state["faults"].append(f"worker killed (pid {pids[busy[0]]}) at {len(done)} results")
                if len(done) >= max(3, n // 5) and not any("corrupted" in f for f in state["faults"]):
                    p = Path(corrupt)
                    data = p.read_bytes()
                    p.write_bytes(data[: len(data) // 3])
                    state["faults"].append(f"{p.name} corrupted (truncated) at {len(done)} results")

            t0 = time.perf_counter()
            rep = run_batch(in_dir, out_dir, method="bnf", client=client, callback=on_result)
            state["seconds"] = time.perf_counter() - t0
            write_report(rep, Path(out_dir) / "meshlab-rnn-report.json")
            state["callbacks"] = len(done)
            state["distinct_callbacks"] = len(set(done))
    Path(state_path).write_text(json.dumps(state))


def run_dask(work: Path, in_dir: Path, expected: dict, local_out: Path, *, workers: int = 4,
             timeout: float = 3600) -> dict:
    din, dout = work / "in_dask", work / "out_dask"
    shutil.copytree(in_dir, din, symlinks=True)
    os.chmod(din / "broken_unreadable.ply", 0)
    seeded = seed_user_files(dout, expected)
    # the last good file in the folder's order: the batch reaches it last, after the corruption
    corrupt = sorted(k for k, (st, _) in expected.items() if st == "ok" and k.startswith("m"))[-1]
    state_path = work / "dask_state.json"
    code = ("import sys; sys.path.insert(0, %r); import chaos; chaos._dask_driver(*sys.argv[1:5], int(sys.argv[5]))"
            % str(Path(__file__).resolve().parent))
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""), OMP_NUM_THREADS="1")
    with open(work / "dask.log", "ab") as fh:
        p = subprocess.Popen([sys.executable, "-c", code, str(din), str(dout), str(din / corrupt), str(state_path),
                              str(workers)], env=env, stdout=fh, stderr=fh, preexec_fn=_preexec(None))
        try:
            rc = p.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()
            raise
    if rc != 0:
        raise RuntimeError(f"the Dask driver failed (rc {rc}); see {work / 'dask.log'}")
    state = json.loads(state_path.read_text())
    c = check(din, dout, dout / "meshlab-rnn-report.json", expected, final=True, ignore={corrupt}, seeded=seeded)
    rows = {Path(r["input"]).name: r for r in json.loads((dout / "meshlab-rnn-report.json").read_text())["files"]}
    crow = rows[corrupt]
    if crow["status"] == "failed" and not crow.get("error"):
        c["problems"].append(f"{corrupt}: corrupted, failed without a reason")
    if state["callbacks"] != state["distinct_callbacks"]:
        c["problems"].append(f"{state['callbacks'] - state['distinct_callbacks']} file(s) reported twice")
    a, b = digests(local_out), digests(dout)
    a.pop(corrupt, None), b.pop(corrupt, None)
    differ = sorted(k for k in set(a) | set(b) if a.get(k) != b.get(k))
    if differ:
        c["problems"].append(f"{len(differ)} output(s) differ from the local batch's: {differ[:5]}")
    n = len(rows)
    return {"files": n, "seconds": round(state["seconds"], 1), "files_per_s": round(n / state["seconds"], 2),
            "faults": state["faults"], "corrupted": f"{corrupt}: {crow['status']} {crow.get('error') or ''}".strip(),
            "equal_to_local": len(a) - len(differ), "final": c}


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["_batch"]:  # a batch of the run (start()): this script is its main module, for the gate
        from meshlab_rnn.cli import main as cli_main

        return cli_main(argv[1:])
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--files", type=int, default=1000, help="inputs in the folder, broken ones included (>= 30)")
    ap.add_argument("--dask", action="store_true", help="then run it on a local Dask cluster too")
    ap.add_argument("--workers", type=int, default=4, help="Dask worker processes (default 4)")
    ap.add_argument("--jobs", type=int, default=2, help="local batch processes (default 2)")
    ap.add_argument("--no-mount", action="store_true", help="fill the disk with RLIMIT_FSIZE, not a tmpfs")
    ap.add_argument("--work", type=Path, help="work folder (default: a temporary one, removed)")
    ap.add_argument("--json", type=Path, help="write the figures there too")
    args = ap.parse_args(argv)
    if args.files < 30:
        ap.error("--files must be >= 30")
    tmp = None
    work = args.work
    if work is None:
        tmp = tempfile.mkdtemp(prefix="meshlab-rnn-chaos-")
        work = Path(tmp)
    try:
        in_dir = work / "in"
        t = time.perf_counter()
        expected = make_folder(in_dir, args.files - 1)  # and the folder x.ply
        log(f"{len(expected)} inputs written in {time.perf_counter() - t:.1f} s ({len(BROKEN)} broken, "
            f"and a folder named x.ply) in {in_dir}")
        res = {"local": run_local(work, in_dir, expected, jobs=args.jobs, mount=not args.no_mount)}
        _print("local", res["local"])
        if args.dask:
            res["dask"] = run_dask(work, in_dir, expected, work / "out_local", workers=args.workers)
            _print("dask", res["dask"])
        if args.json:
            args.json.write_text(json.dumps(res, indent=2) + "\n")
        lost = sum(len(r["final"]["problems"]) for r in res.values())
        log("nothing lost" if not lost else f"{lost} problem(s)")
        return 0 if not lost else 1
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)


def _print(name: str, r: dict) -> None:
    log(f"[{name}] {r['files']} files in {r['seconds']} s: {r['files_per_s']} files/s; final counts "
        f"{r['final']['counts']}; user files removed: {r['final']['user_files_removed']} of {r['final']['user_files']}")
    for f in r["faults"]:
        log(f"[{name}] fault: {f}")
    if r.get("corrupted"):
        log(f"[{name}] corrupted file: {r['corrupted']}; {r['equal_to_local']} outputs equal to the local batch's")
    if r.get("run2"):
        log(f"[{name}] disk-full run: counts {r['run2']['counts']}, problems {len(r['run2']['problems'])}")
        for p in r["run2"]["problems"][:10]:
            log(f"[{name}]   disk-full run problem: {p}")
    for p in r["final"]["problems"][:20]:
        log(f"[{name}] PROBLEM: {p}")


if __name__ == "__main__":
    sys.exit(main())
