"""Vertex update: move vertices to match target face normals (paper Eq 13, Sun et al. 2007).

Eq 13 reads, for vertex ``i`` with incident faces ``F_i``::

    v_i <- v_i + 1 / (3 |F_i|) * sum_{k in F_i} sum_{(i,j) in edges of f_k} n_k (n_k . (v_j - v_i))

For the two edges of face ``k`` at vertex ``i``, ``v_j1 + v_j2 - 2 v_i = 3 (c_k - v_i)``
with ``c_k`` the centroid, so the update is the mean over incident faces of
``n_k (n_k . (c_k - v_i))``: each vertex moves towards the planes through the
face centroids with the target normals. That is what is computed here, with
``bincount`` instead of a loop over faces.
"""

from __future__ import annotations

import numpy as np

from .geometry import MeshContext
from .validation import check_face_vectors, check_int

__all__ = ["update_vertices"]


def update_vertices(V, F, normals, *, iterations: int = 10, context: MeshContext | None = None) -> np.ndarray:
    """Iterate Eq 13 to fit the mesh to the given face normals.

    Parameters
    ----------
    V : array_like, shape (n, 3)
        Starting vertex positions.
    F : array_like, shape (m, 3)
        Triangle indices.
    normals : array_like, shape (m, 3)
        Target unit face normals (rows of zeros leave their face without effect).
    iterations : int
        Number of iterations; 0 returns a copy of ``V``.
    context : MeshContext, optional
        Cached topology of ``F``.

    Returns
    -------
    numpy.ndarray, shape (n, 3), float64
        New vertex positions; ``V`` is not modified. Vertices without faces stay put.

    Raises
    ------
    MeshValidationError
        On invalid arrays or a negative ``iterations``.
    """
    ctx = MeshContext.ensure(V, F, context)
    X = np.array(ctx.check_vertices(V), dtype=np.float64, copy=True)
    Nt = check_face_vectors(normals, ctx.n_faces, name="normals")
    iterations = check_int(iterations, "iterations")
    if iterations == 0:
        return X
    # With fixed normals, sum_k n_k (n_k . (c_k - v_i)) = b_i - M_i v_i, where
    # M_i = sum_k n_k n_k^T is fixed and b_i = sum_k n_k (n_k . c_k) is one
    # sparse product per iteration (k runs over the faces of vertex i).
    A = ctx.face_vertex.T.tocsr()  # (n, m) vertex-face incidence
    count = np.maximum(ctx.vertex_face_count, 1).astype(np.float64)[:, None]
    outer = (Nt[:, :, None] * Nt[:, None, :]).reshape(-1, 9)
    M = np.asarray(A @ outer).reshape(-1, 3, 3)
    F = ctx.F
    for _ in range(iterations):
        C = (X[F[:, 0]] + X[F[:, 1]] + X[F[:, 2]]) / 3.0
        b = A @ (Nt * np.einsum("ij,ij->i", Nt, C)[:, None])
        X += (b - np.einsum("nij,nj->ni", M, X)) / count
    return X
