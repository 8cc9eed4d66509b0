"""The cascade's model file: its card and its arrays (the layout inside a ``.npz``), read and written.

:class:`CascadeFile` gives :class:`meshlab_rnn.cascade.CascadeDenoiser` its ``model_card``,
``save``, ``load``, ``weight_arrays`` and ``from_arrays``; the file format itself (atomic writes,
version checks, reading) is :mod:`meshlab_rnn.models.files`'.
"""

from __future__ import annotations

import json
from pathlib import Path

from ..version import __version__
from ..clustering import FaceClusterer
from ..descriptors import DescriptorConfig
from ..regression import WEIGHT_NAMES, RNNRegressor
from .files import FORMAT, FORMAT_VERSION, ModelError, check_version, json_array, read_model_file, write_npz

__all__ = ["CascadeFile"]


class CascadeFile:
    """The model-file methods of a fitted cascade (mixed into :class:`~meshlab_rnn.cascade.CascadeDenoiser`)."""

    def _params_json(self) -> dict:
        p = self.get_params()
        p["descriptor"] = self.descriptor_config_.to_dict()
        p.pop("random_state", None)
        return p

    def model_card(self) -> dict:
        """JSON-able description of the fitted model.

        Raises
        ------
        meshlab_rnn.NotFittedError
            Before :meth:`fit` or :meth:`load`.
        """
        self._check_fitted()
        return {
            "format": FORMAT,
            "format_version": FORMAT_VERSION,
            "package_version": getattr(self, "package_version_", __version__),
            "params": self._params_json(),
            "random_state": self.random_state,
            "n_features": self.descriptor_config_.n_features,
            "stages": [{"kind": st["kind"], "n_clusters": len(st["regressors"])} for st in self.stages_],
            "training": getattr(self, "training_record_", {}),
            "stage_selection": getattr(self, "stage_selection_", None),
            "training_info": getattr(self, "training_info_", {}),
        }

    def save(self, path) -> Path:
        """Write the model as one ``.npz`` (weights, centres, JSON metadata), atomically.

        Parameters
        ----------
        path : str or os.PathLike
            Target file; ``.npz`` is appended when missing.

        Returns
        -------
        pathlib.Path

        Raises
        ------
        meshlab_rnn.NotFittedError
            Before :meth:`fit`.
        OSError
            If the file cannot be written.
        """
        arrays = {"metadata": json_array(self.model_card()), **self.weight_arrays()}
        return write_npz(path, arrays)

    def weight_arrays(self, prefix: str = "") -> dict:
        """The fitted weights as named arrays ``{prefix + name: array}`` (a routed file holds several under prefixes)."""
        arrays = {}
        for s, st in enumerate(self.stages_):
            arrays[f"{prefix}s{s}_centers"] = st["clusterer"].cluster_centers_
            for l, reg in enumerate(st["regressors"]):
                for k in WEIGHT_NAMES:
                    arrays[f"{prefix}s{s}_c{l}_{k}"] = reg.weights_[k]
        return arrays

    @classmethod
    def load(cls, path):
        """Read a model written by :meth:`save`.

        Parameters
        ----------
        path : str, os.PathLike or binary file object

        Returns
        -------
        CascadeDenoiser
            Fitted.

        Raises
        ------
        ModelError
            If the file is missing, not a model, corrupt, truncated, or of an
            incompatible format version.
        """
        name, arrays, card = read_model_file(path)
        if card.get("format") != FORMAT:
            raise ModelError(f"{name} is not a meshlab-rnn cascade model")
        return cls.from_arrays(arrays, card, name)

    @classmethod
    def from_arrays(cls, arrays: dict, card: dict, name, prefix: str = ""):
        """The cascade a model file's arrays (under ``prefix``) and card describe; :meth:`load` and routed files use it.

        Raises
        ------
        ModelError
            If the card is of an incompatible version or does not match its arrays.
        """
        try:
            check_version(card, name, FORMAT_VERSION)
            params = dict(card["params"])
            config = DescriptorConfig.from_dict(params["descriptor"])
            params["descriptor"] = config
            est = cls(**params, random_state=card.get("random_state"))
            est.check_params()
            stages = []
            for s, st in enumerate(card["stages"]):
                clusterer = FaceClusterer.from_centers(arrays[f"{prefix}s{s}_centers"])
                if clusterer.n_features_in_ != config.n_features:
                    raise ModelError(f"model {name}: stage {s + 1} centres do not match the descriptor size")
                regs = [
                    RNNRegressor.from_weights(
                        {k: arrays[f"{prefix}s{s}_c{l}_{k}"] for k in WEIGHT_NAMES},
                        n_features_in=config.n_features,
                        **est.regressor_params(),
                    )
                    for l in range(int(st["n_clusters"]))
                ]
                if len(regs) != clusterer.n_clusters:
                    raise ModelError(f"model {name}: stage {s + 1} has {len(regs)} regressors for {clusterer.n_clusters} clusters")
                stages.append({"kind": st["kind"], "clusterer": clusterer, "regressors": regs})
        except ModelError:
            raise
        except (KeyError, TypeError, ValueError, json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise ModelError(f"model {name} is corrupt or incompatible: {exc}") from None
        est.stages_ = stages
        est.descriptor_config_ = config
        est.training_record_ = card.get("training", {})
        est.training_info_ = card.get("training_info", {})
        if card.get("stage_selection"):
            est.stage_selection_ = card["stage_selection"]
        est.package_version_ = card.get("package_version")
        return est
