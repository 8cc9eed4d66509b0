#!/usr/bin/env python
"""What a Dask cluster costs per file: 2 Dask workers against ``--jobs 2`` on the same folder.

Generates a folder of noisy icospheres, then times, on this machine:

- the local batch, ``run_batch(jobs=2)`` (what ``meshlab-rnn batch --jobs 2``
  runs; each run starts its own pool of two spawned processes);
- the same batch on a ``LocalCluster`` of two worker processes with one thread
  each on 127.0.0.1 (what ``--scheduler`` runs). The cluster is started once and
  timed apart, as a real cluster outlives a batch; each timed run includes the
  shared-storage probe and sending the model to the workers.

The two are run in alternation (local, Dask, Dask, local, ...), so that both see the
same load on a shared machine. It prints wall seconds (the fastest run, the least
disturbed one, and the median), the overhead per file ``(dask - local) / files``
from both and from the median of the paired differences, the worker time per file spent outside the
per-file job (dispatch, pool start), and checks that both
give byte-identical outputs. The figures in docs/cluster.md come from this script.

Usage::

    python benchmarks/cluster_overhead.py                       # 40 files of 320 faces, 5 repeats
    python benchmarks/cluster_overhead.py --files 4 --subdivisions 2 --repeats 1
"""

from __future__ import annotations

import argparse
import hashlib
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from meshlab_rnn.batch import run_batch  # noqa: E402
from meshlab_rnn.evaluation import machine_description  # noqa: E402
from meshlab_rnn.io import save_mesh  # noqa: E402
from meshlab_rnn.noise import gaussian_noise  # noqa: E402
from meshlab_rnn.synth.shapes import icosphere  # noqa: E402


def _digest(folder: Path) -> dict:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.glob("*.ply"))}


def _timed(fn) -> tuple[float, object]:
    t0 = time.perf_counter()
    res = fn()
    return time.perf_counter() - t0, res


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--files", type=int, default=40, help="meshes in the folder (default 40)")
    ap.add_argument("--subdivisions", type=int, default=2, help="icosphere subdivisions (2: 320 faces: small files show the overhead)")
    ap.add_argument("--repeats", type=int, default=5, help="timed runs of each")
    ap.add_argument("--method", default="rnn", choices=("rnn", "bnf", "gnf"))
    ap.add_argument("--model", default=None, help="model for rnn (default: the shipped default)")
    args = ap.parse_args(argv)
    if args.files < 1 or args.repeats < 1 or args.subdivisions < 0:
        ap.error("--files and --repeats must be >= 1, --subdivisions >= 0")

    from distributed import Client, LocalCluster

    with tempfile.TemporaryDirectory(prefix="meshlab-rnn-cluster-bench-") as tmp:
        tmp = Path(tmp)
        src = tmp / "in"
        src.mkdir()
        V, F = icosphere(args.subdivisions)
        for i in range(args.files):
            save_mesh(src / f"m{i:04d}.ply", gaussian_noise(V, F, level=0.3, seed=i), F)
        kw = dict(method=args.method, model=args.model)

        local, dask_runs = [], []
        outside = {"local": [], "dask": []}  # per file: worker time not spent in the per-file job

        def note(name, t, rep):
            assert rep.ok, rep.summary()
            inside = sum(r.seconds or 0.0 for r in rep.files)
            outside[name].append((2 * t - inside) / len(rep.files))

        def run_local(r):
            t, rep = _timed(lambda: run_batch(src, tmp / f"local{r}", jobs=2, **kw))
            note("local", t, rep)
            local.append(t)

        def run_dask(r):
            t, rep = _timed(lambda: run_batch(src, tmp / f"dask{r}", client=client, **kw))
            note("dask", t, rep)
            dask_runs.append(t)

        t_start, (cluster, client) = _timed(lambda: _start_cluster(LocalCluster, Client))
        try:
            run_batch(src, tmp / "warmup", client=client, **kw)  # workers import PyMeshLab once, untimed
            for r in range(args.repeats):
                for run in ((run_local, run_dask) if r % 2 == 0 else (run_dask, run_local)):
                    run(r)
        finally:
            client.close()
            cluster.close()
        same = all(_digest(tmp / f"dask{r}") == _digest(tmp / "local0") for r in range(args.repeats))

    n = args.files
    ml, md = statistics.median(local), statistics.median(dask_runs)
    fl, fd = min(local), min(dask_runs)
    paired = statistics.median(d - x for d, x in zip(dask_runs, local))
    print(f"# cluster overhead: {n} files, icosphere({args.subdivisions}) = {F.shape[0]} faces, "
          f"method {args.method}, {args.repeats} repeat(s)")
    print(f"machine: {machine_description()}; load average {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    print()
    print("| run | fastest wall s | median wall s | all runs, s | fastest s per file |")
    print("|---|---|---|---|---|")
    print(f"| local `--jobs 2` (pool started per run) | {fl:.2f} | {ml:.2f} | "
          f"{' '.join(f'{x:.2f}' for x in local)} | {fl / n:.3f} |")
    print(f"| Dask, 2 workers x 1 thread (probe + model per run) | {fd:.2f} | {md:.2f} | "
          f"{' '.join(f'{x:.2f}' for x in dask_runs)} | {fd / n:.3f} |")
    print(f"| Dask cluster start (once, not per batch) | {t_start:.2f} | | | |")
    print()
    print(f"overhead per file (Dask - local): fastest runs {(fd - fl) / n * 1000:+.1f} ms, "
          f"median runs {(md - ml) / n * 1000:+.1f} ms, median of paired runs {paired / n * 1000:+.1f} ms")
    print("worker time outside the per-file job, per file (2 x wall - sum of the files' own seconds) / files: "
          f"local {statistics.median(outside['local']) * 1000:.0f} ms, Dask {statistics.median(outside['dask']) * 1000:.0f} ms "
          "(medians; local includes starting the pool and importing PyMeshLab in each run)")
    print(f"outputs byte-identical: {'yes' if same else 'NO'}")
    return 0 if same else 1


def _start_cluster(LocalCluster, Client):
    cluster = LocalCluster(processes=True, n_workers=2, threads_per_worker=1, host="127.0.0.1",
                           dashboard_address=None)
    client = Client(cluster, set_as_default=False)
    client.wait_for_workers(2, timeout=120)
    return cluster, client


if __name__ == "__main__":
    sys.exit(main())
