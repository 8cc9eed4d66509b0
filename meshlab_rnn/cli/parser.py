"""The ``meshlab-rnn`` parser and :func:`main`: every command's options, dispatched lazily.

Each command runs from its own module, imported only when that command runs, so that
``--help`` and ``--version`` import no numpy, scipy or PyMeshLab: ``apply``, ``noise`` and
``batch`` from :mod:`.apply`; ``train`` and ``info`` from :mod:`.model`; ``demo``,
``evaluate``, ``preview`` and ``benchmark`` from :mod:`.inspect`. What they share is in
:mod:`.base`, which imports none of them.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys

from .base import EXIT_FAILURE, EXIT_INTERRUPTED, EXIT_USAGE, PROG, LazyParser, Parser, UsageError, common_options, write_err

__all__ = ["main", "build_parser", "commands"]

#: Which module runs each command (``cmd_NAME`` in it).
COMMAND_MODULES = {"apply": "apply", "noise": "apply", "batch": "apply", "train": "model", "info": "model",
                   "demo": "inspect", "evaluate": "inspect", "preview": "inspect", "benchmark": "inspect"}


def _module(command: str):
    """The module that runs ``command``, imported now."""
    name = COMMAND_MODULES[command]
    # one import statement per module, not import_module(name): the imports stay visible to a reader
    if name == "apply":
        from . import apply as module
    elif name == "model":
        from . import model as module
    elif name == "inspect":
        from . import inspect as module
    else:  # pragma: no cover - a COMMAND_MODULES entry without its import here
        raise LookupError(f"command {command!r}: module {name!r} has no import in cli.parser._module")
    return module


def _run(command: str):
    """``func`` of a command's parser: looks its function up when the command runs."""

    def run(args) -> int:
        return getattr(_module(command), "cmd_" + command)(args)

    run.__name__ = run.__qualname__ = "cmd_" + command
    return run


def _populate(command: str):
    """``populate`` of a :class:`LazyParser`: the command module's ``add_arguments``, on first use."""

    def populate(p) -> None:
        _module(command).add_arguments(command, p)

    return populate



def _filter_args(p) -> None:
    p.add_argument("--sigma-s", type=float, default=None, metavar="S",
                   help="bnf/gnf: spatial sigma, a multiple of the mean adjacent-centroid distance (default: 1.0)")
    p.add_argument("--sigma-r", type=float, default=None, metavar="R",
                   help="bnf/gnf: range sigma on normal differences (default: 0.35)")
    p.add_argument("--normal-iterations", type=int, default=None, metavar="N",
                   help="bnf/gnf: normal-filter iterations (default: 20)")


def _vertex_update_args(p) -> None:
    from .._choices import SPECIALISTS

    p.add_argument("--vertex-update", choices=("eq13", "solve"), default=None,
                   help="rnn: the final vertex update, Eq 13 iterations or the converged least-squares solve "
                        "(default: the model's own, chosen on validation)")
    p.add_argument("--fidelity", type=float, default=None, metavar="W",
                   help="rnn with --vertex-update solve: weight that holds vertices near the input (default: the model's)")
    p.add_argument("--specialist", choices=SPECIALISTS, default=None,
                   help="rnn with a model of specialists (the shipped ones): use this specialist for the whole mesh "
                        "(default: the model's per-face mixture of both)")


def _weld_arg(p) -> None:
    p.add_argument("--weld", action="store_true",
                   help="merge vertices that share a position (unwelded seams) before denoising; this changes "
                        "the vertex count (default: keep the input's vertices, warn about such seams)")


def _float64_arg(p) -> None:
    p.add_argument("--float64", action="store_true",
                   help="write PLY coordinates as float64 (default: the input's precision, float32 unless the "
                        "input PLY stores doubles)")


def _model_arg(p) -> None:
    p.add_argument("--model", metavar="NAME|PATH", default=None,
                   help="model name (e.g. 'scan') or path to a saved model (default: the shipped default model)")


def build_parser() -> argparse.ArgumentParser:
    """The ``meshlab-rnn`` argument parser.

    Cheap to build: it imports no numpy, scipy or PyMeshLab; the ``train`` and
    ``benchmark`` options are added when those parsers are first used (:class:`LazyParser`).
    """
    from ..version import __version__

    parser = Parser(
        prog=PROG,
        description="Learned mesh denoising (cascaded RNN normal regression) for PyMeshLab users.",
        epilog="Exit codes: 0 ok, 1 some files failed or internal error, 2 usage error or bad input, 130 interrupted.",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    common_options(parser)
    # LazyParser: ``train`` and ``benchmark`` add their options on first use (populate=)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=LazyParser)
    _add_demo(sub)
    _add_apply(sub)
    _add_batch(sub)
    _add_noise(sub)
    _add_train(sub)
    _add_evaluate(sub)
    _add_preview(sub)
    _add_info(sub)
    _add_benchmark(sub)
    return parser


def _add_demo(sub) -> None:
    """The ``demo`` command: a shipped model on a noisy sample mesh."""
    p = sub.add_parser("demo", help="denoise a noisy sample mesh and show the error before/after",
                       description="Add Gaussian noise to a clean sample mesh (PyMeshLab's bone.ply, or a "
                       "generated box when PyMeshLab ships no samples), denoise it with a shipped model, print "
                       "the mean angular error before and after, and write clean, noisy, denoised and "
                       "error-coloured meshes to a new temporary folder (or --out) to open in MeshLab.")
    p.add_argument("--out", metavar="DIR", default=None,
                   help="folder for the demo meshes (default: a new temporary folder); existing files are never replaced")
    p.add_argument("--mesh", metavar="CLEAN", default=None, help="use this clean mesh instead of the sample")
    _model_arg(p)
    p.add_argument("--level", type=float, default=0.3, metavar="L",
                   help="noise std as a multiple of the mean edge length (default: %(default)s)")
    p.add_argument("--seed", type=int, default=0, help="noise seed (default: %(default)s)")
    common_options(p)
    p.set_defaults(func=_run("demo"))


def _add_apply(sub) -> None:
    """The ``apply`` command: denoise one mesh file."""
    from .._choices import METHODS

    p = sub.add_parser("apply", help="denoise one mesh file", description="Denoise one mesh file. "
                       "Any format PyMeshLab reads; the output format follows OUT's extension.")
    p.add_argument("input", metavar="IN")
    p.add_argument("output", metavar="OUT")
    _model_arg(p)
    p.add_argument("--method", choices=METHODS, default="rnn",
                   help="rnn: learned cascade (default); bnf: bilateral normal filtering; "
                   "gnf: guided mesh normal filtering (Zhang et al. 2015)")
    p.add_argument("--vertex-iterations", type=int, default=None, metavar="N",
                   help="vertex-update iterations (default: the method's own)")
    _vertex_update_args(p)
    _filter_args(p)
    _weld_arg(p)
    _float64_arg(p)
    p.add_argument("--overwrite", action="store_true", help="replace an existing OUT")
    common_options(p)
    p.set_defaults(func=_run("apply"))


def _add_batch(sub) -> None:
    """The ``batch`` command: denoise every mesh of a folder."""
    from .._choices import DEFAULT_PATTERNS, METHODS

    p = sub.add_parser("batch", help="denoise every mesh of a folder", description="Denoise every mesh of "
                       "IN_DIR into OUT_DIR (same relative paths), with a pool of worker processes, a report "
                       "(JSON, or CSV for a .csv path) and a non-zero exit if any file failed.")
    p.add_argument("in_dir", metavar="IN_DIR")
    p.add_argument("out_dir", metavar="OUT_DIR")
    p.add_argument("--pattern", action="append", metavar="GLOB",
                   help=f"file-name glob, repeatable (default: {' '.join(DEFAULT_PATTERNS)})")
    p.add_argument("--recursive", "-r", action="store_true", help="include sub-folders")
    p.add_argument("--jobs", "-j", type=int, default=1, metavar="N",
                   help="worker processes (default 1; 0: no pool, in this process)")
    p.add_argument("--tasks-per-worker", type=int, default=20, metavar="K",
                   help="files per worker process before it is replaced (PyMeshLab leaks memory; default 20)")
    p.add_argument("--resume", action="store_true", help="skip files whose output already exists")
    p.add_argument("--overwrite", action="store_true", help="replace existing outputs")
    p.add_argument("--report", metavar="PATH", help="report file, .json or .csv (default: OUT_DIR/meshlab-rnn-report.json)")
    p.add_argument("--reference-dir", metavar="DIR",
                   help="clean meshes at the same relative paths: adds the MAE of each output to the report")
    _model_arg(p)
    p.add_argument("--method", choices=METHODS, default="rnn", help="as for apply")
    p.add_argument("--vertex-iterations", type=int, default=None, metavar="N", help="as for apply")
    _vertex_update_args(p)
    _filter_args(p)
    _weld_arg(p)
    _float64_arg(p)
    p.add_argument("--format", metavar="EXT", help="output format (extension), default: the input's")
    p.add_argument("--scheduler", metavar="ADDRESS", help="run on the Dask cluster of this scheduler, e.g. "
                   "tcp://host:8786, instead of local processes (needs meshlab-rnn[dask]; docs/cluster.md)")
    common_options(p)
    p.set_defaults(func=_run("batch"))


def _add_noise(sub) -> None:
    """The ``noise`` command: add synthetic noise to a mesh."""
    p = sub.add_parser("noise", help="add synthetic noise to a mesh", description="Add synthetic noise; "
                       "--level is a multiple of the mean edge length.")
    p.add_argument("input", metavar="IN")
    p.add_argument("output", metavar="OUT")
    p.add_argument("--level", type=float, required=True, metavar="L", help="noise std / mean edge length")
    p.add_argument("--kind", choices=("gaussian", "impulsive", "scan"), default="gaussian",
                   help="gaussian: every vertex moved (default); impulsive: a --fraction of the vertices; "
                        "scan: Kinect-like depth-camera noise")
    p.add_argument("--direction", choices=("normal", "random"), default="normal",
                   help="gaussian/impulsive displacement along the vertex normals (default) or in random directions")
    p.add_argument("--fraction", type=float, default=0.1,
                   help="impulsive: fraction of displaced vertices (default: %(default)s)")
    p.add_argument("--correlation-length", type=float, default=0.0, metavar="C",
                   help="gaussian: spatial correlation length of the noise, in mean edge lengths (default 0: "
                        "white noise; a real depth camera's error is correlated over several edges)")
    p.add_argument("--seed", type=int, default=None,
                   help="random seed; the same seed gives the same noise (default: fresh noise each run)")
    _float64_arg(p)
    p.add_argument("--overwrite", action="store_true", help="replace an existing OUT")
    common_options(p)
    p.set_defaults(func=_run("noise"))


def _add_train(sub) -> None:
    """The ``train`` command; its options are added on first use (``cli.model.add_arguments``)."""
    p = sub.add_parser("train", help="train a model on a folder of clean meshes", populate=_populate("train"),
                       description="Train a cascade on clean meshes (noise synthesised, or paired noisy meshes).")
    p.set_defaults(func=_run("train"))


def _add_evaluate(sub) -> None:
    """The ``evaluate`` command: compare a mesh with its clean original."""
    p = sub.add_parser("evaluate", help="compare a mesh with its clean original",
                       description="MAE (degrees; needs the same connectivity), vertex Hausdorff, and the "
                       "surface distance of OTHER against CLEAN (mean, RMS and maximum, absolute and as a "
                       "percentage of CLEAN's bounding-box diagonal, as PyMeshLab's get_hausdorff_distance).")
    p.add_argument("clean", metavar="CLEAN")
    p.add_argument("other", metavar="OTHER")
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p.add_argument("--no-mae", action="store_true", help="skip the MAE (for meshes of different connectivity)")
    p.add_argument("--no-surface", action="store_true", help="skip the surface distances")
    p.add_argument("--samples", type=int, default=20_000, metavar="N",
                   help="vertices and face points sampled on each surface for the surface distances "
                        "(default: %(default)s); more tighten the maximum, at ~15 us a sample")
    common_options(p)
    p.set_defaults(func=_run("evaluate"))


def _add_preview(sub) -> None:
    """The ``preview`` command: render meshes side by side into a PNG."""
    p = sub.add_parser("preview", help="render meshes side by side into a PNG (headless)",
                       description="Render IN meshes (e.g. noisy and denoised) side by side from one view and "
                       "at one scale into a PNG, without a display; optionally with a reference, a row of "
                       "per-face angular error with a colour bar, and a zoomed crop.")
    p.add_argument("inputs", nargs="+", metavar="IN")
    p.add_argument("-o", "--output", required=True, metavar="OUT.png", help="the picture to write (.png)")
    p.add_argument("--reference", metavar="CLEAN", help="the clean mesh: drawn last, sets the view and scale, "
                   "and is what --error measures against")
    p.add_argument("--error", action="store_true",
                   help="add a row of per-face angular error against --reference (same connectivity), with a legend")
    p.add_argument("--zoom", action="store_true", help="add a row of close-ups of the most detailed region")
    p.add_argument("--max-angle", type=float, default=None, metavar="DEG",
                   help="error at the top of the colour scale (default: 30)")
    p.add_argument("--size", type=int, default=320, metavar="PX", help="pixels per panel side (default: %(default)s)")
    p.add_argument("--view", type=float, nargs=2, metavar=("ELEV", "AZIM"),
                   help="camera elevation and azimuth in degrees (default: a three-quarter view chosen on the mesh)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing OUT.png")
    common_options(p)
    p.set_defaults(func=_run("preview"))


def _add_info(sub) -> None:
    """The ``info`` command: show a model card."""
    p = sub.add_parser("info", help="show a model card", description="Print a model's card "
                       "(format, version, descriptor config, training record, metrics).")
    _model_arg(p)
    p.add_argument("--json", action="store_true", help="machine-readable output")
    common_options(p)
    p.set_defaults(func=_run("info"))


def _add_benchmark(sub) -> None:
    """The ``benchmark`` command; its options are added on first use (``cli.inspect.add_arguments``)."""
    p = sub.add_parser("benchmark", help="run the benchmark (needs the eval extra)", populate=_populate("benchmark"))
    p.set_defaults(func=_run("benchmark"))


def _setup_logging(args) -> None:
    level = logging.WARNING
    if getattr(args, "quiet", False):
        level = logging.ERROR
    elif getattr(args, "verbose", 0):
        level = logging.INFO if args.verbose == 1 else logging.DEBUG
    logger = logging.getLogger("meshlab_rnn")
    for h in list(logger.handlers):
        if getattr(h, "_meshlab_rnn_cli", False):
            logger.removeHandler(h)
    h = logging.StreamHandler(sys.stderr)
    h.setFormatter(logging.Formatter(f"{PROG}: %(levelname)s: %(message)s"))
    h._meshlab_rnn_cli = True
    # -q quiets the console only: the warnings still reach the library (a batch's per-file
    # warnings go into its report), only this handler drops them
    h.setLevel(level)
    logger.addHandler(h)
    logger.setLevel(min(level, logging.WARNING))


def main(argv: list[str] | None = None) -> int:
    """Run ``meshlab-rnn`` with ``argv`` (default ``sys.argv[1:]``) and return the exit code."""
    verbose = False
    args = None
    previous_level = logging.getLogger("meshlab_rnn").level
    try:
        parser = build_parser()
        args = parser.parse_args(argv)
        args.quiet = getattr(args, "quiet", False)
        args.command_line = " ".join([PROG, *(sys.argv[1:] if argv is None else argv)])
        args.verbose = getattr(args, "verbose", 0)
        verbose = bool(args.verbose)
        if not getattr(args, "command", None):
            raise UsageError(f"a command is required: {', '.join(commands(parser))} (see '{PROG} --help')")
        _setup_logging(args)
        return int(args.func(args) or 0)
    except SystemExit as exc:  # --help / --version
        return exc.code if isinstance(exc.code, int) else (0 if exc.code is None else EXIT_USAGE)
    except UsageError as exc:
        write_err(exc)
        return EXIT_USAGE
    except KeyboardInterrupt:
        write_err("interrupted")
        return EXIT_INTERRUPTED
    except BrokenPipeError:  # e.g. `meshlab-rnn info | head`: stop quietly
        try:
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())
        except (OSError, ValueError):
            pass
        return EXIT_FAILURE
    except (ValueError, OSError) as exc:
        write_err(exc)
        if verbose:
            import traceback

            traceback.print_exc()
        return EXIT_USAGE
    except Exception as exc:  # noqa: BLE001 - the CLI edge: one line, never a traceback unless asked
        write_err(f"internal error: {type(exc).__name__}: {exc}"
             + ("" if verbose else " (run with --verbose for the traceback)"))
        if verbose:
            import traceback

            traceback.print_exc()
        return EXIT_FAILURE
    finally:
        logger = logging.getLogger("meshlab_rnn")
        logger.setLevel(previous_level)
        for h in list(logger.handlers):
            if getattr(h, "_meshlab_rnn_cli", False):
                logger.removeHandler(h)


def commands(parser) -> list[str]:
    """The names of ``parser``'s commands, in the order of its ``--help``."""
    for a in parser._actions:
        if isinstance(a, argparse._SubParsersAction):
            return list(a.choices)
    return []
