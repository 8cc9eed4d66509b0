"""The validation splits (meshlab_rnn.synth.splits) are disjoint by object, not only by mesh.

The split functions run as written, with every generator replaced by a stub that returns
the object's identity instead of a mesh: a training mesh by its file stem, a procedural
object by its generator and its own seed (each generator derives one per object from its
``seed`` with ``numpy.random.SeedSequence``, as documented), and a noisy copy or a virtual
scan of an object is that object. So the test follows the splits' own code paths, without
generating a mesh.
"""

from __future__ import annotations

import numpy as np
import pytest

from meshlab_rnn.synth import splits

pytestmark = pytest.mark.skipif(not splits.DATA.is_dir(), reason=f"needs the training meshes at {splits.DATA}")

#: The one known overlap of the parts: these training meshes train the specialists with Gaussian noise
#: and are in the gate's training part too (its cached cases, build/v3/train*.npz, kept as they are).
#: Since issue 25 (review item 7) the gate's fit leaves them out (splits.gate_training_objects_excluded,
#: checked below); the gate of the shipped default up to model 0ee50c117344 was fitted on them.
KNOWN_SPECIALIST_GATE_OVERLAP = {("mesh", name) for name in splits.GATE_SCAN_OBJECTS}


def _seeds(n, seed):
    return [int(s) for s in np.random.SeedSequence(seed).generate_state(max(n, 1), dtype=np.uint32)[:n]]


@pytest.fixture
def objects(monkeypatch):
    """Stub the generators; return ``collect(thing) -> set of object identities``."""
    from meshlab_rnn import io, noise, routing, training
    from meshlab_rnn.synth import cad_parts, depth_scan, shapes

    def obj(*key):
        return (key, None)  # a (V, F) pair whose V is the identity

    def mech(n, *, seed=0, **kw):  # a rejected kind takes the next seeds, up to 3 more: all of them are the part's
        return [obj("mechanical_part", frozenset(range(s, s + 4))) for s in _seeds(n, seed)]

    monkeypatch.setattr(io, "load_mesh", lambda p: obj("mesh", p.stem))
    monkeypatch.setattr(shapes, "cad_shapes", lambda n, *, seed=0, **kw: [obj("cad_shape", s) for s in _seeds(n, seed)])
    monkeypatch.setattr(shapes, "organic_shapes", lambda n, *, seed=0, **kw: [obj("organic_shape", s) for s in _seeds(n, seed)])
    monkeypatch.setattr(cad_parts, "mechanical_parts", mech)
    monkeypatch.setattr(cad_parts, "mixed_objects", lambda n, *, seed=0, **kw: [obj("mixed_object", s) for s in _seeds(n, seed)])
    monkeypatch.setattr(depth_scan, "virtual_scans", lambda meshes, **kw: [(V, V, F) for V, F in meshes])
    monkeypatch.setattr(depth_scan, "virtual_scan", lambda V, F, **kw: (V, V, F))
    monkeypatch.setattr(depth_scan, "random_sensor", lambda rng: {})
    monkeypatch.setattr(splits, "cone_region", lambda region: (("cone", region), ("cone", region), None))
    monkeypatch.setattr(splits, "_OBJECTS", {})  # no object built (for real) by an earlier test
    from meshlab_rnn.synth import lowpoly

    monkeypatch.setattr(lowpoly, "decimated_model", lambda V, F, **kw: (V, F))  # a simplified object is that object
    for gen in ("organic_lowpoly_model", "quad_model", "cad_export_model"):
        monkeypatch.setattr(lowpoly, gen, lambda kind, *, seed, gen=gen, **kw: obj(gen, (kind, seed)))
    monkeypatch.setattr(noise, "gaussian_noise", lambda V, F, **kw: V)
    monkeypatch.setattr(training, "synthesize_pairs", lambda meshes, **kw: [(V, V, F) for V, F in meshes])
    # every training mesh counts as organic-looking: the organic specialist's scans then hold a superset
    monkeypatch.setattr(routing, "geometric_label", lambda V, F, **kw: "organic")

    def flatten(keys):
        out = set()
        for k in keys:
            out |= {(k[0], s) for s in k[1]} if k[0] == "mechanical_part" else {k}
        return out

    return flatten


def _specialists(flatten):
    """The specialists' and the router's training part, with every option on (a superset of any run)."""
    part = splits.training_part(("cad", "organic"), levels=splits.LEVELS, organic_shapes=12, mechanical=16, scans=True,
                                correlated_levels=(0.4,), cone=True, sensor="kinect")
    assert {"cone", "corr_real", "corr_cad", "corr_organic"} <= set(part)  # every option took effect
    return flatten(V for pairs in part.values() for _, V, _ in pairs)


def _v3(flatten, part):
    return flatten(th()[1] for _, th in splits.v3_cases(part))


def test_specialists_gate_and_validation_are_disjoint_by_object_but_for_the_named_exception(objects):
    specialists = _specialists(objects)
    gate = _v3(objects, "train")
    validation = _v3(objects, "val") | objects(V for (_, V, _), _ in splits.all_val())
    assert {k for k, _ in specialists} >= {"mesh", "cad_shape", "organic_shape", "mechanical_part"}
    assert {k for k, _ in gate} >= {"mesh", "cad_shape", "organic_shape", "mechanical_part", "mixed_object"}
    assert {("mesh", n) for n in splits.VAL_OBJECTS} <= validation
    assert specialists & validation == set()
    assert gate & validation == set()
    assert specialists & gate == KNOWN_SPECIALIST_GATE_OVERLAP  # exactly cow, spot, twelve, nothing else


def test_the_noise_seed_variants_validate_the_same_objects(objects):
    assert _v3(objects, "val+1") == _v3(objects, "val")


def test_the_cone_regions_are_disjoint_with_a_gap_and_the_halves_split_training():
    """Issue 23's rule on a generated sheet: val at x >= P70, train below P60, train halved by y for specialists and gate."""
    from conftest import grid

    from meshlab_rnn.synth.splits import cone_regions

    V, F = grid(40)
    Vn = V + 0.01
    r = cone_regions(Vn, V, F)
    c = {k: v[1][v[2]].mean(axis=1) for k, v in r.items()}  # face centroids of each region's clean mesh
    x_all = V[F].mean(axis=1)[:, 0]
    lo, hi = np.percentile(x_all, [60, 70])
    assert (c["val"][:, 0] >= hi).all() and (c["train"][:, 0] < lo).all()
    assert len(c["specialists"]) + len(c["gate"]) == len(c["train"])
    assert c["specialists"][:, 1].max() < c["gate"][:, 1].min() + 1e-12
    for k, (Vn_k, Vc_k, F_k) in r.items():  # compacted, rows paired
        assert Vn_k.shape == Vc_k.shape and F_k.max() == len(Vc_k) - 1
        np.testing.assert_allclose(Vn_k - Vc_k, 0.01)


def test_the_gates_fit_groups_its_meshes_by_object_and_leaves_the_specialists_objects_out(objects):
    """Issue 25 review 7: gate_case_objects names each case's object as the split builds it (same label,
    same object, in every group); the cases of the excluded objects are all the overlap with the specialists."""
    labels = splits.gate_case_objects("train4")
    built = {name: frozenset(objects([th()[1]])) for name, th in splits.v3_cases("train4") if name != "real:cone"}
    assert set(built) | {"real:cone"} == set(labels)
    by_label, by_object = {}, {}
    for name, obj in built.items():
        by_label.setdefault(labels[name], set()).add(obj)
        by_object.setdefault(obj, set()).add(labels[name])
    assert all(len(v) == 1 for v in by_label.values()) and all(len(v) == 1 for v in by_object.values())
    assert max(sum(labels[n] == lab for n in built) for lab in by_label) >= 6  # an object in several groups
    excluded = set(splits.gate_training_objects_excluded())
    assert excluded == {f"mesh:{n}" for n in splits.GATE_SCAN_OBJECTS} and excluded <= set(labels.values())
    kept = set().union(*(obj for name, obj in built.items() if labels[name] not in excluded))
    assert kept & _specialists(objects) == set()


def test_v4_and_the_low_poly_sets_are_disjoint_from_training_by_object(objects):
    """Issue 31 item 12: v4's gate part (train4) and validation (val4), the cone's three regions, and the
    low-poly sets (users, lowpoly2-tune, lowpoly2) checked as v3 is; the tune set shares no object with
    the reported one."""
    specialists = _specialists(objects)
    gate4 = _v3(objects, "train4")
    val4 = _v3(objects, "val4")
    assert ("cone", "specialists") in specialists and ("cone", "gate") in gate4 and ("cone", "val") in val4
    assert specialists & val4 == set()
    assert gate4 & val4 == set()
    assert specialists & gate4 == KNOWN_SPECIALIST_GATE_OVERLAP
    assert _v3(objects, "val4+1") == val4
    tune, report, users = _v3(objects, "lowpoly2-tune"), _v3(objects, "lowpoly2"), _v3(objects, "users")
    # what a threshold is chosen on shares no object with what is reported (v4, users, lowpoly2) ...
    assert tune & (report | users | val4) == set()
    assert {("mesh", n) for n in splits.TRAIN_MESHES} <= tune  # ... though it may hold training meshes
    # and what is reported is trained on nowhere
    assert {("mesh", n) for n in splits.VAL_OBJECTS} <= report
    for held in (users, report - {("mesh", n) for n in splits.VAL_OBJECTS}):
        assert held & (specialists | gate4 | val4) == set()
    assert report & (specialists | gate4) == set()


def test_the_kernel_parts_are_held_out_from_training_and_the_gate(objects):
    """Issue 30: the held-out CAD-kernel parts (white noise and the calibrated camera) are no training object."""
    kernel = _v3(objects, "kernel")
    assert {k for k, _ in kernel} == {"mechanical_part"} and len(kernel) >= 10
    assert kernel & (_specialists(objects) | _v3(objects, "train4") | _v3(objects, "users")) == set()
    names = [n for n, _ in splits.v3_cases("kernel")]
    assert len(names) == len(set(names)) == 10 * (len(splits.KERNEL_LEVELS) + len(splits.KERNEL_SCAN_LEVELS))
    assert {n.split(":")[0] for n in names} == {"kernel", "kernelscan"}


#: Every part a case can come from (the seed-spread variants included).
ALL_PARTS = ("train", "val", "val+1", "val+2", "train4", "val4", "val4+1", "val4+2", "users", "lowpoly2-tune", "lowpoly2",
             "kernel")


@pytest.fixture
def seeds_of(objects, monkeypatch):
    """``seeds_of(part) -> {case: stream}``: the noise stream each case draws, its mesh never built."""
    from meshlab_rnn.synth import depth_scan

    drawn = []

    def stream(seed):
        ss = seed if isinstance(seed, np.random.SeedSequence) else np.random.SeedSequence(seed)
        return tuple(int(x) for x in ss.generate_state(4))

    def record(V, F, *args, seed=None, **kw):
        drawn.append(stream(seed if seed is not None else args[-1]))
        return V

    monkeypatch.setattr(splits, "_gauss", lambda V, F, level, seed: record(V, F, seed=seed))
    monkeypatch.setattr(splits, "_corr", lambda V, F, level, length, seed: record(V, F, seed=seed))
    monkeypatch.setattr(splits, "_scan", lambda vs, V, F, seed, level, faces: (record(V, F, seed=seed), V, F))
    monkeypatch.setattr(depth_scan, "virtual_scan", lambda V, F, *, seed, **kw: (record(V, F, seed=seed), V, F))

    def run(part):
        out = {}
        for name, th in splits.v3_cases(part):
            del drawn[:]
            th()
            if drawn:  # the real cone's region has no noise of ours
                assert len(drawn) == 1, (part, name)
                out[name] = drawn[0]
        return out

    return run


def test_no_two_cases_of_any_two_parts_share_a_noise_seed(seeds_of):
    """Issue 31 item 9: val+1's lowpoly:s0@0.3 drew the seed of train's scan:0@0.2 (24000; also 24010)."""
    owner = {}
    clashes = []
    for part in ALL_PARTS:
        family = part.replace("4", "", 1) if part.startswith(("train4", "val4")) else part  # v4 holds v3's cases
        for name, s in seeds_of(part).items():
            case = (family, name)
            if owner.setdefault(s, case) != case:
                clashes.append(f"{part} {name} ~ {owner[s]}")
    assert len(owner) > 1000 and not clashes, clashes[:10]
