"""Start-up cost: a fresh ``meshlab-rnn`` process imports only what its command needs.

Each check runs in a subprocess, so that the import state is fresh (this test
process has imported scikit-learn, torch and more). The timings themselves are in
``benchmarks/speed.py --fixed-cost``; these tests pin the imports that made them slow.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from meshlab_rnn.io import load_mesh, save_mesh
from meshlab_rnn.synth.shapes import icosphere

# Never needed to denoise one mesh with the shipped model: scikit-learn (~1.2-1.9 s, with
# scipy.stats) was imported by the estimators' base class; the rest by commands apply never runs.
NOT_FOR_APPLY = ("sklearn", "torch", "scipy.stats", "scipy.spatial", "matplotlib", "dask", "distributed",
                 "meshlab_rnn.batch", "meshlab_rnn.batch_report", "meshlab_rnn.jobs", "meshlab_rnn.cluster", "meshlab_rnn.evaluation",
                 "meshlab_rnn.report",
                 "meshlab_rnn.render", "meshlab_rnn.preview", "meshlab_rnn.training", "meshlab_rnn.shapes",
                 "meshlab_rnn.synth", "meshlab_rnn._moved", "meshlab_rnn.gate_training",
                 "meshlab_rnn.cli.model", "meshlab_rnn.cli.inspect")  # the other commands' modules (lazy dispatch)
NOT_FOR_HELP = ("numpy", "scipy", "pymeshlab") + NOT_FOR_APPLY

_RUN = """
import json, sys
from meshlab_rnn.cli import main
rc = main(json.loads(sys.argv[1]))
prefixes = tuple(json.loads(sys.argv[2]))
loaded = sorted({p for p in prefixes for m in sys.modules if m == p or m.startswith(p + ".")})
print("\\n" + json.dumps({"rc": rc, "loaded": loaded}))
"""


def _fresh(argv: list[str], prefixes) -> dict:
    env = dict(os.environ, OMP_NUM_THREADS="1")
    r = subprocess.run([sys.executable, "-c", _RUN, json.dumps(argv), json.dumps(list(prefixes))],
                       capture_output=True, text=True, timeout=300, env=env)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize("noisy", [True, False], ids=["noisy", "clean"])
def test_apply_imports_no_sklearn_torch_scipy_stats_spatial_or_other_commands(tmp_path, noisy):
    import numpy as np

    V, F = icosphere(2)  # closed, 320 faces
    if noisy:  # along the radius, about a fifth of the mean edge
        V = V * (1 + 0.02 * np.random.default_rng(0).standard_normal(len(V)))[:, None]
    src, dst = tmp_path / "ico.ply", tmp_path / "out.ply"
    save_mesh(src, V, F)
    res = _fresh(["apply", str(src), str(dst), "-q"], NOT_FOR_APPLY)
    assert res["rc"] == 0
    assert res["loaded"] == [], f"meshlab-rnn apply imported {res['loaded']}"
    V2, F2 = load_mesh(dst)
    assert V2.shape == V.shape and (F2 == F).all()  # vertex for vertex
    if noisy:  # it did denoise the mesh
        assert 0 < abs(V2 - V).max() < 0.1
    else:  # a clean sphere: the final update's self-check keeps the input (issue 25), on the same imports
        assert abs(V2 - V).max() < 1e-6


@pytest.mark.parametrize("argv", [["--version"], ["--help"], ["apply", "--help"], ["info", "--help"]])
def test_version_and_help_import_no_numpy_scipy_or_pymeshlab(argv):
    res = _fresh(argv, NOT_FOR_HELP)
    assert res["rc"] == 0
    assert res["loaded"] == [], f"meshlab-rnn {' '.join(argv)} imported {res['loaded']}"


def test_importing_the_package_and_its_estimators_imports_no_sklearn():
    code = ("import sys, meshlab_rnn, meshlab_rnn.routing, meshlab_rnn.mixture\n"
            "from meshlab_rnn import NotFittedError\n"
            "print(sorted(m for m in sys.modules if m.split('.')[0] in ('sklearn', 'torch')))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "[]"


#: The workshop: modules only training, validation and the reports use.
TRAINING_MODULES = ("meshlab_rnn.training", "meshlab_rnn.gate_training", "meshlab_rnn.evaluation", "meshlab_rnn.report",
                    "meshlab_rnn.synth")


def test_the_inference_path_imports_no_training_module_even_inside_functions():
    """Statically, over every import (at any depth) reachable from the models and the stage modules (issue 32)."""
    from tests.test_import_circles import import_graph

    graph = import_graph()
    starts = ["meshlab_rnn.models", "meshlab_rnn.routing", "meshlab_rnn.mixture", "meshlab_rnn.cascade"]
    seen, todo = set(), list(starts)
    while todo:
        mod = todo.pop()
        if mod not in seen:
            seen.add(mod)
            todo.extend(graph[mod])
    assert "meshlab_rnn.mixture" in seen and "meshlab_rnn.vertex_update" in seen  # it walks the real path
    bad = sorted(m for m in seen if any(m == t or m.startswith(t + ".") for t in TRAINING_MODULES))
    assert not bad, f"the inference path reaches training modules: {bad}"
