"""``meshlab-rnn train`` and ``meshlab-rnn info``: the model commands, and a model card as text.

The parser (:mod:`.parser`) imports this module only when one of these commands runs or
``train --help`` is asked (:func:`add_arguments`, whose help reads the trainer's defaults).
"""

from __future__ import annotations

import json
import time
from pathlib import Path

from .base import EXIT_OK, PROG, UsageError, common_options, log, print_json, require, write_out


def cmd_train(args) -> int:
    require(("torch",), what="meshlab-rnn train", extra="train")
    try:
        from ..training import train_from_folder
    except ImportError as exc:
        raise UsageError(f"training is not available in this installation ({exc}); install meshlab-rnn[train]")
    clean = Path(args.clean_dir)
    if not clean.is_dir():
        raise UsageError(f"clean folder not found: {clean}")
    if args.noisy_dir and not Path(args.noisy_dir).is_dir():
        raise UsageError(f"noisy folder not found: {args.noisy_dir}")
    out = Path(args.output)
    if out.exists() and not args.overwrite:
        raise UsageError(f"output {out} exists; pass --overwrite to replace it")
    kw = {}
    if args.levels:
        kw["levels"] = tuple(args.levels)
    if args.seeds:
        kw["seeds"] = tuple(args.seeds)
    from ..cascade import PRESETS, CascadeDenoiser

    kw.update(PRESETS[args.preset])
    known = set(CascadeDenoiser().get_params()) - {"random_state"}
    for item in args.param:
        key, sep, value = item.partition("=")
        if not sep or key not in known:
            raise UsageError(f"--param takes KEY=VALUE with KEY one of {', '.join(sorted(known))}; got {item!r}")
        try:
            kw[key] = json.loads(value)
        except json.JSONDecodeError:
            kw[key] = value  # a bare word: a string parameter such as loss=norm
    specialists: dict = {}
    for item in args.specialist_param:
        name, sep, rest = item.partition(":")
        key, sep2, value = rest.partition("=")
        if not (sep and sep2) or name not in ("organic", "cad") or key not in known:
            raise UsageError(f"--specialist-param takes organic:KEY=VALUE or cad:KEY=VALUE; got {item!r}")
        try:
            specialists.setdefault(name, {})[key] = json.loads(value)
        except json.JSONDecodeError:
            specialists.setdefault(name, {})[key] = value
    if specialists and not args.routed:
        raise UsageError("--specialist-param needs --routed")
    t0 = time.perf_counter()
    model = train_from_folder(
        clean,
        out,
        noisy_dir=args.noisy_dir,
        noise=args.noise,
        procedural=args.procedural,
        procedural_faces=args.procedural_faces,
        organic=args.organic,
        organic_faces=tuple(args.organic_faces),
        routed=args.routed,
        router_specialists=specialists,
        exclude=tuple(args.exclude),
        random_state=args.seed,
        progress=not args.quiet,
        command=args.command_line,
        **kw,
    )
    if not args.quiet:
        write_out(f"wrote model {out} ({time.perf_counter() - t0:.1f} s)")
    log.debug("model card: %s", model.model_card() if hasattr(model, "model_card") else None)
    return EXIT_OK


def cmd_info(args) -> int:
    from ..meshset_filters import resolve_model

    model = resolve_model(args.model)
    card = model.model_card()
    names = None
    try:
        from ..models import available_models

        names = list(available_models())
    except ImportError:
        pass
    if args.json:
        print_json(card if names is None else dict(card, available_models=names))
        return EXIT_OK
    for line in _card_lines(args.model or "default", card, sha256=_model_sha256(args.model, names or [])):
        write_out(line)
    if names is not None:
        write_out(f"shipped models: {', '.join(map(str, names)) or '(none)'}; full card: {PROG} info --json")
    return EXIT_OK


def _model_sha256(spec, shipped) -> str | None:
    """SHA-256 of a shipped model's or a model path's file; None when it cannot be read."""
    import hashlib

    try:
        if spec is None or spec in shipped:
            from ..models import model_path

            data = model_path(spec or "default").read_bytes()
        else:
            data = Path(spec).read_bytes()
    except (OSError, ImportError):
        return None
    return hashlib.sha256(data).hexdigest()


def _wrap(label: str, text: str, width: int = 100) -> list[str]:
    import textwrap

    return textwrap.wrap(text, width=width, initial_indent=f"{label}: ", subsequent_indent=" " * 4,
                         break_on_hyphens=False) or [f"{label}:"]


def _card_lines(name: str, card: dict, *, sha256: str | None = None, width: int = 100) -> list[str]:
    """A model card as at most ~40 lines of at most ``width`` columns, for people (``info`` without --json)."""
    info = card.get("training_info") or {}
    kind = "routed format" if "experts" in card else "format"
    lines = [f"model: {name}  ({kind} {card.get('format_version', '?')}, package {card.get('package_version', '?')})"]
    if sha256:
        lines.append(f"sha256: {sha256}")
    if "experts" in card:  # a routed model: the router, then each specialist's cascade
        data = info.get("data") or {}
        if isinstance(data, dict):
            text = (f"{len(data.get('clean_meshes', []))} clean meshes ({', '.join(data.get('clean_meshes', []))}); "
                    f"held out for validation: {', '.join(data.get('held_out_for_validation', []))}; "
                    f"{(data.get('organic_shapes') or {}).get('n', 0)} organic and "
                    f"{(data.get('cad_shapes') or {}).get('n', 0)} CAD procedural shapes")
            lines += _wrap("training data", text, width)
        levels = " ".join(f"{v:g}" for v in info.get("levels", []))
        lines.append(f"specialists' noise: {info.get('noise', '?')}, levels {levels or '?'} (x mean edge length)")
        lines += _gate_lines(card, width)
        r = card.get("router") or {}
        rec = r.get("record") or {}
        role = "; its features feed the gate" if card.get("gate") else ""
        lines += _wrap("router" if not card.get("gate") else "per-mesh router",
                       f"logistic regression on {len(r.get('features', []))} features of the noisy mesh, "
                       f"specialists {', '.join(r.get('classes', []))}; training meshes "
                       f"{', '.join(f'{v} {k}' for k, v in (rec.get('training_meshes') or {}).items()) or '?'}, "
                       f"training accuracy {rec.get('training_accuracy', '?')}{role}", width)
        for ename, ecard in (card.get("experts") or {}).items():
            lines.append(f"--- specialist {ename}")
            lines += _cascade_lines(ecard, width)
        if info.get("wall_seconds"):
            lines.append(f"built: {info.get('built_utc', '?')}, {info.get('wall_seconds', 0):.0f} s wall in all, "
                         f"seed {info.get('seed', '?')}, {' '.join(str(info.get('machine', '')).split())}")
        if info.get("command"):
            lines += _wrap("command", info["command"], width)
        return lines
    data = info.get("data") or []
    meshes = [d for d in data if "mesh" in d]
    extra = [d for d in data if "procedural_shapes" in d]
    if info.get("clean_dir") or meshes:
        text = f"{info.get('clean_dir', '?')}, {len(meshes)} clean meshes"
        if meshes:
            text += f" ({', '.join(d['mesh'] for d in meshes)}; {sum(d.get('faces', 0) for d in meshes):,} faces)"
        for d in extra:
            text += f" + {d['procedural_shapes']} procedural CAD shapes of {d.get('faces_each', '?')} faces"
        lines += _wrap("training data", text, width)
    if info.get("noise") or info.get("levels"):
        levels = " ".join(f"{v:g}" for v in info.get("levels", []))
        seeds = " ".join(str(v) for v in info.get("seeds", []))
        lines.append(f"noise: {info.get('noise', '?')}, levels {levels or '?'} (x mean edge length), seeds {seeds or '?'}")
    lines += _cascade_lines(card, width)
    if info.get("started_utc") or info.get("wall_seconds"):
        lines.append(f"trained: {info.get('started_utc', '?')}, {info.get('wall_seconds', 0):.0f} s wall, "
                     f"seed {info.get('seed', card.get('random_state', '?'))}, {' '.join(str(info.get('machine', '')).split())}")
    if info.get("command"):
        lines += _wrap("command", info["command"], width)
    return lines


def _gate_lines(card: dict, width: int) -> list[str]:
    """The per-face gates of a mixture (the blending gate and the first-stage skip gate), each with its data."""
    lines = []
    for key, label in (("gate", "per-face gate"), ("skip_gate", "skip gate")):
        g = card.get(key)
        if not g:
            continue
        rec = g.get("record") or {}
        shared = key == "gate" and card.get("stages") == "shared"
        what = ("blends the specialists' normals face by face"
                + (" at every stage, from their first stages; the specialists share each stage's descriptor"
                   if shared else "") if key == "gate" else
                f"decides before stage 2 which specialist's later stages run (threshold {g.get('threshold', '?')}, "
                f"halo {g.get('halo', '?')} rings"
                + ("; where it is sure, its 0 or 1 also on faces both ran on" if g.get("sure") == "clip" else "") + ")")
        text = (f"{what}; {g.get('hidden', '?')} hidden units, {g.get('rounds', '?')} rounds, "
                f"{len(g.get('features', []))} features; trained on {rec.get('meshes', '?')} meshes "
                f"({rec.get('held_out', '?')} held out): {rec.get('data') or 'part ' + str(rec.get('part', '?'))}")
        lines += _wrap(label, text, width)
    return lines


def _cascade_lines(card: dict, width: int) -> list[str]:
    """The cascade part of a card: training pairs, configuration, inference settings, one line per stage."""
    rec = card.get("training") or {}
    params = card.get("params") or {}
    lines = []
    if rec.get("n_pairs"):
        lines.append(f"training pairs: {rec['n_pairs']}, {rec.get('n_faces', 0):,} faces, "
                     f"fit {rec.get('fit_seconds', 0):.0f} s")
    stages = card.get("stages") or []
    lines.append(f"cascade: {len(stages)} stages, {card.get('n_features', '?')} features, "
                 f"hidden {params.get('hidden', '?')}, steps {params.get('steps', '?')}, "
                 f"vertex update {params.get('stage_vertex_iterations', '?')} per stage / "
                 + ("solve" if params.get("vertex_update") == "solve"
                    else f"{params.get('final_vertex_iterations', '?')}") + " final")
    by_stage = {s.get("stage"): s for s in rec.get("stages", [])}
    lines.append("stage  kind       clusters  MAE in -> out (deg)  cluster sizes / validation MAE (deg)")
    for i, st in enumerate(stages, start=1):
        r = by_stage.get(i, {})
        mae = (f"{r['input_mae_deg']:6.2f} -> {r['output_mae_deg']:5.2f}"
               if "input_mae_deg" in r and "output_mae_deg" in r else "")
        cl = r.get("clusters") or []
        # a cluster too small for a validation split (under 10 samples) has no validation MAE (None)
        sizes = " ".join(f"{_short(c.get('size'))}/{c['validation_mae_deg']:.1f}" if c.get("validation_mae_deg") is not None
                         else _short(c.get("size")) for c in cl)
        lines.append(f"{i:<6} {st.get('kind', '?'):<10} {st.get('n_clusters', '?'):<9} {mae:<20} {sizes}"[:width])
    light = params.get("light_below")
    lines.append(f"final update: {params.get('vertex_update', 'eq13')}"
                 + (f" (fidelity {params.get('fidelity')})" if params.get("vertex_update") == "solve" else "")
                 + (f"; below {light:g} deg noise estimate: {params.get('light_stages')} stage(s), "
                    f"fidelity {params.get('light_fidelity')}" if light else ""))
    return lines


def _short(n) -> str:
    if not isinstance(n, (int, float)):
        return "?"
    return f"{n / 1e6:.1f}M" if n >= 1e6 else (f"{n / 1e3:.0f}k" if n >= 1e4 else str(int(n)))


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
    common_options(p)


def _train_defaults() -> dict:
    """The trainer's own defaults for ``levels`` and ``seeds``, as help text (read, not copied)."""
    import inspect

    try:
        from ..training import train_from_folder
    except ImportError:  # pragma: no cover - training needs only numpy to import
        return {}
    sig = inspect.signature(train_from_folder).parameters
    return {k: " ".join(f"{v:g}" if isinstance(v, float) else str(v) for v in sig[k].default)
            for k in ("levels", "seeds") if k in sig}


def add_arguments(command: str, p) -> None:
    """Add the options of ``command`` (``train``) to its parser ``p``, on the parser's first use (:class:`.base.LazyParser`)."""
    {"train": _train_arguments}[command](p)
