"""Implicit, screened, feature-aware diffusion of face normals: long reach for one linear solve (issue 30).

The descriptors' explicit filters (Eq 3-5) average over a one-ring and are iterated: ``k``
passes diffuse about ``sqrt(k)`` rings, so a reach of 16 edges costs some 256 passes. Real
scanner error is correlated over 8-32 edges. One implicit step of the same diffusion reaches
as far for the price of a sparse solve::

    (D + t L) X = D N,    L = D - W,    D = diag(sum_j w_ij)

with ``W`` the filter bank's spatial weights, symmetrised, times a range term on the
differences of ``N`` itself (``sigma_r = inf``: none). ``X`` minimises
``sum_i d_i |x_i - n_i|^2 + t/2 sum_ij w_ij |x_i - x_j|^2``: the normals are held to their
input (screened) while their differences across the neighbourhood are penalised, less so
across a feature, where the range weight is small. Its reach grows with ``sqrt(t)``, and
conjugate gradients converge in about 4-5 ``sqrt(t)`` iterations (``benchmarks/reach.py``
measures both: at t = 2048, half the error of noise correlated over 16 edges is removed).
"""

from __future__ import annotations

import math

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import cg

from .geometry import normalize_rows
from .normal_filters import FilterBank
from .validation import MeshValidationError, check_face_vectors, check_positive

__all__ = ["implicit_diffusion", "diffusion_system"]

_CHUNK = 1 << 20  # neighbourhood entries per chunk of the range weights


def diffusion_system(bank: FilterBank, N: np.ndarray, *, t: float, sigma_s: float = 1.0,
                     sigma_r: float = math.inf) -> tuple[sp.csr_matrix, np.ndarray]:
    """The matrix ``(1 + t) D - t W`` and the degrees ``d`` of :func:`implicit_diffusion`'s system.

    Parameters
    ----------
    bank : FilterBank
        The mesh's neighbourhood and spatial weights.
    N : numpy.ndarray, shape (m, 3)
        Unit face normals; their differences give the range weights.
    t : float
        Diffusion time (> 0).
    sigma_s : float
        Spatial sigma, relative to the mesh scale.
    sigma_r : float
        Range sigma on normal differences; ``math.inf`` for none.

    Returns
    -------
    A : scipy.sparse.csr_matrix, shape (m, m)
        Symmetric positive definite where every face has a neighbour of positive weight.
    d : numpy.ndarray, shape (m,)
        The weighted degrees (zero for a face without one).
    """
    w = bank.spatial(sigma_s).astype(np.float64)
    if not math.isinf(sigma_r):
        rows, cols = bank.rows, bank.indices
        for a in range(0, w.size, _CHUNK):  # by entry chunks: two (nnz, 3) gathers are 0.6 GB at 1M faces
            d = N[rows[a : a + _CHUNK]] - N[cols[a : a + _CHUNK]]
            w[a : a + _CHUNK] *= np.exp(np.einsum("ij,ij->i", d, d) * (-0.5 / max(sigma_r, 1e-150) ** 2))
    m = bank.context.n_faces
    Wa = sp.csr_matrix((w, bank.indices, bank.indptr), shape=(m, m))
    W = ((Wa + Wa.T) * 0.5).tocsr()
    W.setdiag(0.0)  # a face's weight with itself has no difference to penalise
    W.eliminate_zeros()
    d = np.asarray(W.sum(axis=1)).ravel()
    return (sp.diags((1.0 + t) * d) - t * W).tocsr(), d


def implicit_diffusion(bank: FilterBank, N, *, t: float, sigma_s: float = 1.0, sigma_r: float = math.inf,
                       rtol: float = 1e-4, max_iterations: int = 1000, info: dict | None = None) -> np.ndarray:
    """Face normals after one implicit step of screened diffusion of time ``t``.

    Parameters
    ----------
    bank : FilterBank
        The mesh's neighbourhood and spatial weights (:meth:`FilterBank.for_mesh`).
    N : array_like, shape (m, 3)
        Face normals (renormalised here); also the range term's guide.
    t : float
        Diffusion time (> 0); the reach grows with ``sqrt(t)``.
    sigma_s : float
        Spatial sigma, relative to the mesh scale.
    sigma_r : float
        Range sigma on normal differences (> 0); ``math.inf`` for the purely spatial diffusion.
    rtol : float
        Relative residual at which conjugate gradients stop (each coordinate).
    max_iterations : int
        Conjugate-gradient iterations at most, per coordinate.
    info : dict, optional
        Receives ``iterations`` (the largest count of the three coordinates) and ``converged``.

    Returns
    -------
    numpy.ndarray, shape (m, 3), float64
        Unit normals; a face whose result vanishes, or that has no weighted neighbour, keeps its input.

    Raises
    ------
    MeshValidationError
        If ``N`` is not an (m, 3) finite array or ``t``, ``sigma_s``, ``sigma_r`` are not positive.
    """
    N = normalize_rows(check_face_vectors(N, bank.context.n_faces, name="N"))[0]
    t = check_positive(t, "t")
    sigma_s = check_positive(sigma_s, "sigma_s")
    if not (isinstance(sigma_r, (int, float)) and sigma_r > 0):
        raise MeshValidationError(f"sigma_r must be > 0 (math.inf for no range term), got {sigma_r!r}")
    A, d = diffusion_system(bank, N, t=t, sigma_s=sigma_s, sigma_r=sigma_r)
    alone = d <= 0
    if alone.any():  # no neighbour of positive weight: the row would be zero; hold the face instead
        A = A + sp.diags(alone.astype(np.float64))
    diag = A.diagonal()
    M = sp.diags(1.0 / diag)  # Jacobi: the degrees differ by orders of magnitude with the face areas
    rhs = N * np.where(alone, 1.0, d)[:, None]
    X = np.empty_like(N)
    its, ok = 0, True
    for k in range(3):
        count = [0]

        def step(_x, count=count):
            count[0] += 1

        X[:, k], flag = cg(A, rhs[:, k], x0=N[:, k], rtol=rtol, atol=0.0, maxiter=max_iterations, M=M, callback=step)
        its, ok = max(its, count[0]), ok and flag == 0
    X, valid = normalize_rows(X)
    X[~valid] = N[~valid]
    if info is not None:
        info.update(iterations=its, converged=ok)
    return X
