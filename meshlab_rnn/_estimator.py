"""A light base class for the learned parts, with scikit-learn's estimator contract.

``from sklearn.base import BaseEstimator`` (or even ``import sklearn.exceptions``)
imports all of scikit-learn and ``scipy.stats``: over a second of every fresh
``meshlab-rnn apply``, for two small methods. :class:`Estimator` keeps the
contract that :func:`sklearn.base.clone`, grid searches and pipelines rely on:

- the parameters are the keyword arguments of ``__init__``, stored unchanged
  as attributes of the same name;
- :meth:`~Estimator.get_params` / :meth:`~Estimator.set_params` read them from
  the ``__init__`` signature, with ``component__param`` names for nested
  estimators, exactly as scikit-learn's ``BaseEstimator`` does;
- the ``repr`` shows the parameters that differ from their defaults.

scikit-learn is imported only where it does the work (``KMeans`` and
``LogisticRegression`` inside ``fit``).
"""

from __future__ import annotations

import inspect

__all__ = ["Estimator", "NotFittedError"]

_REPR_MAX = 700  # characters of a repr before its middle is elided, as scikit-learn's


class NotFittedError(ValueError, AttributeError):
    """An estimator was used before it was fitted (or loaded).

    Subclasses ValueError and AttributeError, as ``sklearn.exceptions.NotFittedError``
    does, so that ``except ValueError`` and ``hasattr``-style checks keep working.
    """


class Estimator:
    """Base class of the learned parts: scikit-learn's ``get_params`` / ``set_params`` contract.

    Subclasses list every parameter as a keyword of ``__init__`` (no ``*args``) and
    store it unchanged under the same attribute name; fitted state ends in ``_``.
    A subclass names the attribute its ``fit`` sets (``_fitted_attribute``) and the
    message of the :class:`NotFittedError` raised without it (``_not_fitted_message``);
    :meth:`_check_fitted` is the one check.
    """

    _fitted_attribute: str | None = None
    _not_fitted_message: str = ""

    def _check_fitted(self) -> None:
        """Raise :class:`NotFittedError` unless ``fit`` (or a load) has set ``_fitted_attribute``."""
        if not hasattr(self, self._fitted_attribute):
            raise NotFittedError(self._not_fitted_message)

    @classmethod
    def _get_param_names(cls) -> list[str]:
        """The sorted parameter names: ``__init__``'s arguments but ``self`` and ``**kwargs``.

        Raises
        ------
        RuntimeError
            If ``__init__`` takes ``*args`` (the parameters could not be named).
        """
        init = cls.__init__
        if init is object.__init__:
            return []
        params = [p for p in inspect.signature(init).parameters.values()
                  if p.name != "self" and p.kind != p.VAR_KEYWORD]
        for p in params:
            if p.kind == p.VAR_POSITIONAL:
                raise RuntimeError(f"{cls.__name__} must name its parameters in __init__ (no *args), "
                                   f"got {inspect.signature(init)}")
        return sorted(p.name for p in params)

    def get_params(self, deep: bool = True) -> dict:
        """The estimator's parameters.

        Parameters
        ----------
        deep : bool
            Also return the parameters of nested estimators, as ``name__param``.

        Returns
        -------
        dict
            Parameter name -> value.
        """
        out = {}
        for key in self._get_param_names():
            value = getattr(self, key)
            if deep and hasattr(value, "get_params") and not isinstance(value, type):
                out.update((f"{key}__{k}", v) for k, v in value.get_params().items())
            out[key] = value
        return out

    def set_params(self, **params):
        """Set parameters, nested ones as ``name__param``; returns ``self``.

        Raises
        ------
        ValueError
            On a name that is not a parameter of this estimator (or of the nested one).
        """
        if not params:
            return self
        valid = self.get_params(deep=True)
        nested: dict[str, dict] = {}
        for key, value in params.items():
            key, delim, sub_key = key.partition("__")
            if key not in valid:
                raise ValueError(f"Invalid parameter {key!r} for estimator {type(self).__name__}. "
                                 f"Valid parameters are: {self._get_param_names()!r}.")
            if delim:
                nested.setdefault(key, {})[sub_key] = value
            else:
                setattr(self, key, value)
                valid[key] = value
        for key, sub_params in nested.items():
            valid[key].set_params(**sub_params)
        return self

    def _changed_params(self) -> dict:
        """The parameters whose value differs from the ``__init__`` default (for the repr)."""
        sig = inspect.signature(type(self).__init__).parameters
        out = {}
        for key, value in self.get_params(deep=False).items():
            default = sig[key].default if key in sig else inspect.Parameter.empty
            if default is inspect.Parameter.empty or (value is not default and repr(value) != repr(default)):
                out[key] = value
        return out

    def __repr__(self) -> str:
        text = f"{type(self).__name__}({', '.join(f'{k}={v!r}' for k, v in self._changed_params().items())})"
        if len(text) > _REPR_MAX:  # e.g. a routed model's specialists: keep both ends
            half = _REPR_MAX // 2
            text = f"{text[:half]}...{text[-half:]}"
        return text
