"""Docs that run: every shell and Python snippet of README.md and docs/*.md, on generated meshes.

Each Markdown file runs in its own sandbox folder (a fresh working directory
holding the file names the docs use, such as ``scan.ply``, ``clean.ply``,
``scans/`` and ``../shared/data``, all generated: tiny meshes, no real data),
its fenced blocks in document order:

- ```` ```bash ```` / ```` ```sh ```` / ```` ```shell ```` blocks, and unlabelled
  blocks that start with a command, run with ``bash -euo pipefail``;
- ```` ```python ```` blocks run with ``exec``, all blocks of one file in one
  namespace (a later block may use the names of an earlier one), as a reader
  would paste them into one session;
- ``pip install`` and ``apt-get install`` commands are not run (they need the
  network; ``.ci/run`` runs them) but checked: extras exist in pyproject.toml
  and are quoted, the pinned CPU torch (the pin of ``.ci/run``) comes first
  when an extra pulls torch, and apt packages are those ``.ci/run`` installs.

A block preceded by ``<!-- docs-test: skip REASON -->`` is not run (see
docs/CONTRIBUTING.md); skips are few and each names its reason. Commands in
4-space-indented blocks are refused: put them in a fenced block so they run.
"""

from __future__ import annotations

import json
import os
import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import box, icosphere

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
SHELL_LANGS = {"bash", "sh", "shell", "console"}
COMMAND_WORDS = ("meshlab-rnn", "python", "pip", "bash", "apt-get", "sudo")
SKIP = re.compile(r"^<!--\s*docs-test:\s*skip\b(.*?)-->\s*$")
MAX_SKIPS = 9  # keep skips few: raising this needs a reason in the review (9: the benchmark commands of docs/performance.md need the real bench data; tests/test_perf_benchmarks.py runs them on generated data)

#: Installing: checked, not run (it needs the network; .ci/run installs the same).
INSTALL = re.compile(r"^\s*(sudo\s+)?((python3?\s+-m\s+)?pip\s+install|apt-get\s+(install|update))\b")


def parse_blocks(path: Path) -> list[dict]:
    """Fenced code blocks of a Markdown file: ``{lang, code, line, skip}``.

    ``line`` is the 1-based line of the opening fence; ``skip`` the reason of a
    skip marker right before the block, else None.
    """
    lines = path.read_text().splitlines()
    blocks, i, pending = [], 0, None
    while i < len(lines):
        m = SKIP.match(lines[i].strip())
        if m:
            pending = m.group(1).strip() or ""
            i += 1
            continue
        fence = re.match(r"^(\s*)(```+)\s*([\w+-]*)", lines[i])
        if fence:
            indent, ticks, lang = len(fence.group(1)), fence.group(2), fence.group(3).lower()
            start, body = i + 1, []
            i += 1
            while i < len(lines) and not lines[i].strip().startswith(ticks):
                body.append(lines[i][indent:] if lines[i][:indent].strip() == "" else lines[i])
                i += 1
            blocks.append({"lang": lang, "code": "\n".join(body) + "\n", "line": start, "skip": pending})
            pending = None
        elif lines[i].strip():
            pending = None  # a marker applies to the next block only, with nothing but blank lines between
        i += 1
    return blocks


def kind(block: dict) -> str | None:
    """'shell', 'python' or None (not run: JSON, text, diagrams)."""
    if block["lang"] in SHELL_LANGS:
        return "shell"
    if block["lang"] in ("python", "py"):
        return "python"
    if not block["lang"]:
        first = next((ln.split()[0] for ln in block["code"].splitlines() if ln.strip()), "")
        if first in COMMAND_WORDS:
            return "shell"
    return None


def indented_commands(path: Path) -> list[str]:
    """Lines outside fences that look like commands in a 4-space-indented code block."""
    bad, fenced = [], False
    for n, line in enumerate(path.read_text().splitlines(), start=1):
        if line.strip().startswith("```"):
            fenced = not fenced
            continue
        if not fenced and re.match(r"^ {4}(" + "|".join(map(re.escape, COMMAND_WORDS)) + r")\s", line):
            bad.append(f"{path.name}:{n}: {line.strip()}")
    return bad


# --------------------------------------------------------------------------------------
# Install commands: checked against pyproject.toml and .ci/run
# --------------------------------------------------------------------------------------


def _ci_facts() -> dict:
    try:
        import tomllib
    except ModuleNotFoundError:  # Python 3.10
        pytest.skip("reading pyproject.toml needs tomllib (Python >= 3.11)")
    ci = (ROOT / ".ci" / "run").read_text()
    pin = re.search(r"pip install -q \"?(torch==[0-9.]+)\"?", ci)
    apt = re.search(r"for pkg in ([\w ]+); do", ci)
    extras = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["optional-dependencies"]
    return {"torch": pin.group(1) if pin else None, "apt": set(apt.group(1).split()) if apt else set(),
            "extras": extras}


def check_install_commands(code: str, where: str) -> list[str]:
    """Problems with the install commands of one shell block (empty when they are right)."""
    facts, problems, torch_pinned = _ci_facts(), [], False
    for segment in re.split(r"&&|;|\n", code):
        seg = segment.split("#", 1)[0].strip()
        if not INSTALL.match(seg):
            continue
        if "apt-get" in seg:
            pkgs = {w for w in shlex.split(seg) if not w.startswith("-")} - {"sudo", "apt-get", "install", "update"}
            if not pkgs <= facts["apt"]:
                problems.append(f"{where}: apt packages {sorted(pkgs - facts['apt'])} are not the ones .ci/run installs")
            continue
        if re.search(r"(^|\s)\.\[", seg) or re.search(r"(^|\s)-e\s+\.\[", seg):
            problems.append(f"{where}: quote the extras (zsh and others expand brackets): {seg}")
        words = shlex.split(seg)
        for w in words:
            if w.startswith("torch"):
                if w != facts["torch"]:
                    problems.append(f"{where}: torch must be pinned as in .ci/run ({facts['torch']}), got {w}")
                torch_pinned = True
            m = re.fullmatch(r"\.\[([\w,]+)\]", w)
            if m:
                for extra in m.group(1).split(","):
                    if extra not in facts["extras"]:
                        problems.append(f"{where}: no extra [{extra}] in pyproject.toml")
                    elif any(d.startswith("torch") for d in facts["extras"][extra]) and not torch_pinned:
                        problems.append(f"{where}: install {facts['torch']} before the [{extra}] extra "
                                        f"(an unpinned torch pulls a multi-GB CUDA build)")
    return problems


def runnable_shell(code: str) -> str:
    """The block with its install commands replaced by ``true`` (they are checked instead)."""
    out = []
    for line in code.splitlines():
        parts = line.split("&&")
        out.append("&&".join("true " if INSTALL.match(p.split("#", 1)[0]) else p for p in parts))
    return "\n".join(out) + "\n"


# --------------------------------------------------------------------------------------
# The sandbox: the file names the docs use, generated
# --------------------------------------------------------------------------------------


def make_sandbox(root: Path) -> Path:
    """``root/work`` (the working directory) with generated inputs; ``root/shared/data`` with two tiny cases."""
    from meshlab_rnn.io import save_mesh
    from meshlab_rnn.noise import gaussian_noise

    work = root / "work"
    Vs, Fs = icosphere(2)
    Vb, Fb = box(4)
    save_mesh(work / "clean.ply", Vs, Fs)
    noisy = gaussian_noise(Vs, Fs, level=0.3, seed=0)
    for name in ("noisy.ply", "scan.ply", "scan.obj"):
        save_mesh(work / name, noisy, Fs)
    for rel, (V, F), seed in (("a.ply", (Vs, Fs), 1), ("parts/b.obj", (Vb, Fb), 2)):
        save_mesh(work / "scans" / rel, gaussian_noise(V, F, level=0.3, seed=seed), F)
        save_mesh(work / "clean" / rel, V, F)
    save_mesh(work / "clean_meshes" / "ball.ply", Vs, Fs)
    save_mesh(work / "clean_meshes" / "cube.ply", Vb, Fb)
    for case, (V, F), seed in (("cube_n3", (Vb, Fb), 3), ("sphere_n2", (Vs, Fs), 4)):
        save_mesh(root / "shared" / "data" / case / "clean.ply", V, F)
        save_mesh(root / "shared" / "data" / case / "noisy.ply", gaussian_noise(V, F, level=0.3, seed=seed), F)
    for folder in ("benchmarks", "plugin_scripts"):  # the docs run them by relative path
        (work / folder).symlink_to(ROOT / folder, target_is_directory=True)
    (root / "tmp").mkdir()
    return work


DRIVER = r'''
import json, os, subprocess, sys, traceback
blocks = json.load(open(sys.argv[1]))
ns = {"__name__": "__docs__"}
for b in blocks:
    where = f"{b['file']}:{b['line']}"
    print(f"== {where} ({b['kind']})", flush=True)
    if b["kind"] == "shell":
        r = subprocess.run(["bash", "-euo", "pipefail", "-c", b["code"]])
        if r.returncode:
            print(f"DOCS-TEST-FAILED {where}: exit code {r.returncode}", flush=True)
            sys.exit(1)
    else:
        try:
            exec(compile(b["code"], where, "exec"), ns)
        except BaseException:
            traceback.print_exc()
            print(f"DOCS-TEST-FAILED {where}: Python error", flush=True)
            sys.exit(1)
'''


def _docs_with_code() -> list[Path]:
    return [p for p in DOCS if any(kind(b) and not b["skip"] for b in parse_blocks(p))]


# --------------------------------------------------------------------------------------
# Tests
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize("doc", _docs_with_code(), ids=lambda p: p.relative_to(ROOT).as_posix())
def test_snippets_run(doc, tmp_path):
    work = make_sandbox(tmp_path)
    rel = doc.relative_to(ROOT).as_posix()
    runs = []
    for b in parse_blocks(doc):
        k = kind(b)
        if k is None or b["skip"] is not None:
            continue
        code = runnable_shell(b["code"]) if k == "shell" else b["code"]
        runs.append({"file": rel, "line": b["line"], "kind": k, "code": code})
    (tmp_path / "blocks.json").write_text(json.dumps(runs))
    (tmp_path / "driver.py").write_text(DRIVER)
    env = dict(os.environ, MPLBACKEND="Agg", TMPDIR=str(tmp_path / "tmp"),
               PATH=os.pathsep.join([str(Path(sys.executable).parent), os.environ.get("PATH", "")]),
               PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep))
    r = subprocess.run([sys.executable, str(tmp_path / "driver.py"), str(tmp_path / "blocks.json")], cwd=work,
                       env=env, capture_output=True, text=True, timeout=1800)  # wall time on a busy machine
    assert r.returncode == 0, f"a snippet of {rel} failed:\n{r.stdout[-3000:]}\n{r.stderr[-4000:]}"
    assert r.stdout.count("== ") == len(runs)
    assert "Traceback" not in r.stderr, r.stderr[-4000:]
    # the pictures the docs' preview commands write are there, and are PNGs; with
    # MRNN_DOCS_PICTURES set they are kept there to look at
    for run in runs:
        for png in re.findall(r"meshlab-rnn preview [^\n]*?-o (\S+\.png)", run["code"]) if run["kind"] == "shell" else []:
            pic = work / png
            assert pic.is_file() and pic.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", f"{rel}: {png} was not written"
            if os.environ.get("MRNN_DOCS_PICTURES"):
                keep = Path(os.environ["MRNN_DOCS_PICTURES"]) / f"{doc.stem}-{pic.name}"
                keep.parent.mkdir(parents=True, exist_ok=True)
                shutil.copyfile(pic, keep)


def test_install_commands_match_pyproject_and_ci():
    problems = []
    for doc in DOCS:
        for b in parse_blocks(doc):
            if kind(b) == "shell":
                problems += check_install_commands(b["code"], f"{doc.name}:{b['line']}")
    assert not problems, "\n".join(problems)


def test_install_checker_catches_the_old_mistakes():
    assert check_install_commands("pip install .[train]\n", "x")  # unquoted, and torch not pinned first
    assert check_install_commands('pip install ".[train]"\n', "x")  # torch not pinned first
    assert check_install_commands('pip install torch\npip install ".[train]"\n', "x")  # unpinned torch
    assert check_install_commands('pip install ".[nope]"\n', "x")
    assert check_install_commands("apt-get install -y libfoo\n", "x")
    pin = _ci_facts()["torch"]
    assert check_install_commands(f'pip install {pin}\npip install ".[train]"\n', "x") == []
    assert check_install_commands('pip install . && meshlab-rnn demo\npip install ".[eval]"\n', "x") == []
    assert runnable_shell("pip install . && meshlab-rnn demo\n") == "true && meshlab-rnn demo\n"


def test_commands_are_in_fenced_blocks():
    bad = [line for doc in DOCS for line in indented_commands(doc)]
    assert not bad, "put these commands in a fenced ```bash block so the docs test runs them:\n" + "\n".join(bad)


def test_skips_are_few_and_give_a_reason():
    skips = [(doc.name, b["line"], b["skip"]) for doc in DOCS for b in parse_blocks(doc) if b["skip"] is not None]
    assert all(reason for _, _, reason in skips), skips
    assert len(skips) <= MAX_SKIPS, skips


def test_parser_on_a_known_document(tmp_path):
    doc = tmp_path / "x.md"
    doc.write_text("text\n\n```bash\necho one\n```\n\n<!-- docs-test: skip needs the network -->\n"
                   "```python\nprint(2)\n```\n\n<!-- docs-test: skip stale -->\nprose\n\n```\npython -V\n```\n"
                   "\n```json\n{}\n```\n\n    mesh -> cluster\n\n    meshlab-rnn info\n")
    blocks = parse_blocks(doc)
    assert [(b["lang"], b["line"], b["skip"]) for b in blocks] == [
        ("bash", 3, None), ("python", 8, "needs the network"), ("", 15, None), ("json", 19, None)]
    assert [kind(b) for b in blocks] == ["shell", "python", "shell", None]
    assert indented_commands(doc) == ["x.md:25: meshlab-rnn info"]


def test_quick_start_is_two_commands():
    text = (ROOT / "README.md").read_text()
    quick = text.split("## Quick start", 1)[1].split("\n## ", 1)[0]
    cmds = [b["code"].strip() for b in parse_blocks_text(quick)]
    assert cmds == ["pip install . && meshlab-rnn demo", "bash .ci/run"], cmds


def parse_blocks_text(text: str) -> list[dict]:
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "t.md"
        p.write_text(text)
        return parse_blocks(p)


def _bench_module(name):
    import importlib.util

    spec = importlib.util.spec_from_file_location(f"bench_{name}", ROOT / "benchmarks" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_quoted_figures_match_their_sources():
    # Issue 19: the README quoted 26 -> 6 for a demo printing 26.28 -> 4.73, and 1.54 / 5.11 where
    # the scores had moved. Every figure quoted between <!-- fig:NAME --> markers is rendered from
    # its JSON source (docs/demo.json, docs/validation_shipped.json) and must read what it gives.
    figs = _bench_module("doc_figures")
    assert figs.stale_sources() == []  # the JSON was made with the models shipped now
    assert figs.stale() == [], "run: python benchmarks/doc_figures.py write"
    marked = {m["name"] for p in DOCS for m in figs.MARK.finditer(p.read_text(encoding="utf-8"))}
    assert marked == set(figs.FIGURES)  # every figure is quoted somewhere, every quote has a source


def test_figure_check_catches_a_stale_figure_and_write_fixes_it(tmp_path):
    figs = _bench_module("doc_figures")
    doc = tmp_path / "page.md"
    doc.write_text("The demo prints <!-- fig:demo -->26 -> 6<!-- /fig --> degrees.\n<!-- fig:nope -->1<!-- /fig -->\n")
    demo = json.loads((ROOT / "docs" / "demo.json").read_text())
    problems = figs.stale([doc])
    assert len(problems) == 2 and "'26 -> 6'" in problems[0] and "unknown figure 'nope'" in problems[1]
    doc.write_text("The demo prints <!-- fig:demo -->26 -> 6<!-- /fig --> degrees.\n")
    assert figs.write([doc]) == [doc] and figs.stale([doc]) == []
    assert f"{demo['noisy_mae']:.2f} -> {demo['denoised_mae']:.2f}" in doc.read_text()


def test_models_md_is_generated_from_the_model_cards():
    # docs/models.md left out that the scan model's organic specialist runs one stage.
    cards = _bench_module("model_cards")
    text = cards.render()
    assert (ROOT / "docs" / "models.md").read_text(encoding="utf-8") == text, "run: python benchmarks/model_cards.py"
    from meshlab_rnn.models import load_model

    for name in ("default", "scan"):
        for ename, e in load_model(name).experts.items():
            active = e.active_stages or len(e.stages_)
            assert (f"runs {active} of its {len(e.stages_)} stages" if active < len(e.stages_)
                    else f"runs all {len(e.stages_)} stages") in text
    assert "runs 1 of its 3 stages" in text


def test_a_retrained_model_makes_its_figures_stale(monkeypatch):
    # After the models are retrained, the sources (and so the sentences) must be regenerated.
    figs = _bench_module("doc_figures")
    real = figs.model_sha256
    monkeypatch.setattr(figs, "model_sha256", lambda name: "0" * 64 if name == "scan" else real(name))
    problems = figs.stale_sources()
    assert len(problems) == 1 and "validation_shipped.json" in problems[0] and "`scan`" in problems[0]


def test_no_doc_or_plugin_script_teaches_the_deprecated_scan_model():
    """Issue 31 item 14: docs/quickstart.md offered ``--model scan`` without saying it is deprecated;
    a code example (a fenced block or a plugin script's usage) names it only on a line that says so."""
    import re

    pat = re.compile(r"""--model scan\b|model=["']scan["']""")
    bad = []
    for path in [*DOCS, *sorted((ROOT / "plugin_scripts").glob("*.py"))]:
        blocks = parse_blocks(path) if path.suffix == ".md" else [{"code": path.read_text()}]
        for block in blocks:
            for line in block["code"].splitlines():
                if pat.search(line) and "deprecated" not in line:
                    bad.append(f"{path.name}: {line.strip()}")
    assert not bad, bad


def test_preview_is_not_said_to_need_an_extra_it_does_not_need():
    """Issue 31 item 14: the README said ``preview`` needs the eval extra; matplotlib is in the base install."""
    import tomllib

    deps = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["dependencies"]
    assert any(d.startswith("matplotlib") for d in deps)
    said = [f"{p.name}: {ln.strip()}" for p in DOCS for ln in p.read_text().splitlines()
            if "preview" in ln and "eval extra" in ln]
    assert not said, said
