"""benchmarks/speed.py and benchmarks/scaling.py run end to end on a generated data folder (the commands of docs/performance.md)."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

from conftest import box

from meshlab_rnn.io import save_mesh
from meshlab_rnn.noise import gaussian_noise

ROOT = Path(__file__).resolve().parents[1]


def _load(name):
    spec = importlib.util.spec_from_file_location(f"bench_{name}", ROOT / "benchmarks" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    d = tmp_path_factory.mktemp("data")
    V, F = box(5)
    (d / "bench" / "tiny").mkdir(parents=True)
    save_mesh(d / "bench" / "tiny" / "clean.ply", V, F)
    save_mesh(d / "bench" / "tiny" / "noisy.ply", gaussian_noise(V, F, level=0.2, seed=1), F)
    (d / "manifest.json").write_text(json.dumps({"train": [], "bench": [
        {"case": "tiny", "clean": "bench/tiny/clean.ply", "noisy": "bench/tiny/noisy.ply", "faces": len(F),
         "paper_row": "Fandisk (Gaussian 0.2)"}]}))
    (d.parent / "paper").mkdir(exist_ok=True)
    (d.parent / "paper" / "tables.json").write_text(json.dumps({"seconds": {
        "columns": ["vertices", "faces", "OURS"], "Fandisk": [6475, 12946, 0.6]}}))
    return d


def test_speed_benchmark(data, tmp_path, capsys):
    out = tmp_path / "speed.json"
    assert _load("speed").main(["--data", str(data), "--repeats", "1", "--json", str(out), "--all",
                                "--scaling", "tiny:0", "--fixed-cost", "1"]) == 0
    text = capsys.readouterr().out
    assert "| tiny |" in text and "stage 3 descriptors" in text and "throughput" in text
    # issue 24: everything in one run: the fixed cost over the floor, batch against the in-process sum, scaling
    assert "Fixed cost over the floor (this)" in text and "against the in-process applies" in text
    assert "| tiny x0 |" in text.split("Scaling:")[1]
    r = json.loads(out.read_text())
    # the fixed-cost section: every floor, the model load, --version and the 320-face apply, timed
    rows = {row["what"]: row for row in r["fixed_cost"]["rows"]}
    assert list(rows) == FIXED_COST_ROWS
    for what, row in rows.items():
        assert f"| {what} | {row['this_s']:.3f} |" in text
        assert row["this_s"] > 0 and len(row["this_runs_s"]) == 1
    assert rows["python -c pass"]["this_s"] < rows["meshlab-rnn apply, icosphere (320 faces)"]["this_s"]
    res = r["results"][0]
    assert res["paper_s"] == 0.6 and res["cli_apply_s"] > 0
    m = res["median_s"]
    assert m["apply"] >= m["denoise"] > 0 and m["two_step"] > 0
    # the stage split covers the denoise: router features, gate, noise estimate, each stage's parts, the final update
    parts = sum(v for k, v in m.items() if k.startswith("stage ") or k in ("route", "gate", "noise estimate", "final vertex update"))
    # the shipped mixture's two specialists: 48 passes each per bilateral stage, 80 per guided first stage
    # (their first stages' shared chains count twice); counts, apart from the seconds
    assert res["filter_passes"]["stage 2"] == 96 and res["filter_passes"]["stage 1"] == 160
    assert "One-ring filter passes per stage" in text
    assert "route" in m and "gate" in m and "final vertex update" in m
    # (the mixture's two specialists may run side by side: their stage times add up to at most twice the wall time)
    assert 0.5 * m["denoise"] < parts <= m["denoise"] * 2.02
    assert set(r["batch_s"]["wall_s"]) == {"1", "2"}
    assert set(r["batch_s"]["per_file_s"]["1"]) == {"tiny"} and r["batch_s"]["per_file_s"]["1"]["tiny"] > 0
    assert "| tiny |" in text.split("Per file in the batch")[1]
    sc = r["scaling"]["rows"][0]
    assert sc["faces"] == res["faces"] and sc["this"]["seconds"] > 0 and sc["this"]["peak_rss_mb"] > 0


FIXED_COST_ROWS = ["python -c pass", 'python -c "import numpy"', 'python -c "import pymeshlab"',
                   'python -c "import numpy, scipy.sparse"', 'python -c "import numpy, scipy.sparse.linalg, pymeshlab"',
                   'python -c "import meshlab_rnn.cli"',
                   "model load (resolve_model, in its own process)", "meshlab-rnn --version",
                   "meshlab-rnn apply, icosphere (320 faces)"]


def test_speed_fixed_cost_only_compares_another_checkout(data, tmp_path, capsys):
    """--compare with this same checkout: both sides time every row and write byte-identical outputs."""
    out = tmp_path / "fixed.json"
    assert _load("speed").main(["--fixed-cost-only", "--fixed-cost", "1", "--compare", str(ROOT), "--data", str(data),
                                "--cases", "tiny", "--json", str(out)]) == 0
    text = capsys.readouterr().out
    fc = json.loads(out.read_text())["fixed_cost"]
    assert [row["what"] for row in fc["rows"]] == FIXED_COST_ROWS + ["meshlab-rnn apply, tiny (300 faces)"]
    assert fc["code"]["this"] == fc["code"]["other"] == str(ROOT / "meshlab_rnn")
    for row in fc["rows"]:
        assert row["this_s"] > 0 and row["other_s"] > 0
        assert row.get("identical", True) is True
        assert f"| {row['what']} | {row['this_s']:.3f} | {row['other_s']:.3f} |" in text
    assert sum("identical" in row for row in fc["rows"]) == 2 and text.count("| yes |") == 2
    assert "| tiny |" not in text  # no per-case section


def test_speed_benchmark_rejects_bad_fixed_cost_options(data, tmp_path, capsys):
    speed = _load("speed")
    assert speed.main(["--fixed-cost-only", "--fixed-cost", "0"]) == 2
    assert speed.main(["--fixed-cost-only", "--compare", str(tmp_path)]) == 2
    assert "neither an interpreter nor a checkout" in capsys.readouterr().err


def test_speed_benchmark_rejects_unknown_case(data, capsys):
    assert _load("speed").main(["--data", str(data), "--cases", "nope"]) == 2
    assert "unknown case" in capsys.readouterr().err


def test_scaling_benchmark(data, tmp_path, capsys):
    plot = tmp_path / "scaling.png"
    out = tmp_path / "scaling.json"
    assert _load("scaling").main(["--data", str(data), "--series", "tiny:0-1", "--plot", str(plot),
                                  "--json", str(out)]) == 0
    r = json.loads(out.read_text())
    faces = [row["faces"] for row in r["rows"]]
    assert faces[1] == 4 * faces[0]  # one midpoint subdivision splits every face in four
    assert all(row["peak_rss_mb"] > 10 and row["seconds"] > 0 for row in r["rows"])
    assert plot.stat().st_size > 1000
    assert r["training"]["wall_seconds"] > 0  # the shipped model's recorded training time
    assert "Growth exponent" in capsys.readouterr().out


def test_scaling_train_option_runs_the_recipe_into_a_scratch_folder(monkeypatch):
    mod = _load("scaling")
    seen = []
    monkeypatch.setattr(mod.subprocess, "run", lambda cmd, **kw: seen.append(cmd))
    rec = mod.train_run()
    assert rec["source"].startswith("measured here") and rec["wall_seconds"] >= 0
    cmd = seen[0]
    assert cmd[0] == "bash" and cmd[1].endswith("benchmarks/train_models.sh") and cmd[2] == "default"
    # the built models go to a temporary folder, never over the shipped ones
    assert len(cmd) == 5 and "meshlab_rnn/models" not in cmd[4]
    script = (ROOT / "benchmarks" / "train_models.sh").read_text()
    assert 'MODELS=${3:-meshlab_rnn/models}' in script and '"$MODELS/${name}.npz"' in script


def test_before_after_benchmark_compares_two_checkouts(data, tmp_path, capsys):
    out = tmp_path / "ba.json"
    # The same code on both sides: same MAE, identical vertices.
    assert _load("before_after").main(["--old", str(ROOT), "--data", str(data), "--json", str(out)]) == 0
    row = json.loads(out.read_text())[0]
    assert row["case"] == "tiny" and row["mae_old"] == row["mae_new"] and row["max_dv_bbox"] == 0.0
    assert row["cpu_old"] > 0 and "| tiny |" in capsys.readouterr().out


def test_stage_timer_labels_the_later_stages_of_a_sub_mesh_run():
    """Issue 31 item 13: StageTimer counted stages by descriptor calls, and the mixture's later stages on a
    sub-mesh start from the first stage's normals (``first=``, no stage-1 descriptors): their stage 2 was
    labelled "stage 1", the vertex update after stage 1 "stage 0". Known answer: the whole-mesh run's labels,
    less stage 1's descriptors and regression."""
    from meshlab_rnn.geometry import MeshContext
    from meshlab_rnn.models import load_model

    speed = _load("speed")
    expert = load_model(None).experts["cad"]
    n = expert.active_stage_count()
    assert n >= 2 and expert.stage_vertex_iterations > 0
    V, F = box(5)
    Vn = gaussian_noise(V, F, level=0.2, seed=1)
    ctx = MeshContext(F, len(Vn))
    with speed.StageTimer() as timer:
        gen = expert.run_stages(Vn, ctx, n)
        first = next(gen)[2]
        for _ in gen:
            pass
        whole = set(timer.split)
        timer.reset()
        for _ in expert.run_stages(Vn, ctx, n, first=first):
            pass
        sub = set(timer.split)
    expect = {f"stage {k} {what}" for k in range(1, n + 1) for what in ("descriptors", "cluster+regress")}
    expect |= {f"stage {k} vertex update" for k in range(1, n)}
    assert whole == expect
    assert sub == expect - {"stage 1 descriptors", "stage 1 cluster+regress"}
    # issue 30 item 4: each stage's descriptor costs its configuration's passes (the first stage is guided)
    assert timer.passes["stage 2"] == expert.descriptor_config_.filter_passes() == 48
    assert "stage 1" not in timer.passes  # the run from the first stage's normals computed no stage-1 descriptor
