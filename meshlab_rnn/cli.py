"""The ``meshlab-rnn`` command.

Subcommands: ``demo``, ``apply``, ``batch``, ``noise``, ``train``, ``evaluate``,
``info`` and ``benchmark`` (which needs the ``eval`` extra, matplotlib, for its
figures). Run ``meshlab-rnn SUBCOMMAND --help`` for each.

Exit codes: 0 success; 1 some files of a batch failed, or an unexpected
internal error; 2 usage errors and bad input (missing or unreadable file,
existing output without ``--overwrite``, bad model); 130 interrupted.
Every error is one line ``meshlab-rnn: error: ...`` on stderr; ``--verbose``
adds the traceback of unexpected errors.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
import time
from pathlib import Path

__all__ = ["main", "build_parser"]

PROG = "meshlab-rnn"
log = logging.getLogger("meshlab_rnn.cli")

EXIT_OK, EXIT_FAILURE, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 130


class UsageError(Exception):
    """A command-line usage error (exit code 2)."""


class _Parser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line and do not exit."""

    def error(self, message):  # noqa: D401 - argparse API
        raise UsageError(f"{message} (see '{self.prog} --help')")


class _LazyParser(_Parser):
    """A subcommand's parser whose options, given as ``populate``, are added on its first use (parse or help).

    Building the ``train`` and ``benchmark`` options imports the trainer and the
    benchmark (numpy and more); every other command, ``--help`` and ``--version``
    would pay for them at start-up. ``build_parser(); parser.parse_args([...])`` and
    ``CMD --help`` see the complete parser all the same.
    """

    def __init__(self, *args, populate=None, **kwargs):
        super().__init__(*args, **kwargs)
        self._populate = populate

    def populate(self) -> "_LazyParser":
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


def _err(msg: str) -> None:
    msg = " ".join(str(msg).split())
    print(f"{PROG}: error: {msg}", file=sys.stderr)


def _out(text: str = "") -> None:
    print(text)


# --------------------------------------------------------------------------------------
# Helpers
# --------------------------------------------------------------------------------------


def _input_file(path: str) -> Path:
    p = Path(path)
    if not p.exists():
        raise UsageError(f"input not found: {p}")
    if not p.is_file():
        raise UsageError(f"input is not a file: {p}")
    return p


def _output_file(path: str, *, inputs: tuple[Path, ...], overwrite: bool) -> Path:
    from ._choices import MESH_EXTENSIONS, WRITE_ONLY_EXTENSIONS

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


def _load_meshset(path: Path):
    from .meshset_filters import DENOISE_BYTES_PER_FACE, load_meshset

    return load_meshset(path, bytes_per_face=DENOISE_BYTES_PER_FACE)


def _require(modules: tuple[str, ...], *, what: str, extra: str | None) -> None:
    """Refuse, before any work, a command whose dependencies are not installed.

    ``extra`` names the optional extra that brings them; None for a base dependency
    (a broken or ``--no-deps`` install).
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


def _print_json(obj) -> None:
    _out(json.dumps(obj, indent=2, default=str))


def _progress(total: int | None, desc: str, args):
    if args.quiet:
        return None
    try:
        from tqdm import tqdm
    except ImportError:  # pragma: no cover
        return None
    return tqdm(total=total, desc=desc, unit="file", file=sys.stderr, dynamic_ncols=True, leave=True)


# --------------------------------------------------------------------------------------
# Subcommands
# --------------------------------------------------------------------------------------


def _denoise_ms(ms, method: str, model, vertex_iterations, vertex_update=None, fidelity=None, filter_params=None,
                specialist=None):
    from . import meshset_filters as mf

    if method == "rnn":
        return mf.apply_coord_rnn_denoising(ms, model, vertex_iterations=vertex_iterations,
                                            vertex_update=vertex_update, fidelity=fidelity, specialist=specialist)
    fn = mf.apply_coord_bilateral_normal_denoising if method == "bnf" else mf.apply_coord_guided_normal_denoising
    kw = {} if vertex_iterations is None else {"vertex_iterations": vertex_iterations}
    return fn(ms, **kw, **(filter_params or {}))


def _filter_params(args) -> dict:
    """--sigma-s/--sigma-r/--normal-iterations of bnf and gnf, checked; {} when none is given."""
    kw = {k: getattr(args, k) for k in ("sigma_s", "sigma_r", "normal_iterations") if getattr(args, k) is not None}
    if kw and args.method == "rnn":
        raise UsageError("--sigma-s, --sigma-r and --normal-iterations set the bnf/gnf filters; "
                         "pass --method bnf or --method gnf")
    for k in ("sigma_s", "sigma_r"):
        if k in kw and not kw[k] > 0:
            raise UsageError(f"--{k.replace('_', '-')} must be > 0, got {kw[k]}")
    if kw.get("normal_iterations", 1) < 1:
        raise UsageError("--normal-iterations must be >= 1")
    return kw


def _route_text(route) -> str:
    """How a model of specialists handled the mesh, for the one-line summary."""
    if not route:
        return ""
    if route["mode"] == "mixture":
        return ": mixture " + ", ".join(f"{k} {100 * v:.0f}%" for k, v in sorted(route["share"].items(), key=lambda kv: -kv[1]))
    return f": {route['expert']} specialist" + (" (forced)" if route["mode"] == "forced" else " (routed)")


def _refuse_unused(args, options) -> None:
    """No silent no-op options: the learned model's options are refused with a classical method."""
    if args.method == "rnn":
        return
    for name in options:
        if getattr(args, name, None) is not None:
            raise UsageError(f"--{name.replace('_', '-')} applies to --method rnn only, not {args.method}")


def cmd_apply(args) -> int:
    from .io import save_meshset_current

    src = _input_file(args.input)
    dst = _output_file(args.output, inputs=(src,), overwrite=args.overwrite)
    if args.vertex_iterations is not None and args.vertex_iterations < 0:
        raise UsageError("--vertex-iterations must be >= 0")
    _refuse_unused(args, ("model", "vertex_update", "fidelity", "specialist"))
    if args.fidelity is not None and not args.fidelity > 0:
        raise UsageError(f"--fidelity must be > 0, got {args.fidelity}")
    params = _filter_params(args)
    t0 = time.perf_counter()
    ms = _load_meshset(src)
    from .seams import check_seams

    check_seams(ms, src, weld=args.weld)
    res = _denoise_ms(ms, args.method, args.model, args.vertex_iterations, args.vertex_update, args.fidelity, params,
                      args.specialist)
    save_meshset_current(ms, dst, overwrite=args.overwrite, precision=_precision(args, src))
    m = ms.current_mesh()
    log.info(
        "%s -> %s: %s, %d vertices, %d faces, %.2f s",
        src, dst, args.method, m.vertex_number(), m.face_number(), time.perf_counter() - t0,
    )
    if not args.quiet:
        _out(f"wrote {dst} ({args.method}{_route_text(res.get('route'))}, {m.vertex_number()} vertices, "
             f"{m.face_number()} faces, max displacement {res['max_displacement']:.4g}, {time.perf_counter() - t0:.2f} s)")
    return EXIT_OK


def _precision(args, src: Path) -> str:
    """PLY output precision: the input's, or float64 with --float64."""
    from .io import coordinate_precision

    return "float64" if args.float64 else coordinate_precision(src)


def cmd_noise(args) -> int:
    from . import meshset_filters as mf
    from .io import save_meshset_current

    src = _input_file(args.input)
    dst = _output_file(args.output, inputs=(src,), overwrite=args.overwrite)
    if args.level < 0:
        raise UsageError("--level must be >= 0")
    if args.correlation_length and args.kind != "gaussian":
        raise UsageError("--correlation-length is for --kind gaussian")
    ms = _load_meshset(src)
    if args.kind == "gaussian":
        mf.apply_coord_gaussian_noise(ms, level=args.level, seed=args.seed, direction=args.direction,
                                      correlation_length=args.correlation_length)
    elif args.kind == "impulsive":
        mf.apply_coord_impulsive_noise(
            ms, level=args.level, fraction=args.fraction, seed=args.seed, direction=args.direction
        )
    else:
        mf.apply_coord_scan_noise(ms, level=args.level, seed=args.seed)
    save_meshset_current(ms, dst, overwrite=args.overwrite, precision=_precision(args, src))
    if not args.quiet:
        _out(f"wrote {dst} ({args.kind} noise, level {args.level:g})")
    return EXIT_OK


def cmd_batch(args) -> int:
    from .batch import REPORT_NAME, run_batch, write_report

    in_dir, out_dir = Path(args.in_dir), Path(args.out_dir)
    if in_dir.is_file():
        raise UsageError(f"{in_dir} is a file; batch takes a folder (for one file: {PROG} apply {in_dir} OUTPUT)")
    if not in_dir.is_dir():
        raise UsageError(f"input folder not found: {in_dir}")
    if args.jobs < 0:
        raise UsageError("--jobs must be >= 0")
    _refuse_unused(args, ("model", "vertex_update", "fidelity", "specialist"))
    if args.fidelity is not None and not args.fidelity > 0:
        raise UsageError(f"--fidelity must be > 0, got {args.fidelity}")
    params = _filter_params(args)
    from .batch import check_dirs, find_inputs

    check_dirs(in_dir, out_dir, recursive=args.recursive)
    if args.reference_dir and not Path(args.reference_dir).is_dir():
        raise UsageError(f"reference folder not found: {args.reference_dir}")
    report_path = Path(args.report) if args.report else out_dir / REPORT_NAME
    previous, kept = _previous_report(report_path, out_dir / REPORT_NAME, resume=args.resume,
                                      overwrite=args.overwrite)
    client = None
    if args.scheduler:
        from .cluster import ClusterUnavailableError, connect

        try:
            client = connect(args.scheduler)
        except ClusterUnavailableError as exc:
            raise UsageError(str(exc)) from None
    try:
        total = len(find_inputs(in_dir, patterns=args.pattern, recursive=args.recursive))
    except OSError:
        total = None
    # on a cluster the bar starts with the first result, after the workers' check, so that
    # a refusal stays one line
    bar = _progress(total, "meshlab-rnn batch", args) if client is None else None

    def on_result(rec):
        nonlocal bar
        if bar is None and client is not None:
            bar = _progress(total, "meshlab-rnn batch", args)
        if bar is not None:
            bar.update(1)

    import contextlib

    redirect = contextlib.nullcontext()
    if bar is not None or (client is not None and not args.quiet):
        try:
            from tqdm.contrib.logging import logging_redirect_tqdm

            redirect = logging_redirect_tqdm(loggers=[logging.getLogger("meshlab_rnn")])
        except ImportError:  # pragma: no cover
            pass
    try:
        with redirect:
            report = run_batch(
            in_dir,
            out_dir,
            patterns=args.pattern,
            recursive=args.recursive,
            jobs=args.jobs,
            resume=args.resume,
            overwrite=args.overwrite,
            reference_dir=args.reference_dir,
            model=args.model,
            method=args.method,
            vertex_iterations=args.vertex_iterations,
            vertex_update=args.vertex_update,
            fidelity=args.fidelity,
            float64=args.float64,
            filter_params=params,
            weld=args.weld,
            specialist=args.specialist,
            fmt=args.format,
            tasks_per_worker=args.tasks_per_worker,
            callback=on_result,
            client=client,
            previous=previous,
            report_path=report_path,
            )
    finally:
        if bar is not None:
            bar.close()
        if client is not None:
            client.close()
    report_path, report_error = _write_batch_report(report, report_path)
    s = report.summary()
    if not args.quiet:
        line = (f"{s['total']} file(s): {s['ok']} ok, {s['failed']} failed, {s['skipped']} skipped"
                + (f", {s['cancelled']} cancelled" if s["cancelled"] else "")
                + f" in {s['seconds']:.1f} s")
        if "mean_mae" in s:
            line += f"; mean MAE {s['mean_mae']:.3f} deg"
        if s.get("not_converged"):
            line += f"; {s['not_converged']} vertex solve(s) did not converge (see the report)"
        if s.get("fallbacks"):
            smooth = s.get("smooth_fallbacks", 0)
            line += (f"; {s['fallbacks']} vertex solve(s) fell back to the input (see the report)" if not smooth else
                     f"; {s['fallbacks']} vertex solve(s) fell back: {smooth} to the smoothed input, "
                     f"{s['fallbacks'] - smooth} to the input (see the report)")
        _out(line)
        _out(f"report: {report_path}")
        if kept is not None:
            _out(f"previous report kept as {kept}")
    if s["total"] == 0:
        log.warning("no input files matched in %s", in_dir)
    if report.failed:
        first = report.failed[0]
        _err(f"{len(report.failed)} file(s) failed, e.g. {first.input}: {first.error} (details in {report_path})")
    if report_error is not None:
        _err(report_error)
    if report.interrupted:
        return EXIT_INTERRUPTED
    return EXIT_OK if report.ok and report_error is None else EXIT_FAILURE


def _write_batch_report(report, path: Path):
    """Write the batch's report; where that fails (the output disk is full), into the temporary folder.

    Returns
    -------
    (pathlib.Path, str or None)
        Where the report is, and the one-line error when it is not where it was asked for.

    Raises
    ------
    OSError
        If neither place can be written.
    """
    import tempfile

    from .batch import write_report

    try:
        return write_report(report, path), None
    except OSError as exc:
        first = exc
    stamp = time.strftime("%Y%m%dT%H%M%S")
    fallback = Path(tempfile.gettempdir()) / f"{path.stem}.{stamp}-{os.getpid()}{path.suffix}"
    try:
        write_report(report, fallback)
    except OSError as exc:
        raise OSError(f"cannot write the batch report {path} ({first.strerror or first}) nor {fallback} "
                      f"({exc.strerror or exc})") from None
    return fallback, (f"cannot write the batch report {path}: {first.strerror or first}; it is in {fallback} "
                      "(free space, then --resume)")


def _previous_report(path: Path, default: Path, *, resume: bool, overwrite: bool):
    """The earlier report to carry results from (``--resume``), and where an earlier report was kept.

    Without ``--overwrite`` a readable earlier report (at ``path``, else the default one in
    OUT_DIR) is merged into the new one: the results of the files it skips (``--resume``)
    or refuses because their outputs exist (a plain rerun). With ``--resume`` the new
    report then replaces it. Otherwise an existing
    report at ``path`` is copied beside it first, unless ``--overwrite``: nothing the
    user has is replaced without being asked.
    """
    from .batch import keep_previous_report, read_report

    previous, source = None, None
    if not overwrite:  # resume carries skipped files' results; a plain rerun, those of the existing outputs
        for cand in dict.fromkeys((path, default)):
            if cand.is_file():
                try:
                    previous, source = read_report(cand), cand
                    break
                except (OSError, ValueError) as exc:
                    log.warning("cannot read the earlier report %s (%s); its results are not carried over", cand, exc)
    kept = None
    if path.is_file() and not overwrite and not (resume and source == path):
        kept = keep_previous_report(path)
    return previous, kept


def cmd_preview(args) -> int:
    """Render meshes side by side into one PNG (headless): :mod:`._cli_inspect`."""
    from ._cli_inspect import cmd_preview

    return cmd_preview(args)


def cmd_train(args) -> int:
    """``meshlab-rnn train``: :mod:`._cli_model`."""
    from ._cli_model import cmd_train

    return cmd_train(args)


def cmd_evaluate(args) -> int:
    """``meshlab-rnn evaluate``: :mod:`._cli_inspect`."""
    from ._cli_inspect import cmd_evaluate

    return cmd_evaluate(args)


def cmd_info(args) -> int:
    """``meshlab-rnn info``: :mod:`._cli_model`."""
    from ._cli_model import cmd_info

    return cmd_info(args)


def cmd_demo(args) -> int:
    """Denoise a noisy copy of a sample mesh and score it: :mod:`._cli_inspect`."""
    from ._cli_inspect import cmd_demo

    return cmd_demo(args)


# --------------------------------------------------------------------------------------
# Parser
# --------------------------------------------------------------------------------------


def _common(p: argparse.ArgumentParser) -> None:
    g = p.add_mutually_exclusive_group()
    g.add_argument("-q", "--quiet", action="store_true", default=argparse.SUPPRESS,
                   help="only errors; no progress bars")
    g.add_argument("-v", "--verbose", action="count", default=argparse.SUPPRESS,
                   help="more log output (-vv: debug); tracebacks of internal errors")


def _filter_args(p) -> None:
    p.add_argument("--sigma-s", type=float, default=None, metavar="S",
                   help="bnf/gnf: spatial sigma, a multiple of the mean adjacent-centroid distance (default: 1.0)")
    p.add_argument("--sigma-r", type=float, default=None, metavar="R",
                   help="bnf/gnf: range sigma on normal differences (default: 0.35)")
    p.add_argument("--normal-iterations", type=int, default=None, metavar="N",
                   help="bnf/gnf: normal-filter iterations (default: 20)")


def _vertex_update_args(p) -> None:
    from ._choices import SPECIALISTS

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
    ``benchmark`` options are added when those parsers are first used (:class:`_LazyParser`).
    """
    from . import __version__
    from ._choices import DEFAULT_PATTERNS, METHODS

    parser = _Parser(
        prog=PROG,
        description="Learned mesh denoising (cascaded RNN normal regression) for PyMeshLab users.",
        epilog="Exit codes: 0 ok, 1 some files failed or internal error, 2 usage error or bad input, 130 interrupted.",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    _common(parser)
    # _LazyParser: ``train`` and ``benchmark`` add their options on first use (populate=)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_LazyParser)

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
    _common(p)
    p.set_defaults(func=cmd_demo)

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
    _common(p)
    p.set_defaults(func=cmd_apply)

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
    _common(p)
    p.set_defaults(func=cmd_batch)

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
    _common(p)
    p.set_defaults(func=cmd_noise)

    p = sub.add_parser("train", help="train a model on a folder of clean meshes", populate=_train_arguments,
                       description="Train a cascade on clean meshes (noise synthesised, or paired noisy meshes).")
    p.set_defaults(func=cmd_train)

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
    _common(p)
    p.set_defaults(func=cmd_evaluate)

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
    _common(p)
    p.set_defaults(func=cmd_preview)

    p = sub.add_parser("info", help="show a model card", description="Print a model's card "
                       "(format, version, descriptor config, training record, metrics).")
    _model_arg(p)
    p.add_argument("--json", action="store_true", help="machine-readable output")
    _common(p)
    p.set_defaults(func=cmd_info)

    p = sub.add_parser("benchmark", help="run the benchmark (needs the eval extra)", populate=_benchmark_arguments)
    p.set_defaults(func=cmd_benchmark)
    return parser


def _train_arguments(p) -> None:
    """The options of ``train`` (its help reads the trainer's defaults, so it imports the trainer)."""
    p.add_argument("clean_dir", metavar="CLEAN_DIR")
    p.add_argument("-o", "--output", required=True, metavar="MODEL", help="model file to write (.npz)")
    p.add_argument("--noisy-dir", metavar="DIR", help="noisy meshes with the same names as the clean ones")
    trainer = _train_defaults()
    p.add_argument("--levels", type=float, nargs="+", metavar="L",
                   help=f"noise levels, x mean edge length (default: {trainer.get('levels', '?')})")
    p.add_argument("--seeds", type=int, nargs="+", metavar="S",
                   help=f"noise seeds per level (default: {trainer.get('seeds', '?')})")
    p.add_argument("--noise", choices=("gaussian", "mixed", "scan", "correlated"), default="gaussian",
                   help="synthetic noise: along vertex normals (default), mixed with random directions, "
                        "Kinect-like scan noise, or along the normals with a spatial correlation length drawn "
                        "per copy (1-32 mean edges, as real scanners' error)")
    p.add_argument("--procedural", type=int, default=0, metavar="N",
                   help="add N generated CAD-like shapes (default: %(default)s)")
    p.add_argument("--procedural-faces", type=int, default=8000, metavar="M",
                   help="faces per generated shape (default: %(default)s)")
    p.add_argument("--organic", type=int, default=0, metavar="N",
                   help="add N generated organic shapes (default: %(default)s)")
    p.add_argument("--organic-faces", type=int, nargs="+", default=[8000, 30000, 100000], metavar="M",
                   help="face counts of the generated organic shapes, cycled (default: 8000 30000 100000)")
    p.add_argument("--routed", action="store_true",
                   help="train an organic and a CAD specialist and a per-mesh router between them (needs --procedural)")
    p.add_argument("--specialist-param", action="append", default=[], metavar="NAME:KEY=VALUE",
                   help="with --routed: a parameter of one specialist (organic or cad), e.g. organic:active_stages=1")
    p.add_argument("--preset", choices=("default", "paper"), default="default",
                   help="default: the configuration chosen on validation; paper: the paper's own "
                        "(3 stages, 4 clusters, 10 tanh units, Eq 8 squared loss, global coordinates); "
                        "--param overrides either (default: %(default)s)")
    p.add_argument("--exclude", nargs="+", default=(), metavar="STEM",
                   help="leave these meshes (file stems) out (default: none)")
    p.add_argument("--param", action="append", default=[], metavar="KEY=VALUE",
                   help="a CascadeDenoiser parameter, VALUE as JSON (e.g. n_stages=3, loss=\"norm\"); "
                        "repeatable (default: the CascadeDenoiser defaults)")
    p.add_argument("--seed", type=int, default=0, help="random state of the training (default: %(default)s)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing MODEL")
    _common(p)


def _benchmark_arguments(p) -> None:
    """The options and description of ``benchmark`` (imports the benchmark module)."""
    from . import evaluation

    p.description = (_plain_text(evaluation.__doc__ or "") + " Needs the eval extra (matplotlib) for the "
                     "figures: pip install \".[eval]\".")
    evaluation.add_arguments(p)
    _common(p)


def cmd_benchmark(args) -> int:
    """``meshlab-rnn benchmark``: the benchmark's own runner, once its extra is checked."""
    from . import evaluation

    if not getattr(args, "no_images", False):
        _require(("matplotlib",), what="meshlab-rnn benchmark", extra="eval")
    return evaluation.run(args)


def _train_defaults() -> dict:
    """The trainer's own defaults for ``levels`` and ``seeds``, as help text (read, not copied)."""
    import inspect

    try:
        from .training import train_from_folder
    except ImportError:  # pragma: no cover - training needs only numpy to import
        return {}
    sig = inspect.signature(train_from_folder).parameters
    return {k: " ".join(f"{v:g}" if isinstance(v, float) else str(v) for v in sig[k].default)
            for k in ("levels", "seeds") if k in sig}


def _plain_text(doc: str) -> str:
    """A docstring without reStructuredText markup (``x``, :mod:`x`), for --help."""
    import re

    doc = re.sub(r":[a-z]+:`~?([^`]+)`", r"\1", doc)
    return " ".join(doc.replace("``", "").split())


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
            raise UsageError(f"a command is required: {', '.join(_commands(parser))} (see '{PROG} --help')")
        _setup_logging(args)
        return int(args.func(args) or 0)
    except SystemExit as exc:  # --help / --version
        return exc.code if isinstance(exc.code, int) else (0 if exc.code is None else EXIT_USAGE)
    except UsageError as exc:
        _err(exc)
        return EXIT_USAGE
    except KeyboardInterrupt:
        _err("interrupted")
        return EXIT_INTERRUPTED
    except BrokenPipeError:  # e.g. `meshlab-rnn info | head`: stop quietly
        try:
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())
        except (OSError, ValueError):
            pass
        return EXIT_FAILURE
    except (ValueError, OSError) as exc:
        _err(exc)
        if verbose:
            import traceback

            traceback.print_exc()
        return EXIT_USAGE
    except Exception as exc:  # noqa: BLE001 - the CLI edge: one line, never a traceback unless asked
        _err(f"internal error: {type(exc).__name__}: {exc}"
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


def _commands(parser) -> list[str]:
    for a in parser._actions:
        if isinstance(a, argparse._SubParsersAction):
            return list(a.choices)
    return []


if __name__ == "__main__":  # pragma: no cover
    # ``python -m meshlab_rnn.cli``: run the package's own copy of this module, the one that
    # ``_cli_model`` and ``_cli_inspect`` import (its UsageError is the one main() catches)
    from meshlab_rnn.cli import main as _main

    sys.exit(_main())
