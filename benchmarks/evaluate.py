#!/usr/bin/env python
"""Regenerate the benchmark report: ``docs/benchmarks.md``, ``docs/benchmarks.json`` and ``docs/images/``.

Runs every denoiser of the toolkit on every bench case (see
:mod:`meshlab_rnn.evaluation`, the same code as ``meshlab-rnn benchmark``)::

    python benchmarks/evaluate.py --data ../shared/data --out docs
    python benchmarks/evaluate.py --data DIR --out OUT --cases fandisk_n2 --methods rnn,bnf --model my.npz

``--data`` defaults to ``../shared/data`` next to the repository.
"""

from __future__ import annotations

import argparse
import logging
import shlex
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from meshlab_rnn import evaluation  # noqa: E402


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    default_data = ROOT.parent / "shared" / "data"
    parser = argparse.ArgumentParser(prog="benchmarks/evaluate.py", description=(evaluation.__doc__ or "").strip(),
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    evaluation.add_arguments(parser, default_data=str(default_data) if default_data.is_dir() else None)
    g = parser.add_mutually_exclusive_group()
    g.add_argument("-q", "--quiet", action="store_true", help="only errors")
    g.add_argument("-v", "--verbose", action="store_true", help="debug log output (tracebacks of failed cases)")
    args = parser.parse_args(argv)
    logging.getLogger("matplotlib").setLevel(logging.WARNING)
    logging.getLogger("PIL").setLevel(logging.WARNING)
    logging.basicConfig(level=logging.WARNING if args.quiet else (logging.DEBUG if args.verbose else logging.INFO),
                        format="%(asctime)s %(levelname)s %(message)s", datefmt="%H:%M:%S")
    args.benchmark_command = " ".join(["python benchmarks/evaluate.py", *map(shlex.quote, argv)])
    return evaluation.run(args)


if __name__ == "__main__":
    sys.exit(main())
