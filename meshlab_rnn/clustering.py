"""Face clustering (paper Eq 11): k-means on descriptors, nearest centre at inference.

Fitting uses scikit-learn's ``KMeans``; prediction is a plain nearest-centre
search in numpy, so a loaded model needs only its stored centres.
"""

from __future__ import annotations

import numpy as np

from ._estimator import Estimator
from .validation import MeshValidationError, check_features, check_int

__all__ = ["FaceClusterer"]


class FaceClusterer(Estimator):
    """k-means over face descriptors.

    Parameters
    ----------
    n_clusters : int
        Number of clusters (paper: 4).
    max_samples : int
        k-means is fitted on at most this many randomly chosen descriptors.
    n_init : int
        k-means restarts.
    random_state : int or None
        Seed for subsampling and k-means.

    Attributes
    ----------
    cluster_centers_ : numpy.ndarray, shape (n_clusters, d)
    """

    _fitted_attribute = "cluster_centers_"
    _not_fitted_message = "This FaceClusterer is not fitted yet; call fit first."

    def __init__(self, *, n_clusters: int = 4, max_samples: int = 200_000, n_init: int = 3, random_state=None):
        self.n_clusters = n_clusters
        self.max_samples = max_samples
        self.n_init = n_init
        self.random_state = random_state

    def fit(self, X) -> "FaceClusterer":
        """Fit k-means on descriptors ``X (N, d)``; returns self.

        Raises
        ------
        MeshValidationError
            On invalid data, or fewer samples than clusters.
        """
        from sklearn.cluster import KMeans

        k = check_int(self.n_clusters, "n_clusters", minimum=1)
        check_int(self.max_samples, "max_samples", minimum=1)
        X = check_features(X)
        if X.shape[0] < k:
            raise MeshValidationError(f"X has {X.shape[0]} samples, fewer than n_clusters={k}")
        rng = np.random.default_rng(self.random_state)
        if X.shape[0] > self.max_samples:
            X = X[rng.choice(X.shape[0], self.max_samples, replace=False)]
        km = KMeans(n_clusters=k, n_init=self.n_init, random_state=int(rng.integers(2**31))).fit(X)
        self.cluster_centers_ = km.cluster_centers_.astype(np.float64)
        self.n_features_in_ = X.shape[1]
        return self

    def predict(self, X) -> np.ndarray:
        """Index of the nearest centre for each row of ``X`` (Eq 11), shape (N,).

        Raises
        ------
        meshlab_rnn.NotFittedError
            Before :meth:`fit`.
        MeshValidationError
            On invalid data or a feature count that differs from the fit.
        """
        self._check_fitted()
        return self.nearest(check_features(X, n_features=self.cluster_centers_.shape[1]))

    def nearest(self, X: np.ndarray) -> np.ndarray:
        """:meth:`predict` of rows already checked, ``X`` (N, d) float64: the nearest centre's index, shape (N,)."""
        # Trusted (N, d) float64 rows (the cascade validates once, at its entry).
        C = self.cluster_centers_
        # |x - c|^2 = |x|^2 - 2 x.c + |c|^2; |x|^2 is the same for every centre.
        d = (C**2).sum(axis=1)[None, :] - 2.0 * X @ C.T
        return np.argmin(d, axis=1)

    @classmethod
    def from_centers(cls, centers, **params) -> "FaceClusterer":
        """Rebuild a fitted clusterer from stored centres."""
        est = cls(**params)
        C = np.asarray(centers, dtype=np.float64)
        if C.ndim != 2 or C.shape[0] < 1 or not np.isfinite(C).all():
            raise MeshValidationError(f"centres must be a finite (k, d) array, got shape {C.shape}")
        est.cluster_centers_ = C
        est.n_clusters = C.shape[0]
        est.n_features_in_ = C.shape[1]
        return est
