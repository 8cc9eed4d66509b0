"""``meshlab-rnn apply``, ``noise`` and ``batch``: the commands that write meshes."""

from __future__ import annotations

import logging
import os
import time
from pathlib import Path

from .base import (EXIT_FAILURE, EXIT_INTERRUPTED, EXIT_OK, PROG, UsageError, input_file, load_meshset, log, output_file,
                   progress, write_err, write_out)


def cmd_apply(args) -> int:
    from ..io import save_meshset_current

    src = input_file(args.input)
    dst = output_file(args.output, inputs=(src,), overwrite=args.overwrite)
    if args.vertex_iterations is not None and args.vertex_iterations < 0:
        raise UsageError("--vertex-iterations must be >= 0")
    _refuse_unused(args, ("model", "vertex_update", "fidelity", "specialist"))
    if args.fidelity is not None and not args.fidelity > 0:
        raise UsageError(f"--fidelity must be > 0, got {args.fidelity}")
    params = _filter_params(args)
    t0 = time.perf_counter()
    ms = load_meshset(src)
    from ..seams import check_seams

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
        write_out(f"wrote {dst} ({args.method}{_route_text(res.get('route'))}, {m.vertex_number()} vertices, "
             f"{m.face_number()} faces, max displacement {res['max_displacement']:.4g}, {time.perf_counter() - t0:.2f} s)")
    return EXIT_OK


def _precision(args, src: Path) -> str:
    """PLY output precision: the input's, or float64 with --float64."""
    from ..io import coordinate_precision

    return "float64" if args.float64 else coordinate_precision(src)


def cmd_noise(args) -> int:
    from .. import meshset_filters as mf
    from ..io import save_meshset_current

    src = input_file(args.input)
    dst = output_file(args.output, inputs=(src,), overwrite=args.overwrite)
    if args.level < 0:
        raise UsageError("--level must be >= 0")
    if args.correlation_length and args.kind != "gaussian":
        raise UsageError("--correlation-length is for --kind gaussian")
    ms = load_meshset(src)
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
        write_out(f"wrote {dst} ({args.kind} noise, level {args.level:g})")
    return EXIT_OK


def cmd_batch(args) -> int:
    from ..batch import REPORT_NAME, run_batch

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
    from ..batch import check_dirs, find_inputs

    check_dirs(in_dir, out_dir, recursive=args.recursive)
    if args.reference_dir and not Path(args.reference_dir).is_dir():
        raise UsageError(f"reference folder not found: {args.reference_dir}")
    report_path = Path(args.report) if args.report else out_dir / REPORT_NAME
    previous, kept = _previous_report(report_path, out_dir / REPORT_NAME, resume=args.resume,
                                      overwrite=args.overwrite)
    client = None
    if args.scheduler:
        from ..cluster import ClusterUnavailableError, connect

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
    bar = progress(total, "meshlab-rnn batch", args) if client is None else None

    def on_result(rec):
        nonlocal bar
        if bar is None and client is not None:
            bar = progress(total, "meshlab-rnn batch", args)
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
        write_out(line)
        write_out(f"report: {report_path}")
        if kept is not None:
            write_out(f"previous report kept as {kept}")
    if s["total"] == 0:
        log.warning("no input files matched in %s", in_dir)
    if report.failed:
        first = report.failed[0]
        write_err(f"{len(report.failed)} file(s) failed, e.g. {first.input}: {first.error} (details in {report_path})")
    if report_error is not None:
        write_err(report_error)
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

    from ..batch import write_report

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
    from ..batch import keep_previous_report, read_report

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


def _denoise_ms(ms, method: str, model, vertex_iterations, vertex_update=None, fidelity=None, filter_params=None,
                specialist=None):
    from .. import meshset_filters as mf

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
