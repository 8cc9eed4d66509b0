"""Routing between specialist cascades: one model for CAD parts and organic surfaces alike.

CAD and organic training data fight inside one cascade: k-means on the
descriptors does not separate the two regimes, and a model trained on both
smooths organic detail away, while a model trained on organic meshes alone
rounds CAD edges off. :class:`RoutedDenoiser` holds one specialist cascade per
regime and a small per-mesh classifier, :class:`MeshRouter`, that picks the
specialist from features of the noisy mesh itself:

* the distribution of dihedral angles between edge-adjacent faces after 8
  and after 32 steps of Gaussian normal smoothing (CAD parts: most angles
  near zero on their flat sides, a few large ones at the creases; organic
  surfaces: a broad spread), and
* a noise estimate at each scale, the median angle between the raw and the
  smoothed normals (so that the router does not read strong noise as curvature).

The router is a scikit-learn ``LogisticRegression`` on standardised features,
stored as plain arrays: inference needs numpy only. The router is learned on
training meshes labelled by where they come from (procedural CAD shapes vs
organic scans) and checked on the validation split, never on the benchmark.
"""

from __future__ import annotations

import json
import logging

import numpy as np

from .version import __version__
from ._estimator import Estimator, NotFittedError
from .cascade import CascadeDenoiser
from .pipeline import UpdateInputs, in_local_order
from .metrics import unit_angles
from .mixture import blend_specialists, final_update, leading_specialist, mix, record_route, run_shared, run_specialists
from .models.files import FORMAT, ROUTED_FORMAT, ROUTED_FORMAT_VERSION, ROUTED_SHARED_VERSION, ModelError, check_version, json_array, read_model_file, write_npz
from .geometry import MeshContext
from .mesh_features import FEATURE_NAMES, route_features, trusted_route_features
from .validation import MeshValidationError

ROUTED_STAGES = ("separate", "shared")

__all__ = ["ROUTED_STAGES", "route_features", "geometric_label", "fit_router", "MeshRouter", "RoutedDenoiser", "ROUTED_FORMAT", "FEATURE_NAMES", "read_denoiser"]

log = logging.getLogger(__name__)

class MeshRouter(Estimator):
    """Per-mesh classifier that names the specialist for a mesh.

    Parameters
    ----------
    C : float
        Inverse regularisation strength of the logistic regression.

    Attributes
    ----------
    classes_ : list of str
        The specialists' names, in the order of :meth:`predict_proba`'s columns.
    mean_, scale_ : numpy.ndarray, shape (k,)
        Feature standardisation.
    coef_ : numpy.ndarray, shape (n_classes or 1, k)
    intercept_ : numpy.ndarray, shape (n_classes or 1,)
    """

    _fitted_attribute = "coef_"
    _not_fitted_message = "This MeshRouter is not fitted yet."

    def __init__(self, *, C: float = 10.0):
        self.C = C

    def fit(self, X, y) -> "MeshRouter":
        """Fit on route features.

        Parameters
        ----------
        X : array_like, shape (n_meshes, k)
            :func:`route_features` of training meshes.
        y : sequence of str, length n_meshes
            The specialist each mesh belongs to (at least two distinct names).

        Returns
        -------
        self

        Raises
        ------
        MeshValidationError
            If shapes disagree or fewer than two classes are given.
        """
        from sklearn.linear_model import LogisticRegression

        X = np.asarray(X, dtype=np.float64)
        y = np.asarray(y).astype(str)
        if X.ndim != 2 or X.shape[1] != len(FEATURE_NAMES) or X.shape[0] != y.shape[0]:
            raise MeshValidationError(f"X must have shape (len(y), {len(FEATURE_NAMES)}), got {X.shape} for {y.shape[0]} labels")
        if not np.isfinite(X).all():
            raise MeshValidationError("X has NaN or inf values")
        if np.unique(y).size < 2:
            raise MeshValidationError(f"y must name at least two specialists, got {sorted(set(y))}")
        self.mean_ = X.mean(axis=0)
        self.scale_ = np.where(X.std(axis=0) > 1e-12, X.std(axis=0), 1.0)
        clf = LogisticRegression(C=self.C, max_iter=1000).fit((X - self.mean_) / self.scale_, y)
        self.classes_ = [str(c) for c in clf.classes_]
        self.coef_ = clf.coef_.astype(np.float64)
        self.intercept_ = clf.intercept_.astype(np.float64)
        return self

    def predict_proba_features(self, X) -> np.ndarray:
        """Class probabilities, shape (n, n_classes), from route features (numpy only)."""
        self._check_fitted()
        Z = (np.atleast_2d(np.asarray(X, dtype=np.float64)) - self.mean_) / self.scale_
        logits = Z @ self.coef_.T + self.intercept_
        if logits.shape[1] == 1:  # binary: sklearn keeps one row of coefficients for classes_[1]
            p1 = 1.0 / (1.0 + np.exp(-logits[:, 0]))
            return np.stack([1.0 - p1, p1], axis=1)
        e = np.exp(logits - logits.max(axis=1, keepdims=True))
        return e / e.sum(axis=1, keepdims=True)

    def predict_proba(self, V, F, *, context: MeshContext | None = None) -> dict:
        """Probability of each specialist for one mesh, as ``{name: p}``.

        Raises
        ------
        meshlab_rnn.NotFittedError
            Before :meth:`fit`.
        MeshValidationError
            On invalid arrays.
        """
        p = self.predict_proba_features(route_features(V, F, context=context))[0]
        return {c: float(q) for c, q in zip(self.classes_, p)}

    def to_arrays(self, prefix: str = "router_") -> dict:
        self._check_fitted()
        return {f"{prefix}{k}": getattr(self, f"{k}_") for k in ("mean", "scale", "coef", "intercept")}

    @classmethod
    def from_arrays(cls, arrays: dict, classes, *, C: float = 10.0, prefix: str = "router_") -> "MeshRouter":
        r = cls(C=C)
        for k in ("mean", "scale", "coef", "intercept"):
            setattr(r, f"{k}_", np.asarray(arrays[f"{prefix}{k}"], dtype=np.float64))
        r.classes_ = [str(c) for c in classes]
        k = len(FEATURE_NAMES)
        n_rows = 1 if len(r.classes_) == 2 else len(r.classes_)
        if r.mean_.shape != (k,) or r.scale_.shape != (k,) or r.coef_.shape != (n_rows, k) or r.intercept_.shape != (n_rows,):
            raise ModelError("router arrays do not match the router's feature count or classes")
        if not all(np.isfinite(a).all() for a in (r.mean_, r.scale_, r.coef_, r.intercept_)):
            raise ModelError("router arrays hold NaN or inf")
        return r


def geometric_label(V, F, *, crease: float = 30.0, smooth: float = 5.0, min_crease: float = 0.005,
                    max_middle: float = 0.35) -> str:
    """``"cad"`` or ``"organic"`` for a clean mesh of unknown origin, from its geometry.

    A CAD-like surface is smooth (flat or gently curved) between sharp creases: at
    least ``min_crease`` of its edge-adjacent face pairs meet over ``crease`` degrees,
    and under ``max_middle`` of them in between, from ``smooth`` to ``crease``
    degrees, where organic relief puts most of its pairs. For example the training
    mesh ``twelve`` (96.5 % under 1 degree, 3.5 % over 30) is CAD-like; ``homer``
    (58 % in between) is organic.

    Parameters
    ----------
    V : array_like, shape (n, 3)
    F : array_like, shape (m, 3)
    crease, smooth : float
        Dihedral angles (degrees) bounding the middle band.
    min_crease, max_middle : float
        Fractions of the face pairs.

    Returns
    -------
    str

    Raises
    ------
    MeshValidationError
        On invalid arrays.
    """
    from .geometry import unit_face_normals

    ctx = MeshContext.ensure(V, F, None)
    V = ctx.check_vertices(V)
    N = unit_face_normals(V, ctx.F)[0]
    pairs = ctx.edge_adjacent_pairs
    if pairs.shape[0] == 0:
        return "organic"
    a = unit_angles(N[pairs[:, 0]], N[pairs[:, 1]])
    middle = ((a >= smooth) & (a <= crease)).mean()
    return "cad" if (a > crease).mean() >= min_crease and middle < max_middle else "organic"


def fit_router(labelled, **params) -> tuple["MeshRouter", dict]:
    """Fit a :class:`MeshRouter` on labelled noisy meshes.

    Parameters
    ----------
    labelled : sequence of ((V_noisy, V_clean, F), str)
        Training pairs and the specialist each belongs to.
    **params
        :class:`MeshRouter` parameters.

    Returns
    -------
    router : MeshRouter
    record : dict
        ``training_meshes`` (count per specialist) and ``training_accuracy``.

    Raises
    ------
    MeshValidationError
        On invalid meshes or fewer than two specialists.
    """
    X = np.array([route_features(Vn, F) for (Vn, _, F), _ in labelled])
    y = np.array([lab for _, lab in labelled])
    router = MeshRouter(**params).fit(X, y)
    predicted = np.array(router.classes_)[router.predict_proba_features(X).argmax(axis=1)]
    record = {
        "training_meshes": {lab: int((y == lab).sum()) for lab in dict.fromkeys(y.tolist())},
        "training_accuracy": round(float((predicted == y).mean()), 4),
    }
    return router, record




class RoutedDenoiser(Estimator):
    """Specialist cascades behind a per-mesh router or a per-face gate; a drop-in for :class:`CascadeDenoiser`.

    With a ``gate`` (:class:`meshlab_rnn.mixture.FaceGate`) every mesh runs
    both specialists and their normals are blended per face (the mixture,
    :mod:`meshlab_rnn.mixture`); without one the router's most probable
    specialist denoises the whole mesh. A gate that reads the specialists'
    first stages (``gate.stage == "first"``) runs their later stages only where
    its weights need them (:func:`meshlab_rnn.mixture.run_gated`).

    Parameters
    ----------
    experts : dict of str -> CascadeDenoiser
        Fitted specialists by name (``"organic"`` and ``"cad"`` for a mixture).
    router : MeshRouter
        Fitted router whose classes are the experts' names (its features also feed the gate).
    gate : FaceGate, optional
        Fitted per-face gate; None routes per mesh.
    skip_gate : FaceGate, optional
        A fitted first-stage gate (``stage="first"``) beside a last-stage ``gate``: it decides
        which later stages run (its weights at most its threshold ``t``: the organic specialist
        alone, at least ``1 - t``: the CAD one), and ``gate`` blends the faces where both ran.
    stages : {"separate", "shared"}
        ``"separate"`` (every model before issue 30): each specialist runs its own cascade and the
        gate blends their outputs. ``"shared"``: specialists that read the same descriptor
        (:meth:`~meshlab_rnn.cascade.CascadeDenoiser.shares_stages`) share each stage's
        descriptor, a first-stage ``gate`` blends every stage, and the next stage filters the blend
        (:func:`meshlab_rnn.mixture.run_shared`): one cascade's filter work.

    Attributes
    ----------
    last_route_ : dict
        How the last mesh was handled, for interactive use (on a model shared by
        threads it is the last thread's; take each mesh's route from
        :func:`meshlab_rnn.mixture.route_reports` instead): ``mode`` (``"mixture"``,
        ``"routed"`` or ``"forced"``), ``expert`` (the specialist with the larger share),
        ``share`` ({name: fraction of the surface area}) and ``proba`` (the router's).
    """

    def __init__(self, experts=None, router=None, gate=None, skip_gate=None, stages="separate"):
        self.experts = experts
        self.router = router
        self.gate = gate
        self.skip_gate = skip_gate
        self.stages = stages

    def _check(self):
        if not self.experts or self.router is None:
            raise NotFittedError("This RoutedDenoiser has no experts or router; build it from fitted parts or load a model.")
        for name in getattr(self.router, "classes_", []):
            if name not in self.experts:
                raise ModelError(f"router names specialist {name!r}, which the model does not hold")
        if self.gate is not None and not {"organic", "cad"} <= set(self.experts):
            raise ModelError("a gated model needs the specialists 'organic' and 'cad'")
        skip = getattr(self, "skip_gate", None)
        if skip is not None and (self.gate is None or skip.stage != "first" or self.gate.stage != "last"):
            raise ModelError("a skip_gate is a first-stage gate beside a last-stage gate")
        stages = getattr(self, "stages", "separate")
        if stages not in ROUTED_STAGES:
            raise ModelError(f"stages must be one of {ROUTED_STAGES}, got {stages!r}")
        if stages == "shared":
            if self.gate is None or self.gate.stage != "first" or skip is not None:
                raise ModelError("shared stages need a first-stage gate and no skip_gate")
            # every face reads both regressors: a threshold that skips a specialist, or a sure weight, has no meaning
            if float(self.gate.threshold) != 0.0 or getattr(self.gate, "sure", "blend") != "blend":
                raise ModelError("shared stages blend every face: the first-stage gate's threshold must be 0 and "
                                 f"its sure 'blend' (got {self.gate.threshold!r}, {getattr(self.gate, 'sure', 'blend')!r})")
            if not self.experts["organic"].shares_stages(self.experts["cad"]):
                raise ModelError("shared stages need specialists with the same descriptor, stages and step between them")

    def _check_specialist(self, specialist):
        if specialist is not None and specialist not in self.experts:
            raise MeshValidationError(f"specialist must be one of {sorted(self.experts)}, got {specialist!r}")

    def route(self, V, F, *, context: MeshContext | None = None) -> tuple[str, dict]:
        """The router's specialist for a mesh: ``(name, {name: probability})``.

        Raises
        ------
        meshlab_rnn.NotFittedError
            Without experts or router.
        MeshValidationError
            On invalid arrays.
        """
        self._check()
        proba = self.router.predict_proba(V, F, context=context)
        name = max(proba, key=proba.get)
        record_route(self, {"mode": "routed", "expert": name, "share": {name: 1.0}, "proba": proba})
        log.info("routed to %s (%s)", name, ", ".join(f"{k} {v:.2f}" for k, v in proba.items()))
        return name, proba

    def _specialists(self, V, ctx):
        """Routing features and both specialists' last stages (:func:`meshlab_rnn.mixture.run_specialists`)."""
        return run_specialists(self, V, ctx, trusted_route_features)

    def _blend(self, V, ctx, out, p):
        """The per-face blend (:func:`meshlab_rnn.mixture.blend_specialists`): ``(V_anchor, N, fidelity, share_cad)``."""
        return blend_specialists(self, V, ctx, out, p)

    def _final(self, V_anchor, N, ctx, fidelity, share_cad, vertex_iterations=None, original=None):
        """The leading specialist's final vertex update (:func:`meshlab_rnn.mixture.final_update`).

        ``original`` is the input mesh (the self-check's reference and fallback); None: ``V_anchor``.
        """
        return final_update(self, V_anchor, N, ctx, fidelity, share_cad, vertex_iterations, original)

    def _mix(self, V, ctx):
        """The mixture's blend on a trusted mesh (:func:`meshlab_rnn.mixture.mix`); sets :attr:`last_route_`."""
        return mix(self, V, ctx, trusted_route_features)

    def _choose(self, V, ctx, specialist):
        """The expert for a whole mesh, or None for the mixture."""
        self._check()
        self._check_specialist(specialist)
        if specialist is not None:
            record_route(self, {"mode": "forced", "expert": specialist, "share": {specialist: 1.0}, "proba": {}})
            log.info("specialist %s (forced)", specialist)
            return specialist
        if self.gate is not None:
            return None
        return self.route(V, ctx.F, context=ctx)[0]

    def predict_normals(self, V, F, *, context: MeshContext | None = None, specialist: str | None = None) -> np.ndarray:
        """Denoised face normals, shape (m, 3): the mixture's blend, or the routed specialist's.

        Raises
        ------
        meshlab_rnn.NotFittedError
            Without experts or router.
        MeshValidationError
            On invalid arrays or an unknown ``specialist``.
        """
        ctx, V = MeshContext.entry(V, F, context)  # validates V and F once for the whole pipeline
        name = self._choose(V, ctx, specialist)
        if name is None:
            return self._mix(V, ctx)[1]
        return self.experts[name].predict_normals(V, ctx.F, context=ctx)

    def denoise(self, V, F, *, context: MeshContext | None = None, vertex_iterations=None, return_normals: bool = False,
                specialist: str | None = None):
        """Denoise with the mixture, the routed specialist, or a forced one (see :meth:`CascadeDenoiser.denoise`).

        Parameters
        ----------
        specialist : str, optional
            Name of the specialist to use for the whole mesh (``meshlab-rnn info`` lists them);
            default: the model's own choice (the per-face mixture when the model has a gate).

        Raises
        ------
        meshlab_rnn.NotFittedError
            Without experts or router.
        MeshValidationError
            On invalid arrays or an unknown ``specialist``.
        """
        ctx, V = MeshContext.entry(V, F, context)  # validates V and F once for the whole pipeline
        name = self._choose(V, ctx, specialist)
        if name is not None:
            return self.experts[name].denoise(
                V, ctx.F, context=ctx, vertex_iterations=vertex_iterations, return_normals=return_normals
            )

        def mixture(V, ctx):
            V_anchor, N, fidelity, share_cad = self._mix(V, ctx)
            return self._final(V_anchor, N, ctx, fidelity, share_cad, vertex_iterations, original=V), N

        V_new, N = in_local_order(V, ctx.F, ctx, mixture)
        return (V_new, N) if return_normals else V_new

    def update_to(self, V, F, normals, *, context: MeshContext | None = None) -> np.ndarray:
        """The final vertex update applied to given normals (see :meth:`CascadeDenoiser.update_to`).

        A gated model uses its CAD specialist's update settings (both specialists share
        the converged solve); a routed one the routed specialist's (:meth:`update_settings`).
        """
        ctx, V = MeshContext.entry(V, F, context)  # validates V and F once for the whole pipeline
        return self.update_settings(V, ctx.F, context=ctx).update_to(V, ctx.F, normals, context=ctx)

    def update_settings(self, V, F, *, context: MeshContext | None = None) -> CascadeDenoiser:
        """The specialist whose final-update settings apply to normals from elsewhere: the CAD one of a
        gated model (both specialists share the converged solve), else the routed one.

        Raises
        ------
        meshlab_rnn.NotFittedError
            Without experts or router.
        """
        self._check()
        return self.experts["cad" if self.gate is not None else self.route(V, F, context=context)[0]]

    def stage_descriptors(self, V, ctx, stage: int):
        """The descriptor that stage ``stage`` (1-based) of specialists that share their stages reads.

        The blend's: the earlier shared stages run first (:func:`meshlab_rnn.mixture.run_shared`).
        ``V`` (n, 3) is trusted by ``ctx``. Returns a :class:`~meshlab_rnn.descriptors.Descriptors`,
        as :meth:`CascadeDenoiser.stage_descriptors <meshlab_rnn.cascade.CascadeDenoiser.stage_descriptors>`.

        Raises
        ------
        MeshValidationError
            If the specialists do not share their stages (ask one of them), or ``stage`` is not in
            ``1 .. len(stages_)``.
        meshlab_rnn.NotFittedError
            Without experts or router.
        ModelError
            If the model's parts do not fit together (:meth:`_check`'s checks).
        """
        from .validation import check_int

        self._check()
        if getattr(self, "stages", "separate") != "shared":
            raise MeshValidationError("this model's specialists run apart: ask one of them (experts[name].stage_descriptors)")
        stage = check_int(stage, "stage", minimum=1)
        n = len(self.experts["cad"].stages_)
        if stage > n:
            raise MeshValidationError(f"stage must be at most {n} (this model's stages), got {stage}")
        return run_shared(self, V, ctx, trusted_route_features, describe=stage)

    def update_inputs(self, V, F, *, context: MeshContext | None = None, specialist: str | None = None) -> UpdateInputs:
        """What the final vertex update starts from (see :meth:`CascadeDenoiser.update_inputs`).

        For the mixture: the blended normals, the blend of the specialists' meshes, the blended
        fidelity and the leading specialist (the larger share of the surface), as :meth:`denoise`
        uses them; ``apply_final_update(model.update_inputs(V, F), V, F)`` is ``model.denoise(V, F)``.

        Raises
        ------
        meshlab_rnn.NotFittedError, MeshValidationError
            As :meth:`denoise`.
        """
        ctx, V = MeshContext.entry(V, F, context)  # validates V and F once for the whole pipeline
        name = self._choose(V, ctx, specialist)
        if name is not None:
            return self.experts[name].update_inputs(V, ctx.F, context=ctx)
        plan = {}

        def mixture(V2, ctx2):
            V_anchor, N, plan["fidelity"], share_cad = self._mix(V2, ctx2)
            plan["lead"] = leading_specialist(share_cad)  # as the mixture's final update picks it
            return V_anchor, N

        anchor, N = in_local_order(V, ctx.F, ctx, mixture)
        return UpdateInputs(anchor, N, plan["fidelity"], self.experts[plan["lead"]])

    # ------------------------------------------------------------------
    def model_card(self) -> dict:
        """JSON-able description: the router and every specialist's own card."""
        self._check()
        return {
            "format": ROUTED_FORMAT,
            "format_version": ROUTED_SHARED_VERSION if getattr(self, "stages", "separate") == "shared" else ROUTED_FORMAT_VERSION,
            "package_version": getattr(self, "package_version_", __version__),
            "router": {
                "classes": list(self.router.classes_),
                "C": self.router.C,
                "features": list(FEATURE_NAMES),
                "record": getattr(self, "router_record_", {}),
            },
            "experts": {name: self.experts[name].model_card() for name in self.router.classes_},
            "training_info": getattr(self, "training_info_", {}),
            **({"gate": self._gate_card()} if self.gate is not None else {}),
            **({"skip_gate": self._gate_card(self.skip_gate, getattr(self, "skip_gate_record_", {}))}
               if getattr(self, "skip_gate", None) is not None else {}),
            # issue 30: written only when shared, so that every earlier model's card stays as it was
            **({"stages": "shared"} if getattr(self, "stages", "separate") == "shared" else {}),
        }

    def _gate_card(self, g=None, record=None) -> dict:
        from .mixture import GATE_FEATURES

        if g is None:
            g, record = self.gate, getattr(self, "gate_record_", {})
        card = {"weight_of": "cad", "hidden": int(g.hidden), "rounds": int(g.rounds),
                "features": list(getattr(g, "feature_names", tuple(GATE_FEATURES) + FEATURE_NAMES)),
                "record": {**getattr(g, "fit_record_", {}), **(record or {})}}
        if getattr(g, "mesh_bias_", False) or getattr(g, "stage", "last") != "last":
            # issue 24's gates; an older gate's card stays as it was (no entry: last stages, broadcast, no threshold)
            card.update({"reads": "first stage" if g.stage == "first" else "last stage", "stage": g.stage,
                         "threshold": float(g.threshold), "halo": int(g.halo), "mesh_bias": bool(g.mesh_bias_)})
        if getattr(g, "sure", "blend") != "blend":  # issue 30: a card without it blends, as every gate before
            card["sure"] = g.sure
        return card

    def save(self, path):
        """Write router and specialists into one ``.npz`` (arrays plus JSON metadata; no pickle), atomically.

        Raises
        ------
        meshlab_rnn.NotFittedError
            Without experts or router.
        OSError
            If the file cannot be written.
        """
        card = self.model_card()
        arrays = {"metadata": json_array(card), **self.router.to_arrays()}
        for i, name in enumerate(self.router.classes_):
            arrays.update(self.experts[name].weight_arrays(prefix=f"e{i}_"))
        if self.gate is not None:
            arrays.update(self.gate.to_arrays())
        if getattr(self, "skip_gate", None) is not None:
            arrays.update(self.skip_gate.to_arrays(prefix="skip_gate_"))
        return write_npz(path, arrays)

    @classmethod
    def load(cls, path) -> "RoutedDenoiser":
        """Read a routed model written by :meth:`save`.

        Raises
        ------
        ModelError
            If the file is missing, corrupt, truncated or of another format version.
        """
        name, arrays, card = read_model_file(path)
        return cls.from_card(name, arrays, card)

    @classmethod
    def from_card(cls, name, arrays, card) -> "RoutedDenoiser":
        """The routed model a model file's arrays and card describe (:func:`read_denoiser` reads them).

        Raises
        ------
        ModelError
            If the card is not a routed model's, of an incompatible version, or does not match its arrays.
        """
        if card.get("format") != ROUTED_FORMAT:
            raise ModelError(f"{name} is not a routed meshlab-rnn model")
        if card.get("stages", "separate") not in ROUTED_STAGES:
            raise ModelError(f"model {name} is corrupt or incompatible: stages {card.get('stages')!r} "
                             f"is not one of {ROUTED_STAGES}")
        shared = card.get("stages") == "shared"
        check_version(card, name, ROUTED_SHARED_VERSION if shared else ROUTED_FORMAT_VERSION, "routed format")
        try:
            rc = card["router"]
            router = MeshRouter.from_arrays(arrays, rc["classes"], C=float(rc.get("C", 10.0)))
            experts = {
                ename: CascadeDenoiser.from_arrays(arrays, card["experts"][ename], name, prefix=f"e{i}_")
                for i, ename in enumerate(router.classes_)
            }
            gate = skip_gate = None
            if "gate" in card:
                gate = _gate_from_card(arrays, card["gate"], "gate_")
            if "skip_gate" in card:
                skip_gate = _gate_from_card(arrays, card["skip_gate"], "skip_gate_")
        except ModelError:
            raise
        except (KeyError, TypeError, ValueError, json.JSONDecodeError) as exc:
            raise ModelError(f"model {name} is corrupt or incompatible: {exc}") from None
        model = cls(experts=experts, router=router, gate=gate, skip_gate=skip_gate,
                    stages="shared" if shared else "separate")
        model._check()
        if gate is not None:
            model.gate_record_ = card["gate"].get("record", {})
        if skip_gate is not None:
            model.skip_gate_record_ = card["skip_gate"].get("record", {})
        model.router_record_ = rc.get("record", {})
        model.training_info_ = card.get("training_info", {})
        model.package_version_ = card.get("package_version")
        return model


def _gate_from_card(arrays, gc: dict, prefix: str):
    """A :class:`~meshlab_rnn.mixture.FaceGate` from its card entry; a card without issue 24's entries is an older gate."""
    from .mixture import FaceGate, all_gate_features

    features = tuple(gc.get("features") or all_gate_features())
    return FaceGate.from_arrays(
        arrays, rounds=int(gc["rounds"]), n_features=len(features), prefix=prefix,
        features=None if features == all_gate_features() else features,
        stage=str(gc.get("stage", "last")), threshold=float(gc.get("threshold", 0.0)),
        halo=int(gc.get("halo", 2)), mesh_bias=bool(gc.get("mesh_bias", False)), sure=str(gc.get("sure", "blend")))


#: CascadeDenoiser parameters that change inference only (not the learned weights).
INFERENCE_PARAMS = ("vertex_update", "fidelity", "robust", "active_stages", "final_vertex_iterations",
                    "light_below", "light_stages", "light_fidelity", "edge_weight", "edge_weight_above", "self_check",
                    "fallback", "detail_check")


def _ignored(model, params: dict) -> dict:
    """The settings of ``params`` that a cascade configured as ``model`` would not use, with the reason."""
    solve = model.vertex_update == "solve"
    light = model.light_below is not None
    out = {}
    if "fidelity" in params and not solve:
        out["fidelity"] = "the final update is Eq 13 (it applies to vertex_update='solve')"
    for k in ("edge_weight", "edge_weight_above", "self_check", "detail_check"):
        if k in params and not solve and not light:
            out[k] = "the final update is Eq 13 and there is no light-noise solve (it applies to vertex_update='solve')"
    if "fallback" in params and params["fallback"] != "input" and model.self_check is None and params.get("self_check") is None:
        out["fallback"] = "self_check is None (the fallback is what the self-check returns)"
    if params.get("edge_weight_above") and not model.edge_weight:  # 0 is the off value: turning both off is fine
        out["edge_weight_above"] = "edge_weight is 0 (it says which meshes get the edge weighting)"
    if "robust" in params and not solve and not light:
        out["robust"] = "the final update is Eq 13 and there is no light-noise solve (it applies to vertex_update='solve')"
    if "final_vertex_iterations" in params and solve:
        out["final_vertex_iterations"] = ("the final update is the solve, which converges "
                                          "(vertex_iterations caps its iterations)")
    for k in ("light_stages", "light_fidelity"):
        if k in params and not light:
            out[k] = "the light-noise stop is off (light_below is None)"
    return out


def with_inference_params(model, **params):
    """A copy of a cascade or routed model with other inference settings; ``model`` is unchanged.

    A setting that the resulting configuration would not use (for example
    ``fidelity`` with the Eq 13 update) is refused rather than silently ignored;
    for a routed model, one that no specialist would use.

    Parameters
    ----------
    model : CascadeDenoiser or RoutedDenoiser
    **params
        Any of :data:`INFERENCE_PARAMS`; None values are ignored. For a routed
        model they apply to every specialist.

    Returns
    -------
    CascadeDenoiser or RoutedDenoiser

    Raises
    ------
    MeshValidationError
        On an unknown or invalid setting, or one the configuration ignores.
    """
    params = {k: v for k, v in params.items() if v is not None}
    unknown = sorted(set(params) - set(INFERENCE_PARAMS))
    if unknown:
        raise MeshValidationError(f"not an inference setting: {', '.join(unknown)} (one of {', '.join(INFERENCE_PARAMS)})")
    if not params:
        return model
    out, ignored = _with_params(model, params)
    if ignored:
        raise MeshValidationError("; ".join(f"{k} has no effect on this model: {why}" for k, why in sorted(ignored.items())))
    return out


def _with_params(model, params: dict):
    import copy

    out = copy.copy(model)
    if isinstance(model, RoutedDenoiser):
        parts = {k: _with_params(m, params) for k, m in model.experts.items()}
        out.experts = {k: m for k, (m, _) in parts.items()}
        ignored = [set(why) for _, why in parts.values()]
        common = set.intersection(*ignored) if ignored else set()
        return out, {k: next(why for _, why in parts.values() if k in why)[k] for k in common}
    out.set_params(**params)
    out.check_params()
    return out, _ignored(out, params)


def read_denoiser(path):
    """The denoiser a model file holds: a :class:`RoutedDenoiser` or a :class:`CascadeDenoiser`.

    Parameters
    ----------
    path : str, os.PathLike or binary file object

    Returns
    -------
    RoutedDenoiser or CascadeDenoiser

    Raises
    ------
    ModelError
        If the file is missing, corrupt, truncated or incompatible.
    """
    name, arrays, card = read_model_file(path)
    if card.get("format") == ROUTED_FORMAT:
        return RoutedDenoiser.from_card(name, arrays, card)
    if card.get("format") != FORMAT:
        raise ModelError(f"{name} is not a meshlab-rnn model")
    return CascadeDenoiser.from_arrays(arrays, card, name)


def __getattr__(name):
    # Moved names, importable from here for one release.
    if name == "load_any":
        import warnings

        warnings.warn("meshlab_rnn.routing.load_any is deprecated: it moved to meshlab_rnn.models.load_any",
                      DeprecationWarning, stacklevel=2)
        return read_denoiser
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
