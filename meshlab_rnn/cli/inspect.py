"""``meshlab-rnn demo``, ``preview``, ``evaluate`` and ``benchmark``: the commands that show and score results.

The parser (:mod:`.parser`) imports this module only when one of these commands runs or
``benchmark --help`` is asked (:func:`add_arguments`, whose help is the benchmark's docstring).
"""

from __future__ import annotations

import time
from pathlib import Path

from .base import EXIT_OK, UsageError, common_options, input_file, plain_text, print_json, require, write_out


def cmd_demo(args) -> int:
    """Denoise a noisy copy of a sample mesh with a shipped model and score it against the clean one."""
    import tempfile

    from .. import meshset_filters as mf
    from ..io import meshset_from_arrays, save_mesh, save_meshset_current
    from ..metrics import mean_angular_error
    from ..noise import gaussian_noise

    if args.level < 0:
        raise UsageError("--level must be >= 0")
    (V, F), source = _demo_mesh(args.mesh)
    model = mf.resolve_model(args.model)  # a bad model fails before anything is written
    names = ("clean.ply", "noisy.ply", "denoised.ply", "denoised_error.ply")
    if args.out:
        out = Path(args.out)
        if out.exists() and not out.is_dir():
            raise UsageError(f"--out {out} is a file, not a folder")
        taken = [n for n in names if (out / n).exists()]
        if taken:
            raise UsageError(f"{out / taken[0]} exists; the demo never overwrites: pass another --out")
    else:
        out = Path(tempfile.mkdtemp(prefix="meshlab-rnn-demo-"))
    Vn = gaussian_noise(V, F, level=args.level, seed=args.seed)
    t0 = time.perf_counter()
    Vd = model.denoise(Vn, F)
    seconds = time.perf_counter() - t0
    before, after = mean_angular_error(Vn, F, V), mean_angular_error(Vd, F, V)
    paths = [save_mesh(out / names[0], V, F), save_mesh(out / names[1], Vn, F), save_mesh(out / names[2], Vd, F)]
    # The error as face colour (and quality), for MeshLab, on the pictures' scale: inferno over 0..30 deg.
    ms = meshset_from_arrays((V, F), (Vd, F))
    ms.set_current_mesh(1)
    mf.compute_scalar_angular_error_per_face(ms, reference_mesh=0, max_angle=30.0)
    paths.append(save_meshset_current(ms, out / names[3]))
    if not args.quiet:
        write_out(f"demo mesh: {source} ({V.shape[0]:,} vertices, {F.shape[0]:,} faces), Gaussian noise level "
             f"{args.level:g} x mean edge length, seed {args.seed}")
        write_out(f"model: {args.model or 'default'}, denoised in {seconds:.2f} s")
        write_out(f"mean angular error (MAE, deg) against the clean mesh: noisy {before:.2f} -> denoised {after:.2f}")
        write_out(f"wrote {len(paths)} meshes to {out}:")
        for p in paths:
            write_out(f"  {p}")
        write_out("open them in MeshLab (File > Import Mesh, or on the command line):")
        write_out(f"  meshlab {paths[1]} {paths[2]}")
        write_out("  denoised_error.ply: per-face error as colour (Render > Color > Per Face), the benchmark pictures' "
             "scale: dark small, bright yellow >= 30 deg")
    return EXIT_OK


def _demo_mesh(path):
    """The demo's clean mesh ``((V, F), description)``: ``path``, else PyMeshLab's bone.ply, else a generated box."""
    from ..meshset_filters import load_arrays

    if path:
        p = input_file(path)
        return load_arrays(p), str(p)
    try:
        import pymeshlab

        bone = Path(pymeshlab.__file__).parent / "tests" / "sample_meshes" / "bone.ply"
    except ImportError:  # pragma: no cover - pymeshlab is a dependency
        bone = None
    if bone is not None and bone.is_file():
        return load_arrays(bone), f"PyMeshLab's sample {bone.name}"
    from ..synth.primitives import box

    return box((1.0, 0.6, 0.4), target_faces=3000), "a generated box"


def cmd_preview(args) -> int:
    """Render meshes side by side into one PNG (headless)."""
    from ..io import atomic_path
    from ..meshset_filters import load_arrays

    require(("matplotlib",), what="meshlab-rnn preview", extra=None)  # a base dependency
    inputs = [input_file(p) for p in args.inputs]
    ref = input_file(args.reference) if args.reference else None
    out = Path(args.output)
    if out.suffix.lower() != ".png":
        raise UsageError(f"output {out} must be a .png file")
    if out.exists() and not args.overwrite:
        raise UsageError(f"output {out} exists; pass --overwrite to replace it")
    if args.error and ref is None:
        raise UsageError("--error needs --reference CLEAN (the error is measured against it)")
    if args.size < 32:
        raise UsageError(f"--size must be >= 32, got {args.size}")
    from ..preview import preview_image
    from ..render import save_png

    # panels are titled by file name, or by the path as given where two files share a name (in/a.ply, out/a.ply)
    names = [p.name for p in [*inputs, *([ref] if ref is not None else [])]]
    title = {p: (p.name if names.count(p.name) == 1 else str(p)) for p in [*inputs, *([ref] if ref else [])]}
    meshes = [(title[p], *load_arrays(p)) for p in inputs]
    reference = (title[ref], *load_arrays(ref)) if ref is not None else None
    img = preview_image(meshes, reference=reference, error=args.error, zoom=args.zoom, size=args.size,
                        vmax=args.max_angle, view=tuple(args.view) if args.view else None)
    with atomic_path(out) as tmp:
        save_png(tmp, img)
    if not args.quiet:
        write_out(f"wrote {out} ({img.shape[1]} x {img.shape[0]} pixels, {len(meshes) + (ref is not None)} meshes)")
    return EXIT_OK


def cmd_evaluate(args) -> int:
    from ..meshset_filters import load_arrays as load_mesh
    from ..metrics import angular_error_summary, vertex_hausdorff
    from ..surface_distance import surface_distances

    clean, other = input_file(args.clean), input_file(args.other)
    Vc, Fc = load_mesh(clean)
    Vo, Fo = load_mesh(other)
    from ..metrics import shared_faces

    # a quad mesh reads back with other diagonals (PyMeshLab writes each polygon from another
    # vertex): the same polygons over the same vertices are scored on the clean mesh's triangles
    Fs = shared_faces(Fo, Fc, Vc.shape[0]) if Vc.shape == Vo.shape else None
    res: dict = {"clean": str(clean), "other": str(other), "vertices": int(Vo.shape[0]), "faces": int(Fo.shape[0])}
    if not args.no_mae:
        if Fs is None:
            counts = (f"{clean} has {Vc.shape[0]} vertices / {Fc.shape[0]} faces, "
                      f"{other} has {Vo.shape[0]} / {Fo.shape[0]}")
            why = ("the same counts, but its faces join other vertices (not a retriangulation of the same polygons)"
                   if Vc.shape == Vo.shape and Fc.shape == Fo.shape else "")
            raise UsageError(f"MAE needs the same connectivity: {counts}"
                             + (f": {why}" if why else "") + "; pass --no-mae for Hausdorff only")
        e = angular_error_summary(Vo, Fs, Vc, Fs)
        res.update(mae=e["mean"], median_angular_error=e["median"], max_angular_error=e["max"],
                   degenerate_faces=e["degenerate_faces"])
    import numpy as np

    res["diag"] = float(np.linalg.norm(np.ptp(Vc, axis=0)))
    res["vertex_hausdorff"] = vertex_hausdorff(Vo, Vc)
    if args.samples < 1:
        raise UsageError(f"--samples must be >= 1, got {args.samples}")
    if not args.no_surface:
        d = surface_distances(Vo, Fo, Vc, Fc, samples=args.samples)
        res.update(surface_hausdorff=d["max"], surface_mean=d["mean"], surface_rms=d["rms"],
                   surface_hausdorff_pct=d["max_pct"], surface_mean_pct=d["mean_pct"], surface_rms_pct=d["rms_pct"],
                   surface_samples=d["samples"])
    if args.json:
        print_json(res)
        return EXIT_OK
    pct = (lambda v: f"  ({100.0 * v / res['diag']:.4f}% of the diagonal)") if res["diag"] > 0 else (lambda v: "")
    if "mae" in res:
        write_out(f"MAE (deg):             {res['mae']:.4f}"
             + (f" ({res['degenerate_faces']} zero-area reference face(s) left out)" if res["degenerate_faces"] else ""))
    write_out(f"vertex Hausdorff:      {res['vertex_hausdorff']:.6g}{pct(res['vertex_hausdorff'])}")
    if "surface_hausdorff" in res:
        write_out(f"surface distance mean: {res['surface_mean']:.6g}{pct(res['surface_mean'])}")
        write_out(f"surface distance RMS:  {res['surface_rms']:.6g}{pct(res['surface_rms'])}")
        write_out(f"surface Hausdorff:     {res['surface_hausdorff']:.6g}{pct(res['surface_hausdorff'])}"
             f"  (max over {res['surface_samples']:,} surface samples)")
    write_out(f"bbox diagonal:         {res['diag']:.6g}")
    return EXIT_OK


def _benchmark_arguments(p) -> None:
    """The options and description of ``benchmark`` (imports the benchmark module)."""
    from .. import evaluation

    p.description = (plain_text(evaluation.__doc__ or "") + " Needs the eval extra (matplotlib) for the "
                     "figures: pip install \".[eval]\".")
    evaluation.add_arguments(p)
    common_options(p)


def cmd_benchmark(args) -> int:
    """``meshlab-rnn benchmark``: the benchmark's own runner, once its extra is checked."""
    from .. import evaluation

    if not getattr(args, "no_images", False):
        require(("matplotlib",), what="meshlab-rnn benchmark", extra="eval")
    return evaluation.run(args)


def add_arguments(command: str, p) -> None:
    """Add the options of ``command`` (``benchmark``) to its parser ``p``, on the parser's first use (:class:`.base.LazyParser`)."""
    {"benchmark": _benchmark_arguments}[command](p)
