"""The validation splits, in one module: what the specialists, the router and the gate train on, and what validates them.

Moved unchanged from ``benchmarks/validate_routed.py`` (split v2: the specialists' and the
router's training part, :func:`training_part`, and v2's validation part, :func:`all_val`) and
``benchmarks/validate_v3.py`` (split v3: the gate's training part and the validation table,
:func:`v3_cases`), which import them from here. Every object is a training mesh (by file stem,
under :data:`DATA`) or a procedural one (by generator and seed); none is a benchmark mesh or object.

The three parts are disjoint by object with one known, named exception
(``tests/test_splits.py``): the training meshes :data:`GATE_SCAN_OBJECTS` (cow, spot, twelve)
train the specialists with Gaussian noise and also the gate (Gaussian noise and virtual scans);
they are only kept out of the specialists' virtual scans. The shipped models were trained so;
changing it would change them.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

#: The clean training meshes: the checkout's ``../shared/data/train``.
DATA = Path(__file__).resolve().parents[3] / "shared" / "data" / "train"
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


def mechanical_train(n=16):
    """Mechanical parts from the CAD kernel for the CAD specialist (seed 1000; validation uses 2024)."""
    from .cad_parts import mechanical_parts

    return mechanical_parts(n, seed=1000, target_faces=[3000, 6000, 12000]) if n else []


def scan_train(kind, *, levels=(0.2, 0.4), mechanical=16):
    """Virtual depth scans for a specialist: of organic training meshes and shapes, or of CAD shapes and parts."""
    from .depth_scan import virtual_scans
    from ..routing import geometric_label

    if kind == "organic":
        tr, _ = real_split()
        objs = [(V, F) for n, V, F in tr if n not in GATE_SCAN_OBJECTS and geometric_label(V, F) == "organic"]
        objs += organic_train()[:4]
        return virtual_scans(objs, levels=levels, seed=31, target_faces=10000)
    objs = cad_split()[0][:8] + mechanical_train(mechanical)[:8]
    return virtual_scans(objs, levels=levels, seed=32, target_faces=10000)


def training_part(groups, *, levels, noise="gaussian", organic_shapes=12, mechanical=0, scans=False) -> dict:
    """Noisy/clean pairs of the training part: ``{"real": ..., "cad": ..., "organic": ...}`` for ``groups``.

    ``real`` (the training meshes) is always there; each group has its own noise seed. With
    ``mechanical`` the CAD group also gets that many kernel-made parts; with ``scans`` each group
    also gets virtual depth scans of its kind of object (``"scan_cad"``, ``"scan_organic"``).
    """
    from ..training import synthesize_pairs

    kw = dict(levels=tuple(levels), seeds=(0,), noise=noise)
    tr, _ = real_split()
    out = {"real": synthesize_pairs([(V, F) for _, V, F in tr], random_state=7, **kw)}
    if "cad" in groups:
        out["cad"] = synthesize_pairs(cad_split()[0], random_state=8, **kw)
        if mechanical:
            out["cad"] += synthesize_pairs(mechanical_train(mechanical), random_state=10, **kw)
        if scans:
            out["scan_cad"] = scan_train("cad", mechanical=mechanical or 16)
    if "organic" in groups:
        out["organic"] = synthesize_pairs(organic_train(organic_shapes), random_state=9, **kw) if organic_shapes else []
        if scans:
            out["scan_organic"] = scan_train("organic")
    return out


# split v3: the gate's training part ("train") and the validation table ("val", "val+K"), benchmarks/validate_v3.py


def _gauss(V, F, level, seed):
    from ..noise import gaussian_noise

    return gaussian_noise(V, F, level=level, seed=seed)


def v3_cases(part: str):
    """Yield ``(name, thunk)``; the thunk makes ``(V_noisy, V_clean, F)``.

    ``part`` is ``"train"``, ``"val"``, or ``"val+K"``: the validation meshes with the K-th other
    set of noise seeds (for the seed spread of a decision).
    """
    part, _, k = part.partition("+")
    offset = 1000 * int(k or 0)
    from . import cad_parts as cp
    from . import shapes as sh
    from .depth_scan import virtual_scan

    def gauss_cases(group, objs, levels, seed):
        for i, (V, F) in enumerate(objs):
            for j, lv in enumerate(levels):
                yield f"{group}:{i}@{lv}", (lambda V=V, F=F, lv=lv, s=[seed + offset, i, j]: (_gauss(V, F, lv, np.random.default_rng(s)), V, F))

    def scan_cases(objs, levels, seed, faces):
        for i, (V, F) in enumerate(objs):
            for j, lv in enumerate(levels):
                yield f"scan:{i}@{lv}", (lambda V=V, F=F, lv=lv, s=seed * 1000 + 10 * i + j + 7 * offset: _scan(virtual_scan, V, F, s, lv, faces))

    if part == "val":
        tr, va = real_split()
        real = {n: (V, F) for n, V, F in va}
        poly = cad_split()[1]
        curved = cp.mechanical_parts(8, seed=2024, target_faces=[5000, 9000])
        organic = [real[n] for n in VAL_OBJECTS] + organic_val()
        yield from gauss_cases("poly", poly, (0.1, 0.3, 0.6), 11)
        yield from gauss_cases("curved", curved, (0.1, 0.3), 12)
        yield from gauss_cases("organic", organic, (0.1, 0.2, 0.3), 13)
        yield from scan_cases([real["homer"], real["cheburashka"], curved[0], curved[3], organic[4], organic[5], poly[0], poly[2]],
                              (0.2, 0.4), 14, 10000)
        yield from gauss_cases("mixed", cp.mixed_objects(6, seed=2025, target_faces=[6000, 12000]), (0.1, 0.3), 15)
        low = (sh.cad_shapes(3, seed=77, target_faces=1500) + cp.mechanical_parts(3, seed=78, target_faces=[2000, 4000], triangulations=("cad",))
               + sh.organic_shapes(3, seed=79, target_faces=[1500, 3000]))
        yield from gauss_cases("lowpoly", low, (0.2,), 16)
        for name, th in scan_cases([curved[1], organic[6]], (0.3,), 17, 2500):
            yield "lowpoly:s" + name[5:], th
    else:
        tr, _ = real_split()
        real = {n: (V, F) for n, V, F in tr}
        poly = sh.cad_shapes(8, seed=4321, target_faces=6000)
        curved = cp.mechanical_parts(16, seed=100, target_faces=[3000, 6000, 12000])
        organic = sh.organic_shapes(6, seed=600, target_faces=[8000, 20000]) + [real["cow"], real["spot"]]
        yield from gauss_cases("poly", poly, (0.1, 0.3, 0.5), 21)
        yield from gauss_cases("curved", curved, (0.1, 0.2, 0.4), 22)
        yield from gauss_cases("organic", organic, (0.1, 0.2, 0.3), 23)
        yield from scan_cases([real["cow"], real["spot"], real["twelve"], curved[0], curved[2], curved[5], organic[0], organic[1], poly[1], poly[4]],
                              (0.2, 0.4), 24, 10000)
        yield from gauss_cases("mixed", cp.mixed_objects(6, seed=300, target_faces=[6000, 12000]), (0.1, 0.3), 25)
        low = (sh.cad_shapes(3, seed=301, target_faces=1500) + cp.mechanical_parts(4, seed=302, target_faces=[1500, 3000])
               + sh.organic_shapes(3, seed=303, target_faces=[1500, 3000]))
        yield from gauss_cases("lowpoly", low, (0.1, 0.3), 26)


def _scan(virtual_scan, V, F, seed, level, faces):
    return virtual_scan(V, F, seed=seed, level=level, target_faces=faces)
