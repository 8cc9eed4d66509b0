"""The evaluation suite (meshlab_rnn.evaluation, `meshlab-rnn benchmark`, benchmarks/evaluate.py) on tiny generated cases."""

from __future__ import annotations

import argparse
import json
import re
from pathlib import Path

import numpy as np
import pytest

from conftest import SHARED, box, icosphere
from model_fixtures import tiny_cascade, tiny_model_path  # noqa: F401

pytest.importorskip("matplotlib")

from meshlab_rnn import evaluation as ev  # noqa: E402
from meshlab_rnn.io import save_mesh  # noqa: E402
from meshlab_rnn.noise import gaussian_noise  # noqa: E402

OUR_METHODS = ("bnf", "gnf", "laplacian", "taubin", "two_step")


def _write_cases(root: Path) -> Path:
    """Two tiny cases as DIR/<case>/clean.ply + noisy.ply; the sphere also carries a 'peer' output."""
    data = root / "data"
    for name, (V, F), level, seed in (("cube_n3", box(6), 0.3, 3), ("sphere_n2", icosphere(2), 0.2, 4)):
        d = data / name
        Vn = gaussian_noise(V, F, level=level, seed=seed)
        save_mesh(d / "clean.ply", V, F)
        save_mesh(d / "noisy.ply", Vn, F)
        if name == "sphere_n2":
            save_mesh(d / "peer_demo.ply", 0.5 * (V + Vn), F)
    return data


def _args(argv):
    p = argparse.ArgumentParser()
    ev.add_arguments(p)
    return p.parse_args(argv)


@pytest.fixture(scope="module")
def bench(tmp_path_factory, tiny_model_path):  # noqa: F811
    root = tmp_path_factory.mktemp("bench")
    data = _write_cases(root)
    out = root / "out"
    args = _args(["--data", str(data), "--out", str(out), "--model", str(tiny_model_path), "--quick"])
    args.quiet = True
    rc = ev.run(args)
    report = json.loads((out / "benchmarks.json").read_text())
    return rc, out, report


def test_run_writes_json_markdown_and_images(bench):
    rc, out, report = bench
    assert rc == 0
    assert (out / "benchmarks.md").is_file()
    assert [c["case"] for c in report["cases"]] == ["cube_n3", "sphere_n2"]
    assert report["failed"] == []
    for key in ("mae_bars", "hausdorff_bars", "noise_sweep", "error_histogram"):
        p = out / report["images"][key]
        assert p.is_file() and p.stat().st_size > 1000, key
    assert report["images"]["renders"], "one case is pictured by default"
    for p in report["images"]["renders"].values():
        assert (out / p).is_file()
    assert report["wall_seconds"] > 0 and report["machine"]


def test_every_method_has_every_metric(bench):
    _, _, report = bench
    keys = report["method_keys"]
    assert keys == ["rnn_tiny"] + list(OUR_METHODS)
    for c in report["cases"]:
        res = c["results"]
        for k in keys:
            for metric in ev.METRICS:
                v = res[k][metric]
                assert isinstance(v, float) and np.isfinite(v) and v >= 0, (c["case"], k, metric)
        for k in ("clean", "noisy"):
            for metric in ("mae", "vertex_hausdorff", "surface_hausdorff"):
                assert np.isfinite(res[k][metric])
        assert np.isfinite(res["rnn_tiny"]["mae_normals"])


def test_values_are_sane(bench):
    _, _, report = bench
    for c in report["cases"]:
        res = c["results"]
        assert res["clean"]["mae"] == pytest.approx(0.0, abs=1e-5)
        assert res["clean"]["vertex_hausdorff"] == pytest.approx(0.0, abs=1e-12)
        assert res["clean"]["surface_hausdorff"] == pytest.approx(0.0, abs=1e-6)
        assert res["noisy"]["mae"] > 1.0 and res["noisy"]["vertex_hausdorff"] > 0
        # the denoisers help on these easy cases
        assert res["bnf"]["mae"] < res["noisy"]["mae"]
        assert res["rnn_tiny"]["mae"] < res["noisy"]["mae"]
        assert c["group"] == "organic" and c["paper"] is None and "target" not in c
    sphere = report["cases"][1]["results"]
    assert "peer_demo" in sphere and 0 < sphere["peer_demo"]["mae"] < sphere["noisy"]["mae"]
    assert sphere["peer_demo"]["seconds"] is None
    assert report["peer_keys"] == ["peer_demo"]
    gm = report["group_means"]
    assert gm["n_organic"] == 2 and gm["n_cad"] == 0
    assert gm["organic"]["bnf"] == pytest.approx(np.mean([c["results"]["bnf"]["mae"] for c in report["cases"]]))
    assert gm["organic"]["peer_demo"] is None  # missing on one case of the group
    sw = report["noise_sweep"]
    assert sw["levels"] == [0.2, 0.6] and len(sw["mae"]["bnf"]) == 2
    assert sw["mae"]["noisy"][1] > sw["mae"]["noisy"][0]


def test_markdown_tables_bold_best(bench):
    _, out, report = bench
    md = (out / "benchmarks.md").read_text()
    for title in ("Table 1", "Table 2", "Table 3"):
        assert title in md
    assert "python" in md or "benchmark" in md  # the regeneration command is at the top
    assert "Boy (Kinect V1)" in md and "6,627" in md  # dataset caveats
    keys = report["method_keys"] + report["peer_keys"]
    full = md.split("## Full tables", 1)[1]
    for c in report["cases"]:
        vals = {k: c["results"][k]["mae"] for k in keys if k in c["results"]}
        best = min(vals.values())
        row = next(line for line in full.splitlines() if line.startswith(f"| {c['case']} |"))
        assert f"**{best:.3f}**" in row
        assert row.count("**") == 2 or len([v for v in vals.values() if f"{v:.3f}" == f"{best:.3f}"]) > 1
    assert "*organic mean* (2)" in md
    for p in report["images"].values():
        for q in ([p] if isinstance(p, str) else p.values()):
            assert f"]({q})" in md


def test_methods_and_cases_selection(tmp_path):
    data = _write_cases(tmp_path)
    rep = ev.evaluate(data, tmp_path / "o", methods=["bnf", "taubin"], cases=["sphere_n2"], images=False, quick=True)
    assert rep["method_keys"] == ["bnf", "taubin"]
    assert [c["case"] for c in rep["cases"]] == ["sphere_n2"]
    assert (tmp_path / "o" / "benchmarks.json").is_file() and not (tmp_path / "o" / "images").exists()
    with pytest.raises(ValueError, match="unknown case"):
        ev.discover_cases(data, cases=["nope"])
    with pytest.raises(ValueError, match="unknown method"):
        ev.build_methods(["bogus"], models=[])


def test_clean_noisy_subfolder_layout_and_bad_case(tmp_path):
    V, F = icosphere(1)
    for sub, W in (("clean", V), ("noisy", gaussian_noise(V, F, level=0.2, seed=0))):
        save_mesh(tmp_path / "pairs" / sub / "ball.ply", W, F)
    save_mesh(tmp_path / "pairs" / "clean" / "lonely.ply", V, F)  # no noisy partner: ignored
    cases = ev.discover_cases(tmp_path / "pairs")
    assert [c.name for c in cases] == ["ball"]
    # a case whose connectivity differs is reported as failed, the others still run
    Vb, Fb = box(3)
    save_mesh(tmp_path / "pairs" / "clean" / "odd.ply", Vb, Fb)
    save_mesh(tmp_path / "pairs" / "noisy" / "odd.ply", V, F)
    rep = ev.evaluate(tmp_path / "pairs", tmp_path / "o", methods=["laplacian"], images=False, quick=True)
    assert [f["case"] for f in rep["failed"]] == ["odd"]
    assert "results" in rep["cases"][0]
    with pytest.raises(FileNotFoundError):
        ev.discover_cases(tmp_path / "missing")


def test_paper_columns_and_table_layout():
    tables = {
        "methods": list(ev.PAPER_METHODS),
        "mae_deg": {"Fandisk (Gaussian 0.2)": [2.0, 2.1, 5.1, 1.7, 2.0, 4.2, 1.6, 1.7]},
        "hausdorff": {"Fandisk (Gaussian 0.2)": [0.8, 0.9, 0.9, 0.7, 0.7, 0.7, 0.7, 0.7]},
        "seconds": {"columns": ["vertices", "faces", "edges", *ev.PAPER_METHODS],
                    "Fandisk": [6475, 12946, 19419, 1.8, 33.8, 131.9, 0.6, 4.0, 132.2, 5.1, 0.6]},
    }
    p = ev.paper_columns(tables, "Fandisk (Gaussian 0.2)")
    assert p["mae"]["GCN"] == 1.6 and p["seconds"]["OURS"] == 0.6 and p["hausdorff"]["BNF"] == 0.8
    assert ev.paper_columns(tables, "Fandisk (Gaussian 0.9, Figure 8)") is None
    report = {
        "labels": {"noisy": "noisy", "bnf": "BNF"}, "method_keys": ["bnf"], "peer_keys": [],
        "cases": [{"case": "fandisk_n2", "faces": 12946, "group": "cad", "paper": p,
                   "results": {"noisy": {"mae": 20.0}, "bnf": {"mae": 1.5}},
                   "target": {"target": 1.64, "met": True}}],
        "group_means": {"n_cad": 1, "n_organic": 0, "cad": {"noisy": 20.0, "bnf": 1.5}, "organic": {}},
    }
    md = ev.metric_table(report, "mae", "mae", targets=False, means=True)
    head, _, row, mean = md.splitlines()
    assert "paper GCN" in head and "paper OURS" in head
    assert "**1.500**" in row and "**1.600**" not in row  # ours beats the paper's best here
    assert mean.startswith("| *CAD mean* (1)")


def test_target_column_for_rnn(tmp_path, tiny_model_path):  # noqa: F811
    V, F = box(4)
    d = tmp_path / "data" / "fandisk_n2"  # a name with a target; a generated cube, not the real mesh
    save_mesh(d / "clean.ply", V, F)
    save_mesh(d / "noisy.ply", gaussian_noise(V, F, level=0.2, seed=1), F)
    rep = ev.evaluate(tmp_path / "data", tmp_path / "o", methods=["rnn"], models=[str(tiny_model_path)],
                      images=False, quick=True, tables=None)
    c = rep["cases"][0]
    assert c["group"] == "cad"
    assert c["target"]["target"] == ev.TARGETS["fandisk_n2"]
    assert c["target"]["met"] == (c["results"]["rnn_tiny"]["mae"] <= ev.TARGETS["fandisk_n2"])
    md = (tmp_path / "o" / "benchmarks.md").read_text()
    assert re.search(r"1\.64 (met|not met)", md)
    assert rep["targets_summary"]["total"] == 1


def test_cli_benchmark_subcommand(tmp_path, tiny_model_path, capsys):  # noqa: F811
    from meshlab_rnn.cli import main

    assert main(["benchmark", "--help"]) == 0
    assert "--methods" in capsys.readouterr().out
    data = _write_cases(tmp_path)
    rc = main(["benchmark", "--data", str(data), "--out", str(tmp_path / "o"), "--methods", "rnn,bnf",
               "--model", str(tiny_model_path), "--cases", "cube_n3", "--no-images", "-q"])
    assert rc == 0
    rep = json.loads((tmp_path / "o" / "benchmarks.json").read_text())
    assert rep["method_keys"] == ["rnn_tiny", "bnf"]
    assert main(["benchmark", "--data", str(tmp_path / "nowhere"), "--out", str(tmp_path / "o2")]) == 2


def test_script_entry_point_help():
    import subprocess
    import sys

    root = Path(__file__).resolve().parents[1]
    r = subprocess.run([sys.executable, str(root / "benchmarks" / "evaluate.py"), "--help"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and "--data" in r.stdout and "--quick" in r.stdout


def test_shared_manifest_cases():
    if not (SHARED / "data" / "manifest.json").is_file():
        pytest.skip(f"shared data not found at {SHARED}")
    cases = ev.discover_cases(SHARED / "data")
    names = [c.name for c in cases]
    assert set(ev.TARGETS) <= set(names)
    tables = json.loads((SHARED / "paper" / "tables.json").read_text())
    rows = {c.name: ev.paper_columns(tables, c.paper_row) for c in cases}
    assert rows["fandisk_n2"]["mae"]["OURS"] == pytest.approx(1.740)
    assert rows["fandisk_n9"] is None and rows["julius_n2"] is None
    groups = {c.name: c.group for c in cases}
    assert groups["pyramid_kinect"] == "cad" and groups["bunny_hi_n3"] == "organic"
    assert all(p.is_file() for c in cases for p in c.peers.values())


def _hand_report():
    """A two-case report with known numbers: a CAD case with a paper row and target, an organic one with a peer."""
    res_cad = {"noisy": {"mae": 20.0}, "rnn": {"mae": 1.5, "seconds": 2.0}, "rnn_scan": {"mae": 1.9}, "bnf": {"mae": 2.2},
               "taubin": {"mae": 8.0, "seconds": 0.1}}
    res_org = {"noisy": {"mae": 24.0}, "rnn": {"mae": 7.0, "seconds": 6.0}, "rnn_scan": {"mae": 6.5}, "bnf": {"mae": 6.9},
               "taubin": {"mae": 6.0, "seconds": 0.2}, "peer_gcn": {"mae": 5.5}}
    return {
        "labels": {"noisy": "noisy", "rnn": "RNN", "rnn_scan": "RNN (scan)", "bnf": "BNF", "taubin": "Taubin",
                   "peer_gcn": "GCN (published)"},
        "method_keys": ["rnn", "rnn_scan", "bnf", "taubin"], "peer_keys": ["peer_gcn"],
        "kinds": {"rnn": "rnn", "rnn_scan": "rnn", "bnf": "classical", "taubin": "pymeshlab"},
        "cases": [
            {"case": "fandisk_n2", "group": "cad", "diag": 2.0, "results": res_cad,
             "paper": {"mae": {"OURS": 1.74}}, "target": {"target": 1.64, "met": True}},
            {"case": "bunny_n3", "group": "organic", "diag": 4.0, "results": res_org, "paper": None},
        ],
    }


def test_lead_table_known_answers():
    md = ev.lead_table(_hand_report())
    head, align, cad, org, cad_mean, org_mean = md.splitlines()
    assert head == ("| case | noisy | best classical | RNN | RNN (scan) | paper's Ours | peer (published) | target "
                    "| RNN vs target | seconds: RNN / Taubin |")
    assert len(head.split("|")) == len(align.split("|")) == 12  # 10 columns, not 24
    assert cad == "| fandisk_n2 | 20.00 | 2.20 (BNF) | **1.50** | 1.90 | 1.74 | — | 1.64 | met | 2.00 / 0.10 (20x) |"
    assert org == "| bunny_n3 | 24.00 | 6.00 (Taubin) | 7.00 | 6.50 | — | **5.50** (GCN) | — | — | 6.00 / 0.20 (30x) |"
    assert cad_mean.startswith("| *CAD mean* (1) | 20.00 | 2.20 (per-case best) | 1.50 | 1.90 |")
    assert cad_mean.endswith("| 1 of 1 met | 2.00 / 0.10 (20x) |")
    assert org_mean.startswith("| *organic mean* (1) | 24.00 | 6.00 (per-case best) | 7.00 | 6.50 |")


def test_lead_table_follows_the_method_list():
    rep = _hand_report()  # a renamed or added classical method is picked up from the report, not a fixed list
    for c in rep["cases"]:
        c["results"]["guided_joint"] = {"mae": 0.9}
    rep["method_keys"].append("guided_joint")
    rep["kinds"]["guided_joint"] = "classical"
    rep["labels"]["guided_joint"] = "GJF"
    cad = ev.lead_table(rep).splitlines()[2]
    assert "| **0.90** (GJF) |" in cad
    del rep["kinds"]  # reports written before the kinds were recorded: rnn* keys are the learned ones
    assert "| **0.90** (GJF) | 1.50 | 1.90 |" in ev.lead_table(rep).splitlines()[2]


def test_bar_series_and_grouped_chart(tmp_path):
    rep = _hand_report()
    series = ev.bar_series(rep)
    assert [(label, kind) for label, kind, _ in series] == [
        ("best classical", "classical"), ("ours: RNN", "ours"), ("ours: RNN (scan)", "ours"),
        ("paper's Ours", "paper"), ("published peer", "peer")]
    assert [v for _, _, v in series] == [[2.2, 6.0], [1.5, 7.0], [1.9, 6.5], [1.74, None], [None, 5.5]]
    for c, h in zip(rep["cases"], (0.1, 0.2)):
        for r in c["results"].values():
            r["vertex_hausdorff"] = h
    rel = ev.bar_series(rep, "vertex_hausdorff", relative=True)
    assert [label for label, _, _ in rel] == ["best classical", "ours: RNN", "ours: RNN (scan)", "published peer"]
    assert rel[0][2] == pytest.approx([5.0, 5.0])  # 100 * 0.1 / 2 and 100 * 0.2 / 4
    p = ev.plot_bars(rep, "mae", tmp_path / "bars.png")
    from PIL import Image

    w, h = Image.open(p).size
    assert p.stat().st_size > 5000 and w > 2 * h  # one wide figure holding both panels


def _fold_and_bumps(n: int = 40):
    """A square grid seen from +z: a sharp crease along x = 0.75 and fine bumps around (0.25, 0.5).

    Returns (V, F, crease_x, bump_centre).
    """
    from conftest import grid

    V, F = grid(n, 1.0)
    x, y = V[:, 0], V[:, 1]
    z = 0.6 * np.abs(x - 0.75)  # the crease: a ridge of dihedral angle ~ 62 degrees
    r2 = (x - 0.25) ** 2 + (y - 0.5) ** 2
    z = z + 0.02 * np.sin(60 * x) * np.sin(60 * y) * np.exp(-r2 / 0.01)
    return np.stack([x, y, -z], axis=1), F, 0.75, (0.25, 0.5)


def test_zoom_windows_find_the_detail_and_the_sharp_edge():
    from meshlab_rnn.render import zoom_windows

    V, F, crease, (bx, by) = _fold_and_bumps()
    view, up = (0.0, 0.0, 1.0), (0.0, 1.0, 0.0)  # from +z: picture x = world x, picture y = world y
    win = zoom_windows(V, F, view=view, up=up, fraction=0.3)
    x0, x1, y0, y1 = win["detail"]
    assert x0 <= bx <= x1 and y0 <= by <= y1, win
    x0, x1, y0, y1 = win["sharp edge"]
    assert x0 < crease < x1, win
    for x0, x1, y0, y1 in win.values():
        assert x1 - x0 == pytest.approx(y1 - y0) and 0.2 < x1 - x0 < 0.4  # 30% of the picture, square
    from meshlab_rnn.validation import MeshValidationError

    with pytest.raises(MeshValidationError, match="fraction"):
        zoom_windows(V, F, fraction=0)


def test_render_comparison_adds_two_close_up_rows(tmp_path):
    from PIL import Image

    V, F, _, _ = _fold_and_bumps(16)
    Vn = gaussian_noise(V, F, level=0.2, seed=0)
    outs = [("noisy", Vn), ("half", 0.5 * (V + Vn))]
    with_zoom = ev.render_comparison(V, F, outs, tmp_path / "z.png", panel=80)
    without = ev.render_comparison(V, F, outs, tmp_path / "n.png", panel=80, zoom=False)
    (wz, hz), (wn, hn) = Image.open(with_zoom).size, Image.open(without).size
    assert wz == pytest.approx(wn, abs=2) and hz - hn == pytest.approx(2 * 80, abs=4)
    # the close-ups are magnified: the noisy crop is not one flat colour
    img = np.asarray(Image.open(with_zoom).convert("L"), dtype=float)
    crop = img[hz - 80:hz - 5, wz // 3 + 5: 2 * wz // 3 - 5]
    assert crop.std() > 5


def test_markdown_leads_with_the_compact_table(bench):
    _, out, report = bench
    md = (out / "benchmarks.md").read_text()
    lead, full = md.split("## Full tables", 1)
    assert "## In one table" in lead and "### Table 1" in full and "### Table" not in lead
    header = next(line for line in lead.splitlines() if line.startswith("| case |"))
    assert len(header.split("|")) - 2 <= 10
    assert "```bash\n" in md  # the regeneration command is a runnable shell block


def test_a_failed_case_is_recorded_once_and_not_retried(tmp_path, monkeypatch):
    # Issue 19: a failed case was retried once, silently (hiding a flaky failure, timing a warm run).
    data = _write_cases(tmp_path)
    calls = []
    real = ev._run_case

    def flaky(case, *a, **kw):
        calls.append(case.name)
        if case.name == "cube_n3" and calls.count("cube_n3") == 1:
            raise RuntimeError("transient failure")
        return real(case, *a, **kw)

    monkeypatch.setattr(ev, "_run_case", flaky)
    report = ev.evaluate(data, tmp_path / "out", methods=["bnf"], models=[], quick=True, images=False)
    assert calls == ["cube_n3", "sphere_n2"]
    assert report["failed"] == [{"case": "cube_n3", "error": "RuntimeError: transient failure"}]
    # a programming error is not a broken case: it stops the benchmark
    monkeypatch.setattr(ev, "_run_case", lambda *a, **kw: {}["missing"])
    with pytest.raises(KeyError):
        ev.evaluate(data, tmp_path / "out2", methods=["bnf"], models=[], quick=True, images=False)


def test_routed_model_card_reaches_the_report():
    # Issue 19: an `except Exception: pass` dropped the card of a routed model (it has no stages_).
    from meshlab_rnn.models import load_model

    (m,) = [x for x in ev.build_methods(["rnn"], models=["default"]) if x.kind == "rnn"]
    experts = load_model(None).experts
    assert set(m.params["experts"]) == set(experts)
    for name, card in m.params["experts"].items():
        assert card["n_stages"] == len(experts[name].stages_)
        assert card["params"]["vertex_update"] == experts[name].vertex_update


def test_pictures_show_pymeshlabs_smoothers(tmp_path, monkeypatch):
    """Issue 17: the pictures show Laplacian and Taubin, what PyMeshLab users run, beside BNF/GNF."""
    data = _write_cases(tmp_path)
    seen = {}

    def capture(V_clean, F, outputs, path, **kw):
        seen[kw.get("case")] = [label for label, _ in outputs]
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(b"")
        return path

    monkeypatch.setattr(ev, "render_comparison", capture)
    monkeypatch.setattr(ev, "plot_bars", lambda *a, **k: a[2])
    monkeypatch.setattr(ev, "plot_sweep", lambda *a, **k: a[2])
    monkeypatch.setattr(ev, "plot_histogram", lambda *a, **k: a[3])
    ev.evaluate(data, tmp_path / "o", methods=["bnf", "gnf", "laplacian", "taubin"], models=[], cases=["sphere_n2"],
                quick=True, render_cases=["sphere_n2"], sweep_case="sphere_n2", histogram_case="sphere_n2")
    assert seen["sphere_n2"][:5] == ["noisy", "Laplacian", "Taubin", "BNF", "GNF"]
    md = (tmp_path / "o" / "benchmarks.md").read_text()
    assert "Laplacian | Taubin (PyMeshLab's smoothers)" in md
