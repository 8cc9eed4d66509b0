"""The per-cluster recurrent regressor (paper Eq 8-10).

For a descriptor ``D`` the network runs ``T`` steps of::

    s_t = tanh(U x_t + W s_{t-1} + W s_{t-2} + b),   s_0 = s_{-1} = 0     (Eq 10)
    R(D) = V s_T                                                          (Eq 9)

with ``N_r`` hidden tanh units, the *same* ``W`` on both delayed states, and a
linear output. What a time step is, is ambiguous in the paper; two readings
are implemented:

- ``reading="full"`` (faithful to ``U in R^{3L}``): every step sees the whole
  descriptor, ``x_t = D`` for ``t = 1..T``.
- ``reading="scales"``: one step per filter scale, ``x_t`` the t-th 3-vector
  of the descriptor, so ``T = L`` and ``U in R^3``.

Training (Eq 8) minimises ``sum ||norm(R(D_i)) - n_i||^2 + mu ||theta||^2``
with torch, stopping when the validation error rises. Inference is numpy only:
torch is imported only inside :meth:`RNNRegressor.fit`.
"""

from __future__ import annotations

import logging
import math

import numpy as np

from ._estimator import Estimator
from .geometry import normalize_rows
from .validation import MeshValidationError, check_features, check_int, check_nonnegative, check_positive

__all__ = ["RNNRegressor", "rnn_forward", "READINGS"]

log = logging.getLogger(__name__)

READINGS = ("full", "scales")
#: The network and training hyper-parameters a cascade passes to each cluster's regressor.
NETWORK_PARAMS = ("hidden", "steps", "reading", "mu", "loss", "residual", "max_epochs", "batch_size", "learning_rate", "patience")
LOSSES = ("squared", "norm")
WEIGHT_NAMES = ("U", "W", "b", "V")


def _sequence(X: np.ndarray, reading: str, steps: int):
    if reading == "full":
        return [X] * steps
    return [X[:, 3 * t : 3 * t + 3] for t in range(X.shape[1] // 3)]


def rnn_forward(
    X: np.ndarray,
    U: np.ndarray,
    W: np.ndarray,
    b: np.ndarray,
    V: np.ndarray,
    *,
    reading: str,
    steps: int,
    residual: bool = False,
):
    """Numpy forward pass of Eq 9-10 (before normalisation).

    Parameters
    ----------
    X : numpy.ndarray, shape (N, 3L)
        Descriptors.
    U : numpy.ndarray, shape (N_r, d)
        Input weights; ``d = 3L`` for ``reading="full"``, 3 for ``"scales"``.
    W : numpy.ndarray, shape (N_r, N_r)
        Shared feedback weights for ``s_{t-1}`` and ``s_{t-2}``.
    b : numpy.ndarray, shape (N_r,)
    V : numpy.ndarray, shape (3, N_r)
        Linear output weights.
    reading : {"full", "scales"}
    steps : int
        T for ``reading="full"`` (ignored for ``"scales"``, where T = L).
    residual : bool
        Add the frame's z axis ``(0, 0, 1)`` to the output (see :class:`RNNRegressor`).

    Returns
    -------
    numpy.ndarray, shape (N, 3)
        ``R(D)``, not normalised.
    """
    X = np.asarray(X, dtype=np.float64)
    s1 = np.zeros((X.shape[0], U.shape[0]))
    s2 = np.zeros_like(s1)
    seq = _sequence(X, reading, steps)
    # "full" reads the same descriptor at every step: its input term is computed once.
    inputs = [seq[0] @ U.T] * len(seq) if reading == "full" else (x @ U.T for x in seq)
    for xu in inputs:
        s = np.tanh(xu + (s1 + s2) @ W.T + b)
        s2, s1 = s1, s
    out = s1 @ V.T
    if residual:
        out[:, 2] += 1.0
    return out


class RNNRegressor(Estimator):
    """Recurrent normal regressor of one cluster (Eq 8-10).

    Parameters
    ----------
    hidden : int
        N_r, the number of tanh units (paper: 10).
    steps : int
        T, the number of recurrent steps for ``reading="full"``.
    reading : {"full", "scales"}
        What a time step is (see the module docstring).
    mu : float
        Weight of the L2 regulariser in Eq 8 (paper: 0.05), on the summed loss.
    loss : {"squared", "norm"}
        Data term per face: ``||norm(R(D)) - n||^2`` as in Eq 8, or its square
        root ``||norm(R(D)) - n||`` (= 2 sin(angle/2)), which weighs small
        errors like the mean angular error does.
    residual : bool
        Predict ``e_z + V s_T`` instead of ``V s_T`` (Eq 9 with a fixed output
        offset): in the local frame ``e_z`` is the descriptor's reference
        normal, so a network with small weights leaves it alone, and the L2
        term of Eq 8 pulls towards "keep" rather than towards zero.
    max_epochs : int
        Upper bound on training epochs.
    batch_size : int
        Minibatch size for Adam.
    learning_rate : float
        Adam learning rate.
    patience : int
        Epochs without a validation improvement before stopping (1 stops as
        soon as the validation error rises, as in the paper).
    validation_fraction, test_fraction : float
        Shares of the samples held out for early stopping and for the reported
        test error.
    random_state : int or None
        Seed for the split, the initialisation and the batches.

    Attributes
    ----------
    weights_ : dict of numpy.ndarray
        ``U``, ``W``, ``b``, ``V`` (float64).
    n_features_in_ : int
    training_record_ : dict
        Epochs run, best epoch, train/validation/test mean angular error (deg), sample counts.
    """

    _fitted_attribute = "weights_"
    _not_fitted_message = "This RNNRegressor is not fitted yet; call fit or load a model first."

    def __init__(
        self,
        *,
        hidden: int = 10,
        steps: int = 3,
        reading: str = "full",
        mu: float = 0.05,
        loss: str = "squared",
        residual: bool = False,
        max_epochs: int = 60,
        batch_size: int = 1024,
        learning_rate: float = 1e-2,
        patience: int = 3,
        validation_fraction: float = 0.15,
        test_fraction: float = 0.1,
        random_state: int | None = None,
    ):
        self.hidden = hidden
        self.steps = steps
        self.reading = reading
        self.mu = mu
        self.loss = loss
        self.residual = residual
        self.max_epochs = max_epochs
        self.batch_size = batch_size
        self.learning_rate = learning_rate
        self.patience = patience
        self.validation_fraction = validation_fraction
        self.test_fraction = test_fraction
        self.random_state = random_state

    # -- validation ------------------------------------------------------
    def check_params(self):
        """Check every hyper-parameter (the cascade checks its regressors' with it).

        Raises
        ------
        MeshValidationError
            Naming the first bad parameter.
        """
        check_int(self.hidden, "hidden", minimum=1)
        check_int(self.steps, "steps", minimum=1)
        if self.reading not in READINGS:
            raise MeshValidationError(f"reading must be one of {READINGS}, got {self.reading!r}")
        check_nonnegative(self.mu, "mu")
        if self.loss not in LOSSES:
            raise MeshValidationError(f"loss must be one of {LOSSES}, got {self.loss!r}")
        check_int(self.max_epochs, "max_epochs", minimum=1)
        check_int(self.batch_size, "batch_size", minimum=1)
        check_positive(self.learning_rate, "learning_rate")
        check_int(self.patience, "patience", minimum=1)
        for name in ("validation_fraction", "test_fraction"):
            v = check_nonnegative(getattr(self, name), name)
            if v >= 0.5:
                raise MeshValidationError(f"{name} must be < 0.5, got {v}")

    # -- fit ---------------------------------------------------------------
    def fit(self, X, y) -> "RNNRegressor":
        """Train on descriptors ``X (N, 3L)`` and target unit normals ``y (N, 3)``.

        Returns
        -------
        self

        Raises
        ------
        MeshValidationError
            On invalid data or hyper-parameters.
        ImportError
            If torch is not installed (training needs the ``train`` extra).
        """
        import torch

        self.check_params()
        X = check_features(X, multiple_of=3)
        y = np.asarray(y, dtype=np.float64)
        if y.shape != (X.shape[0], 3) or not np.isfinite(y).all():
            raise MeshValidationError(f"y must be finite with shape ({X.shape[0]}, 3), got shape {y.shape}")
        y = normalize_rows(y)[0]
        rng = np.random.default_rng(self.random_state)
        n = X.shape[0]
        perm = rng.permutation(n)
        n_val = int(round(self.validation_fraction * n)) if n >= 10 else 0
        n_test = int(round(self.test_fraction * n)) if n >= 10 else 0
        val, test, train = perm[:n_val], perm[n_val : n_val + n_test], perm[n_val + n_test :]

        # A local generator: the caller's global torch random state is neither reseeded nor advanced.
        gen = torch.Generator().manual_seed(int(rng.integers(2**31)))
        d_in = X.shape[1] if self.reading == "full" else 3
        model = _TorchRNN(d_in, self.hidden, self.reading, self.steps, bool(self.residual), generator=gen)
        opt = torch.optim.Adam(model.parameters(), lr=self.learning_rate)
        sched = torch.optim.lr_scheduler.ReduceLROnPlateau(opt, factor=0.3, patience=1)
        Xt = torch.as_tensor(X, dtype=torch.float32)
        yt = torch.as_tensor(y, dtype=torch.float32)
        n_train = len(train)
        # Eq 8 sums the data term over the training set; per sample that is mu / N_train on ||theta||^2.
        reg = self.mu / max(n_train, 1)

        def data_loss(idx):
            out = torch.nn.functional.normalize(model(Xt[idx]), dim=1, eps=1e-12)
            sq = ((out - yt[idx]) ** 2).sum(dim=1)
            return sq if self.loss == "squared" else torch.sqrt(sq + 1e-12)

        def evaluate(idx) -> float:
            if len(idx) == 0:
                return float("nan")
            with torch.no_grad():
                return float(data_loss(torch.as_tensor(idx)).mean())

        best = (np.inf, None, 0)
        bad = 0
        epoch = 0
        for epoch in range(1, self.max_epochs + 1):
            order = torch.as_tensor(rng.permutation(train))
            model.train()
            for start in range(0, n_train, self.batch_size):
                idx = order[start : start + self.batch_size]
                loss = data_loss(idx).mean() + reg * model.l2()
                opt.zero_grad()
                loss.backward()
                opt.step()
            score = evaluate(val) if n_val else evaluate(train)
            sched.step(score)
            if score < best[0] - 1e-7:
                best = (score, {k: v.detach().clone() for k, v in model.state_dict().items()}, epoch)
                bad = 0
            else:
                bad += 1
                if bad >= self.patience:
                    break
        model.load_state_dict(best[1])
        self.weights_ = model.numpy_weights()
        self.n_features_in_ = X.shape[1]

        def mae(idx):
            if len(idx) == 0:
                return None
            p = self.predict(X[idx])
            return float(np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", p, y[idx]), -1, 1))).mean())

        self.training_record_ = {
            "epochs": epoch,
            "best_epoch": best[2],
            "n_train": int(n_train),
            "n_validation": int(n_val),
            "n_test": int(n_test),
            "train_mae_deg": mae(train[: min(len(train), 20000)]),
            "validation_mae_deg": mae(val),
            "test_mae_deg": mae(test),
        }
        log.debug("RNN cluster fit: %s", self.training_record_)
        return self

    # -- inference -------------------------------------------------------
    def decision_function(self, X) -> np.ndarray:
        """``R(D)`` before normalisation, shape (N, 3)."""
        self._check_fitted()
        return self._forward(check_features(X, n_features=self.n_features_in_, multiple_of=3))

    def _forward(self, X: np.ndarray) -> np.ndarray:
        # Trusted (N, d) float64 descriptors: the cascade validates its mesh once, at its entry.
        w = self.weights_
        return rnn_forward(
            X, w["U"], w["W"], w["b"], w["V"], reading=self.reading, steps=self.steps, residual=bool(self.residual)
        )

    def predict_trusted(self, X: np.ndarray) -> np.ndarray:
        """:meth:`predict` of rows already checked (the cascade validates once, at its entry): shape (N, 3) unit."""
        out, ok = normalize_rows(self._forward(X))
        out[~ok] = (0.0, 0.0, 1.0)
        return out

    def predict(self, X) -> np.ndarray:
        """Predicted unit normals ``norm(R(D))`` (Eq 12), shape (N, 3), numpy only.

        Raises
        ------
        meshlab_rnn.NotFittedError
            Before :meth:`fit`.
        MeshValidationError
            On invalid descriptors.
        """
        self._check_fitted()
        # A zero output falls back to the frame's z axis, never NaN.
        return self.predict_trusted(check_features(X, n_features=self.n_features_in_, multiple_of=3))

    @classmethod
    def from_weights(cls, weights: dict, *, n_features_in: int, **params) -> "RNNRegressor":
        """Rebuild a fitted regressor from its weights (used when loading a model)."""
        est = cls(**params)
        w = {k: np.asarray(weights[k], dtype=np.float64) for k in WEIGHT_NAMES}
        d_in = n_features_in if est.reading == "full" else 3
        expect = {"U": (est.hidden, d_in), "W": (est.hidden, est.hidden), "b": (est.hidden,), "V": (3, est.hidden)}
        for k, shape in expect.items():
            if w[k].shape != shape:
                raise MeshValidationError(f"weight {k} has shape {w[k].shape}, expected {shape}")
            bad = int((~np.isfinite(w[k])).sum())
            if bad:
                raise MeshValidationError(f"weight {k} has {bad} NaN or inf value(s) of {w[k].size}")
        est.weights_ = w
        est.n_features_in_ = int(n_features_in)
        return est


def _torch_module():
    import torch

    class TorchRNN(torch.nn.Module):
        """The same network as :func:`rnn_forward`, in torch, for training."""

        def __init__(self, d_in: int, hidden: int, reading: str, steps: int, residual: bool = False, generator=None):
            super().__init__()
            self.reading, self.steps, self.residual = reading, steps, residual
            # Built on the meta device (no random draw), then initialised from ``generator``
            # as torch.nn.Linear would be, with W orthogonal.
            self.U = torch.nn.Linear(d_in, hidden, bias=True, device="meta")  # U x + b
            self.W = torch.nn.Linear(hidden, hidden, bias=False, device="meta")
            self.V = torch.nn.Linear(hidden, 3, bias=False, device="meta")
            self.to_empty(device="cpu")
            init = torch.nn.init
            with torch.no_grad():
                init.kaiming_uniform_(self.U.weight, a=math.sqrt(5), generator=generator)
                init.uniform_(self.U.bias, -1 / math.sqrt(d_in), 1 / math.sqrt(d_in), generator=generator)
                init.orthogonal_(self.W.weight, gain=0.5, generator=generator)
                init.kaiming_uniform_(self.V.weight, a=math.sqrt(5), generator=generator)

        def forward(self, X):
            xs = [X] * self.steps if self.reading == "full" else list(X.split(3, dim=1))
            s1 = X.new_zeros((X.shape[0], self.W.weight.shape[0]))
            s2 = s1
            for x in xs:
                s = torch.tanh(self.U(x) + self.W(s1 + s2))
                s2, s1 = s1, s
            out = self.V(s1)
            if self.residual:
                out = out + out.new_tensor([0.0, 0.0, 1.0])
            return out

        def l2(self):
            return sum((p**2).sum() for p in self.parameters())

        def numpy_weights(self) -> dict:
            return {
                "U": self.U.weight.detach().double().numpy().copy(),
                "W": self.W.weight.detach().double().numpy().copy(),
                "b": self.U.bias.detach().double().numpy().copy(),
                "V": self.V.weight.detach().double().numpy().copy(),
            }

    return TorchRNN


def _TorchRNN(d_in, hidden, reading, steps, residual=False, generator=None):  # noqa: N802 - a factory for the lazily built class
    return _torch_module()(d_in, hidden, reading, steps, residual, generator)
