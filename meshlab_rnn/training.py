"""Training data and training runs for :class:`~meshlab_rnn.cascade.CascadeDenoiser`.

Training pairs are synthesised from clean meshes: each clean mesh gets noisy
copies at several noise levels and seeds (Gaussian along vertex normals, the
benchmark's noise, by default; or Kinect-like scan noise), optionally joined
by procedural CAD-like shapes with sharp edges (:mod:`meshlab_rnn.synth.shapes`).
Real scans with ground truth come as paired folders of clean and noisy meshes
with the same relative paths.
"""

from __future__ import annotations

import logging
import platform
import sys
import time
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from .validation import MeshValidationError, check_int, check_nonnegative

# io (PyMeshLab) and noise (scipy) are imported where they are used: the CLI reads this
# module's defaults for its --help text, which must stay fast.

__all__ = ["NOISE_KINDS", "MESH_SUFFIXES", "find_meshes", "synthesize_pairs", "paired_folder", "train_from_folder"]

log = logging.getLogger(__name__)

NOISE_KINDS = ("gaussian", "mixed", "scan", "correlated")

#: The range the "correlated" training noise draws its correlation length from (mean edge lengths,
#: log-uniform) and its white share from (uniform): from nearly white to tens of edges, around the
#: real Kinect cone's (about 8-12 edges, docs/sensor.md). Domain randomisation over the sensor: a
#: model fitted to one measured length would be fitted to one scan.
CORRELATION_LENGTHS = (1.0, 32.0)
WHITE_SHARES = (0.0, 0.3)
MESH_SUFFIXES = (".ply", ".obj", ".off", ".stl")


def find_meshes(folder, *, suffixes=MESH_SUFFIXES) -> list[Path]:
    """Mesh files under ``folder`` (recursive), sorted by relative path.

    Raises
    ------
    MeshValidationError
        If ``folder`` is not a directory or holds no mesh.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise MeshValidationError(f"not a folder: {folder}")
    files = sorted(p for p in folder.rglob("*") if p.is_file() and p.suffix.lower() in suffixes)
    if not files:
        raise MeshValidationError(f"no mesh files ({', '.join(suffixes)}) under {folder}")
    return files


def _noisy(V, F, kind: str, level: float, rng: np.random.Generator) -> np.ndarray:
    from .noise import gaussian_noise

    if kind == "gaussian":
        return gaussian_noise(V, F, level=level, seed=rng)
    if kind == "correlated":
        lo, hi = np.log(CORRELATION_LENGTHS[0]), np.log(CORRELATION_LENGTHS[1])
        length = float(np.exp(rng.uniform(lo, hi)))
        return gaussian_noise(V, F, level=level, seed=rng, correlation_length=length,
                              white_share=float(rng.uniform(*WHITE_SHARES)))
    if kind == "mixed":
        # Mostly the benchmark's normal-direction noise, some in random directions.
        direction = "random" if rng.random() < 0.3 else "normal"
        return gaussian_noise(V, F, level=level, direction=direction, seed=rng)
    from .noise import scan_noise

    return scan_noise(V, F, level=level, seed=rng)


def synthesize_pairs(meshes, *, levels=(0.1, 0.2, 0.3, 0.5, 0.7), seeds=(0,), noise: str = "gaussian", random_state=0):
    """Noisy copies of clean meshes.

    Parameters
    ----------
    meshes : iterable of (V, F)
        Clean meshes.
    levels : sequence of float
        Noise levels (multiples of the mean edge length); one copy per level and seed.
    seeds : sequence of int
        Noise seeds; every (mesh, level, seed) gets an independent stream.
    noise : {"gaussian", "mixed", "scan", "correlated"}
        Gaussian along vertex normals; a mix with random directions; scan noise; or
        Gaussian along the normals with a spatial correlation length drawn per copy
        (log-uniform over :data:`CORRELATION_LENGTHS` edges, a white share uniform over
        :data:`WHITE_SHARES`).
    random_state : int
        Base seed combined with ``seeds``.

    Returns
    -------
    list of (V_noisy, V_clean, F)

    Raises
    ------
    MeshValidationError
        On an unknown noise kind or bad levels/seeds.
    """
    if noise not in NOISE_KINDS:
        raise MeshValidationError(f"noise must be one of {NOISE_KINDS}, got {noise!r}")
    levels = [check_nonnegative(l, "levels") for l in levels]
    seeds = [check_int(s, "seeds") for s in seeds]
    if not levels or not seeds:
        raise MeshValidationError("levels and seeds must not be empty")
    pairs = []
    for i, (V, F) in enumerate(meshes):
        for j, level in enumerate(levels):
            for s in seeds:
                rng = np.random.default_rng([int(random_state), i, j, s])
                pairs.append((_noisy(V, F, noise, level, rng), V, F))
    return pairs


def subdivide_small(meshes, *, below: int) -> list:
    """Loop-subdivided copies (PyMeshLab) of the meshes with fewer than ``below`` faces.

    Low-resolution scans carry much detail per triangle; their subdivided
    copies are smooth at the scale of a triangle, like high-resolution scans,
    which teaches the regressors how much to smooth there.

    Parameters
    ----------
    meshes : iterable of (V, F)
    below : int
        Face-count threshold; 0 returns an empty list.

    Returns
    -------
    list of (V, F)
        One subdivided copy (4x the faces) per small mesh.
    """
    import pymeshlab

    from .io import meshset_from_arrays

    out = []
    for V, F in meshes:
        if F.shape[0] >= below:
            continue
        ms = meshset_from_arrays((V, F))
        ms.meshing_surface_subdivision_loop(iterations=1, threshold=pymeshlab.PercentageValue(0))
        m = ms.current_mesh()
        out.append((np.array(m.vertex_matrix(), dtype=np.float64), np.array(m.face_matrix(), dtype=np.int64)))
    return out


def paired_folder(clean_dir, noisy_dir, *, exclude=()) -> list:
    """Pairs from two folders whose meshes share relative paths (stem match, any extension).

    Meshes whose file stem is in ``exclude`` are left out (for validation splits).

    Raises
    ------
    MeshValidationError
        If a folder is missing, nothing pairs up, or a pair's connectivity differs.
    """
    from .io import load_mesh

    clean = {p.relative_to(clean_dir).with_suffix(""): p for p in find_meshes(clean_dir)}
    pairs = []
    exclude = set(exclude)
    for p in find_meshes(noisy_dir):
        if p.stem in exclude:
            continue
        key = p.relative_to(noisy_dir).with_suffix("")
        if key not in clean:
            log.warning("no clean mesh for %s; skipped", p)
            continue
        Vc, Fc = load_mesh(clean[key])
        Vn, Fn = load_mesh(p)
        if Fc.shape != Fn.shape or not np.array_equal(Fc, Fn):
            raise MeshValidationError(f"{p} and {clean[key]} have different connectivity")
        pairs.append((Vn, Vc, Fc))
    if not pairs:
        raise MeshValidationError(f"no mesh in {noisy_dir} has a same-named clean mesh in {clean_dir}")
    return pairs


def train_from_folder(
    clean_dir,
    output_path,
    *,
    noisy_dir=None,
    levels=(0.1, 0.2, 0.3, 0.5, 0.7),
    seeds=(0,),
    noise: str = "gaussian",
    procedural: int = 0,
    procedural_faces: int = 8000,
    organic: int = 0,
    organic_faces=(8000, 30000, 100000),
    routed: bool = False,
    router_specialists: dict | None = None,
    subdivide_below: int = 0,
    exclude=(),
    random_state: int = 0,
    progress: bool = True,
    command: str | None = None,
    **estimator_params,
):
    """Train a cascade on a folder of clean meshes (or clean/noisy pairs) and save it.

    Parameters
    ----------
    clean_dir : path
        Folder of clean meshes (searched recursively).
    output_path : path
        Where the model (``.npz``) is written.
    noisy_dir : path, optional
        Folder of real noisy meshes matching ``clean_dir`` by relative path;
        when given, no noise is synthesised for those meshes.
    levels, seeds, noise
        Synthetic noise (see :func:`synthesize_pairs`).
    procedural : int
        Number of procedural CAD-like shapes to add (needs ``manifold3d``).
    procedural_faces : int
        Approximate face count of each procedural shape.
    organic : int
        Number of procedural organic shapes to add (:func:`meshlab_rnn.synth.shapes.organic_shapes`).
    organic_faces : int or sequence of int
        Face counts of the organic shapes (cycled).
    routed : bool
        Train two specialists and a router instead of one cascade
        (:class:`~meshlab_rnn.routing.RoutedDenoiser`): ``organic`` on the
        clean meshes and the organic shapes, ``cad`` on the clean meshes and
        the CAD shapes; a clean mesh that is CAD-like by its geometry
        (:func:`~meshlab_rnn.routing.geometric_label`) trains only the CAD
        specialist, and the router learns each pair's geometric label.
    router_specialists : dict, optional
        Per-specialist CascadeDenoiser parameters that override
        ``estimator_params``, as ``{"organic": {...}, "cad": {...}}``.
    subdivide_below : int
        Also train on a Loop-subdivided copy of every clean mesh with fewer
        faces than this (see :func:`subdivide_small`); 0 disables it.
    exclude : sequence of str
        File stems to leave out (for validation splits).
    random_state : int
        Seed of everything: noise, shapes, clustering and training.
    progress : bool
        tqdm progress bars on stderr.
    command : str, optional
        The command line to record in the model card (default ``sys.argv``).
    **estimator_params
        Passed to :class:`~meshlab_rnn.cascade.CascadeDenoiser`.

    Returns
    -------
    CascadeDenoiser or RoutedDenoiser
        The fitted model (also written to ``output_path``).

    Raises
    ------
    MeshValidationError
        On bad folders or parameters.
    MeshIOError
        If a mesh cannot be read.
    """
    from .cascade import CascadeDenoiser

    t0 = time.perf_counter()
    started = datetime.now(timezone.utc)
    procedural = check_int(procedural, "procedural")
    pairs, data = _folder_pairs(clean_dir, noisy_dir, exclude=exclude, levels=levels, seeds=seeds, noise=noise,
                                subdivide_below=subdivide_below, random_state=random_state)
    cad_pairs, organic_pairs = _shape_pairs(data, procedural=procedural, procedural_faces=procedural_faces,
                                            organic=organic, organic_faces=organic_faces, levels=levels, seeds=seeds,
                                            noise=noise, random_state=random_state)
    if routed:
        model = _fit_routed(pairs, organic_pairs, cad_pairs, router_specialists=router_specialists,
                            random_state=random_state, progress=progress, estimator_params=estimator_params)
        pairs = pairs + organic_pairs + cad_pairs
    else:
        pairs = pairs + organic_pairs + cad_pairs
        log.info("training on %d pairs", len(pairs))
        model = CascadeDenoiser(random_state=random_state, **estimator_params)
        model.fit(pairs, progress=progress)
    model.training_info_ = {
        "command": command if command is not None else " ".join(sys.argv),
        "seed": random_state,
        "clean_dir": str(clean_dir),
        "noise": noise if noisy_dir is None else "paired",
        "levels": list(levels),
        "seeds": list(seeds),
        "data": data,
        "n_pairs": len(pairs),
        "started_utc": started.isoformat(timespec="seconds"),
        "wall_seconds": round(time.perf_counter() - t0, 1),
        "machine": f"{platform.machine()} {platform.processor() or ''} python {platform.python_version()}".strip(),
    }
    model.save(output_path)
    return model


def _folder_pairs(clean_dir, noisy_dir, *, exclude, levels, seeds, noise, subdivide_below, random_state):
    """The training pairs of the folder: paired with ``noisy_dir``, else synthesised (and subdivided copies).

    Returns
    -------
    pairs : list of (V_noisy, V_clean, F)
    data : list of dict
        The model card's record of where the pairs came from (one entry per mesh, or the paired folder).
    """
    from .io import load_mesh

    files = [p for p in find_meshes(clean_dir) if p.stem not in set(exclude)]
    data = []
    if noisy_dir is not None:
        pairs = paired_folder(clean_dir, noisy_dir, exclude=exclude)
        data = [{"source": str(noisy_dir), "kind": "paired", "pairs": len(pairs)}]
    else:
        meshes = []
        for p in files:
            V, F = load_mesh(p)
            meshes.append((V, F))
            data.append({"mesh": p.stem, "faces": int(F.shape[0])})
        extra = subdivide_small(meshes, below=check_int(subdivide_below, "subdivide_below"))
        if extra:
            data.append({"subdivided_copies": len(extra), "below_faces": subdivide_below})
        pairs = synthesize_pairs(meshes + extra, levels=levels, seeds=seeds, noise=noise, random_state=random_state)
    return pairs, data


def _shape_pairs(data: list, *, procedural: int, procedural_faces, organic, organic_faces, levels, seeds, noise,
                 random_state: int) -> tuple[list, list]:
    """The pairs of the procedural CAD and organic shapes, ``(cad_pairs, organic_pairs)``; ``data`` records them."""
    cad_pairs, organic_pairs = [], []
    if procedural:
        from .synth.shapes import cad_shapes

        shapes = cad_shapes(procedural, seed=random_state, target_faces=procedural_faces)
        cad_pairs = synthesize_pairs(shapes, levels=levels, seeds=seeds, noise=noise, random_state=random_state + 1)
        data.append({"procedural_shapes": procedural, "faces_each": procedural_faces, "seed": random_state})
    organic = check_int(organic, "organic")
    if organic:
        from .synth.shapes import organic_shapes

        faces = [organic_faces] if np.isscalar(organic_faces) else list(organic_faces)
        shapes = organic_shapes(organic, seed=random_state + 500, target_faces=faces)
        organic_pairs = synthesize_pairs(shapes, levels=levels, seeds=seeds, noise=noise, random_state=random_state + 2)
        data.append({"organic_shapes": organic, "faces": faces, "seed": random_state + 500})
    return cad_pairs, organic_pairs


def _fit_routed(pairs: list, organic_pairs: list, cad_pairs: list, *, router_specialists, random_state: int,
                progress: bool, estimator_params: dict):
    """Two specialists and a router (:class:`~meshlab_rnn.routing.RoutedDenoiser`), fitted as :func:`train_from_folder` says.

    Raises
    ------
    MeshValidationError
        Without CAD shape pairs.
    """
    from .cascade import CascadeDenoiser
    from .routing import RoutedDenoiser, fit_router

    if not cad_pairs:
        raise MeshValidationError("routed training needs procedural CAD shapes (procedural > 0)")
    from .routing import geometric_label

    overrides = router_specialists or {}
    # a training mesh is CAD-like or organic by its geometry, not by where it comes from
    labels = [geometric_label(Vc, F) for _, Vc, F in pairs]
    sets = {"organic": [p for p, lab in zip(pairs, labels) if lab == "organic"] + organic_pairs, "cad": pairs + cad_pairs}
    experts = {}
    for name, subset in sets.items():
        log.info("training the %s specialist on %d pairs", name, len(subset))
        params = {**estimator_params, **overrides.get(name, {})}
        experts[name] = CascadeDenoiser(random_state=random_state, **params).fit(subset, progress=progress)
    # real meshes by their geometry; generated shapes by their kind (a CAD part by construction)
    labelled = ([(p, lab) for p, lab in zip(pairs, labels)] + [(p, "organic") for p in organic_pairs]
                + [(p, "cad") for p in cad_pairs])
    router, record = fit_router(labelled)
    model = RoutedDenoiser(experts=experts, router=router)
    model.router_record_ = record
    return model
