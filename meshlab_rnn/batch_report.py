"""The batch report: one record per file, the summary, and the report file (JSON or CSV), read and written.

A batch's planning reads an earlier report back (``resume`` carries its finished results over,
and keeps its rows for outputs this run does not plan); :func:`write_report` writes it atomically,
in strict JSON (a non-finite number becomes null) or CSV.
"""

from __future__ import annotations

import csv
import io as _io
import json
import math
import shutil
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from .io import atomic_path

__all__ = ["FileResult", "BatchReport", "RESULT_FIELDS", "result_key", "earlier_results", "rows_outside",
           "has_result", "carry_result", "read_report", "keep_previous_report", "write_report"]


@dataclass
class FileResult:
    """The record of one file of a batch (one row of the report)."""

    input: str
    output: str
    status: str = "pending"  # ok | failed | skipped | cancelled
    error: str | None = None
    vertices: int | None = None
    faces: int | None = None
    seconds: float | None = None
    mae: float | None = None
    mae_input: float | None = None
    reference: str | None = None
    route: dict | None = None  # a model of specialists: mode, expert and share per specialist
    solve_converged: bool | None = None  # None: no vertex solve ran (Eq 13 or a classical method)
    # the vertex solve's fallback: None, "input" (the output keeps the input's positions:
    # the model's self-check predicted harm, or the solve gave non-finite positions) or
    # "smooth" (the self-check predicted harm; the output is the input gently smoothed)
    solve_fallback: str | None = None
    solve_self_check: float | None = None  # the self-check's misfit ratio, when the model checks
    solve_detail_blend: float | None = None  # the low-poly detail check kept this share of the change
    warning: str | None = None


@dataclass
class BatchReport:
    """Everything a batch did, for the summary and the machine-readable report."""

    in_dir: str
    out_dir: str
    options: dict
    files: list[FileResult] = field(default_factory=list)
    seconds: float = 0.0
    interrupted: bool = False

    def counts(self) -> dict:
        c = {"ok": 0, "failed": 0, "skipped": 0, "cancelled": 0}
        for r in self.files:
            c[r.status] = c.get(r.status, 0) + 1
        c["total"] = len(self.files)
        return c

    @property
    def failed(self) -> list[FileResult]:
        return [r for r in self.files if r.status == "failed"]

    @property
    def ok(self) -> bool:
        """True when nothing failed and the run was not interrupted."""
        return not self.failed and not self.interrupted

    def summary(self) -> dict:
        c = self.counts()
        # a file skipped on --resume counts with the result carried over from the earlier run
        maes = [r.mae for r in self.files if r.status in ("ok", "skipped") and r.mae is not None]
        out = dict(c, seconds=round(self.seconds, 3), interrupted=self.interrupted)
        if maes:
            out["mean_mae"] = float(np.mean(maes))
        out["not_converged"] = sum(1 for r in self.files if r.solve_converged is False)
        out["fallbacks"] = sum(1 for r in self.files if r.solve_fallback)
        if any(r.solve_fallback == "smooth" for r in self.files):  # only a model with fallback="smooth" adds the key
            out["smooth_fallbacks"] = sum(1 for r in self.files if r.solve_fallback == "smooth")
        if any(r.solve_detail_blend is not None for r in self.files):  # only where the low-poly detail check acted
            out["detail_blends"] = sum(1 for r in self.files if r.solve_detail_blend is not None)
        return out

    def to_dict(self) -> dict:
        from .version import __version__

        return {
            "tool": "meshlab-rnn batch",
            "version": __version__,
            "in_dir": self.in_dir,
            "out_dir": self.out_dir,
            "options": self.options,
            "summary": self.summary(),
            "files": [asdict(r) for r in self.files],
        }


#: Fields of a record that are a file's result (carried over by ``resume``), not its identity or status.
RESULT_FIELDS = tuple(f for f in FileResult.__dataclass_fields__ if f not in ("input", "output", "status", "error"))


def result_key(output, out_dir) -> str:
    """A report row's output, relative to the output folder when it lies in it (runs may differ in cwd)."""
    p, root = Path(output), Path(out_dir)
    try:
        return p.relative_to(root).as_posix()
    except ValueError:
        try:
            return p.resolve().relative_to(root.resolve()).as_posix()
        except ValueError:
            return str(p.resolve())


def earlier_results(previous: dict | None, out_dir: Path) -> dict:
    """Finished rows of an earlier report (:func:`read_report`), by :func:`result_key`."""
    if not previous:
        return {}
    root = previous.get("out_dir") or out_dir
    return {result_key(r["output"], root): r for r in previous.get("files", [])
            if r.get("output") and has_result(r)}


def rows_outside(previous: dict, out_dir: Path, planned: set) -> list[FileResult]:
    """The earlier report's rows for outputs this run does not plan (another pattern), as they were."""
    root = previous.get("out_dir") or out_dir
    fields = FileResult.__dataclass_fields__
    out = []
    for r in previous.get("files", []):
        if not (r.get("input") and r.get("output")) or result_key(r["output"], root) in planned:
            continue
        row = {k: v for k, v in r.items() if k in fields}
        if isinstance(row.get("route"), str):  # a CSV report holds it as JSON
            try:
                row["route"] = json.loads(row["route"])
            except json.JSONDecodeError:
                row["route"] = None
        out.append(FileResult(**row))
    return out


def has_result(row: dict) -> bool:
    """A report row that holds a successful result: ok, skipped, or refused as existing with one carried.

    Result fields are filled only by a success (a failure records ``error`` and
    ``seconds`` only), so a failed row with ``vertices`` carries its output's last result.
    """
    return row.get("status") in ("ok", "skipped") or (row.get("status") == "failed" and row.get("vertices") is not None)


def carry_result(rec: FileResult, earlier: dict | None) -> None:
    """Copy an earlier report row's result fields (:data:`RESULT_FIELDS`) that are set onto ``rec``."""
    if not earlier:
        return
    for k in RESULT_FIELDS:
        if earlier.get(k) is not None:
            setattr(rec, k, earlier[k])


def _csv_value(text: str):
    if text == "":
        return None
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text


def read_report(path) -> dict:
    """An earlier report (JSON or CSV, as :func:`write_report` writes them) as a dict.

    Returns
    -------
    dict
        ``files`` (one dict per row; CSV values as numbers where they are), and
        for JSON everything else the report holds (``out_dir``, ``summary``, ...).

    Raises
    ------
    OSError
        If the file cannot be read.
    ValueError
        If it is not a report.
    """
    path = Path(path)
    text = path.read_text(encoding="utf-8")
    if path.suffix.lower() == ".csv":
        rows = list(csv.DictReader(_io.StringIO(text)))
        if rows and not {"input", "output", "status"} <= set(rows[0]):
            raise ValueError(f"{path} is not a meshlab-rnn batch report")
        return {"files": [{k: _csv_value(v or "") for k, v in r.items()} for r in rows]}
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path} is not a meshlab-rnn batch report ({exc})") from None
    if not isinstance(data, dict) or not isinstance(data.get("files"), list):
        raise ValueError(f"{path} is not a meshlab-rnn batch report")
    return data


def keep_previous_report(path) -> Path | None:
    """Copy an existing report to a new name beside it, before a new run replaces it.

    The copy is named after the old report's time, ``NAME.YYYYmmddTHHMMSS.EXT``
    (with ``-2``, ``-3``, ... if that is taken); an existing file is never replaced.

    Returns
    -------
    pathlib.Path or None
        The copy, or None when there was no report.

    Raises
    ------
    OSError
        If the copy cannot be written.
    """
    path = Path(path)
    if not path.is_file():
        return None
    stamp = time.strftime("%Y%m%dT%H%M%S", time.localtime(path.stat().st_mtime))
    n = 1
    while True:
        dst = path.with_name(f"{path.stem}.{stamp}{'' if n == 1 else f'-{n}'}{path.suffix}")
        try:
            with open(path, "rb") as src, open(dst, "xb") as out:  # "x": never replace a file
                shutil.copyfileobj(src, out)
            return dst
        except FileExistsError:
            n += 1


def _finite_or_null(obj):
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _finite_or_null(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite_or_null(v) for v in obj]
    return obj


def write_report(report: BatchReport, path) -> Path:
    """Write the report atomically: CSV for a ``.csv`` path, JSON otherwise.

    Raises
    ------
    OSError
        If the file cannot be written.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.suffix.lower() == ".csv":
        buf = _io.StringIO()
        cols = list(FileResult.__dataclass_fields__)
        w = csv.DictWriter(buf, fieldnames=cols, lineterminator="\n")
        w.writeheader()
        for r in report.files:
            w.writerow({k: ("" if v is None else json.dumps(v) if isinstance(v, dict) else v) for k, v in asdict(r).items()})
        text = buf.getvalue()
    else:
        # strict JSON (jq, JSON.parse): a non-finite number, which json writes as NaN or Infinity, becomes null
        text = json.dumps(_finite_or_null(report.to_dict()), indent=2, allow_nan=False) + "\n"
    with atomic_path(path) as tmp:
        with open(tmp, "w", encoding="utf-8", newline="") as fh:
            fh.write(text)
    return path
