"""docs/cli.md documents every option of every subcommand, and no option that does not exist.

The options are read from each subcommand's ``--help``, as a user sees them;
the docs' section of a subcommand is the text from its ``## `name ...`` heading
to the next ``## `` heading. The options every subcommand takes (``-h``,
``-q``, ``-v``) are documented once, at the top.
"""

from __future__ import annotations

import re
import sys
from pathlib import Path

import pytest

from meshlab_rnn.cli import build_parser, main
from meshlab_rnn.cli.parser import commands

ROOT = Path(__file__).resolve().parents[1]
COMMON = {"--help", "--quiet", "--verbose"}
_OPT = re.compile(r"(?<![\w`-])--[a-z][a-z0-9-]*|(?<=`)--[a-z][a-z0-9-]*")


def _sections() -> dict[str, str]:
    text = (ROOT / "docs" / "cli.md").read_text(encoding="utf-8")
    parts = re.split(r"^## `", text, flags=re.M)
    return {p.split("`")[0].split()[0]: p for p in parts[1:]}


def _help_options(cmd: str, capsys) -> set[str]:
    assert main([cmd, "--help"]) == 0
    out = capsys.readouterr().out
    opts = out.split("options:", 1)[1]  # the option list, not the usage line or description
    return {m for m in re.findall(r"(?m)^\s+(?:-\w[ ,\w|{}.\[\]-]*?, )?(--[a-z][a-z0-9-]*)", opts)}


def _commands_list():
    return commands(build_parser())


@pytest.mark.parametrize("cmd", _commands_list())
def test_every_option_of_the_help_is_in_the_docs(cmd, capsys):
    sections = _sections()
    assert cmd in sections, f"docs/cli.md has no section '## `{cmd} ...`'"
    documented = set(_OPT.findall(sections[cmd]))
    missing = sorted(_help_options(cmd, capsys) - COMMON - documented)
    assert not missing, f"{cmd}: options in --help but not in docs/cli.md: {missing}"


@pytest.mark.parametrize("cmd", _commands_list())
def test_the_docs_name_no_option_that_does_not_exist(cmd, capsys):
    documented = set(_OPT.findall(_sections()[cmd]))
    real = _help_options(cmd, capsys)
    stale = sorted(o for o in documented - real - COMMON
                   if not any(o in _help_options(other, capsys) for other in _commands_list()))
    assert not stale, f"docs/cli.md's {cmd} section names options no subcommand has: {stale}"


def test_pyproject_license_is_an_spdx_string():
    """`pip install .` warned three times about the deprecated license table."""
    if sys.version_info < (3, 11):
        pytest.skip("tomllib needs Python 3.11")
    import tomllib

    data = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))
    assert data["project"]["license"] == "MIT"
    setuptools = [r for r in data["build-system"]["requires"] if r.startswith("setuptools")]
    assert setuptools == ["setuptools>=77"]  # the first setuptools that reads an SPDX license string
