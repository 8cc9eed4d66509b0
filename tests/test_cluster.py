"""Batch on a real localhost Dask cluster: same bytes as a local run, probe, killed workers, poisoned files.

Every cluster here listens on 127.0.0.1 only, every wait has a timeout, and every
process a test starts is stopped by the test (LocalCluster's context, or the
subprocess fixture's kill of the process group it created).
"""

from __future__ import annotations

import hashlib
import json
import os
import signal
import socket
import subprocess
import sys
import time

import pytest

from model_fixtures import tiny_cascade, tiny_model_path  # noqa: F401

from meshlab_rnn import cluster
from meshlab_rnn.batch import run_batch
from meshlab_rnn.cli import main
from meshlab_rnn.io import load_mesh, save_mesh
from meshlab_rnn.noise import gaussian_noise
from meshlab_rnn.synth.shapes import icosphere

N_FILES = 6
BROKEN = b"ply\nformat ascii 1.0\nelement vertex 3\nend_header\n1 2\n"


@pytest.fixture(scope="module")
def tiny_model(tiny_model_path):  # noqa: F811
    return str(tiny_model_path)


@pytest.fixture(scope="module")
def distributed():
    d = pytest.importorskip("distributed", reason="the dask extra (dask[distributed]) is not installed")
    import cloudpickle

    # the worker-side helpers below travel by value (workers cannot import this test module)
    cloudpickle.register_pickle_by_value(sys.modules[__name__])
    return d


@pytest.fixture(scope="module")
def local_cluster(distributed):
    """Two worker processes (one thread each) and a scheduler on 127.0.0.1.

    One failure allowed, so a poisoned file is given up on after two dead workers, and
    one task per worker thread, so a dying worker takes only the file it was running.
    """
    import dask

    with dask.config.set({"distributed.scheduler.allowed-failures": 1,
                          "distributed.scheduler.worker-saturation": 1.0}):
        with distributed.LocalCluster(processes=True, n_workers=2, threads_per_worker=1, host="127.0.0.1",
                                      dashboard_address=None, death_timeout=60) as lc:
            with distributed.Client(lc, set_as_default=False, timeout=60) as client:
                client.wait_for_workers(2, timeout=120)
                yield lc, client


@pytest.fixture
def client(local_cluster):
    lc, client = local_cluster
    client.wait_for_workers(2, timeout=120)  # a test before may have killed one (its nanny restarts it)
    return client


def _make_folder(root, n=N_FILES, *, subdivisions=2, broken=True):
    V, F = icosphere(subdivisions)
    src, ref = root / "in", root / "ref"
    src.mkdir(parents=True)
    ref.mkdir()
    for i in range(n):
        save_mesh(src / f"s{i}.ply", gaussian_noise(V, F, level=0.3, seed=i), F)
    save_mesh(ref / "s0.ply", V, F)
    if broken:
        (src / "broken.ply").write_bytes(BROKEN)
    return src, ref


def _digest(folder, pattern="*.ply"):
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.glob(pattern))
            if not p.name.startswith(".")}


def _hidden(folder):
    return sorted(p.name for p in folder.rglob(".*"))


# --------------------------------------------------------------------------------------
# Without a cluster
# --------------------------------------------------------------------------------------


def test_scheduler_without_dask_says_how_to_install(tmp_path, monkeypatch, capsys):
    src, _ = _make_folder(tmp_path, n=1, broken=False)
    monkeypatch.setitem(sys.modules, "distributed", None)  # as if not installed
    rc = main(["batch", str(src), str(tmp_path / "out"), "--scheduler", "tcp://127.0.0.1:8786"])
    assert rc == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and err.startswith("meshlab-rnn: error:")
    assert "pip install 'meshlab-rnn[dask]'" in err
    assert not (tmp_path / "out").exists()  # refused before any work


def test_unreachable_scheduler_is_an_os_error(distributed):
    with pytest.raises(OSError, match="cannot reach the Dask scheduler at tcp://127.0.0.1:9"):
        cluster.connect("tcp://127.0.0.1:9", timeout=1)
    with pytest.raises(ValueError):
        cluster.connect("", timeout=1)


def test_rerun_keeps_an_output_an_earlier_attempt_wrote(tmp_path):
    """A worker that died after the atomic rename: the rerun reports it and does not write again."""
    V, F = icosphere(1)
    out = save_mesh(tmp_path / "out.ply", V, F)
    before = (out.stat().st_mtime_ns, out.read_bytes())
    task = {"input": str(tmp_path / "in.ply"), "output": str(out), "overwrite": False}
    res = cluster._job(task, "no-plugin-needed", True)
    assert res["status"] == "ok" and res["vertices"] == 42 and res["faces"] == 80
    assert "its metrics were not collected" in res["warning"]  # the input is gone: it cannot be run again
    assert (out.stat().st_mtime_ns, out.read_bytes()) == before


_RESULT_KEYS = ("status", "vertices", "faces", "mae", "mae_input", "solve_converged", "solve_fallback",
                "solve_self_check", "warning", "route")


@pytest.mark.parametrize("method", ["bnf", "rnn"])
def test_a_recomputed_task_collects_its_metrics(tmp_path, monkeypatch, tiny_cascade, method):  # noqa: F811
    """Issue 31 item 7: a task run again after its worker died between the atomic rename and its report
    found the output written and returned only the counts: no MAE, no solve_converged / solve_fallback,
    so the summary's mean MAE and fallbacks undercounted, silently. Now the job runs again beside the
    output (kept, not written again) and the record is the first attempt's."""
    src, ref = _make_folder(tmp_path, n=1, broken=False)
    monkeypatch.setattr(cluster, "_worker_model", lambda plugin: tiny_cascade, raising=False)
    task = {"input": str(src / "s0.ply"), "output": str(tmp_path / "s0.ply"), "reference": str(ref / "s0.ply"),
            "method": method, "model": None, "vertex_iterations": None, "overwrite": False,
            "vertex_update": "solve" if method == "rnn" else None}
    first = cluster._job(task, "plugin", True)  # the attempt whose worker then died before reporting
    out = tmp_path / "s0.ply"
    before = (out.stat().st_mtime_ns, out.read_bytes())
    again = cluster._job(task, "plugin", True)
    assert (out.stat().st_mtime_ns, out.read_bytes()) == before
    assert first["mae"] is not None and first["mae"] < first["mae_input"]
    if method == "rnn":
        assert first["solve_converged"] is not None and "solve_fallback" in first
    assert {k: again.get(k) for k in _RESULT_KEYS} == {k: first.get(k) for k in _RESULT_KEYS}
    assert again["output"] == str(out) and sorted(p.name for p in tmp_path.iterdir()) == ["in", "ref", "s0.ply"]


def test_stale_temporaries_of_our_outputs_are_removed(tmp_path):
    from meshlab_rnn.io import TEMP_MARK

    (tmp_path / "a.ply").write_bytes(b"x")
    ours = f".a.ply{TEMP_MARK}4242-k2j_8x0q"
    for name in (f"{ours}.ply", f"{ours}.obj", f".b.ply{TEMP_MARK}4242-k2j_8x0q.ply"):
        (tmp_path / name).write_bytes(b"partial")
    cluster._remove_stale_temporaries([tmp_path / "a.ply"])
    assert _hidden(tmp_path) == [f"{ours}.obj", f".b.ply{TEMP_MARK}4242-k2j_8x0q.ply"]


USER_FILES = (".{stem}.original.ply", ".{stem}.20240101.ply", ".{stem}.notes.ply", ".{stem}.k2j_8x0q.ply",
              ".{name}.bak", ".{name}.mrnn-tmp-old.ply")


def test_a_users_hidden_files_beside_an_output_are_kept(tmp_path):
    """Issue 31 item 1: the clean-up matched any eight-character word (``.NAME.XXXXXXXX.EXT``, an earlier
    naming of this package's temporaries), so a user's ``.scan.original.ply`` and ``.scan.20240101.ply``
    beside an output ``scan.ply`` were deleted. Only names with the package's mark, PID and random part go."""
    from meshlab_rnn.io import TEMP_MARK

    (tmp_path / "scan.ply").write_bytes(b"x")
    users = [f.format(stem="scan", name="scan.ply") for f in USER_FILES]
    for name in users:
        (tmp_path / name).write_bytes(b"the user's own")
    (tmp_path / f".scan.ply{TEMP_MARK}77-abc123.ply").write_bytes(b"partial")
    cluster._remove_stale_temporaries([tmp_path / "scan.ply"])
    assert _hidden(tmp_path) == sorted(users)
    assert all((tmp_path / n).read_bytes() == b"the user's own" for n in users)


def test_a_killed_workers_temporary_folder_is_removed(tmp_path):
    """io.save_mesh writes OBJ (and other formats with side files) into a hidden temporary folder, not a file.

    Found by CI: a worker killed while writing an OBJ left ``.m0002.obj.mrnn-tmp-PID-RAND/`` behind, which only
    file names (``.NAME.mrnn-tmp-PID-RAND.EXT``) were matched against.
    """
    from meshlab_rnn.io import TEMP_MARK

    left = tmp_path / f".m0002.obj{TEMP_MARK}13623-6dbynawe"
    left.mkdir()
    (left / "m0002.obj").write_text("v 0 0 0\n")
    (left / "m0002.obj.mtl").write_text("")
    other = tmp_path / f".m0003.obj{TEMP_MARK}13623-6dbynawe"  # not an output of this batch: kept
    other.mkdir()
    cluster._remove_stale_temporaries([tmp_path / "m0002.obj"])
    assert not left.exists() and other.is_dir()


# --------------------------------------------------------------------------------------
# On a LocalCluster
# --------------------------------------------------------------------------------------


def _count_model_loads():
    """On a worker: count model-file loads (models.load_any, which the plugin calls) from now on."""
    from meshlab_rnn import models

    orig = models.load_any
    models._test_loads = 0

    def load_any(path):
        models._test_loads += 1
        return orig(path)

    models._test_orig_load_any = orig
    models.load_any = load_any


def _model_loads_and_restore():
    from meshlab_rnn import models

    models.load_any = models._test_orig_load_any
    return models._test_loads


def test_cluster_batch_is_byte_identical_to_local_jobs_1(client, tmp_path, tiny_model):
    src, ref = _make_folder(tmp_path)
    local = run_batch(src, tmp_path / "local", model=tiny_model, jobs=1, reference_dir=ref)
    client.run(_count_model_loads)
    seen = []
    rep = run_batch(src, tmp_path / "dask", model=tiny_model, reference_dir=ref, client=client,
                    callback=seen.append)
    loads = client.run(_model_loads_and_restore)
    assert [r.status for r in rep.files] == [r.status for r in local.files] == ["failed"] + ["ok"] * N_FILES
    assert "broken.ply" in rep.files[0].input and rep.files[0].error.startswith("MeshIOError")
    assert _digest(tmp_path / "dask") == _digest(tmp_path / "local") and len(_digest(tmp_path / "local")) == N_FILES
    assert sorted(r.input for r in seen) == sorted(r.input for r in rep.files)  # each file reported once
    s0 = rep.files[1]
    assert s0.mae is not None and s0.mae == pytest.approx(local.files[1].mae) and s0.mae < s0.mae_input
    assert rep.options["scheduler"] == client.scheduler.address
    assert _hidden(tmp_path / "dask") == []  # no probe or temporary files left
    # the model reached every worker once (the plugin), not once per file
    assert sorted(loads.values()) == [1, 1], loads

    # resume skips the finished files on the cluster too; the broken one fails again
    again = run_batch(src, tmp_path / "dask", model=tiny_model, resume=True, client=client)
    assert [r.status for r in again.files] == ["failed"] + ["skipped"] * N_FILES
    # without resume or overwrite, existing outputs fail and are not touched
    mtimes = {p: p.stat().st_mtime_ns for p in (tmp_path / "dask").glob("*.ply")}
    third = run_batch(src, tmp_path / "dask", model=tiny_model, client=client)
    assert {r.status for r in third.files} == {"failed"} and "exists" in third.files[1].error
    assert {p: p.stat().st_mtime_ns for p in mtimes} == mtimes


def _private_storage():
    """On a worker: look for the client's probe under another name, as if it saw another disk."""
    from meshlab_rnn import cluster as c

    c._test_prefix, c.PROBE_PREFIX = c.PROBE_PREFIX, ".elsewhere-"


def _shared_storage_again():
    from meshlab_rnn import cluster as c

    c.PROBE_PREFIX = c._test_prefix


def test_a_worker_without_the_shared_folder_is_refused_up_front(client, tmp_path, capsys):
    src, _ = _make_folder(tmp_path, n=2, broken=False)
    one = sorted(client.scheduler_info()["workers"])[0]
    client.run(_private_storage, workers=[one])
    try:
        with pytest.raises(cluster.SharedStorageError, match=f"1 of 2 Dask worker.*{one}.*not visible"):
            run_batch(src, tmp_path / "out", method="bnf", client=client)
        assert list((tmp_path / "out").iterdir()) == []  # no output, no probe file left
        rc = main(["batch", str(src), str(tmp_path / "out"), "--method", "bnf",
                   "--scheduler", client.scheduler.address])
    finally:
        client.run(_shared_storage_again, workers=[one])
    assert rc == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "shared" in err.lower() and one in err
    assert not any((tmp_path / "out").glob("*.ply"))
    plugins = client.run(lambda dask_worker: list(dask_worker.plugins))
    assert not [p for v in plugins.values() for p in v if p.startswith("meshlab-rnn-model")]  # withdrawn


def test_an_unknown_model_is_refused_before_any_work(client, tmp_path):
    src, _ = _make_folder(tmp_path, n=1, broken=False)
    with pytest.raises(ValueError, match="neither a shipped model"):
        run_batch(src, tmp_path / "out", model="no-such-model", client=client)
    assert not any((tmp_path / "out").glob("*.ply"))


def test_a_killed_worker_costs_no_file(client, tmp_path, tiny_model):
    src, _ = _make_folder(tmp_path, n=8, subdivisions=3, broken=False)
    run_batch(src, tmp_path / "local", model=tiny_model, jobs=1)
    # issue 31 item 1: a user's own hidden files beside the outputs survive the clean-up
    (tmp_path / "dask").mkdir()
    users = sorted(f.format(stem=f"s{i}", name=f"s{i}.ply") for i in range(8) for f in USER_FILES[:2])
    for name in users:
        (tmp_path / "dask" / name).write_bytes(name.encode())
    pids = client.run(os.getpid)
    killed = {}

    def on_result(rec):
        if killed:
            return
        busy = [a for a, keys in client.processing().items() if keys]
        if busy:  # kill a worker in the middle of a file
            killed["worker"], killed["done_before"] = busy[0], len(done)
            os.kill(pids[busy[0]], signal.SIGKILL)

    done = []
    rep = run_batch(src, tmp_path / "dask", model=tiny_model, client=client,
                    callback=lambda r: (done.append(r.input), on_result(r)))
    assert killed and killed["done_before"] < 8, "the test did not kill a worker mid-run"
    assert [r.status for r in rep.files] == ["ok"] * 8, [r.error for r in rep.files]
    assert sorted(done) == sorted(set(done)) and len(done) == 8  # every file once
    assert _digest(tmp_path / "dask") == _digest(tmp_path / "local")
    assert _hidden(tmp_path / "dask") == users
    assert all((tmp_path / "dask" / n).read_bytes() == n.encode() for n in users)
    for p in (tmp_path / "dask").glob("s*.ply"):
        V, F = load_mesh(p)
        assert F.shape == (1280, 3)


def test_a_poisoned_file_is_given_up_on_and_reported(client, tmp_path, capsys):
    from distributed.diagnostics.plugin import WorkerPlugin

    class Poison(WorkerPlugin):
        """A file named poison*.ply kills the worker process that opens it (every worker, new ones too)."""

        def setup(self, worker):
            import meshlab_rnn.jobs as b

            self.orig = orig = b.process_file

            def process_file(input_path, *args, **kwargs):
                if os.path.basename(str(input_path)).startswith("poison"):
                    os._exit(3)  # like a segfault in a mesh reader
                return orig(input_path, *args, **kwargs)

            b.process_file = process_file

        def teardown(self, worker):
            import meshlab_rnn.jobs as b

            b.process_file = self.orig

    src, _ = _make_folder(tmp_path, n=5, broken=False)
    (src / "poison.ply").write_bytes((src / "s0.ply").read_bytes())
    client.register_plugin(Poison(), name="test-poison")
    try:
        rc = main(["batch", str(src), str(tmp_path / "out"), "--method", "bnf", "-q",
                   "--scheduler", client.scheduler.address])
    finally:
        client.wait_for_workers(2, timeout=120)
        client.unregister_worker_plugin("test-poison")  # its teardown restores process_file
    assert rc == 1
    err = capsys.readouterr().err
    assert "poison.ply" in err and "died 2 times" in err and "Traceback" not in err
    report = json.loads((tmp_path / "out" / "meshlab-rnn-report.json").read_text())
    status = {os.path.basename(r["input"]): r["status"] for r in report["files"]}
    assert status == {"poison.ply": "failed", **{f"s{i}.ply": "ok" for i in range(5)}}
    assert sorted(p.name for p in (tmp_path / "out").glob("*.ply")) == [f"s{i}.ply" for i in range(5)]


# --------------------------------------------------------------------------------------
# `dask scheduler` / `dask worker` / `meshlab-rnn batch --scheduler` as processes (docs/cluster.md)
# --------------------------------------------------------------------------------------


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def dask_processes(distributed, tmp_path):
    """Start `dask scheduler` and `dask worker --nworkers 2` (own process groups; killed afterwards)."""
    procs = []

    def start(*args):
        log = open(tmp_path / f"{args[0]}.log", "w")
        procs.append(subprocess.Popen([sys.executable, "-m", "dask", *args], stdout=log, stderr=subprocess.STDOUT,
                                      start_new_session=True, env=dict(os.environ, OMP_NUM_THREADS="1")))

    address = f"tcp://127.0.0.1:{_free_port()}"
    start("scheduler", "--host", "127.0.0.1", "--port", address.rsplit(":", 1)[1], "--no-dashboard")
    start("worker", address, "--nworkers", "2", "--nthreads", "1", "--host", "127.0.0.1", "--no-dashboard")
    try:
        with distributed.Client(address, timeout=60, set_as_default=False) as c:
            c.wait_for_workers(2, timeout=120)
        yield address
    finally:
        for p in procs[::-1]:
            try:
                os.killpg(p.pid, signal.SIGTERM)
            except ProcessLookupError:
                pass
        deadline = time.monotonic() + 30
        for p in procs:
            try:
                p.wait(timeout=max(1.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait(timeout=10)


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "meshlab_rnn.cli", *map(str, args)], capture_output=True,
                          text=True, timeout=300, env=dict(os.environ, OMP_NUM_THREADS="1"))


def test_cli_on_dask_scheduler_and_worker_processes(dask_processes, tmp_path, tiny_model):
    src, ref = _make_folder(tmp_path, n=4)
    local = _cli("batch", src, tmp_path / "local", "--model", tiny_model, "--jobs", "1", "-q")
    assert local.returncode == 1
    r = _cli("batch", src, tmp_path / "dask", "--model", tiny_model, "--scheduler", dask_processes,
             "--reference-dir", ref, "--report", tmp_path / "report.csv")
    assert r.returncode == 1, r.stderr  # the broken file
    assert "5 file(s): 4 ok, 1 failed" in r.stdout
    assert "5/5" in r.stderr  # the progress bar reached the end
    err = [ln for ln in r.stderr.splitlines() if ln.startswith("meshlab-rnn: error:")]
    assert len(err) == 1 and "broken.ply" in err[0] and "Traceback" not in r.stderr
    assert _digest(tmp_path / "dask") == _digest(tmp_path / "local") and len(_digest(tmp_path / "dask")) == 4
    assert "s0.ply" in (tmp_path / "report.csv").read_text()
    r = _cli("batch", src, tmp_path / "dask", "--model", tiny_model, "--scheduler", dask_processes, "--resume", "-q")
    assert r.returncode == 1
    rep = json.loads((tmp_path / "dask" / "meshlab-rnn-report.json").read_text())
    assert rep["summary"]["skipped"] == 4 and rep["summary"]["failed"] == 1


def test_cluster_overhead_benchmark_runs(distributed, tmp_path):
    script = os.path.join(os.path.dirname(__file__), "..", "benchmarks", "cluster_overhead.py")
    r = subprocess.run([sys.executable, script, "--files", "2", "--subdivisions", "1", "--repeats", "1",
                        "--method", "bnf"], capture_output=True, text=True, timeout=300, cwd=tmp_path,
                       env=dict(os.environ, OMP_NUM_THREADS="1"))
    assert r.returncode == 0, r.stderr[-3000:]
    assert "outputs byte-identical: yes" in r.stdout
    assert "| local `--jobs 2`" in r.stdout and "overhead per file (Dask - local):" in r.stdout


def test_no_worker_is_a_timeout(distributed, tmp_path):
    src, _ = _make_folder(tmp_path, n=1, broken=False)
    with distributed.LocalCluster(processes=True, n_workers=0, host="127.0.0.1", dashboard_address=None) as lc:
        with distributed.Client(lc, set_as_default=False, timeout=60) as c:
            with pytest.raises(TimeoutError, match="no Dask worker joined"):
                cluster.prepare(c, src, tmp_path / "out", timeout=1)


def _executing(dask_worker):
    return len(dask_worker.state.executing)


def test_interrupt_cancels_the_cluster_tasks_and_resume_finishes(client, tmp_path, tiny_model):
    src, _ = _make_folder(tmp_path, n=8, broken=False)
    # one Ctrl-C (a callback that raised again on the files recorded while the batch waits would be a second)
    rep = run_batch(src, tmp_path / "out", model=tiny_model, client=client, callback=_interrupt_once())
    assert rep.interrupted and not rep.ok
    counts = rep.counts()
    # a task cancelled while it runs finishes on its worker (Python threads cannot be stopped):
    # the batch waits for it, so the report matches the folder (issue 25 defect C)
    assert not any(client.run(_executing).values())  # nothing left running on the cluster
    assert counts["ok"] >= 1 and counts["ok"] + counts["cancelled"] == 8
    written = {p.name for p in (tmp_path / "out").glob("*.ply")}
    assert {os.path.basename(r.output) for r in rep.files if r.status == "ok"} == written
    rest = run_batch(src, tmp_path / "out", model=tiny_model, client=client, resume=True)
    assert rest.ok and rest.counts()["ok"] + rest.counts()["skipped"] == 8
    assert len(list((tmp_path / "out").glob("*.ply"))) == 8 and _hidden(tmp_path / "out") == []


# --------------------------------------------------------------------------------------
# Issue 25: defect A (relative --reference-dir) and review item 1 (a mixture model file)
# --------------------------------------------------------------------------------------


def test_relative_reference_dir_scores_on_workers_elsewhere(client, tmp_path, tiny_model, monkeypatch):
    """Defect A: the workers run in another folder; a relative reference folder must still be found."""
    src, ref = _make_folder(tmp_path, n=2, broken=False)
    monkeypatch.chdir(tmp_path)  # the workers were started in another folder
    cwds = client.run(os.getcwd)
    assert all(c != str(tmp_path) for c in cwds.values())
    rep = run_batch("in", "out", model=tiny_model, reference_dir="ref", client=client)
    assert [r.status for r in rep.files] == ["ok", "ok"], [r.error for r in rep.files]
    s0 = rep.files[0]
    local = run_batch("in", "local", model=tiny_model, reference_dir="ref", jobs=0)
    assert s0.mae is not None and s0.mae == pytest.approx(local.files[0].mae) and s0.mae < s0.mae_input


def test_plugin_loads_a_mixture_model_file():
    """Review item 1: the plugin loads any model kind the CLI loads, from the file's bytes."""
    from meshlab_rnn.models import load_model, model_path
    from meshlab_rnn.routing import RoutedDenoiser

    data = model_path("default").read_bytes()
    m = cluster.ModelPlugin("test-mixture", data).model()
    try:
        assert isinstance(m, RoutedDenoiser)
        assert type(m) is type(load_model()) and m.get_params().keys() == load_model().get_params().keys()
    finally:
        cluster.ModelPlugin("test-mixture").teardown()


def test_batch_on_dask_with_the_shipped_mixture_file(client, tmp_path):
    """Review item 1 end to end: `--model default.npz` (a mixture) on Dask equals the local run."""
    from meshlab_rnn.models import model_path

    src, _ = _make_folder(tmp_path, n=1, subdivisions=1, broken=False)
    model = tmp_path / "my_model.npz"
    model.write_bytes(model_path("default").read_bytes())
    local = run_batch(src, tmp_path / "local", model=str(model), jobs=0)
    rep = run_batch(src, tmp_path / "dask", model=str(model), client=client)
    assert [r.status for r in rep.files] == ["ok"], [r.error for r in rep.files]
    assert rep.files[0].route == local.files[0].route
    assert _digest(tmp_path / "dask") == _digest(tmp_path / "local")


def test_a_model_no_worker_can_load_is_one_line(client, tmp_path, capsys):
    """Review item 1: the worker probe's failure is the batch's one-line error, naming the model."""
    src, _ = _make_folder(tmp_path, n=1, subdivisions=1, broken=False)
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a model")
    rc = main(["batch", str(src), str(tmp_path / "out"), "--model", str(bad), "--scheduler", client.scheduler.address])
    assert rc == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and err.startswith("meshlab-rnn: error:"), err
    assert "cannot load the model" in err and "bad.npz" in err and "shared" not in err.lower()
    assert not any((tmp_path / "out").glob("*.ply"))


def test_a_killed_writers_temporary_file_is_removed(tmp_path):
    """Issue 25 review 9: the flake of test_a_killed_worker_costs_no_file.

    A worker killed while it wrote leaves io.atomic_path's temporary file
    (``.s3.ply.mrnn-tmp-PID-RANDOM.ply``), which the run's clean-up did not match
    (it knew only an earlier naming): the run left it whenever the kill landed in a write.
    """
    from meshlab_rnn.io import _temp_prefix

    out = tmp_path / "s3.ply"
    left = tmp_path / f"{_temp_prefix(out)}k2j_8x0q.ply"  # the name a write of out.ply gets
    left.write_bytes(b"partial")
    other = tmp_path / f"{_temp_prefix(tmp_path / 's4.ply')}k2j_8x0q.ply"  # not an output of this run
    other.write_bytes(b"partial")
    cluster._remove_stale_temporaries([out])
    assert not left.exists() and other.exists()


def test_every_failure_prints_its_line_on_dask_as_locally(client, tmp_path, capsys):
    """Issue 25 F: with Dask every failed file has its own warning line, as with the local pool, and a
    planning message (no reference mesh) is in the file's report row."""
    src, ref = _make_folder(tmp_path, n=2, broken=False)
    for i in range(3):
        (src / f"broken{i}.ply").write_bytes(BROKEN)
    lines = {}
    for name, extra in (("local", ["-j", "1"]), ("dask", ["--scheduler", client.scheduler.address])):
        rc = main(["batch", str(src), str(tmp_path / name), "--method", "bnf", "--reference-dir", str(ref), *extra])
        assert rc == 1
        err = capsys.readouterr().err
        lines[name] = sorted(ln.split("failed: ", 1)[1].split(":", 1)[0] for ln in err.splitlines()
                             if "WARNING: failed: " in ln)
        rows = {os.path.basename(r["input"]): r for r in
                json.loads((tmp_path / name / "meshlab-rnn-report.json").read_text())["files"]}
        assert rows["s1.ply"]["warning"] == f"no reference mesh for s1.ply in {ref}: no MAE"
        assert rows["s0.ply"]["warning"] is None and rows["s0.ply"]["mae"] is not None
    assert lines["dask"] == lines["local"] == [str(src / f"broken{i}.ply") for i in range(3)]


def test_a_result_lost_with_its_worker_before_it_is_read_is_not_a_failure(tmp_path, monkeypatch):
    """Found by the chaos test under load: a task finished, its worker was killed before the batch read its
    result, so the future was "lost" (computed again) when read; the batch went by its status and reported
    the file failed with "NoneType: None" although its output was written. Now it waits for the result.
    (A fake client: on a real cluster the window is a few milliseconds.)"""
    import types

    from meshlab_rnn.batch import FileResult

    class LostThenRecomputed:
        status = "lost"

        def __init__(self, task):
            self.task = task

        def result(self):
            self.status = "finished"
            return {"input": self.task["input"], "output": self.task["output"], "status": "ok", "faces": 320}

        def exception(self):
            self.result()
            return None

        def release(self):
            pass

    class Client:
        loop = None

        def run_on_scheduler(self, fn):
            return 3

        def submit(self, fn, task, plugin, fresh, key, pure):
            return LostThenRecomputed(task)

        def cancel(self, futures):
            pass

        def unregister_worker_plugin(self, name):
            pass

    fake = types.SimpleNamespace(as_completed=lambda futures, loop=None: list(futures),
                                 KilledWorker=type("KilledWorker", (Exception,), {}))
    monkeypatch.setattr(cluster, "_distributed", lambda: fake)
    tasks = [(FileResult(input=f"s{i}.ply", output=str(tmp_path / f"s{i}.ply")),
              {"input": f"s{i}.ply", "output": str(tmp_path / f"s{i}.ply")}) for i in range(3)]
    done = []
    cluster.run_tasks(Client(), tasks, lambda rec, res: done.append((rec.input, res["status"], res.get("error"))),
                      plugin="p")
    assert done == [(f"s{i}.ply", "ok", None) for i in range(3)]


# --------------------------------------------------------------------------------------
# Issue 31: Ctrl-C on Dask says what it does and does it; per-file warnings on the client
# --------------------------------------------------------------------------------------


def _gate_plugin(started, release, *, temp_for=()):
    """A worker plugin: every file marks ``started/NAME`` and waits for ``release/NAME`` (events, not the clock).

    For the names in ``temp_for`` it first leaves a temporary file as io's atomic write names it, beside the
    output, as a write in progress does."""
    from distributed.diagnostics.plugin import WorkerPlugin

    class Gate(WorkerPlugin):
        def setup(self, worker):
            import meshlab_rnn.jobs as b

            self.orig = orig = b.process_file

            def process_file(input_path, output_path, *args, **kwargs):
                from meshlab_rnn.io import TEMP_MARK

                name = os.path.basename(str(input_path))
                if name in temp_for:
                    out = os.path.join(os.path.dirname(str(output_path)), f".{name}{TEMP_MARK}{os.getpid()}-w1ting.ply")
                    open(out, "w").close()
                open(os.path.join(started, name), "w").close()
                deadline = time.monotonic() + 120
                while not os.path.exists(os.path.join(release, name)) and time.monotonic() < deadline:
                    time.sleep(0.02)
                return orig(input_path, output_path, *args, **kwargs)

            b.process_file = process_file

        def teardown(self, worker):
            import meshlab_rnn.jobs as b

            b.process_file = self.orig

    return Gate()


class _OnMessage(__import__("logging").Handler):
    """Runs ``action`` when the package logs a message containing ``text`` (an event to wait on)."""

    def __init__(self, text, action):
        super().__init__()
        self.text, self.action, self.seen = text, action, []

    def emit(self, record):
        msg = record.getMessage()
        if self.text in msg:
            self.seen.append(msg)
            self.action()


def _wait_for_files(folder, n, timeout=120):
    deadline = time.monotonic() + timeout
    while len(list(folder.iterdir())) < n:
        assert time.monotonic() < deadline, f"fewer than {n} files in {folder}"
        time.sleep(0.02)
    return sorted(p.name for p in folder.iterdir())


def _release_all(started, release):
    for p in started.iterdir():
        (release / p.name).touch()


@pytest.fixture
def gate(client, tmp_path):
    import logging

    started, release = tmp_path / "started", tmp_path / "release"
    started.mkdir()
    release.mkdir()
    handlers = []

    def install(*, temp_for=(), on_message=None):
        client.register_plugin(_gate_plugin(str(started), str(release), temp_for=temp_for), name="test-gate")
        if on_message is not None:
            handlers.append(_OnMessage(*on_message))
            logging.getLogger("meshlab_rnn").addHandler(handlers[-1])
        return handlers[-1] if handlers else None

    yield started, release, install
    for h in handlers:
        logging.getLogger("meshlab_rnn").removeHandler(h)
    for name in [f"s{i}.ply" for i in range(20)]:
        (release / name).touch()
    deadline = time.monotonic() + 60  # no task of the test may still run when the next test starts
    while any(client.run(_executing).values()) and time.monotonic() < deadline:
        time.sleep(0.1)
    client.unregister_worker_plugin("test-gate")


def test_ctrl_c_on_dask_waits_for_the_files_in_progress_and_says_so(client, tmp_path, gate, monkeypatch):
    """Issue 31 item 14: Ctrl-C on a Dask batch ended (exit 130) with no message while the files in progress
    finished on the workers, their results thrown away (the folder settled them, metrics not collected). Now
    it says it waits for them, and records them with their metrics, as the local batch does."""
    started, release, install = gate
    src, _ = _make_folder(tmp_path, n=8, broken=False)
    said = install(on_message=("waiting up to", lambda: _release_all(started, release)))
    monkeypatch.setattr(cluster, "INTERRUPT_GRACE", 20.0)  # before the fix the wait timed out
    first = _wait_in_thread(started, release, 2)  # both workers inside a file: let one finish
    rep = run_batch(src, tmp_path / "out", method="bnf", client=client, callback=_interrupt_once())
    first.join()
    assert rep.interrupted
    import re

    # the worker that finished the first file may have started another before the interrupt: 1 or 2 in progress
    m = [re.search(r"waiting up to 20 s for the (\d) file\(s\) in progress on the Dask cluster", t) for t in said.seen]
    assert len(m) == 1 and m[0], said.seen
    busy = int(m[0].group(1))
    assert sorted(p.name for p in started.iterdir()) == sorted(os.path.basename(r.input) for r in rep.files
                                                                 if r.status == "ok")
    ok = [r for r in rep.files if r.status == "ok"]
    assert busy in (1, 2) and len(ok) == 1 + busy and {r.status for r in rep.files} == {"ok", "cancelled"}
    for r in ok:  # recorded from their results, not settled from the folder
        assert r.faces == 320 and r.seconds is not None and r.warning is None, r
    assert {os.path.basename(r.output) for r in ok} == {p.name for p in (tmp_path / "out").glob("*.ply")}


def _interrupt_once():
    calls = []

    def callback(rec):
        calls.append(rec)
        if len(calls) == 1:
            raise KeyboardInterrupt

    return callback


def _wait_in_thread(started, release, n):
    """In a thread: once ``n`` files are started (every worker busy), release the first of them."""
    import threading

    def go():
        names = _wait_for_files(started, n)
        (release / names[0]).touch()

    t = threading.Thread(target=go, daemon=True)
    t.start()
    return t


def test_ctrl_c_on_dask_leaves_what_may_still_be_written(client, tmp_path, gate, monkeypatch):
    """Issue 31 item 1: after Ctrl-C, a wait for the running tasks that timed out went on to remove their
    temporaries ("every task has ended" was false there). A file still running keeps its temporary and its
    row says so."""
    from meshlab_rnn.io import TEMP_MARK

    started, release, install = gate
    src, _ = _make_folder(tmp_path, n=8, broken=False)
    install(temp_for=tuple(f"s{i}.ply" for i in range(8)))
    monkeypatch.setattr(cluster, "INTERRUPT_GRACE", 1.0)
    first = _wait_in_thread(started, release, 2)
    rep = run_batch(src, tmp_path / "out", method="bnf", client=client, callback=_interrupt_once())
    first.join()
    done = [os.path.basename(r.input) for r in rep.files if r.status == "ok"]
    for p in started.iterdir():  # a write in progress (every file started and not released): not removed
        if p.name not in done:
            assert len(list((tmp_path / "out").glob(f".{p.name}{TEMP_MARK}*"))) == 1, _hidden(tmp_path / "out")
    still = [r for r in rep.files if r.warning and cluster.STILL_RUNNING in r.warning]
    # every file started and not released is still running: named, and cancelled in the report
    assert len(done) == 1 and sorted(os.path.basename(r.input) for r in still) == sorted(
        p.name for p in started.iterdir() if p.name not in done), [(r.status, r.warning) for r in rep.files]
    assert still and {r.status for r in still} == {"cancelled"}


def test_a_dask_batch_prints_each_files_warnings_on_the_client(client, tmp_path, capsys):
    """Issue 31 item 14: the local batch prints a file's warnings on stderr (its workers do); a Dask batch
    printed none on the client (they went to the workers' logs). -q quiets them and keeps them in the report."""
    V, F = icosphere(2)
    src = tmp_path / "in"
    src.mkdir()
    (src / "loose.obj").write_text("".join(f"v {x} {y} {z}\n" for x, y, z in V)
                                   + "".join(f"v {5 + i} 0 0\n" for i in range(7))
                                   + "".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in F))
    save_mesh(src / "plain.ply", V, F)
    for quiet in (False, True):
        out = tmp_path / f"out{quiet}"
        rc = main(["batch", str(src), str(out), "--method", "bnf", "--scheduler", client.scheduler.address,
                   *(["-q"] if quiet else [])])
        assert rc == 0
        err = capsys.readouterr().err
        lines = [ln for ln in err.splitlines() if "WARNING" in ln]
        want = f"meshlab-rnn: WARNING: {src.resolve() / 'loose.obj'}: 7 of its 169 vertices are in no face"
        assert [ln.startswith(want) for ln in lines] == ([] if quiet else [True]), err
        rows = json.loads((out / "meshlab-rnn-report.json").read_text())["files"]
        assert [r["warning"] is not None and "7 of its 169" in r["warning"] for r in rows] == [True, False]
