"""The validation splits, in one module: what the specialists, the router and the gate train on, and what validates them.

Moved unchanged from ``benchmarks/validate_routed.py`` (split v2: the specialists' and the
router's training part, :func:`training_part`, and v2's validation part, :func:`all_val`) and
``benchmarks/validate_v3.py`` (split v3: the gate's training part and the validation table,
:func:`v3_cases`), which import them from here. Every object is a training mesh (by file stem,
under :data:`DATA`) or a procedural one (by generator and seed); none is a benchmark mesh or object.

The three parts are disjoint by object with one known, named exception
(``tests/test_splits.py``): the training meshes :data:`GATE_SCAN_OBJECTS` (cow, spot, twelve)
train the specialists with Gaussian noise and are in the gate's training part (Gaussian noise and
virtual scans); they are only kept out of the specialists' virtual scans. Since issue 25 (review
item 7) the gate's fit leaves their cases out (:func:`gate_case_objects`,
:func:`gate_training_objects_excluded`; the cached part is unchanged); the gate of the shipped
default up to model 0ee50c117344 was fitted on them.

Issue 23 adds the real Kinect cone's fixed regions (:func:`cone_regions`), spatially correlated
noise and calibrated virtual scans to the specialists' training part (:func:`training_part`), and
validation v4 (:func:`v3_cases` with ``"val4"``; the gate's ``"train4"``): v3 and three groups of
real depth-camera error, on objects none of the models trains on.
"""

from __future__ import annotations

from pathlib import Path

import logging

import numpy as np

logger = logging.getLogger(__name__)

#: The clean training meshes: the checkout's ``../shared/data/train``.
DATA = Path(__file__).resolve().parents[3] / "shared" / "data" / "train"
#: The real scans with ground truth: ``../shared/data/scans`` (issue 23).
SCANS = DATA.parent / "scans"
VAL_OBJECTS = ("homer", "cheburashka", "angel", "rabbit")
LEVELS = (0.1, 0.2, 0.3, 0.5, 0.7)
ORG_LEVELS = (0.1, 0.2, 0.3)
CAD_LEVELS = (0.1, 0.3, 0.6)


def real_split():
    from ..io import load_mesh

    tr, va = [], []
    for p in sorted(DATA.glob("*.ply")):
        V, F = load_mesh(p)
        (va if p.stem in VAL_OBJECTS else tr).append((p.stem, V, F))
    return tr, va


def cad_split(n_train=24, n_val=6, faces=6000):
    from .shapes import cad_shapes

    cad = cad_shapes(n_train + n_val, seed=1234, target_faces=faces)
    return cad[:n_train], cad[n_train:]


def organic_train(n=12):
    from .shapes import organic_shapes

    return organic_shapes(n, seed=500, target_faces=[8000, 20000, 50000]) if n else []


def organic_val(n=4):
    from .shapes import organic_shapes

    return organic_shapes(n, seed=900, target_faces=[20000, 60000]) if n else []


#: Validation levels of scan noise (the scan model trains on 0.2-1.0), both groups.
SCAN_LEVELS = (0.2, 0.4, 0.6)


def val_pairs(va_real, va_cad, va_org=(), *, noise="gaussian"):
    """Validation pairs ``((V_noisy, V_clean, F), "group:name@level")``."""
    from ..training import synthesize_pairs

    org_levels, cad_levels = (ORG_LEVELS, CAD_LEVELS) if noise == "gaussian" else (SCAN_LEVELS, SCAN_LEVELS)
    kw = dict(seeds=(99,), noise=noise)
    out = []
    for name, V, F in va_real:
        for lv in org_levels:
            out.append((synthesize_pairs([(V, F)], levels=(lv,), random_state=11, **kw)[0], f"org:{name}@{lv}"))
    for i, (V, F) in enumerate(va_org):
        for lv in org_levels:
            out.append((synthesize_pairs([(V, F)], levels=(lv,), random_state=13, **kw)[0], f"org:proc{i}@{lv}"))
    for i, (V, F) in enumerate(va_cad):
        for lv in cad_levels:
            out.append((synthesize_pairs([(V, F)], levels=(lv,), random_state=11, **kw)[0], f"cad:cad{i}@{lv}"))
    return out


def all_val(noise="gaussian"):
    _, va = real_split()
    _, vc = cad_split()
    return val_pairs(va, vc, organic_val(), noise=noise)


#: Training meshes kept out of the specialists' virtual scans: their scans train the gate
#: (benchmarks/validate_v3.py), which must see the specialists on meshes they were not fitted to.
GATE_SCAN_OBJECTS = ("cow", "spot", "twelve")


def mechanical_train(n=16, *, report: dict | None = None):
    """Mechanical parts from the CAD kernel for the CAD specialist (seed 1000; validation uses 2024).

    ``report`` (optional dict) is filled as :func:`meshlab_rnn.synth.cad_parts.mechanical_parts` fills it:
    what the kernel refused, and its versions.
    """
    from .cad_parts import mechanical_parts

    return mechanical_parts(n, seed=1000, target_faces=[3000, 6000, 12000], report=report) if n else []


def scan_train(kind, *, levels=(0.2, 0.4), mechanical=16, sensor=None, report: dict | None = None):
    """Virtual depth scans for a specialist: of organic training meshes and shapes, or of CAD shapes and parts.

    v3's sensor at ``levels``; ``sensor="kinect"`` adds as many scans through sensors drawn around
    the one calibrated on the real cone (:func:`meshlab_rnn.synth.depth_scan.random_sensor`, one per scan,
    seed 33/34) at levels about the cone's (``KINECT_LEVEL`` 0.79): 0.5 and 0.9.

    ``report`` (optional dict) is filled with what was left out: ``scans`` (the report of
    :func:`meshlab_rnn.synth.depth_scan.virtual_scans`), ``sensor_dropped`` (calibrated-sensor
    scans left out after 8 viewpoints each), ``objects`` and, for CAD, ``mechanical`` (the
    kernel's report of the parts scanned).
    """
    from .depth_scan import random_sensor, virtual_scan, virtual_scans
    from ..routing import geometric_label
    from ..validation import MeshValidationError

    if kind == "organic":
        tr, _ = real_split()
        objs = [(V, F) for n, V, F in tr if n not in GATE_SCAN_OBJECTS and geometric_label(V, F) == "organic"]
        objs += organic_train()[:4]
    else:
        parts_report: dict = {}
        objs = cad_split()[0][:8] + mechanical_train(mechanical, report=parts_report)[:8]
    scans_report: dict = {}
    out = virtual_scans(objs, levels=levels, seed=31 if kind == "organic" else 32, target_faces=10000,
                        report=scans_report)
    if report is not None:
        report.update(objects=len(objs), scans=scans_report, sensor_dropped=0)
        if kind != "organic":
            report["mechanical"] = parts_report
    if sensor is None:
        return out
    dropped = 0
    rng = np.random.default_rng(33 if kind == "organic" else 34)
    for V, F in objs:
        for lv in (0.5, 0.9):
            for _ in range(8):  # viewpoints: one that sees too little of the object is drawn again
                params = random_sensor(rng)
                try:
                    out.append(virtual_scan(V, F, seed=int(rng.integers(2**31)), level=lv, target_faces=10000, **params))
                    break
                except MeshValidationError:
                    continue
            else:
                dropped += 1
    if dropped:
        logger.warning("scan_train(%s): %d scans dropped after 8 viewpoints each", kind, dropped)
    if report is not None:
        report["sensor_dropped"] = dropped
    return out


def training_part(groups, *, levels, noise="gaussian", organic_shapes=12, mechanical=0, scans=False,
                  correlated_levels=(), cone=False, sensor=None, report: dict | None = None) -> dict:
    """Noisy/clean pairs of the training part: ``{"real": ..., "cad": ..., "organic": ...}`` for ``groups``.

    ``real`` (the training meshes) is always there; each group has its own noise seed. With
    ``mechanical`` the CAD group also gets that many kernel-made parts; with ``scans`` each group
    also gets virtual depth scans of its kind of object (``"scan_cad"``, ``"scan_organic"``). With
    ``correlated_levels`` every group's meshes also get copies with spatially correlated noise at
    those levels (``"corr_real"``, ``"corr_cad"``, ``"corr_organic"``; issue 23), each copy with its
    own correlation length; ``sensor="kinect"`` makes the scans through randomised calibrated sensors
    (:func:`scan_train`); with ``cone`` the CAD group gets the specialists' region of the real
    Kinect cone (``"cone"``, ``cone_region``).

    ``report`` (optional dict) is filled with what the generators left out, so that a model's
    training record can say so: ``mechanical`` (the CAD kernel's refusals and versions),
    ``scan_cad`` and ``scan_organic`` (:func:`scan_train`'s reports), and ``versions`` (the CAD
    kernel's, :func:`meshlab_rnn.synth.cad_parts.kernel_versions`, when it was used).
    """
    from ..training import synthesize_pairs

    report = {} if report is None else report

    kw = dict(levels=tuple(levels), seeds=(0,), noise=noise)
    ckw = dict(levels=tuple(correlated_levels), seeds=(0,), noise="correlated")
    tr, _ = real_split()
    out = {"real": synthesize_pairs([(V, F) for _, V, F in tr], random_state=7, **kw)}
    if correlated_levels:
        out["corr_real"] = synthesize_pairs([(V, F) for _, V, F in tr], random_state=17, **ckw)
    if "cad" in groups:
        report["mechanical"] = {}
        shapes, parts = cad_split()[0], (mechanical_train(mechanical, report=report["mechanical"]) if mechanical else [])
        out["cad"] = synthesize_pairs(shapes, random_state=8, **kw)
        if parts:
            out["cad"] += synthesize_pairs(parts, random_state=10, **kw)
        if correlated_levels:
            out["corr_cad"] = synthesize_pairs(shapes + parts, random_state=18, **ckw)
        if scans:
            out["scan_cad"] = scan_train("cad", mechanical=mechanical or 16, sensor=sensor,
                                         report=report.setdefault("scan_cad", {}))
        if cone:
            out["cone"] = [cone_region("specialists")]
    if "organic" in groups:
        org = organic_train(organic_shapes) if organic_shapes else []
        out["organic"] = synthesize_pairs(org, random_state=9, **kw) if org else []
        if correlated_levels and org:
            out["corr_organic"] = synthesize_pairs(org, random_state=19, **ckw)
        if scans:
            out["scan_organic"] = scan_train("organic", sensor=sensor, report=report.setdefault("scan_organic", {}))
    versions = report.get("mechanical", {}).get("versions") or report.get("scan_cad", {}).get("mechanical", {}).get("versions")
    if versions:
        report["versions"] = versions
    return out


#: The keys of :func:`training_part` whose pairs are of one kind by construction.
ORGANIC_KEYS = ("organic", "scan_organic", "corr_organic")
CAD_KEYS = ("cad", "scan_cad", "corr_cad", "cone")


# Validation v4 (issue 23): v3's six groups and three of real depth-camera error. ``real``: the
# held-out region of the real Kinect cone (:func:`cone_regions`); ``calibrated``: virtual scans
# through the sensor calibrated on the cone's training region (``depth_scan.KINECT``) of objects not
# trained on; ``correlated``: CAD, organic and mixed objects not trained on, Gaussian noise along the
# normals at RMS 0.4 mean edges with correlation lengths of 0, 2, 4, 8 and 16 edges.
#: The correlation lengths (mean edges) of v4's ``correlated`` validation cases.
CORRELATED_LENGTHS = (0.0, 2.0, 4.0, 8.0, 16.0)


# The real Kinect cone (``../shared/data/scans/cone_kinect``, issue 23). One rule splits it, used by
# the specialists, the gate and validation alike: on the clean mesh, the faces whose centroid x is at
# or above the 70th percentile of the centroids' x are the validation region; those below the 60th
# percentile the training region; the band between is a gap, since the sensor's error is correlated
# over several edges (docs/sensor.md). The training region is cut once more at its median centroid y:
# the lower half trains the specialists, the upper half the gate, so that the gate sees the
# specialists on real scan data they were not fitted to.


def submesh(Vn, Vc, F, keep):
    """The faces ``keep`` (bool, shape (m,)) of a noisy/clean pair, unused vertices dropped: ``(Vn, Vc, F)``."""
    from ..geometry import face_subset

    Fk, used = face_subset(np.asarray(F, dtype=np.int64), np.asarray(keep, bool))
    return Vn[used], Vc[used], Fk


def cone_regions(Vn, Vc, F) -> dict:
    """``{"val", "train", "specialists", "gate"}``: each ``(V_noisy, V_clean, F)`` of the rule above."""
    c = Vc[F].mean(axis=1)
    x = c[:, 0]
    lo, hi = np.percentile(x, [60, 70])
    train = x < lo
    y_mid = np.median(c[train, 1])
    return {"val": submesh(Vn, Vc, F, x >= hi), "train": submesh(Vn, Vc, F, train),
            "specialists": submesh(Vn, Vc, F, train & (c[:, 1] < y_mid)),
            "gate": submesh(Vn, Vc, F, train & (c[:, 1] >= y_mid))}


def cone_region(region: str):
    """One region of ``cone_kinect`` (see :func:`cone_regions`): ``(V_noisy, V_clean, F)``.

    Raises
    ------
    FileNotFoundError
        Without ``../shared/data/scans/cone_kinect``.
    """
    from ..io import load_mesh

    folder = SCANS / "cone_kinect"
    if not folder.is_dir():
        raise FileNotFoundError(f"no real scan at {folder}")
    Vc, F = load_mesh(folder / "clean.ply")
    Vn, Fn = load_mesh(folder / "noisy.ply")
    if not np.array_equal(F, Fn):
        raise ValueError("cone_kinect: clean and noisy connectivity differ")
    return cone_regions(Vn, Vc, F)[region]


# split v3: the gate's training part ("train") and the validation table ("val", "val+K"), benchmarks/validate_v3.py


def _gauss(V, F, level, seed):
    from ..noise import gaussian_noise

    return gaussian_noise(V, F, level=level, seed=np.random.default_rng(seed))


def _seeder(part: str, k: int):
    """The noise seeds of ``part``'s cases: ``seed(legacy, group, i, j, as_int=False)``.

    The base parts (``k == 0``: train, val, train4, val4) keep the seeds they were recorded and the
    shipped gate was fitted with (``legacy``; distinct across those parts, ``tests/test_splits.py``).
    The K-th other set of noise seeds (``val+K``, ``val4+K``) draws from :func:`case_seed` over
    ``(part, group, i, j)``: the old ``legacy + 7000 K`` arithmetic gave ``val+1``'s ``lowpoly:s0@0.3``
    the seed of ``train``'s ``scan:0@0.2`` (issue 31 item 9). ``as_int``: a 31-bit int for
    :func:`~meshlab_rnn.synth.depth_scan.virtual_scan`, which takes ints.
    """
    def seed(legacy, group, i, j, *, as_int=False):
        if k == 0:
            return legacy
        ss = case_seed(part, group, i, j)
        return int(ss.generate_state(1, dtype=np.uint32)[0] >> 1) if as_int else ss

    return seed


#: The objects :func:`v3_cases` made last, by part ("train" or "val"): :func:`_v4_cases` takes the
#: same objects instead of building them again, since a kernel-made part can come out otherwise (or
#: not at all) when it is built again later in the same process (OpenCascade keeps state).
_OBJECTS: dict = {}


def v3_cases(part: str):
    """Yield ``(name, thunk)``; the thunk makes ``(V_noisy, V_clean, F)``.

    ``part`` is ``"train"``, ``"val"``, or ``"val+K"``: the validation meshes with the K-th other
    set of noise seeds (for the seed spread of a decision); ``"train4"`` and ``"val4"`` (``"val4+K"``)
    are v4's: v3's part and the cases of :func:`_v4_cases`; ``"pyramid"`` is issue 23's square-pyramid
    check (:func:`_pyramid_case`), never a group; ``"users"`` is issue 25's low-poly set (:func:`users_cases`).
    """
    if part == "pyramid":
        yield "check:pyramid", _pyramid_case
        return
    if part == "users":
        yield from users_cases()
        return
    if part == "kernel":
        yield from kernel_cases()
        return
    if part.startswith("lowpoly2"):
        yield from lowpoly2_cases(part)
        return
    if part.startswith(("train4", "val4")):
        base = part.replace("4", "", 1)
        yield from v3_cases(base)
        yield from _v4_cases(base)
        return
    whole = part
    part, _, k = part.partition("+")
    seed = _seeder(whole, int(k or 0))
    from . import cad_parts as cp
    from . import shapes as sh
    from .depth_scan import virtual_scan

    def gauss_cases(group, objs, levels, base):
        for i, (V, F) in enumerate(objs):
            for j, lv in enumerate(levels):
                yield f"{group}:{i}@{lv}", (lambda V=V, F=F, lv=lv, s=seed([base, i, j], group, i, j): (_gauss(V, F, lv, s), V, F))

    def scan_cases(objs, levels, base, faces, group="scan"):
        for i, (V, F) in enumerate(objs):
            for j, lv in enumerate(levels):
                s = seed(base * 1000 + 10 * i + j, group, i, j, as_int=True)
                yield f"scan:{i}@{lv}", (lambda V=V, F=F, lv=lv, s=s: _scan(virtual_scan, V, F, s, lv, faces))

    if part == "val":
        tr, va = real_split()
        real = {n: (V, F) for n, V, F in va}
        poly = cad_split()[1]
        curved = cp.mechanical_parts(8, seed=2024, target_faces=[5000, 9000])
        organic = [real[n] for n in VAL_OBJECTS] + organic_val()
        _OBJECTS[part] = {"real": real, "poly": poly, "curved": curved, "organic": organic}
        yield from gauss_cases("poly", poly, (0.1, 0.3, 0.6), 11)
        yield from gauss_cases("curved", curved, (0.1, 0.3), 12)
        yield from gauss_cases("organic", organic, (0.1, 0.2, 0.3), 13)
        yield from scan_cases([real["homer"], real["cheburashka"], curved[0], curved[3], organic[4], organic[5], poly[0], poly[2]],
                              (0.2, 0.4), 14, 10000)
        _OBJECTS[part]["mixed"] = mixed = cp.mixed_objects(6, seed=2025, target_faces=[6000, 12000])
        yield from gauss_cases("mixed", mixed, (0.1, 0.3), 15)
        low = (sh.cad_shapes(3, seed=77, target_faces=1500) + cp.mechanical_parts(3, seed=78, target_faces=[2000, 4000], triangulations=("cad",))
               + sh.organic_shapes(3, seed=79, target_faces=[1500, 3000]))
        yield from gauss_cases("lowpoly", low, (0.2,), 16)
        for name, th in scan_cases([curved[1], organic[6]], (0.3,), 17, 2500, group="lowpoly:s"):
            yield "lowpoly:s" + name[5:], th
    else:
        tr, _ = real_split()
        real = {n: (V, F) for n, V, F in tr}
        poly = sh.cad_shapes(8, seed=4321, target_faces=6000)
        curved = cp.mechanical_parts(16, seed=100, target_faces=[3000, 6000, 12000])
        organic = sh.organic_shapes(6, seed=600, target_faces=[8000, 20000]) + [real["cow"], real["spot"]]
        _OBJECTS[part] = {"real": real, "poly": poly, "curved": curved, "organic": organic}
        yield from gauss_cases("poly", poly, (0.1, 0.3, 0.5), 21)
        yield from gauss_cases("curved", curved, (0.1, 0.2, 0.4), 22)
        yield from gauss_cases("organic", organic, (0.1, 0.2, 0.3), 23)
        yield from scan_cases([real["cow"], real["spot"], real["twelve"], curved[0], curved[2], curved[5], organic[0], organic[1], poly[1], poly[4]],
                              (0.2, 0.4), 24, 10000)
        _OBJECTS[part]["mixed"] = mixed = cp.mixed_objects(6, seed=300, target_faces=[6000, 12000])
        yield from gauss_cases("mixed", mixed, (0.1, 0.3), 25)
        low = (sh.cad_shapes(3, seed=301, target_faces=1500) + cp.mechanical_parts(4, seed=302, target_faces=[1500, 3000])
               + sh.organic_shapes(3, seed=303, target_faces=[1500, 3000]))
        yield from gauss_cases("lowpoly", low, (0.1, 0.3), 26)


def _corr(V, F, level, length, seed):
    from ..noise import gaussian_noise

    return gaussian_noise(V, F, level=level, seed=np.random.default_rng(seed), correlation_length=length)


#: Seed bases of v4's calibrated and correlated cases: of the validation part, and of the gate's
#: training part (whose correlated draws :func:`_gate_correlation` makes, for the cases and for
#: :func:`gate_case_objects`'s names alike).
_V4_VAL_SEED0 = 40
_V4_GATE_SEED0 = 50


def _gate_correlation(i: int, j: int) -> tuple[float, float]:
    """``(length, level)`` of the gate's ``j``-th correlated case of object ``i`` (``j`` = 0: white noise).

    The length is log-uniform over the training range (:data:`meshlab_rnn.training.CORRELATION_LENGTHS`),
    the level uniform over 0.2-0.8, both drawn from the seed ``[_V4_GATE_SEED0 + 1, i, j]``.
    """
    from ..training import CORRELATION_LENGTHS

    rng = np.random.default_rng([_V4_GATE_SEED0 + 1, i, j])
    L = 0.0 if j == 0 else float(np.exp(rng.uniform(*np.log(CORRELATION_LENGTHS))))
    lv = float(rng.uniform(0.2, 0.8))
    return L, lv


def _v4_cases(part: str):
    """v4's cases of ``part`` (``"train"``, ``"val"`` or ``"val+K"``): ``(name, thunk)`` as :func:`_cases`.

    Validation objects are v3's held-out ones; the gate's training part takes its objects from v3's
    training part, its real scan from the cone's gate region, and draws the correlation length per
    mesh (log-uniform over the training range) instead of the fixed grid.
    """
    whole = part
    part, _, k = part.partition("+")
    seed = _seeder(whole, int(k or 0))
    from .depth_scan import KINECT, virtual_scan

    val = part == "val"
    yield "real:cone", (lambda: cone_region("val" if val else "gate"))
    objs = _OBJECTS.get(part) or _objects_again(part)
    real, poly, curved, organic, mixed = (objs[k] for k in ("real", "poly", "curved", "organic", "mixed"))
    if val:
        scan_objs = [real["homer"], real["cheburashka"], curved[0], curved[3], organic[4], organic[5], poly[0], poly[2]]
        corr_objs = [poly[1], poly[3], poly[5], curved[2], curved[5], organic[0], organic[2], organic[6], mixed[1], mixed[4]]
        seed0 = _V4_VAL_SEED0
    else:
        organic = organic[:6]  # the procedural ones (v3's list ends with cow and spot)
        scan_objs = [real["cow"], real["spot"], curved[1], curved[4], organic[2], organic[3], poly[0], poly[5]]
        corr_objs = [poly[2], poly[3], poly[6], curved[3], curved[6], curved[8], organic[4], organic[5], real["spot"],
                     mixed[0], mixed[2], mixed[5]]
        seed0 = _V4_GATE_SEED0
    for i, (V, F) in enumerate(scan_objs):
        for j, lv in enumerate((0.6, 1.0)):
            s = seed(seed0 * 1000 + 10 * i + j, "calibrated", i, j, as_int=True)
            yield f"calibrated:{i}@{lv}", (lambda V=V, F=F, lv=lv, s=s: virtual_scan(V, F, seed=s, level=lv, target_faces=10000, **KINECT))
    for i, (V, F) in enumerate(corr_objs):
        if val:
            for j, L in enumerate(CORRELATED_LENGTHS):
                yield f"correlated:{i}@L{L:g}", (lambda V=V, F=F, L=L, s=seed([seed0 + 1, i, j], "correlated", i, j): (_corr(V, F, 0.4, L, s), V, F))
        else:
            for j in range(3):
                L, lv = _gate_correlation(i, j)
                yield f"correlated:{i}@L{L:.1f}", (lambda V=V, F=F, L=L, lv=lv, s=[seed0 + 2, i, j]: (_corr(V, F, lv, L, s), V, F))


def _objects_again(part: str) -> dict:
    """v3's objects of ``part`` when :func:`v3_cases` has not run in this process (its cases consumed)."""
    for _ in v3_cases(part):
        pass
    return _OBJECTS[part]


#: Noise levels of the users' low-poly set (Gaussian along the normals, times the mean edge length).
USERS_LEVELS = (0.1, 0.2)


def users_cases():
    """Issue 25's low-poly set of the kind users bring: ``(name, thunk)`` as :func:`v3_cases` yields them.

    Two groups of ~1k-face models, all procedural (no training or benchmark object):

    * ``quads``: modelling-tool models, quads triangulated (:func:`meshlab_rnn.synth.lowpoly.quad_model`:
      box, UV sphere, cylinder, torus; seeds 0-2);
    * ``cadexport``: CAD-export triangulations, mostly slivers (:func:`meshlab_rnn.synth.lowpoly.cad_export_model`:
      fan-capped cylinder and slot, strip box; seeds 0-1) and three OpenCascade parts in the kernel's
      own triangulation at 1000 faces (seed 2525; v3's ``lowpoly`` uses seeds 78 and 302).

    Each at :data:`USERS_LEVELS`, noise seeded by case. Part ``"users"`` of ``validate_v3.py score``.
    """
    from . import cad_parts as cp
    from .lowpoly import CAD_EXPORT_KINDS, QUAD_KINDS, cad_export_model, quad_model

    objs = [("quads", f"{k}{s}", (lambda k=k, s=s: quad_model(k, seed=s))) for k in QUAD_KINDS for s in range(3)]
    objs += [("cadexport", f"{k}{s}", (lambda k=k, s=s: cad_export_model(k, seed=s))) for k in CAD_EXPORT_KINDS for s in range(2)]
    made: dict = {}

    def occ(i):
        if "occ" not in made:
            made["occ"] = cp.mechanical_parts(3, seed=2525, target_faces=1000, triangulations=("cad",))
        return made["occ"][i]

    objs += [("cadexport", f"occ{i}", (lambda i=i: occ(i))) for i in range(3)]
    for o, (group, name, build) in enumerate(objs):
        for j, lv in enumerate(USERS_LEVELS):
            def thunk(build=build, lv=lv, s=[2500, o, j]):
                V, F = build()
                return _gauss(V, F, lv, s), V, F

            yield f"{group}:{name}@{lv}", thunk


#: Seed of :func:`kernel_cases`' parts (the specialists train on seed 1000's, the users' set has 2525's).
KERNEL_SEED = 3131
#: Gaussian levels of :func:`kernel_cases`' ``kernel`` group, and the sensor levels of its ``kernelscan`` group.
KERNEL_LEVELS = (0.1, 0.2, 0.3)
KERNEL_SCAN_LEVELS = (0.6, 1.0)


def kernel_cases(*, n: int = 10):
    """Held-out CAD-kernel parts, white noise and the calibrated depth camera: ``(name, thunk)`` as :func:`v3_cases`.

    Issue 30: validation v4 has no part made by the CAD kernel, and its one real depth-camera region
    is of a cone. ``n`` OpenCascade parts (:func:`meshlab_rnn.synth.cad_parts.mechanical_parts`, seed
    :data:`KERNEL_SEED`, every part kind, 6k-20k faces; no training or benchmark object):

    * ``kernel``: Gaussian noise along the normals at :data:`KERNEL_LEVELS`;
    * ``kernelscan``: virtual scans through the sensor calibrated on the cone's training region
      (``depth_scan.KINECT``) at :data:`KERNEL_SCAN_LEVELS`, 10k faces.

    Part ``"kernel"`` of :func:`v3_cases`; noise seeded by case.

    Parameters
    ----------
    n : int
        How many parts.

    Yields
    ------
    (str, callable)
        ``"kernel:I@LEVEL"`` or ``"kernelscan:I@LEVEL"``, and a thunk that builds
        ``(V_noisy (n_v, 3), V_clean (n_v, 3), F (m, 3))`` (a scan's clean mesh is its ground truth).
    """
    from . import cad_parts as cp
    from .depth_scan import KINECT, virtual_scan

    made: dict = {}

    def part(i):
        if "parts" not in made:  # built once: OpenCascade keeps state between builds
            made["parts"] = cp.mechanical_parts(n, seed=KERNEL_SEED, target_faces=[6000, 12000, 20000])
        return made["parts"][i]

    for i in range(n):
        for j, lv in enumerate(KERNEL_LEVELS):
            def thunk(i=i, lv=lv, s=[KERNEL_SEED, i, j]):
                V, F = part(i)
                return _gauss(V, F, lv, s), V, F

            yield f"kernel:{i}@{lv}", thunk
        for j, lv in enumerate(KERNEL_SCAN_LEVELS):
            def scan(i=i, lv=lv, s=KERNEL_SEED * 100 + 10 * i + j):
                V, F = part(i)
                return virtual_scan(V, F, seed=s, level=lv, target_faces=10000, **KINECT)

            yield f"kernelscan:{i}@{lv}", scan


#: The clean training meshes (not :data:`VAL_OBJECTS`), by file stem.
TRAIN_MESHES = ("alligator", "beast", "beetle-alt", "cow", "iron", "nefertiti", "ogre", "spot", "twelve")
#: Noise levels of issue 31's low-poly sets (Gaussian along the normals, times the mean edge length).
LOWPOLY2_LEVELS = (0.1, 0.2, 0.3)
#: Face budgets of issue 31's decimated models.
LOWPOLY2_FACES = (600, 1000, 2000, 3000)


def case_seed(part: str, group: str, i: int, j: int) -> np.random.SeedSequence:
    """The noise seed of case ``(i, j)`` of ``group`` in ``part``: distinct for every distinct tuple.

    The words are hashed (CRC-32, stable across processes and machines, unlike ``hash``) into the
    entropy beside ``i`` and ``j``, so that no two cases of any two parts share a stream.
    """
    import zlib

    return np.random.SeedSequence([zlib.crc32(part.encode()), zlib.crc32(group.encode()), int(i), int(j)])


def lowpoly2_cases(part: str):
    """Issue 31 item 5's low-poly models, ``(name, thunk)`` as :func:`v3_cases` yields them.

    Closed organic low-poly models of 500-3,000 faces with large, unevenly sized faces, the kind
    a user's export is and the default once made worse than its noisy input:

    * ``decimated``: procedural organic shapes (:func:`meshlab_rnn.synth.shapes.organic_shapes`,
      20k faces) simplified by PyMeshLab's quadric edge collapse to each of :data:`LOWPOLY2_FACES`
      (:func:`meshlab_rnn.synth.lowpoly.decimated_model`);
    * ``quadorganic``: modelling-tool models, quads and fanned triangles with a dense detail region
      (:func:`meshlab_rnn.synth.lowpoly.organic_lowpoly_model`) at 1,000 and 2,000 faces;
    * ``heldout`` (``"lowpoly2"`` only): the held-out validation meshes :data:`VAL_OBJECTS`
      decimated to 1,000 and 2,500 faces.

    ``part`` is ``"lowpoly2-tune"`` (organic shapes of seed 3100, model seeds 0-3, and the users' kinds
    of :func:`users_cases` from other seeds, ``quads`` and ``cadexport`` with seeds 20-21 and three
    kernel parts of seed 2626 (users' are 2525): what a threshold is chosen on) or ``"lowpoly2"`` (seed 3200, model seeds 10-13, and the held-out meshes:
    what is reported, with ``"users"``). Each case at :data:`LOWPOLY2_LEVELS`, seeded by :func:`case_seed`.
    """
    if part not in ("lowpoly2-tune", "lowpoly2"):
        raise ValueError(f"part must be 'lowpoly2-tune' or 'lowpoly2', got {part!r}")
    from .lowpoly import ORGANIC_LOWPOLY_KINDS, decimated_model, organic_lowpoly_model
    from .shapes import organic_shapes

    tune = part == "lowpoly2-tune"
    objs = []
    made: dict = {}

    def shape(k):
        if "shapes" not in made:
            made["shapes"] = organic_shapes(4, seed=3100 if tune else 3200, target_faces=20000)
        return made["shapes"][k]

    for k in range(4):
        for nf in LOWPOLY2_FACES:
            objs.append(("decimated", f"{k}f{nf}", lambda k=k, nf=nf: decimated_model(*shape(k), target_faces=nf)))
    for kind in ORGANIC_LOWPOLY_KINDS:
        for sd in (range(4) if tune else range(10, 14)):
            for nf in (1000, 2000):
                objs.append(("quadorganic", f"{kind}{sd}f{nf}",
                             lambda kind=kind, sd=sd, nf=nf: organic_lowpoly_model(kind, seed=sd, target_faces=nf)))
    if tune:  # the users' kinds too (users_cases has seeds 0-2 and 0-1): CAD-like low-poly models to decide on
        from .lowpoly import CAD_EXPORT_KINDS, QUAD_KINDS, cad_export_model, quad_model

        objs += [("quads", f"{k}{sd}", lambda k=k, sd=sd: quad_model(k, seed=sd)) for k in QUAD_KINDS for sd in (20, 21)]
        objs += [("cadexport", f"{k}{sd}", lambda k=k, sd=sd: cad_export_model(k, seed=sd))
                 for k in CAD_EXPORT_KINDS for sd in (20, 21)]

        def occ(i):
            if "occ" not in made:
                from . import cad_parts as cp

                made["occ"] = cp.mechanical_parts(3, seed=2626, target_faces=1000, triangulations=("cad",))
            return made["occ"][i]

        objs += [("cadexport", f"occ{i}", lambda i=i: occ(i)) for i in range(3)]

        def train_mesh(name):  # the specialists' training meshes: not reported, and real shapes decimated
            if "train" not in made:
                made["train"] = {n: (V, F) for n, V, F in real_split()[0]}
            return made["train"][name]

        for name in TRAIN_MESHES:
            for nf in (1000, 2500):
                objs.append(("decimatedtrain", f"{name}f{nf}",
                             lambda name=name, nf=nf: decimated_model(*train_mesh(name), target_faces=nf)))
    else:
        def held(name):
            if "real" not in made:
                made["real"] = {n: (V, F) for n, V, F in real_split()[1]}
            return made["real"][name]

        for name in VAL_OBJECTS:
            for nf in (1000, 2500):
                objs.append(("heldout", f"{name}f{nf}", lambda name=name, nf=nf: decimated_model(*held(name), target_faces=nf)))
    for o, (group, name, build) in enumerate(objs):
        for j, lv in enumerate(LOWPOLY2_LEVELS):
            def thunk(build=build, lv=lv, seed=case_seed(part, group, o, j)):
                V, F = build()
                return _gauss(V, F, lv, seed), V, F

            yield f"{group}:{name}@{lv}", thunk


def _pyramid_case():
    """Issue 23's experiment, reproduced without bench data: a virtual scan of a square pyramid
    (remeshed, about 11k faces) at level 0.4, its error smoothed twice over the scan
    (``e <- (A e + e) / (deg + 1)``) and rescaled to its RMS before smoothing."""
    import scipy.sparse as sp

    from .depth_scan import virtual_scan
    from ._common import load_manifold3d, normalise, remesh, target_length

    m3d = load_manifold3d()
    man = m3d.Manifold.cylinder(0.6, 0.5, 0.0, 4, True)
    length = target_length(float(man.surface_area()), 11000)
    mesh = man.refine_to_length(length).to_mesh()
    V, F = remesh(np.asarray(mesh.vert_properties, dtype=np.float64)[:, :3], np.asarray(mesh.tri_verts, dtype=np.int64),
                   length, 11000)
    V = normalise(V)
    Vn, Vc, Fs = virtual_scan(V, F, seed=3, level=0.4, target_faces=11000)
    e = Vn - Vc
    n = Vc.shape[0]
    E = np.concatenate([Fs[:, [0, 1]], Fs[:, [1, 2]], Fs[:, [2, 0]]])
    A = sp.coo_matrix((np.ones(len(E)), (E[:, 0], E[:, 1])), shape=(n, n)).tocsr()
    A = ((A + A.T) > 0).astype(np.float64)
    deg = np.asarray(A.sum(axis=1)).ravel()
    rms = np.sqrt(np.mean(np.sum(e * e, axis=1)))
    for _ in range(2):
        e = (A @ e + e) / (deg + 1.0)[:, None]
    e *= rms / np.sqrt(np.mean(np.sum(e * e, axis=1)))
    return Vc + e, Vc, Fs


def _scan(virtual_scan, V, F, seed, level, faces):
    return virtual_scan(V, F, seed=seed, level=level, target_faces=faces)


def gate_case_objects(part: str = "train4") -> dict:
    """``{case name: object}`` of the gate's training part (``"train"`` or ``"train4"``), without building a mesh.

    The same object appears at several noise levels and in several groups (a training mesh
    as a Gaussian case and as a virtual scan, a mechanical part as a ``curved`` case and as a
    scan): the gate's early stop holds out whole objects (issue 25, review item 7), and
    :data:`GATE_SCAN_OBJECTS`, which train the specialists too, are left out of its fit. An
    object is ``"mesh:NAME"`` (a training mesh), ``"KIND:I"`` (the I-th procedural object of
    v3's list of that kind, whichever group it appears in) or ``"cone:gate"`` (the real cone's
    gate region). The lists mirror :func:`v3_cases` and :func:`_v4_cases`;
    ``tests/test_splits.py`` checks them against what those build.

    Raises
    ------
    ValueError
        On another part.
    """
    if part not in ("train", "train4"):
        raise ValueError(f"part must be 'train' or 'train4', got {part!r}")
    organic = [f"organic:{i}" for i in range(6)] + ["mesh:cow", "mesh:spot"]
    poly = lambda i: f"poly:{i}"  # noqa: E731
    curved = lambda i: f"curved:{i}"  # noqa: E731
    scans = ["mesh:cow", "mesh:spot", "mesh:twelve", curved(0), curved(2), curved(5), organic[0], organic[1], poly(1), poly(4)]
    calibrated = ["mesh:cow", "mesh:spot", curved(1), curved(4), organic[2], organic[3], poly(0), poly(5)]
    correlated = [poly(2), poly(3), poly(6), curved(3), curved(6), curved(8), organic[4], organic[5], "mesh:spot",
                  "mixed:0", "mixed:2", "mixed:5"]
    out = {}
    for i in range(8):
        for lv in (0.1, 0.3, 0.5):
            out[f"poly:{i}@{lv}"] = poly(i)
    for i in range(16):
        for lv in (0.1, 0.2, 0.4):
            out[f"curved:{i}@{lv}"] = curved(i)
    for i, o in enumerate(organic):
        for lv in (0.1, 0.2, 0.3):
            out[f"organic:{i}@{lv}"] = o
    for i, o in enumerate(scans):
        for lv in (0.2, 0.4):
            out[f"scan:{i}@{lv}"] = o
    for i in range(6):
        for lv in (0.1, 0.3):
            out[f"mixed:{i}@{lv}"] = f"mixed:{i}"
    for i in range(10):
        for lv in (0.1, 0.3):
            out[f"lowpoly:{i}@{lv}"] = f"lowpoly:{i}"
    if part == "train4":
        out["real:cone"] = "cone:gate"
        for i, o in enumerate(calibrated):
            for lv in (0.6, 1.0):
                out[f"calibrated:{i}@{lv}"] = o
        for i, o in enumerate(correlated):
            out.update({f"correlated:{i}@{name}": o for name in _correlated_labels(i)})
    return out


def _correlated_labels(i: int) -> list:
    """The ``L...`` labels of the gate's correlated cases of object ``i`` (:func:`_gate_correlation`, as :func:`_v4_cases`)."""
    return [f"L{_gate_correlation(i, j)[0]:.1f}" for j in range(3)]


def gate_training_objects_excluded() -> tuple:
    """The objects the gate's fit leaves out: :data:`GATE_SCAN_OBJECTS`, which train the specialists."""
    return tuple(f"mesh:{n}" for n in GATE_SCAN_OBJECTS)
