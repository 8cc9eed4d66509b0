"""A per-face mixture of the specialist cascades: every face gets both predictions and a learned gate.

A per-mesh choice between the organic and the CAD specialist is too coarse:
real mechanical parts are curved faces and fillets meeting at creases, and a
router that reads one mesh-level histogram sends them, with full confidence,
to the wrong specialist. Real objects mix the two regimes on one surface
anyway. :class:`FaceGate` decides per face instead: it reads where the two
specialists' outputs disagree and how each looks locally (a CAD output is
piecewise flat, an organic one is smooth), next to the mesh-level routing
features, and gives each face a weight ``p`` for the CAD specialist. The
weights are smoothed over the surface (the regime is regional, not a
per-triangle coin toss), the normals are blended,
``n = normalise(p n_cad + (1 - p) n_organic)``, and one vertex update makes
the mesh.

The gate is a scikit-learn ``LogisticRegression`` fitted on faces of training
meshes, each face labelled by which specialist is closer to the truth and
weighted by how much closer (so the faces where the choice matters decide),
every mesh weighing the same. It is stored as plain arrays: inference needs
numpy and scipy only.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from sklearn.base import BaseEstimator
from sklearn.exceptions import NotFittedError

from .geometry import MeshContext
from .validation import MeshValidationError

__all__ = ["GATE_FEATURES", "gate_features", "smooth_on_faces", "FaceGate"]

#: Names of the per-face gate features (the mesh-level routing features follow them).
GATE_FEATURES = (
    "log angle between the specialists' normals",
    "log roughness of the CAD specialist's normals (mean angle to edge neighbours)",
    "log roughness of the organic specialist's normals",
    "log crease strength of the CAD normals (max angle to edge neighbours)",
    "log angle between the noisy and the CAD normals",
    "log angle between the noisy and the organic normals",
    "log10 face count",
    "boundary edge fraction of the mesh",
)
#: Rounds of neighbour averaging of the gate's logits.
SMOOTHING_ROUNDS = 4


def _angle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", a, b), -1.0, 1.0)))


def _adjacency(ctx: MeshContext) -> sp.csr_matrix:
    pairs = ctx.edge_adjacent_pairs
    m = ctx.n_faces
    if pairs.shape[0] == 0:
        return sp.csr_matrix((m, m))
    i, j = pairs[:, 0], pairs[:, 1]
    A = sp.coo_matrix((np.ones(2 * i.size), (np.concatenate([i, j]), np.concatenate([j, i]))), shape=(m, m))
    return A.tocsr()


def _neighbour_stats(N: np.ndarray, ctx: MeshContext) -> tuple[np.ndarray, np.ndarray]:
    """Per face: mean and max angle (degrees) to its edge neighbours' normals."""
    pairs = ctx.edge_adjacent_pairs
    m = ctx.n_faces
    mean, mx = np.zeros(m), np.zeros(m)
    if pairs.shape[0] == 0:
        return mean, mx
    a = _angle(N[pairs[:, 0]], N[pairs[:, 1]])
    idx = np.concatenate([pairs[:, 0], pairs[:, 1]])
    aa = np.concatenate([a, a])
    cnt = np.bincount(idx, minlength=m)
    mean = np.bincount(idx, weights=aa, minlength=m) / np.maximum(cnt, 1)
    np.maximum.at(mx, idx, aa)
    return mean, mx


def gate_features(ctx: MeshContext, N_noisy, N_organic, N_cad, route) -> np.ndarray:
    """Per-face features of the gate, shape (m, len(GATE_FEATURES) + len(route)).

    Parameters
    ----------
    ctx : MeshContext
        The mesh's topology.
    N_noisy, N_organic, N_cad : numpy.ndarray, shape (m, 3)
        Unit face normals of the noisy mesh and of the two specialists' last stages.
    route : numpy.ndarray, shape (k,)
        The mesh-level routing features (:func:`meshlab_rnn.routing.route_features`).

    Returns
    -------
    numpy.ndarray, shape (m, len(GATE_FEATURES) + k)
    """
    m = ctx.n_faces
    rough_c, crease_c = _neighbour_stats(N_cad, ctx)
    rough_o, _ = _neighbour_stats(N_organic, ctx)
    boundary = _boundary_fraction(ctx)
    local = np.stack([
        np.log1p(_angle(N_cad, N_organic)),
        np.log1p(rough_c),
        np.log1p(rough_o),
        np.log1p(crease_c),
        np.log1p(_angle(N_noisy, N_cad)),
        np.log1p(_angle(N_noisy, N_organic)),
        np.full(m, np.log10(max(m, 1))),
        np.full(m, boundary),
    ], axis=1)
    return np.hstack([local, np.broadcast_to(np.asarray(route, dtype=np.float64), (m, len(route)))])


def _boundary_fraction(ctx: MeshContext) -> float:
    # a manifold interior edge is one edge-adjacent pair; a boundary edge is none (open scans)
    n_edges = ctx.edges.shape[0]
    return float(max(n_edges - ctx.edge_adjacent_pairs.shape[0], 0) / max(n_edges, 1))


def smooth_on_faces(x: np.ndarray, ctx: MeshContext, rounds: int = SMOOTHING_ROUNDS) -> np.ndarray:
    """``x`` (m,) averaged with its edge neighbours ``rounds`` times (each face counts once itself)."""
    if rounds <= 0:
        return x
    A = _adjacency(ctx) + sp.identity(ctx.n_faces, format="csr")
    deg = np.asarray(A.sum(axis=1)).ravel()
    out = x
    for _ in range(rounds):
        out = (A @ out) / deg
    return out


class FaceGate(BaseEstimator):
    """Per-face weight of the CAD specialist in the mixture (logistic regression, numpy inference).

    Parameters
    ----------
    C : float
        Inverse regularisation strength.
    rounds : int
        Rounds of neighbour averaging of the logits at inference.

    Attributes
    ----------
    mean_, scale_ : numpy.ndarray, shape (k,)
        Feature standardisation.
    coef_ : numpy.ndarray, shape (k,)
    intercept_ : float
    """

    def __init__(self, *, C: float = 1.0, rounds: int = SMOOTHING_ROUNDS):
        self.C = C
        self.rounds = rounds

    def fit(self, X, y, sample_weight=None) -> "FaceGate":
        """Fit on per-face features, labels (1: the CAD specialist is closer) and weights.

        Parameters
        ----------
        X : array_like, shape (n_faces, k)
        y : array_like of {0, 1}, shape (n_faces,)
        sample_weight : array_like, shape (n_faces,), optional

        Returns
        -------
        self

        Raises
        ------
        MeshValidationError
            On mismatched shapes, non-finite values or a single class.
        """
        from sklearn.linear_model import LogisticRegression

        X = np.asarray(X, dtype=np.float64)
        y = np.asarray(y).astype(int)
        if X.ndim != 2 or X.shape[0] != y.shape[0]:
            raise MeshValidationError(f"X must have shape (len(y), k), got {X.shape} for {y.shape[0]} labels")
        if not np.isfinite(X).all():
            raise MeshValidationError("X has NaN or inf values")
        if np.unique(y).size < 2:
            raise MeshValidationError("y must hold both classes")
        self.mean_ = X.mean(axis=0)
        sd = X.std(axis=0)
        self.scale_ = np.where(sd > 1e-12, sd, 1.0)
        clf = LogisticRegression(C=self.C, max_iter=2000).fit((X - self.mean_) / self.scale_, y, sample_weight=sample_weight)
        self.coef_ = clf.coef_[0].astype(np.float64)
        self.intercept_ = float(clf.intercept_[0])
        return self

    def _check_fitted(self):
        if not hasattr(self, "coef_"):
            raise NotFittedError("This FaceGate is not fitted yet.")

    def logits(self, X) -> np.ndarray:
        """Raw per-face logits, shape (n,), numpy only."""
        self._check_fitted()
        return ((np.asarray(X, dtype=np.float64) - self.mean_) / self.scale_) @ self.coef_ + self.intercept_

    def weights(self, X, ctx: MeshContext) -> np.ndarray:
        """Per-face CAD weights in [0, 1], shape (m,): the logits smoothed over the surface, then the sigmoid."""
        z = smooth_on_faces(self.logits(X), ctx, int(self.rounds))
        return 1.0 / (1.0 + np.exp(-np.clip(z, -60, 60)))

    def to_arrays(self, prefix: str = "gate_") -> dict:
        self._check_fitted()
        return {f"{prefix}mean": self.mean_, f"{prefix}scale": self.scale_, f"{prefix}coef": self.coef_,
                f"{prefix}intercept": np.array([self.intercept_])}

    @classmethod
    def from_arrays(cls, arrays: dict, *, C: float = 1.0, rounds: int = SMOOTHING_ROUNDS, n_features: int,
                    prefix: str = "gate_") -> "FaceGate":
        from .cascade import ModelError

        g = cls(C=C, rounds=rounds)
        g.mean_ = np.asarray(arrays[f"{prefix}mean"], dtype=np.float64)
        g.scale_ = np.asarray(arrays[f"{prefix}scale"], dtype=np.float64)
        g.coef_ = np.asarray(arrays[f"{prefix}coef"], dtype=np.float64)
        g.intercept_ = float(np.asarray(arrays[f"{prefix}intercept"]).ravel()[0])
        if any(a.shape != (n_features,) for a in (g.mean_, g.scale_, g.coef_)):
            raise ModelError("gate arrays do not match the gate's feature count")
        if not all(np.isfinite(a).all() for a in (g.mean_, g.scale_, g.coef_)) or not np.isfinite(g.intercept_):
            raise ModelError("gate arrays hold NaN or inf")
        return g
