"""The per-file job lives in ``meshlab_rnn.jobs``; the local pool and Dask are two executors over it.

``batch.py`` (the local process pool) and ``cluster.py`` (Dask) used to import each other:
``batch`` took ``prepare``/``run_tasks`` from ``cluster`` and ``cluster`` took the job
(``_worker``) from ``batch``. Now both take the job (``jobs.run_job``) from ``jobs`` and
``cluster`` does not import ``batch`` at all, so the circle is gone.
"""

from __future__ import annotations

import ast
from pathlib import Path

import meshlab_rnn

PKG = Path(meshlab_rnn.__file__).resolve().parent


def _imports(module: str) -> list[tuple[int, str, tuple[str, ...], bool]]:
    """(line, imported module, names, at module level) of every import in ``meshlab_rnn/<module>.py``."""
    tree = ast.parse((PKG / f"{module}.py").read_text(encoding="utf-8"))
    top = {id(n) for n in tree.body}
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            if node.level == 1:
                name = node.module or ""
            elif node.level == 0 and (node.module or "").startswith("meshlab_rnn."):
                name = node.module.split(".", 1)[1]
            else:
                continue
            names = tuple(a.name for a in node.names)
            if not name:  # "from . import batch"
                for n in names:
                    out.append((node.lineno, n, (), id(node) in top))
            else:
                out.append((node.lineno, name.split(".")[0], names, id(node) in top))
        elif isinstance(node, ast.Import):
            for a in node.names:
                if a.name.startswith("meshlab_rnn."):
                    out.append((node.lineno, a.name.split(".")[1], (), id(node) in top))
    return out


def test_cluster_does_not_import_batch():
    bad = [i for i in _imports("cluster") if i[1] == "batch"]
    assert bad == []


def test_batch_imports_cluster_only_lazily_and_only_the_executor():
    from_cluster = [i for i in _imports("batch") if i[1] == "cluster"]
    # run_batch hands planned tasks to the Dask executor when given a client; nothing at module level
    assert all(not top for *_, top in from_cluster)
    assert {n for _, _, names, _ in from_cluster for n in names} == {"prepare", "run_tasks"}


def test_both_executors_take_the_job_from_jobs():
    assert any(i[1] == "jobs" and "run_job" in i[2] for i in _imports("batch"))
    assert any(i[1] == "jobs" and "run_job" in i[2] for i in _imports("cluster"))
    assert [i for i in _imports("jobs") if i[1] in ("batch", "cluster")] == []


def test_the_job_is_defined_once_and_re_exported():
    from meshlab_rnn import batch, cluster, jobs

    assert jobs.process_file is batch.process_file
    assert jobs.run_job is batch.run_job is cluster.run_job
    assert "run_job" in jobs.__all__
    assert jobs.METHODS is batch.METHODS == ("rnn", "bnf", "gnf")
    assert jobs.process_file.__module__ == "meshlab_rnn.jobs"
    assert "process_file" in batch.__all__


def test_the_job_records_a_bad_file_instead_of_raising(tmp_path):
    from meshlab_rnn.jobs import run_job

    task = {"input": str(tmp_path / "missing.ply"), "output": str(tmp_path / "out.ply"),
            "method": "bnf", "model": None, "vertex_iterations": None}
    rec = run_job(task)
    assert rec["status"] == "failed"
    assert rec["error"] == f"MeshIOError: no such mesh file: {tmp_path / 'missing.ply'}"
    assert not (tmp_path / "out.ply").exists()
