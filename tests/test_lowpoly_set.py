"""Issue 25's low-poly set of the kind users bring (``synth.lowpoly``, ``splits.users_cases``)."""

import numpy as np
import pytest

from meshlab_rnn import MeshValidationError
from meshlab_rnn.synth.lowpoly import CAD_EXPORT_KINDS, QUAD_KINDS, cad_export_model, quad_model, sliver_fraction
from meshlab_rnn.synth.primitives import is_closed_oriented


@pytest.mark.parametrize("kind", QUAD_KINDS)
def test_quad_models_are_closed_oriented_1k_face_meshes_without_slivers(kind):
    V, F = quad_model(kind, seed=1)
    assert is_closed_oriented(V, F) and 800 <= len(F) <= 1200
    assert sliver_fraction(V, F) < 0.05
    r = np.linalg.norm(V, axis=1).max()  # centred in a box of unit diagonal, then rotated about its centre
    assert 0.25 < r <= 0.5 + 1e-12
    V2, F2 = quad_model(kind, seed=1)
    np.testing.assert_array_equal(V, V2)
    np.testing.assert_array_equal(F, F2)
    assert not np.array_equal(quad_model(kind, seed=2)[0][:10], V[:10])


@pytest.mark.parametrize("kind", CAD_EXPORT_KINDS)
def test_cad_exports_are_closed_oriented_and_mostly_slivers(kind):
    V, F = cad_export_model(kind, seed=0)
    assert is_closed_oriented(V, F) and 800 <= len(F) <= 1200
    assert sliver_fraction(V, F) > 0.9


def test_sliver_fraction_known_values():
    V = np.array([[0, 0, 0], [1, 0, 0], [0.5, np.sqrt(3) / 2, 0], [0.5, 0.01, 0]], float)
    assert sliver_fraction(V, np.array([[0, 1, 2]])) == 0.0  # equilateral: quality 1
    assert sliver_fraction(V, np.array([[0, 3, 1]])) == 1.0
    assert sliver_fraction(V, np.array([[0, 1, 2], [0, 3, 1]])) == 0.5


def test_generators_refuse_bad_arguments():
    with pytest.raises(MeshValidationError, match="kind"):
        quad_model("cone", seed=0)
    with pytest.raises(MeshValidationError, match="kind"):
        cad_export_model("box", seed=0)
    with pytest.raises(MeshValidationError, match="target_faces"):
        quad_model("box", seed=0, target_faces=10)


def test_users_part_names_groups_and_noise():
    from meshlab_rnn.synth.splits import USERS_LEVELS, users_cases, v3_cases

    cases = list(users_cases())
    names = [n for n, _ in cases]
    assert len(set(names)) == len(names) == 2 * (3 * len(QUAD_KINDS) + 2 * len(CAD_EXPORT_KINDS) + 3)
    assert {n.split(":")[0] for n in names} == {"quads", "cadexport"}
    assert [n for n, _ in v3_cases("users")] == names
    by_name = dict(cases)
    for name in ("quads:box0@0.1", "cadexport:fan_slot1@0.2"):
        Vn, V, F = by_name[name]()
        assert Vn.shape == V.shape and np.isfinite(Vn).all()
        edges = np.linalg.norm(V[F[:, [1, 2, 0]]] - V[F], axis=2).mean()
        level = float(name.rsplit("@", 1)[1])
        assert level in USERS_LEVELS
        # Gaussian noise along the normals at level x the mean edge length
        assert 0.5 * level * edges < np.linalg.norm(Vn - V, axis=1).mean() < 1.5 * level * edges
        np.testing.assert_array_equal(Vn, by_name[name]()[0])  # seeded by case


@pytest.mark.parametrize("kind", ["head", "limb", "cage"])
def test_organic_low_poly_models_are_closed_oriented_and_unevenly_sized(kind):
    """Issue 31 item 5: quads and fanned triangles of very uneven size, as a modeller's export."""
    from meshlab_rnn.synth.lowpoly import ORGANIC_LOWPOLY_KINDS, organic_lowpoly_model

    assert kind in ORGANIC_LOWPOLY_KINDS
    for target in (600, 2500):
        V, F = organic_lowpoly_model(kind, seed=3, target_faces=target)
        assert is_closed_oriented(V, F) and 0.75 * target <= len(F) <= 1.4 * target
        P = V[F]
        area = np.linalg.norm(np.cross(P[:, 1] - P[:, 0], P[:, 2] - P[:, 0]), axis=1)
        assert area.max() / area.min() > 10  # large and small faces side by side
        assert 0.25 < np.linalg.norm(V, axis=1).max() <= 0.5 + 1e-12  # unit diagonal about its centre, then rotated
    V2, F2 = organic_lowpoly_model(kind, seed=3, target_faces=2500)
    np.testing.assert_array_equal(V, V2)
    np.testing.assert_array_equal(F, F2)
    with pytest.raises(MeshValidationError, match="kind"):
        organic_lowpoly_model("box", seed=0)


def test_decimated_model_keeps_a_closed_surface_at_the_budget():
    from meshlab_rnn.synth.lowpoly import decimated_model
    from meshlab_rnn.synth.primitives import icosphere

    V, F = icosphere(4)  # 5,120 faces
    Vd, Fd = decimated_model(V * 3.0 + 1.0, F, target_faces=800)
    assert len(Fd) == 800 and is_closed_oriented(Vd, Fd)
    assert np.linalg.norm(Vd.max(axis=0) - Vd.min(axis=0)) == pytest.approx(1.0)
    np.testing.assert_allclose(np.linalg.norm(Vd, axis=1), 0.5 / np.sqrt(3), rtol=0.05)  # still a sphere
    with pytest.raises(MeshValidationError, match="target_faces"):
        decimated_model(V, F, target_faces=len(F))
