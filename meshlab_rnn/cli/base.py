"""What every ``meshlab-rnn`` command shares: exit codes, the usage error, the parsers, output and argument checks.

Every command module (:mod:`.apply`, :mod:`.model`, :mod:`.inspect`) and the parser
(:mod:`.parser`) import this module; it imports none of them.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
from pathlib import Path

__all__ = ["PROG", "EXIT_OK", "EXIT_FAILURE", "EXIT_USAGE", "EXIT_INTERRUPTED", "UsageError", "Parser", "LazyParser",
           "write_err", "write_out", "input_file", "output_file", "load_meshset", "require", "print_json", "progress",
           "common_options", "plain_text", "log"]

PROG = "meshlab-rnn"
log = logging.getLogger("meshlab_rnn.cli")

EXIT_OK, EXIT_FAILURE, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 130


class UsageError(Exception):
    """A command-line usage error (exit code 2)."""


class Parser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line and do not exit."""

    def error(self, message):  # noqa: D401 - argparse API
        raise UsageError(f"{message} (see '{self.prog} --help')")


class LazyParser(Parser):
    """A subcommand's parser whose options, given as ``populate``, are added on its first use (parse or help).

    Building the ``train`` and ``benchmark`` options imports the trainer and the
    benchmark (numpy and more); every other command, ``--help`` and ``--version``
    would pay for them at start-up. ``build_parser(); parser.parse_args([...])`` and
    ``CMD --help`` see the complete parser all the same.
    """

    def __init__(self, *args, populate=None, **kwargs):
        super().__init__(*args, **kwargs)
        self._populate = populate

    def populate(self) -> "LazyParser":
        """Add the options now (once); returns the parser."""
        fill, self._populate = self._populate, None
        if fill is not None:
            fill(self)
        return self

    def parse_known_args(self, args=None, namespace=None):
        self.populate()
        return super().parse_known_args(args, namespace)

    def format_usage(self):
        self.populate()
        return super().format_usage()

    def format_help(self):
        self.populate()
        return super().format_help()


def write_err(msg: str) -> None:
    """Print ``msg`` as one line ``meshlab-rnn: error: ...`` on stderr (its whitespace runs collapsed)."""
    msg = " ".join(str(msg).split())
    print(f"{PROG}: error: {msg}", file=sys.stderr)


def write_out(text: str = "") -> None:
    """Print ``text`` on stdout: what a command reports (the library logs; only the CLI prints)."""
    print(text)


def input_file(path: str) -> Path:
    """``path`` as a Path, once it is an existing file.

    Raises
    ------
    UsageError
        If it does not exist or is not a file.
    """
    p = Path(path)
    if not p.exists():
        raise UsageError(f"input not found: {p}")
    if not p.is_file():
        raise UsageError(f"input is not a file: {p}")
    return p


def output_file(path: str, *, inputs: tuple[Path, ...], overwrite: bool) -> Path:
    """``path`` as a Path, once it may be written as a mesh.

    Raises
    ------
    UsageError
        If it is one of ``inputs``, has no or an unwritable extension, is a folder, or exists
        without ``overwrite``.
    """
    from .._choices import MESH_EXTENSIONS, WRITE_ONLY_EXTENSIONS

    p = Path(path)
    for i in inputs:
        if p.resolve() == i.resolve() or (p.exists() and os.path.samefile(p, i)):
            raise UsageError(f"output {p} is the input file; write to another file")
    ext = p.suffix.lower().lstrip(".")
    if not ext:
        raise UsageError(f"output {p} has no extension to choose a mesh format from")
    if ext not in MESH_EXTENSIONS + WRITE_ONLY_EXTENSIONS:
        raise UsageError(f"cannot write .{ext} meshes; use one of {', '.join(MESH_EXTENSIONS)}")
    if p.exists() and not overwrite:
        raise UsageError(f"output {p} exists; pass --overwrite to replace it")
    if p.exists() and p.is_dir():
        raise UsageError(f"output {p} is a folder")
    return p


def load_meshset(path: Path):
    """A MeshSet of the mesh at ``path``, refused up front where it would not fit in memory to denoise.

    Raises
    ------
    OSError, ValueError
        As :func:`meshlab_rnn.meshset_filters.load_meshset`: unreadable, not a mesh, too large.
    """
    from ..meshset_filters import DENOISE_BYTES_PER_FACE, load_meshset

    return load_meshset(path, bytes_per_face=DENOISE_BYTES_PER_FACE)


def require(modules: tuple[str, ...], *, what: str, extra: str | None) -> None:
    """Refuse, before any work, a command whose dependencies are not installed.

    ``extra`` names the optional extra that brings them; None for a base dependency
    (a broken or ``--no-deps`` install).

    Raises
    ------
    UsageError
        Naming the first missing module and the command that installs it.
    """
    import importlib

    for name in modules:
        try:
            importlib.import_module(name)
        except ImportError:
            if extra is None:
                raise UsageError(f"{what} needs {name}, a dependency of meshlab-rnn that is not installed; "
                                 f"install it with: pip install {name}") from None
            torch = "pip install torch==2.13.0, then " if extra == "train" else ""
            raise UsageError(f"{what} needs {name}, which is not installed; install it with: "
                             f"{torch}pip install \".[{extra}]\" (or pip install \"meshlab-rnn[{extra}]\")") from None


def print_json(obj) -> None:
    """Print ``obj`` as indented JSON on stdout (``--json``)."""
    write_out(json.dumps(obj, indent=2, default=str))


def progress(total: int | None, desc: str, args):
    """A tqdm progress bar on stderr, or None with ``-q`` or without tqdm."""
    if args.quiet:
        return None
    try:
        from tqdm import tqdm
    except ImportError:  # pragma: no cover
        return None
    return tqdm(total=total, desc=desc, unit="file", file=sys.stderr, dynamic_ncols=True, leave=True)


def common_options(p: argparse.ArgumentParser) -> None:
    """Add ``-q`` / ``-v``, which every command and the top-level parser take, to ``p``."""
    g = p.add_mutually_exclusive_group()
    g.add_argument("-q", "--quiet", action="store_true", default=argparse.SUPPRESS,
                   help="only errors; no progress bars")
    g.add_argument("-v", "--verbose", action="count", default=argparse.SUPPRESS,
                   help="more log output (-vv: debug); tracebacks of internal errors")


def plain_text(doc: str) -> str:
    """A docstring without reStructuredText markup (``x``, :mod:`x`), for --help."""
    import re

    doc = re.sub(r":[a-z]+:`~?([^`]+)`", r"\1", doc)
    return " ".join(doc.replace("``", "").split())
