"""The Eq 9-10 RNN: numpy inference against the torch forward pass, the estimator contract."""

from __future__ import annotations

import numpy as np
import pytest
from meshlab_rnn import NotFittedError

from meshlab_rnn.regression import RNNRegressor, rnn_forward
from meshlab_rnn.validation import MeshValidationError

torch = pytest.importorskip("torch")


def _data(n=600, L=4, seed=0):
    rng = np.random.default_rng(seed)
    y = rng.standard_normal((n, 3))
    y /= np.linalg.norm(y, axis=1, keepdims=True)
    X = np.concatenate([y + 0.2 * rng.standard_normal((n, 3)) for _ in range(L)], axis=1)
    return X, y


@pytest.mark.parametrize("reading", ["full", "scales"])
def test_numpy_matches_torch(reading):
    from meshlab_rnn.regression import _TorchRNN

    X, _ = _data()
    torch.manual_seed(0)
    d_in = X.shape[1] if reading == "full" else 3
    net = _TorchRNN(d_in, 10, reading, 3)
    with torch.no_grad():
        for p in net.parameters():
            p.copy_(torch.randn_like(p))
        ref = net.double()(torch.as_tensor(X)).numpy()
    w = net.numpy_weights()
    out = rnn_forward(X, w["U"], w["W"], w["b"], w["V"], reading=reading, steps=3)
    np.testing.assert_allclose(out, ref, atol=1e-6)


def test_forward_hand_computed():
    # One hidden unit, one step per scale, known weights: s1 = tanh(u.x1 + b), s2 = tanh(u.x2 + w s1 + b).
    U = np.array([[1.0, 0.0, 0.0]])
    W = np.array([[0.5]])
    b = np.array([0.1])
    V = np.array([[1.0], [0.0], [0.0]])
    X = np.array([[0.2, 0, 0, 0.4, 0, 0]])
    s1 = np.tanh(0.2 + 0.1)
    s2 = np.tanh(0.4 + 0.5 * (s1 + 0.0) + 0.1)
    out = rnn_forward(X, U, W, b, V, reading="scales", steps=0)
    np.testing.assert_allclose(out, [[s2, 0, 0]])
    # "full": the same W feeds s_{t-1} and s_{t-2}.
    X3 = np.array([[0.3, 0.0, 0.0]])
    a1 = np.tanh(0.3 + 0.1)
    a2 = np.tanh(0.3 + 0.5 * a1 + 0.1)
    a3 = np.tanh(0.3 + 0.5 * (a2 + a1) + 0.1)
    np.testing.assert_allclose(rnn_forward(X3, U, W, b, V, reading="full", steps=3), [[a3, 0, 0]])


@pytest.mark.parametrize("reading", ["full", "scales"])
def test_fit_learns_and_predicts_unit_normals(reading):
    X, y = _data(2000)
    est = RNNRegressor(reading=reading, max_epochs=30, random_state=0)
    assert est.fit(X, y) is est
    p = est.predict(X)
    np.testing.assert_allclose(np.linalg.norm(p, axis=1), 1.0, atol=1e-9)
    noisy = np.degrees(np.arccos(np.clip((X[:, :3] * y).sum(1) / np.linalg.norm(X[:, :3], axis=1), -1, 1))).mean()
    assert est.training_record_["test_mae_deg"] < 0.8 * noisy
    assert est.training_record_["best_epoch"] <= est.training_record_["epochs"]


def test_early_stopping_stops_before_max_epochs():
    X, y = _data(400)
    est = RNNRegressor(max_epochs=500, patience=1, random_state=0).fit(X, y)
    assert est.training_record_["epochs"] < 500


def test_not_fitted_and_bad_input():
    with pytest.raises(NotFittedError):
        RNNRegressor().predict(np.zeros((2, 6)))
    X, y = _data(100)
    with pytest.raises(MeshValidationError):
        RNNRegressor(reading="sideways").fit(X, y)
    with pytest.raises(MeshValidationError):
        RNNRegressor().fit(X[:, :4], y)
    with pytest.raises(MeshValidationError):
        RNNRegressor().fit(X, y[:-1])
    Xn = X.copy()
    Xn[0, 0] = np.nan
    with pytest.raises(MeshValidationError):
        RNNRegressor().fit(Xn, y)
    est = RNNRegressor(max_epochs=1).fit(X, y)
    with pytest.raises(MeshValidationError):
        est.predict(X[:, :6])


def test_from_weights_checks_shapes():
    w = {"U": np.zeros((10, 6)), "W": np.zeros((10, 10)), "b": np.zeros(10), "V": np.zeros((3, 10))}
    est = RNNRegressor.from_weights(w, n_features_in=6)
    assert est.predict(np.ones((2, 6))).shape == (2, 3)  # zero output falls back to +z, never NaN
    with pytest.raises(MeshValidationError):
        RNNRegressor.from_weights({**w, "W": np.zeros((9, 9))}, n_features_in=6)


def test_fit_leaves_torchs_global_generator_alone_and_is_deterministic_per_seed():
    # Issue 19: fit reseeded torch's global random generator (torch.manual_seed).
    X, y = _data(n=300)
    torch.manual_seed(1234)
    state = torch.get_rng_state()
    a = RNNRegressor(hidden=6, max_epochs=3, random_state=7).fit(X, y)
    assert torch.equal(torch.get_rng_state(), state)  # neither reseeded nor advanced
    torch.manual_seed(99)  # another global state: the same seed still gives the same network
    b = RNNRegressor(hidden=6, max_epochs=3, random_state=7).fit(X, y)
    c = RNNRegressor(hidden=6, max_epochs=3, random_state=8).fit(X, y)
    for k in a.weights_:
        np.testing.assert_array_equal(a.weights_[k], b.weights_[k])
    assert not np.array_equal(a.weights_["U"], c.weights_["U"])


def test_network_initialisation_is_torchs_linear_with_an_orthogonal_feedback():
    from meshlab_rnn.regression import _TorchRNN

    g = torch.Generator().manual_seed(0)
    net = _TorchRNN(12, 10, "full", 3, generator=g)
    U, b, W, V = net.U.weight, net.U.bias, net.W.weight, net.V.weight
    bound = 1 / np.sqrt(12)  # kaiming_uniform(a=sqrt 5) = U(-1/sqrt(fan_in), 1/sqrt(fan_in))
    assert U.abs().max() <= bound and b.abs().max() <= bound and V.abs().max() <= 1 / np.sqrt(10)
    assert U.std() > 0.4 * bound  # drawn, not zero (a uniform's std is 0.577 of its bound)
    np.testing.assert_allclose((W @ W.T).detach().numpy(), 0.25 * np.eye(10), atol=1e-5)  # gain 0.5
