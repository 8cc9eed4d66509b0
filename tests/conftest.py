"""Generated meshes with known answers, shared by the test suite (numpy only)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from meshlab_rnn.synth import shapes

SHARED = Path(__file__).resolve().parents[1].parent / "shared"


def icosphere(subdivisions: int = 2, radius: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """:func:`meshlab_rnn.synth.shapes.icosphere` scaled to ``radius``; outward-facing triangles.

    Returns ``V (10*4**s + 2, 3)``, ``F (20*4**s, 3)``.
    """
    V, F = shapes.icosphere(subdivisions)
    return V * radius, F


def grid(n: int = 10, size: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """A planar square grid in z=0 of ``n x n`` cells, each split into two triangles (normal +z).

    Vertices ``(n+1)**2``, faces ``2 n**2``; edge lengths: ``h`` (axis) and ``h*sqrt(2)`` (diagonal).
    """
    h = size / n
    x, y = np.meshgrid(np.arange(n + 1) * h, np.arange(n + 1) * h, indexing="ij")
    V = np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], axis=1)
    idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
    a, b = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel()
    c, d = idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    F = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    return V, F


def box(n: int = 6, size: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """A closed axis-aligned cube ``[0, size]^3`` with sharp edges, ``n x n`` cells per side, outward normals."""
    Vg, Fg = grid(n, 1.0)
    u, v = Vg[:, 0], Vg[:, 1]
    verts, faces, off = [], [], 0
    # (origin, axis_u, axis_v): u x v points outward.
    sides = [
        ((0, 0, 0), (0, 1, 0), (1, 0, 0)),  # z=0, normal -z
        ((0, 0, 1), (1, 0, 0), (0, 1, 0)),  # z=1, normal +z
        ((0, 0, 0), (1, 0, 0), (0, 0, 1)),  # y=0, normal -y
        ((0, 1, 0), (0, 0, 1), (1, 0, 0)),  # y=1, normal +y
        ((0, 0, 0), (0, 0, 1), (0, 1, 0)),  # x=0, normal -x
        ((1, 0, 0), (0, 1, 0), (0, 0, 1)),  # x=1, normal +x
    ]
    for o, au, av in sides:
        P = np.asarray(o, float) + u[:, None] * np.asarray(au, float) + v[:, None] * np.asarray(av, float)
        verts.append(P)
        faces.append(Fg + off)
        off += P.shape[0]
    V = np.vstack(verts)
    F = np.vstack(faces)
    # Weld the duplicated seam vertices.
    key = np.round(V * n).astype(np.int64)
    _, first, inv = np.unique(key, axis=0, return_index=True, return_inverse=True)
    V = V[first] * size
    F = inv.ravel()[F]
    return V, F


def tetrahedron() -> tuple[np.ndarray, np.ndarray]:
    """A regular-ish closed tetrahedron with outward normals."""
    V = np.array([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]], dtype=np.float64)
    F = np.array([[0, 1, 2], [0, 3, 1], [0, 2, 3], [1, 3, 2]], dtype=np.int64)
    return V, F


def rotation(axis=(1.0, 2.0, 3.0), angle: float = 0.7) -> np.ndarray:
    """A 3x3 rotation matrix (Rodrigues)."""
    k = np.asarray(axis, float)
    k = k / np.linalg.norm(k)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def filter_bank(V, F):
    """The filter bank of a generated mesh (one-ring neighbourhood, its own context)."""
    from meshlab_rnn.geometry import MeshContext
    from meshlab_rnn.normal_filters import FilterBank

    return FilterBank(V, MeshContext(F, V.shape[0]))


def normal_mae(N, Nc) -> float:
    """Mean angular error of face normals ``N`` against ``Nc`` (degrees)."""
    from meshlab_rnn.metrics import normal_angular_errors

    return float(normal_angular_errors(N, Nc).mean())


def noisy_normals(N: np.ndarray, sigma: float, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    M = N + sigma * rng.standard_normal(N.shape)
    return M / np.linalg.norm(M, axis=1, keepdims=True)


@pytest.fixture
def sphere():
    return icosphere(3)


@pytest.fixture
def plane():
    return grid(12)


@pytest.fixture
def cube():
    return box(6)


@pytest.fixture
def shared_dir():
    if not (SHARED / "data" / "manifest.json").is_file():
        pytest.skip(f"shared data not found at {SHARED}")
    return SHARED
