"""The figures the docs quote, rendered from the JSON they come from (and checked against it).

A quoted figure in README.md or docs/*.md sits between two markers::

    <!-- fig:NAME -->about 26.28 -> 4.73<!-- /fig -->

and :data:`FIGURES` says how NAME (lowercase letters, digits and hyphens) is rendered
from its JSON source. After the
sources change (new models, a new benchmark run), regenerate the sources, then
the sentences::

    python benchmarks/doc_figures.py demo               # docs/demo.json: run `meshlab-rnn demo`
    python benchmarks/validate_routed.py shipped docs/validation_shipped.json
    python benchmarks/validate_v3.py score default build/v3/score.json --record docs/validation_v3.json
    python benchmarks/validate_v3.py score default build/v3/v4.json --part val4 --classical --record docs/validation_v4.json
    python benchmarks/doc_figures.py write              # re-render every marked figure
    python benchmarks/doc_figures.py check              # what tests/test_docs.py runs

``check`` exits 1 and names every stale figure, and every source made with another
model file than the one shipped (each source records the sha256 of the model it ran); it
writes nothing.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
MARK = re.compile(r"<!-- fig:(?P<name>[a-z0-9-]+) -->(?P<text>.*?)<!-- /fig -->", re.S)


def _load(name: str) -> dict:
    return json.loads((ROOT / "docs" / name).read_text(encoding="utf-8"))


def _demo(d):
    return f"{d['noisy_mae']:.2f} -> {d['denoised_mae']:.2f}"


def _validation(model: str):
    def render(d):
        m, t = d[model]["means"], d[model]["taubin_means"]
        return (f"{m['cad']:.2f}° on CAD parts and {m['org']:.2f}° on organic meshes, against "
                f"{t['cad']:.2f}° and {t['org']:.2f}° for PyMeshLab's Taubin smoothing")

    return render


def _validation_scan(d):
    m, t = d["scan"]["means"], d["scan"]["taubin_means"]
    better = "beats" if m["cad"] < t["cad"] else "does not beat"
    org = "and" if m["org"] < t["org"] else "but not"
    return (f"{better} Taubin on CAD parts ({m['cad']:.2f}° vs {t['cad']:.2f}°) {org} on organic "
            f"surfaces ({m['org']:.2f}° vs {t['org']:.2f}°)")


def _shipped_row(model: str):
    def render(d):
        m = d[model]["means"]
        return f"{m['cad']:.3f} | {m['org']:.3f} | {m['equal_weight']:.3f}"

    return render


_V3_COLUMNS = (("noisy", "noisy"), ("taubin", "Taubin"), ("organic", "organic alone"), ("cad", "CAD alone"),
               ("routed", "per-mesh router"), ("mixture", "**shipped mixture**"), ("mesh_oracle", "per-mesh oracle"),
               ("face_oracle", "per-face oracle"))


def _v3_table(key: str):
    """A split v3 group table (benchmarks/validate_v3.py score --record, under ``key``)."""
    return lambda d: _v3_rows(d[key]["groups"])


def _v3_rows(g):
    head = "| group | meshes | " + " | ".join(label for _, label in _V3_COLUMNS) + " |"
    rows = [head, "|---|---:|" + "---:|" * len(_V3_COLUMNS)]
    for name, m in g.items():
        rows.append(f"| {name} | {m['n']} | " + " | ".join(f"{m[k]:.2f}" for k, _ in _V3_COLUMNS) + " |")
    return "\n\n" + "\n".join(rows) + "\n\n"  # blank lines around: a table is its own block


def _v3_checks(d, key="default"):
    c = d[key]["checks"]
    return (f"{c['within_0.2_of_mesh_oracle']} of {c['groups']} group means within 0.2° of the per-mesh oracle; "
            f"{c['more_than_1_worse']} of {c['meshes']} meshes more than 1.0° worse than the better specialist "
            f"(largest {c['largest_loss']:.2f}°, {c['largest_loss_case']}); {c['worse_than_noisy']} worse than the noisy input")


_V4_COLUMNS = (("noisy", "noisy"), ("best_classical", "best classical per mesh"), ("organic", "organic alone"),
               ("cad", "CAD alone"), ("mixture", "**shipped mixture**"), ("mesh_oracle", "per-mesh oracle"),
               ("face_oracle", "per-face oracle"))


def _v4_table(d):
    """Validation v4's group table (benchmarks/validate_v3.py score --part val4 --classical --record), with the
    earlier default's mixture (``issue23``) beside the shipped one, and how many meshes beat the best classical filter."""
    g, before, below = d["default"]["groups"], d["issue23"]["groups"], d["default"]["checks"]["not_below_best_classical"]
    head = ("| group | meshes | " + " | ".join(label for _, label in _V4_COLUMNS)
            + " | issue 23's mixture (before) | shipped below the best classical |")
    rows = [head, "|---|---:|" + "---:|" * (len(_V4_COLUMNS) + 2)]
    for name, m in g.items():
        n_below = f"{m['n'] - below[name]} of {m['n']}" if name in below else "—"
        rows.append(f"| {name} | {m['n']} | " + " | ".join(f"{m[k]:.2f}" for k, _ in _V4_COLUMNS)
                    + f" | {before[name]['mixture']:.2f} | {n_below} |")
    return "\n\n" + "\n".join(rows) + "\n\n"


#: name -> (JSON source under docs/, renderer)
FIGURES = {
    "v4-table": ("validation_v4.json", _v4_table),
    "v3-table": ("validation_v3.json", _v3_table("default")),
    "v3-table-first-gate": ("validation_v3.json", _v3_table("first_gate")),
    "v3-table-seed1": ("validation_v3.json", _v3_table("seed1")),
    "v3-checks": ("validation_v3.json", _v3_checks),
    "v3-table-issue16": ("validation_v3.json", _v3_table("issue16")),
    "v3-checks-issue16": ("validation_v3.json", lambda d: _v3_checks(d, "issue16")),
    "demo": ("demo.json", _demo),
    "validation-default": ("validation_shipped.json", _validation("default")),
    "validation-scan": ("validation_shipped.json", _validation_scan),
    "shipped-default": ("validation_shipped.json", _shipped_row("default")),
    "shipped-scan": ("validation_shipped.json", _shipped_row("scan")),
}


def model_sha256(name: str) -> str:
    """sha256 of a shipped model file (the sources record the model they were made with)."""
    import hashlib

    from meshlab_rnn.models import model_path

    return hashlib.sha256(model_path(name).read_bytes()).hexdigest()


def stale_sources() -> list[str]:
    """One line per JSON source made with another model file than the one shipped now."""
    out = []
    used = {"demo.json": {"default": _load("demo.json").get("model_sha256")}}
    used["validation_shipped.json"] = {k: v.get("model_sha256") for k, v in _load("validation_shipped.json").items()}
    # only the shipped model's entry: the others record ablations (their model files are not shipped)
    used["validation_v3.json"] = {"default": _load("validation_v3.json")["default"].get("model_sha256")}
    used["validation_v4.json"] = {"default": _load("validation_v4.json")["default"].get("model_sha256")}
    for source, models in used.items():
        for name, sha in models.items():
            if sha != model_sha256(name):
                out.append(f"docs/{source}: made with another `{name}` model file than the shipped one "
                           f"(regenerate it: see benchmarks/doc_figures.py --help)")
    return out


def render(name: str) -> str:
    """The text of figure ``name`` from its source; KeyError for an unknown name."""
    source, fn = FIGURES[name]
    return fn(_load(source))


def stale(paths=None) -> list[str]:
    """One line per marked figure whose text differs from its source (or whose name is unknown)."""
    out = []
    for path in paths or DOCS:
        text = path.read_text(encoding="utf-8")
        for m in MARK.finditer(text):
            line = text.count("\n", 0, m.start()) + 1
            where = f"{path.relative_to(ROOT) if path.is_relative_to(ROOT) else path}:{line}"
            if m["name"] not in FIGURES:
                out.append(f"{where}: unknown figure {m['name']!r} (one of {', '.join(FIGURES)})")
            elif m["text"] != render(m["name"]):
                out.append(f"{where}: figure {m['name']!r} reads {m['text']!r}, its source gives {render(m['name'])!r}")
    return out


def write(paths=None) -> list[Path]:
    """Re-render every marked figure in place; returns the files changed."""
    changed = []
    for path in paths or DOCS:
        text = path.read_text(encoding="utf-8")
        new = MARK.sub(lambda m: f"<!-- fig:{m['name']} -->{render(m['name'])}<!-- /fig -->", text)
        if new != text:
            path.write_text(new, encoding="utf-8")
            changed.append(path)
    return changed


def run_demo() -> dict:
    """Run ``meshlab-rnn demo`` (its defaults) in a temporary folder and read the MAE it prints."""
    import contextlib
    import io

    from meshlab_rnn.cli import main as cli

    buf = io.StringIO()
    with tempfile.TemporaryDirectory() as tmp, contextlib.redirect_stdout(buf):
        rc = cli(["demo", "--out", str(Path(tmp) / "demo")])
    m = re.search(r"noisy ([0-9.]+) -> denoised ([0-9.]+)", buf.getvalue())
    if rc != 0 or not m:
        raise RuntimeError(f"the demo failed (exit {rc}) or printed no MAE line:\n{buf.getvalue()}")
    return {"command": "meshlab-rnn demo", "model_sha256": model_sha256("default"),
            "noisy_mae": float(m[1]), "denoised_mae": float(m[2])}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    sub.add_parser("check", help="list the figures that differ from their source (exit 1 if any); writes nothing")
    sub.add_parser("write", help="re-render every marked figure from its source")
    sub.add_parser("demo", help="run `meshlab-rnn demo` and write docs/demo.json")
    args = ap.parse_args(argv)
    if args.cmd == "check":
        bad = stale_sources() + stale()
        for line in bad:
            print(line)
        return 1 if bad else 0
    if args.cmd == "write":
        for p in write():
            print(f"updated {p.relative_to(ROOT)}")
        return 0
    d = run_demo()
    (ROOT / "docs" / "demo.json").write_text(json.dumps(d, indent=1) + "\n", encoding="utf-8")
    print(f"wrote docs/demo.json: {d}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
