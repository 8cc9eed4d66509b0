"""Training runs end to end on tiny generated meshes: synthetic pairs, paired folders, the CLI."""

from __future__ import annotations

import math

import numpy as np
import pytest

from conftest import SHARED, box, icosphere

from meshlab_rnn.cascade import CascadeDenoiser
from meshlab_rnn.io import save_mesh
from meshlab_rnn.noise import gaussian_noise
from meshlab_rnn.training import find_meshes, paired_folder, subdivide_small, synthesize_pairs, train_from_folder
from meshlab_rnn.validation import MeshValidationError

pytest.importorskip("torch")

TINY = dict(
    n_stages=1,
    n_clusters=2,
    max_epochs=3,
    descriptor=dict(sigma_r=(0.3, math.inf), checkpoints=(1, 2)),
    max_faces_per_mesh=2000,
)


def test_synthesize_pairs_levels_seeds_and_determinism():
    V, F = icosphere(2)
    pairs = synthesize_pairs([(V, F)], levels=(0.1, 0.3), seeds=(0, 1), random_state=5)
    assert len(pairs) == 4
    assert all(np.array_equal(p[1], V) and p[2] is F for p in pairs)
    again = synthesize_pairs([(V, F)], levels=(0.1, 0.3), seeds=(0, 1), random_state=5)
    for a, b in zip(pairs, again):
        np.testing.assert_array_equal(a[0], b[0])
    # A higher level moves the vertices further.
    d = [np.linalg.norm(p[0] - V, axis=1).mean() for p in pairs]
    assert d[2] > 2 * d[0]
    with pytest.raises(MeshValidationError):
        synthesize_pairs([(V, F)], noise="pink")
    with pytest.raises(MeshValidationError):
        synthesize_pairs([(V, F)], levels=())


def test_subdivide_small_quadruples_small_meshes_only():
    small, big = icosphere(1), icosphere(3)
    out = subdivide_small([small, big], below=1000)
    assert len(out) == 1 and out[0][1].shape[0] == 4 * small[1].shape[0]


def test_train_from_folder_writes_a_reproducible_model(tmp_path):
    clean = tmp_path / "clean"
    clean.mkdir()
    save_mesh(clean / "ball.ply", *icosphere(3))
    save_mesh(clean / "cube.obj", *box(8))
    out = tmp_path / "m.npz"
    model = train_from_folder(clean, out, levels=(0.2, 0.4), progress=False, command="test", **TINY)
    assert out.is_file()
    card = CascadeDenoiser.load(out).model_card()
    info = card["training_info"]
    assert info["command"] == "test" and info["n_pairs"] == 4 and info["seed"] == 0
    assert {d.get("mesh") for d in info["data"]} == {"ball", "cube"}
    V, F = icosphere(3)
    Vn = gaussian_noise(V, F, level=0.3, seed=9)
    again = train_from_folder(clean, tmp_path / "m2.npz", levels=(0.2, 0.4), progress=False, **TINY)
    np.testing.assert_allclose(again.predict_normals(Vn, F), model.predict_normals(Vn, F), atol=1e-6)


def test_paired_folders(tmp_path):
    clean, noisy = tmp_path / "clean", tmp_path / "noisy"
    (clean / "sub").mkdir(parents=True)
    (noisy / "sub").mkdir(parents=True)
    V, F = icosphere(2)
    save_mesh(clean / "sub" / "a.ply", V, F)
    save_mesh(noisy / "sub" / "a.ply", gaussian_noise(V, F, level=0.3, seed=1), F)
    save_mesh(noisy / "orphan.ply", V, F)  # no clean partner: skipped with a warning
    pairs = paired_folder(clean, noisy)
    assert len(pairs) == 1
    model = train_from_folder(clean, tmp_path / "p.npz", noisy_dir=noisy, progress=False, **TINY)
    assert model.training_info_["noise"] == "paired"
    Vc, Fc = box(3)
    save_mesh(noisy / "sub" / "a.ply", Vc, Fc, overwrite=True)
    with pytest.raises(MeshValidationError, match="different connectivity"):
        paired_folder(clean, noisy)


def test_exclude_applies_to_paired_folders_too(tmp_path):
    clean, noisy = tmp_path / "clean", tmp_path / "noisy"
    clean.mkdir()
    noisy.mkdir()
    for name, (V, F) in (("keep", icosphere(2)), ("held_out", box(4))):
        save_mesh(clean / f"{name}.ply", V, F)
        save_mesh(noisy / f"{name}.ply", gaussian_noise(V, F, level=0.3, seed=1), F)
    assert len(paired_folder(clean, noisy)) == 2
    pairs = paired_folder(clean, noisy, exclude=("held_out",))
    assert len(pairs) == 1 and pairs[0][2].shape == icosphere(2)[1].shape
    model = train_from_folder(clean, tmp_path / "p.npz", noisy_dir=noisy, exclude=("held_out",), progress=False, **TINY)
    assert model.training_info_["n_pairs"] == 1  # the excluded mesh was not trained on


def test_find_meshes_errors(tmp_path):
    with pytest.raises(MeshValidationError, match="not a folder"):
        find_meshes(tmp_path / "missing")
    with pytest.raises(MeshValidationError, match="no mesh files"):
        find_meshes(tmp_path)


def test_routed_training_writes_a_routed_model(tmp_path):
    """Two specialists and a router from one folder plus procedural CAD shapes."""
    pytest.importorskip("manifold3d")
    from meshlab_rnn.models import load_model
    from meshlab_rnn.routing import RoutedDenoiser

    clean = tmp_path / "clean"
    clean.mkdir()
    save_mesh(clean / "ball.ply", *icosphere(3))
    out = tmp_path / "routed.npz"
    model = train_from_folder(
        clean, out, levels=(0.2,), procedural=2, procedural_faces=1500, routed=True, progress=False, command="t", **TINY
    )
    assert isinstance(model, RoutedDenoiser) and set(model.experts) == {"organic", "cad"}
    loaded = load_model(out)
    assert isinstance(loaded, RoutedDenoiser)
    card = loaded.model_card()
    assert card["router"]["record"]["training_meshes"] == {"organic": 1, "cad": 2}
    assert card["training_info"]["data"][-1]["procedural_shapes"] == 2
    V, F = icosphere(2)
    Vn = gaussian_noise(V, F, level=0.2, seed=1)
    out_v = loaded.denoise(Vn, F)
    assert out_v.shape == V.shape and np.isfinite(out_v).all()
    with pytest.raises(MeshValidationError, match="procedural"):
        train_from_folder(clean, tmp_path / "x.npz", levels=(0.2,), routed=True, progress=False, **TINY)


#: What the paper states (shared/paper/mesh-denoising-rnn.txt), with the sentence it says it in.
PAPER = {
    "n_clusters": (4, "divide the training data into four clusters"),
    "mu": (0.05, "μ is set as 0.05"),
    "hidden": (10, "N_r is set to 10"),
    "loss": ("squared", r"\|norm(R_l(D_i)) - \overline{n_i}\|^2"),  # Eq 8
    "residual": (False, r"R_l(D) = g(s_{T,l}V)"),  # Eq 9: no offset
    "patience": (1, "iteratively trained until the approximation error on the validation set increases"),
    "first_stage": ("guided", "$D_{g,i}$ is used in the first cascaded regression and D_i in the remaining"),
    "stage_input": ("predicted", "the denoised normals will be used to calculate the new feature descriptors"),
    "vertex_update": ("eq13", "We adopt the iterative scheme from [23] for the vertex update"),
    "stage_vertex_iterations": (0, "Finally, the normals obtained from the trained regression model are used to update"),
}


def test_paper_preset_is_the_papers_configuration():
    # Issue 19: the test compared the preset with the dict it was built from. It checks the
    # paper's stated values now; the paper's text, when present, must contain each sentence quoted.
    from meshlab_rnn.cascade import PRESETS

    m = CascadeDenoiser(**PRESETS["paper"])
    m.check_params()
    for name, (value, _) in PAPER.items():
        assert getattr(m, name) == value, name
    assert m.descriptor == {"local_frame": False}  # Eq 9 predicts the normal itself, in world coordinates
    assert m.final_vertex_iterations > 0  # the vertex update of section 4 runs once, after the last stage
    paper = SHARED / "paper" / "mesh-denoising-rnn.txt"
    if not paper.is_file():
        pytest.skip(f"the paper's text is not at {paper}: the values are checked, not their sources")
    text = " ".join(paper.read_text(encoding="utf-8").split())
    for name, (_, quote) in PAPER.items():
        assert quote in text, f"{name}: {quote!r} is not in the paper"
