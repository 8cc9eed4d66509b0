"""Batch processing: a broken file fails alone, reports, resume, inputs untouched."""

from __future__ import annotations

import csv
import hashlib
import json

import numpy as np
import pytest

from model_fixtures import tiny_cascade, tiny_model_path  # noqa: F401

from meshlab_rnn.batch import find_inputs, process_file, run_batch, write_report
from meshlab_rnn.cli import main
from meshlab_rnn.io import load_mesh, save_mesh
from meshlab_rnn.noise import gaussian_noise
from meshlab_rnn.synth.shapes import icosphere


@pytest.fixture(scope="module")
def tiny_model(tiny_model_path):  # noqa: F811
    """Path of the session's tiny trained model (tests/model_fixtures.py), as a string."""
    return str(tiny_model_path)


@pytest.fixture
def scans(tmp_path):
    """in/ with 3 good meshes (one in a sub-folder, one .obj) and a broken one; ref/ with clean meshes."""
    V, F = icosphere(2)
    src, ref = tmp_path / "in", tmp_path / "ref"
    (src / "sub").mkdir(parents=True)
    ref.mkdir()
    for i, name in enumerate(["a.ply", "b.obj", "sub/c.ply"]):
        save_mesh(src / name, gaussian_noise(V, F, level=0.3, seed=i), F)
    save_mesh(ref / "a.ply", V, F)
    (src / "broken.ply").write_bytes(b"ply\nformat ascii 1.0\nelement vertex 3\nend_header\n1 2\n")
    (src / "notes.txt").write_text("not a mesh")
    return tmp_path


def _digest(folder):
    return {p.relative_to(folder): hashlib.sha256(p.read_bytes()).hexdigest() for p in folder.rglob("*") if p.is_file()}


def test_find_inputs(scans):
    assert [str(p) for p in find_inputs(scans / "in")] == ["a.ply", "b.obj", "broken.ply"]
    assert [str(p) for p in find_inputs(scans / "in", recursive=True)] == ["a.ply", "b.obj", "broken.ply", "sub/c.ply"]
    assert [str(p) for p in find_inputs(scans / "in", patterns=["*.OBJ"])] == ["b.obj"]
    (scans / "in" / ".a.tmp.ply").write_bytes(b"")
    assert ".a.tmp.ply" not in [str(p) for p in find_inputs(scans / "in")]


def test_cli_batch_with_a_broken_file(scans, tiny_model, capsys):
    before = _digest(scans / "in")
    out = scans / "out"
    rc = main(["batch", str(scans / "in"), str(out), "--recursive", "--model", tiny_model, "--jobs", "2",
               "--reference-dir", str(scans / "ref"), "--quiet"])
    assert rc == 1
    err = capsys.readouterr().err
    assert "broken.ply" in err and "Traceback" not in err
    assert (out / "a.ply").is_file() and (out / "b.obj").is_file() and (out / "sub" / "c.ply").is_file()
    assert not (out / "broken.ply").exists()
    assert not [p for p in out.rglob(".*")]  # no temporary files left
    report = json.loads((out / "meshlab-rnn-report.json").read_text())
    by_name = {r["input"].split("in/")[-1]: r for r in report["files"]}
    assert by_name["broken.ply"]["status"] == "failed" and by_name["broken.ply"]["error"]
    assert {by_name[k]["status"] for k in ("a.ply", "b.obj", "sub/c.ply")} == {"ok"}
    assert by_name["a.ply"]["faces"] == 320 and by_name["a.ply"]["vertices"] == 162
    assert by_name["a.ply"]["mae"] < by_name["a.ply"]["mae_input"]  # the reference was found
    assert by_name["b.obj"]["mae"] is None
    assert report["summary"]["failed"] == 1 and report["summary"]["ok"] == 3
    assert _digest(scans / "in") == before  # inputs untouched
    V, F = load_mesh(out / "a.ply")
    assert np.isfinite(V).all() and F.shape == (320, 3)

    # --resume skips what is done; the broken file fails again
    mtime = (out / "a.ply").stat().st_mtime_ns
    rc = main(["batch", str(scans / "in"), str(out), "-r", "--model", tiny_model, "--jobs", "0", "--resume",
               "--report", str(scans / "report.csv"), "-q"])
    assert rc == 1
    rows = list(csv.DictReader((scans / "report.csv").open()))
    status = {r["input"].split("in/")[-1]: r["status"] for r in rows}
    assert status == {"a.ply": "skipped", "b.obj": "skipped", "sub/c.ply": "skipped", "broken.ply": "failed"}
    assert (out / "a.ply").stat().st_mtime_ns == mtime
    assert _digest(scans / "in") == before


def test_batch_all_good_exits_zero_and_prints_summary(scans, capsys):
    (scans / "in" / "broken.ply").unlink()
    rc = main(["batch", str(scans / "in"), str(scans / "out"), "--method", "bnf", "--jobs", "1",
               "--format", "off"])
    assert rc == 0
    out = capsys.readouterr().out
    assert "2 file(s): 2 ok, 0 failed" in out
    assert (scans / "out" / "a.off").is_file() and (scans / "out" / "b.off").is_file()


def test_existing_outputs_fail_without_resume_or_overwrite(scans):
    out = scans / "out"
    run_batch(scans / "in", out, method="bnf", jobs=0)
    again = run_batch(scans / "in", out, method="bnf", jobs=0)
    assert {r.status for r in again.files if not r.input.endswith("broken.ply")} == {"failed"}
    assert "exists" in again.files[0].error
    third = run_batch(scans / "in", out, method="bnf", jobs=0, overwrite=True)
    assert [r.status for r in third.files] == ["ok", "ok", "failed"]


def test_refuses_output_folder_equal_to_or_inside_input(scans, capsys):
    src = scans / "in"
    with pytest.raises(ValueError, match="is the input folder"):
        run_batch(src, src, method="bnf")
    with pytest.raises(ValueError, match="inside the input folder"):
        run_batch(src, src / "out", method="bnf", recursive=True)
    assert main(["batch", str(src), str(src), "--method", "bnf"]) == 2
    err = capsys.readouterr().err
    assert err.strip().count("\n") == 0 and err.startswith("meshlab-rnn: error:")
    assert main(["batch", str(scans / "missing"), str(scans / "out")]) == 2


def test_output_clash_is_reported(tmp_path):
    V, F = icosphere(1)
    save_mesh(tmp_path / "in" / "x.ply", V, F)
    save_mesh(tmp_path / "in" / "x.obj", V, F)
    rep = run_batch(tmp_path / "in", tmp_path / "out", method="bnf", jobs=0, fmt="ply")
    assert sorted(r.status for r in rep.files) == ["failed", "ok"]
    assert any("clash" in (r.error or "") for r in rep.files)
    assert not rep.ok


def test_callback_and_report_formats(scans, tmp_path):
    seen = []
    rep = run_batch(scans / "in", scans / "out", method="gnf", jobs=0, callback=seen.append,
                    patterns=["a.*"])
    assert [r.status for r in seen] == ["ok"]
    js = json.loads(write_report(rep, tmp_path / "r.json").read_text())
    assert js["summary"]["ok"] == 1 and js["options"]["method"] == "gnf"
    rows = list(csv.DictReader(write_report(rep, tmp_path / "r.csv").open()))
    assert rows[0]["status"] == "ok" and float(rows[0]["seconds"]) > 0


def test_process_file_refuses_to_overwrite_its_input(scans):
    a = scans / "in" / "a.ply"
    with pytest.raises(ValueError, match="input"):
        process_file(a, a, method="bnf", overwrite=True)


def test_bad_options(scans):
    with pytest.raises(ValueError):
        run_batch(scans / "in", scans / "out", method="nope")
    with pytest.raises(ValueError):
        run_batch(scans / "in", scans / "out", method="bnf", fmt="doc")
    with pytest.raises(ValueError):
        run_batch(scans / "in", scans / "out", method="bnf", jobs=-1)


def test_several_workers_start_with_the_largest_files(tmp_path):
    from meshlab_rnn.batch import _largest_first

    sizes = {"a.ply": 10, "b.ply": 3000, "c.ply": 200}
    tasks = []
    for name, n in sizes.items():
        (tmp_path / name).write_bytes(b"x" * n)
        tasks.append((name, {"input": str(tmp_path / name)}))
    tasks.append(("gone.ply", {"input": str(tmp_path / "gone.ply")}))  # vanished: last, no error
    assert [t[0] for t in _largest_first(tasks)] == ["b.ply", "c.ply", "a.ply", "gone.ply"]


def _report(path):
    return json.loads(path.read_text())


def test_resume_carries_the_earlier_results(scans, capsys):
    (scans / "in" / "broken.ply").unlink()
    out = scans / "out"
    args = ["batch", str(scans / "in"), str(out), "--method", "bnf", "--jobs", "0", "--reference-dir", str(scans / "ref")]
    assert main(args) == 0
    first = _report(out / "meshlab-rnn-report.json")
    a1 = {r["output"]: r for r in first["files"]}
    assert a1[str(out / "a.ply")]["mae"] is not None and "mean_mae" in first["summary"]
    capsys.readouterr()
    assert main([*args, "--resume"]) == 0
    assert "previous report kept" not in capsys.readouterr().out  # merged, so replaced in place
    second = _report(out / "meshlab-rnn-report.json")
    assert [r["status"] for r in second["files"]] == ["skipped", "skipped"]
    for r in second["files"]:
        before = a1[r["output"]]
        for k in ("mae", "mae_input", "seconds", "vertices", "faces", "reference"):
            assert r[k] == before[k], k
    assert second["summary"]["mean_mae"] == pytest.approx(first["summary"]["mean_mae"])
    assert sorted(p.name for p in out.iterdir()) == ["a.ply", "b.obj", "meshlab-rnn-report.json"]


def test_resume_reads_a_csv_report(scans):
    (scans / "in" / "broken.ply").unlink()
    out, rep = scans / "out", scans / "run.csv"
    args = ["batch", str(scans / "in"), str(out), "--method", "bnf", "--jobs", "0", "--reference-dir",
            str(scans / "ref"), "--report", str(rep), "-q"]
    assert main(args) == 0
    mae = {r["output"]: r["mae"] for r in csv.DictReader(rep.open())}
    assert main([*args, "--resume"]) == 0
    rows = list(csv.DictReader(rep.open()))
    assert [r["status"] for r in rows] == ["skipped", "skipped"]
    assert {r["output"]: r["mae"] for r in rows} == mae and mae[str(out / "a.ply")] != ""


def test_a_plain_rerun_keeps_the_previous_report(scans, capsys):
    out = scans / "out"
    args = ["batch", str(scans / "in"), str(out), "--method", "bnf", "--jobs", "0"]
    assert main(args) == 1  # broken.ply
    old = (out / "meshlab-rnn-report.json").read_bytes()
    capsys.readouterr()
    assert main(args) == 1  # every output exists now: all fail
    kept = sorted(out.glob("meshlab-rnn-report.*.json"))
    assert len(kept) == 1 and kept[0].read_bytes() == old
    assert f"previous report kept as {kept[0]}" in capsys.readouterr().out
    assert {r["status"] for r in _report(out / "meshlab-rnn-report.json")["files"]} == {"failed"}
    assert main(args) == 1  # a second rerun keeps the first rerun's report under another name
    assert len(list(out.glob("meshlab-rnn-report.*.json"))) == 2
    assert main([*args, "--overwrite"]) == 1  # asked for: replaced, no copy
    assert len(list(out.glob("meshlab-rnn-report.*.json"))) == 2


def test_the_report_is_written_while_the_batch_runs(scans):
    out, path = scans / "out", scans / "progress.json"
    seen = []

    def look(rec):  # the report on disk, as a kill at this moment would leave it
        seen.append(json.loads(path.read_text()) if path.exists() else None)

    run_batch(scans / "in", out, method="bnf", jobs=0, callback=look, report_path=path, report_every=0.0)
    assert seen[0] is not None and {r["status"] for r in seen[0]["files"]} == {"pending"}
    assert [r["status"] for r in seen[2]["files"]] == ["ok", "ok", "pending"]
    assert seen[2]["files"][0]["seconds"] > 0


def test_a_failed_report_write_leaves_the_old_report(scans, tmp_path, monkeypatch):
    import meshlab_rnn.io as mio

    rep = run_batch(scans / "in", scans / "out", method="bnf", jobs=0, patterns=["a.*"])
    path = write_report(rep, tmp_path / "reports" / "r.json")
    old = path.read_bytes()

    def boom(a, b):
        raise OSError("disk full")

    monkeypatch.setattr(mio.os, "replace", boom)
    with pytest.raises(OSError, match="disk full"):
        write_report(rep, path)
    assert path.read_bytes() == old and sorted(p.name for p in path.parent.iterdir()) == ["r.json"]


def test_a_plain_rerun_then_resume_keeps_every_metric(scans, capsys):
    """Issue 25 defect B: an accidental plain rerun, then --resume, still carries each file's last result."""
    (scans / "in" / "broken.ply").unlink()
    out = scans / "out"
    args = ["batch", str(scans / "in"), str(out), "--method", "bnf", "--jobs", "0", "--reference-dir",
            str(scans / "ref"), "-q"]
    assert main(args) == 0
    first = _report(out / "meshlab-rnn-report.json")
    assert first["files"][0]["mae"] is not None
    assert main(args) == 1  # the accidental rerun: every output exists
    rerun = _report(out / "meshlab-rnn-report.json")
    assert {r["status"] for r in rerun["files"]} == {"failed"} and "exists" in rerun["files"][0]["error"]
    assert main([*args, "--resume"]) == 0
    third = _report(out / "meshlab-rnn-report.json")
    assert [r["status"] for r in third["files"]] == ["skipped", "skipped"]
    for r, before in zip(third["files"], first["files"]):
        for k in ("mae", "mae_input", "seconds", "vertices", "faces", "reference"):
            assert r[k] == before[k], k
    assert third["summary"]["mean_mae"] == pytest.approx(first["summary"]["mean_mae"])


def test_resume_with_another_pattern_keeps_the_earlier_rows(scans):
    """Issue 25 review 8: --resume with a different --pattern keeps the rows of files outside it."""
    out = scans / "out"
    base = ["batch", str(scans / "in"), str(out), "--method", "bnf", "--jobs", "0", "--reference-dir",
            str(scans / "ref"), "-q"]
    assert main([*base, "--pattern", "a.*"]) == 0
    first = _report(out / "meshlab-rnn-report.json")
    assert main([*base, "--pattern", "b.*", "--resume"]) == 0
    second = _report(out / "meshlab-rnn-report.json")
    rows = {r["output"]: r for r in second["files"]}
    assert sorted(rows) == [str(out / "a.ply"), str(out / "b.obj")]
    assert rows[str(out / "a.ply")] == first["files"][0]  # kept as it was
    assert rows[str(out / "b.obj")]["status"] == "ok"
    assert second["summary"]["total"] == 2 and second["summary"]["mean_mae"] == pytest.approx(first["summary"]["mean_mae"])


def test_planning_and_reference_messages_are_in_the_report_rows(tmp_path):
    """Issue 25 F: "no reference mesh" was only logged (at info level), and a reference of another
    connectivity only warned on stderr; both are in the file's row now, beside the load warnings."""
    V, F = icosphere(2)
    src, ref = tmp_path / "in", tmp_path / "ref"
    src.mkdir()
    ref.mkdir()
    for name in ("a", "b", "c"):
        save_mesh(src / f"{name}.ply", gaussian_noise(V, F, level=0.3, seed=1), F)
    save_mesh(ref / "a.ply", V, F)
    perm = np.random.default_rng(0).permutation(len(V))  # the same surface, its vertices in another order
    save_mesh(ref / "c.ply", V[perm], np.argsort(perm)[F])  # so faces over other indices: no MAE
    rep = run_batch(src, tmp_path / "out", method="bnf", jobs=0, reference_dir=ref)
    rows = {r.input.rsplit("/", 1)[-1]: r for r in rep.files}
    assert rows["a.ply"].warning is None and rows["a.ply"].mae is not None
    assert rows["b.ply"].warning == f"no reference mesh for b.ply in {ref}: no MAE" and rows["b.ply"].mae is None
    assert rows["c.ply"].warning == f"reference {ref / 'c.ply'} has another connectivity than {src / 'c.ply'}: no MAE"
    assert rows["c.ply"].mae is None
    assert [r.status for r in rep.files] == ["ok"] * 3


@pytest.mark.parametrize("jobs", ["0", "1"])
def test_quiet_changes_the_console_not_the_report(tmp_path, capfd, jobs):
    """Issue 31 item 14: with -q a file's warnings (here: an OBJ with vertices in no face) were missing from
    the JSON report (``warning: None``): -q raised the package logger's level, so the job's collector never
    saw them, in this process (-j 0) and in the pool's workers alike."""
    V, F = icosphere(2)
    src = tmp_path / "in"
    src.mkdir()
    loose = "".join(f"v {5 + i} 0 0\n" for i in range(7))
    (src / "loose.obj").write_text("".join(f"v {x} {y} {z}\n" for x, y, z in V) + loose
                                   + "".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in F))
    rows = {}
    for quiet in (False, True):
        out = tmp_path / f"out_{quiet}"
        rc = main(["batch", str(src), str(out), "--method", "bnf", "-j", jobs, *(["-q"] if quiet else [])])
        assert rc == 0
        err = capfd.readouterr().err  # the pool's workers print on the file descriptor
        assert ("vertices are in no face" in err) is (not quiet), err
        rows[quiet] = json.loads((out / "meshlab-rnn-report.json").read_text())["files"][0]["warning"]
    assert rows[False] is not None and "7 of its 169 vertices are in no face" in rows[False]
    assert rows[True] == rows[False]


def test_a_read_error_states_one_reason_once(tmp_path):
    """Issue 31 item 14: a read error named the path three times ("cannot read mesh P: Unable to open file: P
    Error encountered while loading file: "t.ply" Error details: ...") and a failed file also carried the
    planning's "no reference mesh ... no MAE"."""
    src, ref = tmp_path / "in", tmp_path / "ref"
    src.mkdir()
    ref.mkdir()
    bad = src / "t.ply"
    bad.write_bytes(b"ply\nformat ascii 1.0\nelement vertex 3\nend_header\n1 2\n")
    (src / "e.ply").write_bytes(b"")
    rep = run_batch(src, tmp_path / "out", method="bnf", jobs=0, reference_dir=ref)
    rows = {r.input.rsplit("/", 1)[1]: r for r in rep.files}
    assert rows["t.ply"].error == f"MeshIOError: cannot read mesh {bad}: No vertex field found"
    assert rows["e.ply"].error == f"MeshIOError: cannot read mesh {src / 'e.ply'}: Eof in header"
    assert [r.warning for r in rep.files] == [None, None]
    assert [r.status for r in rep.files] == ["failed", "failed"]
