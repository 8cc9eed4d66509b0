"""The light estimator base (meshlab_rnn._estimator): scikit-learn's contract without importing scikit-learn."""

import pytest
from sklearn.base import BaseEstimator, clone

import meshlab_rnn
from meshlab_rnn._estimator import Estimator, NotFittedError
from meshlab_rnn.cascade import CascadeDenoiser
from meshlab_rnn.clustering import FaceClusterer
from meshlab_rnn.gate_training import TrainableFaceGate
from meshlab_rnn.mixture import FaceGate
from meshlab_rnn.regression import RNNRegressor
from meshlab_rnn.routing import MeshRouter, RoutedDenoiser

from model_fixtures import tiny_cascade  # noqa: F401


def _routed():
    return RoutedDenoiser(experts={"organic": CascadeDenoiser(n_stages=2), "cad": CascadeDenoiser(hidden=7)},
                          router=MeshRouter(C=3.0), gate=FaceGate(hidden=8))


# One non-default setting each, so that a clone that fell back to the defaults shows.
ESTIMATORS = {
    "CascadeDenoiser": lambda: CascadeDenoiser(n_stages=2, light_below=1.5, random_state=3),
    "RNNRegressor": lambda: RNNRegressor(hidden=6, loss="norm", random_state=1),
    "FaceClusterer": lambda: FaceClusterer(n_clusters=3, random_state=2),
    "MeshRouter": lambda: MeshRouter(C=2.5),
    "FaceGate": lambda: FaceGate(hidden=5, epochs=7),
    "TrainableFaceGate": lambda: TrainableFaceGate(hidden=6, stage="first", threshold=0.1),
    "RoutedDenoiser": _routed,
}


def test_not_fitted_error_is_a_value_and_attribute_error_exported_from_the_package():
    assert meshlab_rnn.NotFittedError is NotFittedError
    assert issubclass(NotFittedError, ValueError) and issubclass(NotFittedError, AttributeError)
    from meshlab_rnn import NotFittedError as exported

    assert exported is NotFittedError
    # every learned part raises it before fit
    with pytest.raises(ValueError):
        FaceClusterer().predict([[0.0, 1.0]])
    with pytest.raises(AttributeError):
        MeshRouter().predict_proba_features([[0.0] * 16])


@pytest.mark.parametrize("name", sorted(ESTIMATORS))
def test_learned_parts_do_not_derive_from_sklearn(name):
    est = ESTIMATORS[name]()
    assert isinstance(est, Estimator) and not isinstance(est, BaseEstimator)


@pytest.mark.parametrize("name", sorted(ESTIMATORS))
def test_get_params_is_sklearns(name):
    """Known answer: the same __init__ on scikit-learn's own BaseEstimator gives the same params."""
    est = ESTIMATORS[name]()
    cls = type(est)
    twin = type("Twin", (BaseEstimator,), {"__init__": cls.__init__})(**est.get_params(deep=False))
    assert sorted(est.get_params(deep=False)) == sorted(twin.get_params(deep=False)) == cls._get_param_names()
    assert est.get_params(deep=True).keys() == twin.get_params(deep=True).keys()
    for k, v in est.get_params(deep=True).items():
        assert v is twin.get_params(deep=True)[k] or v == twin.get_params(deep=True)[k], k


@pytest.mark.parametrize("name", sorted(ESTIMATORS))
def test_clone_and_set_params_round_trip(name):
    est = ESTIMATORS[name]()
    params = est.get_params(deep=False)
    twin = clone(est)
    assert type(twin) is type(est) and twin is not est
    got = twin.get_params(deep=False)
    assert got.keys() == params.keys()
    for k, v in params.items():
        if isinstance(v, Estimator):  # nested estimators are cloned, not shared
            assert got[k] is not v and repr(got[k]) == repr(v)
        elif isinstance(v, dict):
            assert got[k] is not v and {a: repr(b) for a, b in got[k].items()} == {a: repr(b) for a, b in v.items()}
        else:
            assert got[k] == v, k
    # set_params of the defaults' values gives back the defaults, and returns self
    fresh = type(est)()
    assert fresh.set_params(**params) is fresh
    assert repr(fresh) == repr(est)
    assert type(est)().set_params().get_params(deep=False) == type(est)().get_params(deep=False)


def test_set_params_nested_and_refuses_unknown_names():
    routed = _routed()
    routed.set_params(router__C=0.5, gate__hidden=3)
    assert routed.router.C == 0.5 and routed.gate.hidden == 3
    assert routed.get_params()["router__C"] == 0.5
    with pytest.raises(ValueError, match="Invalid parameter 'n_stage' for estimator CascadeDenoiser"):
        CascadeDenoiser().set_params(n_stage=2)
    with pytest.raises(ValueError, match="Invalid parameter 'nope'"):
        routed.set_params(router__nope=1)


def test_repr_shows_the_changed_parameters_only():
    assert repr(MeshRouter()) == "MeshRouter()"
    assert repr(MeshRouter(C=2.5)) == "MeshRouter(C=2.5)"
    assert repr(CascadeDenoiser(n_stages=2, random_state=3)) == "CascadeDenoiser(n_stages=2, random_state=3)"
    assert repr(RoutedDenoiser(router=MeshRouter(C=1.0))) == "RoutedDenoiser(router=MeshRouter(C=1.0))"
    long = RoutedDenoiser(experts={f"e{i}": CascadeDenoiser(n_stages=2, hidden=i) for i in range(60)})
    assert len(repr(long)) <= 703 and "..." in repr(long)


def test_varargs_init_is_refused():
    class Bad(Estimator):
        def __init__(self, *args):
            self.args = args

    with pytest.raises(RuntimeError, match="no \\*args"):
        Bad().get_params()


def test_clone_of_a_fitted_cascade_is_unfitted_with_the_same_params(tiny_cascade):  # noqa: F811
    twin = clone(tiny_cascade)
    assert twin.get_params(deep=False).keys() == tiny_cascade.get_params(deep=False).keys()
    assert repr(twin) == repr(tiny_cascade)
    assert hasattr(tiny_cascade, "stages_") and not hasattr(twin, "stages_")
