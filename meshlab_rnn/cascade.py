"""The learned cascade: descriptors -> cluster -> regress, three times, then the vertex update.

:class:`CascadeDenoiser` is a scikit-learn style estimator. Stage 1 uses the
guided descriptor D_g (Eq 7), later stages the bilateral descriptor D (Eq 6),
each computed from the previous stage's output normals. Each stage clusters
faces with k-means (Eq 11) and regresses a normal per face with the RNN of its
cluster (Eq 9-10, 12). Between stages the vertices can be moved to the new
normals with Eq 13, so that the next stage's spatial weights see the improved
geometry; the last stage's vertex update produces the output mesh.

Models are data, not pickles: :meth:`CascadeDenoiser.save` writes one ``.npz``
holding the weights and the cluster centres plus a JSON metadata record
(format version, package version, descriptor config, training record).
"""

from __future__ import annotations

import logging
import math
import time

import numpy as np

from ._estimator import Estimator
from .clustering import FaceClusterer
from .descriptors import DescriptorConfig, Descriptors, compute_descriptors, to_local, to_world
from .geometry import MeshContext, unit_face_normals, mean_centroid_distance
from .metrics import unit_angles
from .models.cascade_file import CascadeFile
from .models.files import FORMAT_VERSION, ModelError
from .mesh_features import noise_angle, smoothed_normals  # noqa: F401 - smoothed_normals importable from here too
from .normal_filters import FilterBank
from .pipeline import UpdateInputs, apply_final_update, in_local_order  # noqa: F401 - importable from here too
from ._blas import single_thread_blas
from .regression import NETWORK_PARAMS, RNNRegressor
from .validation import MeshValidationError, check_int, check_mesh, check_positive, check_unit_interval, check_vertices
from .vertex_update import FALLBACKS, VERTEX_UPDATES, sliver_share, solve_vertices, update_vertices

__all__ = ["CascadeDenoiser", "ModelError", "FORMAT_VERSION", "PRESETS", "UpdateInputs", "apply_final_update", "in_local_order"]

log = logging.getLogger(__name__)

#: Faces per block of the regression at inference (bounds its float64 copy of the descriptors).
_PREDICT_CHUNK = 1 << 15

STAGE_INPUTS = ("predicted", "mesh")

#: Named configurations. ``paper`` is the paper's own: 4 clusters, 10 tanh
#: units, Eq 8's squared loss with mu = 0.05, training stopped as soon as the
#: validation error rises, the plain Eq 9 output in global coordinates, the
#: guided descriptor first and the bilateral one after, the next stage
#: filtering the predicted normals, and only the final Eq 13 vertex update;
#: the paper does not state the stage count or T (3 and 3 here). ``default`` is the
#: configuration chosen on the validation split (docs/ablation.md).
PRESETS = {
    "paper": dict(
        n_stages=3, n_clusters=4, hidden=10, steps=3, mu=0.05, loss="squared", residual=False, patience=1,
        descriptor={"local_frame": False}, first_stage="guided", stage_vertex_iterations=0,
        final_vertex_iterations=20, stage_input="predicted", vertex_update="eq13",
    ),
    "default": {},
}


def _as_config(descriptor) -> DescriptorConfig:
    if descriptor is None:
        return DescriptorConfig()
    if isinstance(descriptor, DescriptorConfig):
        return descriptor
    if isinstance(descriptor, dict):
        return DescriptorConfig.from_dict(descriptor) if "sigma_r" in descriptor else DescriptorConfig(**descriptor)
    raise MeshValidationError(f"descriptor must be a DescriptorConfig or dict, got {type(descriptor).__name__}")


def _progress(iterable, enabled: bool, **kw):
    if not enabled:
        return iterable
    from tqdm.auto import tqdm

    return tqdm(iterable, **kw)


def _check_final_update_options(fallback, self_check, edge_weight, edge_weight_above) -> None:
    """Refuse an option of the final update that another one switches off (no silent no-op).

    Raises
    ------
    MeshValidationError
        ``fallback`` other than "input" with ``self_check=None`` (the fallback is what the
        self-check returns), or ``edge_weight_above`` above 0 with ``edge_weight=0`` (it says
        which meshes get the edge weighting).
    """
    if fallback != "input" and self_check is None:
        raise MeshValidationError(f"fallback={fallback!r} has no effect with self_check=None (the fallback is "
                                  "what the self-check returns): give a self_check or fallback='input'")
    if edge_weight_above and not edge_weight:
        raise MeshValidationError(f"edge_weight_above={edge_weight_above!r} has no effect with edge_weight=0 "
                                  "(it says which meshes get the edge weighting): give an edge_weight or "
                                  "edge_weight_above=0")


class CascadeDenoiser(CascadeFile, Estimator):
    """Cascaded RNN normal regression (the paper's method).

    Parameters
    ----------
    n_stages : int
        Number of cascaded regression stages (paper: 3).
    n_clusters : int
        k-means clusters per stage (paper: 4).
    hidden, steps, reading, mu, loss, residual, max_epochs, batch_size, learning_rate, patience
        Hyper-parameters of each cluster's :class:`~meshlab_rnn.regression.RNNRegressor`.
        The defaults are the ones chosen on the validation split of the
        training data (``docs/ablation.md``): ``loss="norm"`` beat Eq 8's
        squared loss (4.37 vs 5.20 degrees mean mesh MAE), and ``residual=True``
        with the feature-preserving frame axis beat plain Eq 9 (3.65 vs 4.02).
    descriptor : DescriptorConfig or dict, optional
        The descriptor filter bank (default ``DescriptorConfig()``).
    first_stage : {"guided", "bilateral"}
        Descriptor kind of stage 1 (paper: guided).
    stage_vertex_iterations : int
        Eq 13 iterations after every stage but the last. 0 disables updates
        between stages.
    final_vertex_iterations : int or None
        Eq 13 iterations after the last stage, which make the output mesh;
        None means ``stage_vertex_iterations``.
    stage_input : {"predicted", "mesh"}
        What the next stage filters: the predicted normals, or the face normals
        of the mesh updated to them (the default; it was better on validation).
    vertex_update : {"eq13", "solve"}
        The final vertex update: ``final_vertex_iterations`` steps of Eq 13
        (the paper's), or the converged least-squares fit of
        :func:`~meshlab_rnn.vertex_update.solve_vertices` (which does not use
        ``final_vertex_iterations``: it converges from the stage's mesh).
    fidelity : float
        Fidelity weight of ``vertex_update="solve"``.
    robust : int
        Reweighting rounds of ``vertex_update="solve"``.
    edge_weight : float
        In [0, 1], the final solve's edge weighting (``solve_vertices(edge_weight=...)``):
        0 (default, and every model file written before it) weighs edge terms by their
        squared length; 1 makes each edge term scale-free, with each vertex's fidelity
        relative to its edge weights, which keeps slivers' long edges from dominating.
    edge_weight_above : float
        In [0, 1]: ``edge_weight`` applies only to a mesh whose input has at least
        this share of sliver faces (:func:`~meshlab_rnn.vertex_update.sliver_share`);
        other meshes get the unweighted solve, to the bit. 0 applies it to every mesh.
        Above 0 it needs an ``edge_weight`` above 0 (refused otherwise: it would do nothing).
    self_check : float or None
        The final solve's self-check threshold (``solve_vertices(self_check=...)``):
        a result that keeps more than this fraction of the input's misfit to the
        predicted normals is replaced by the input, and the
        solve's report says so. None (default, and every older model file) checks nothing.
    fallback : {"input", "smooth"}
        What the final solve returns where its self-check fires
        (``solve_vertices(fallback=...)``): "input" (default, and every older model
        file) the input; "smooth" the input after 5 half steps of cotangent Laplacian
        smoothing where that meets the predicted normals better than the solve and
        the input did, else the input (``fallback="smooth"`` in the solve's report).
        "smooth" needs a ``self_check`` (refused with None: it would do nothing).
    detail_check : bool or None
        The final solve's second self-check, for low-poly models
        (``solve_vertices(detail_check=...)``): on a mesh of at most 2,500 faces, a result
        whose change to the input neighbouring vertices share (detail taken for noise)
        goes part of the way back to the input. None (default, and every older model
        file): on with the self-check (``self_check`` set), off without it.
    active_stages : int or None
        Stages used at inference (the first ``active_stages`` of the fitted
        ones); None uses all. :meth:`select_stages` sets it on validation
        pairs, so that a later stage that makes things worse is not run.
    light_below : float or None
        A per-mesh stop for lightly noisy meshes: when the mesh's noise
        estimate (the median angle, in degrees, between its face normals and
        the normals after 8 Gaussian smoothing steps) is below this, only
        ``light_stages`` stages run and the final update is the converged
        solve with ``light_fidelity``, which keeps more of the input's fine
        detail. None disables it. Chosen on validation (docs/ablation.md).
    light_stages : int
        Stages run on a lightly noisy mesh.
    light_fidelity : float
        Fidelity weight of the final solve on a lightly noisy mesh.
    max_faces_per_mesh : int
        Training faces sampled from each training pair per stage.
    max_samples_per_cluster : int
        Cap on one cluster's RNN training set.
    random_state : int or None
        Seed of every random choice in :meth:`fit`.

    Attributes
    ----------
    stages_ : list of dict
        Per stage: ``kind``, ``clusterer`` (:class:`FaceClusterer`), ``regressors`` (list).
    training_record_ : dict
        What :meth:`fit` saw and measured.

    Raises
    ------
    MeshValidationError
        At construction, ``fallback="smooth"`` with ``self_check=None`` or ``edge_weight_above``
        above 0 with ``edge_weight=0`` (an option another one switches off); loading such a
        model file raises :class:`ModelError`. The other parameters are checked by
        :meth:`fit` and at load.
    """

    _fitted_attribute = "stages_"
    _not_fitted_message = "This CascadeDenoiser is not fitted yet; call fit or load a model first."

    def __init__(
        self,
        *,
        n_stages: int = 3,
        n_clusters: int = 4,
        hidden: int = 10,
        steps: int = 3,
        reading: str = "full",
        mu: float = 0.05,
        loss: str = "norm",
        residual: bool = True,
        max_epochs: int = 60,
        batch_size: int = 1024,
        learning_rate: float = 1e-2,
        patience: int = 3,
        descriptor=None,
        first_stage: str = "guided",
        stage_vertex_iterations: int = 5,
        final_vertex_iterations: int | None = 40,
        stage_input: str = "mesh",
        vertex_update: str = "eq13",
        fidelity: float = 0.01,
        robust: int = 0,
        edge_weight: float = 0.0,
        edge_weight_above: float = 0.0,
        self_check: float | None = None,
        fallback: str = "input",
        detail_check: bool | None = None,
        active_stages: int | None = None,
        light_below: float | None = None,
        light_stages: int = 1,
        light_fidelity: float = 0.1,
        max_faces_per_mesh: int = 20_000,
        max_samples_per_cluster: int = 150_000,
        random_state: int | None = None,
    ):
        self.n_stages = n_stages
        self.n_clusters = n_clusters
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
        self.descriptor = descriptor
        self.first_stage = first_stage
        self.stage_vertex_iterations = stage_vertex_iterations
        self.final_vertex_iterations = final_vertex_iterations
        self.stage_input = stage_input
        self.vertex_update = vertex_update
        self.fidelity = fidelity
        self.robust = robust
        self.edge_weight = edge_weight
        self.edge_weight_above = edge_weight_above
        self.self_check = self_check
        self.fallback = fallback
        self.detail_check = detail_check
        self.active_stages = active_stages
        self.light_below = light_below
        self.light_stages = light_stages
        self.light_fidelity = light_fidelity
        self.max_faces_per_mesh = max_faces_per_mesh
        self.max_samples_per_cluster = max_samples_per_cluster
        self.random_state = random_state
        # refused here, not only in fit and at load: a constructed model is used as it is
        _check_final_update_options(fallback, self_check, edge_weight, edge_weight_above)

    # ------------------------------------------------------------------
    def regressor_params(self) -> dict:
        """The network parameters each cluster's :class:`~meshlab_rnn.regression.RNNRegressor` takes."""
        return {k: getattr(self, k) for k in NETWORK_PARAMS}

    def check_params(self):
        """Check every hyper-parameter; return the descriptor configuration.

        Raises
        ------
        MeshValidationError
            Naming the first bad parameter.
        """
        check_int(self.n_stages, "n_stages", minimum=1)
        check_int(self.n_clusters, "n_clusters", minimum=1)
        check_int(self.stage_vertex_iterations, "stage_vertex_iterations")
        if self.final_vertex_iterations is not None:
            check_int(self.final_vertex_iterations, "final_vertex_iterations")
        if self.first_stage not in ("guided", "bilateral"):
            raise MeshValidationError(f"first_stage must be 'guided' or 'bilateral', got {self.first_stage!r}")
        if self.stage_input not in STAGE_INPUTS:
            raise MeshValidationError(f"stage_input must be one of {STAGE_INPUTS}, got {self.stage_input!r}")
        if self.vertex_update not in VERTEX_UPDATES:
            raise MeshValidationError(f"vertex_update must be one of {VERTEX_UPDATES}, got {self.vertex_update!r}")
        check_positive(self.fidelity, "fidelity")
        check_int(self.robust, "robust")
        check_unit_interval(self.edge_weight, "edge_weight")
        check_unit_interval(self.edge_weight_above, "edge_weight_above")
        if self.self_check is not None:
            check_positive(self.self_check, "self_check")
        if self.fallback not in FALLBACKS:
            raise MeshValidationError(f"fallback must be one of {FALLBACKS}, got {self.fallback!r}")
        if self.detail_check not in (None, True, False):
            raise MeshValidationError(f"detail_check must be None, True or False, got {self.detail_check!r}")
        _check_final_update_options(self.fallback, self.self_check, self.edge_weight, self.edge_weight_above)
        if self.active_stages is not None:
            check_int(self.active_stages, "active_stages", minimum=1)
        if self.light_below is not None:
            check_positive(self.light_below, "light_below")
        check_int(self.light_stages, "light_stages", minimum=1)
        check_positive(self.light_fidelity, "light_fidelity")
        check_int(self.max_faces_per_mesh, "max_faces_per_mesh", minimum=1)
        check_int(self.max_samples_per_cluster, "max_samples_per_cluster", minimum=1)
        RNNRegressor(**self.regressor_params()).check_params()
        return _as_config(self.descriptor)

    def _stage_kind(self, s: int) -> str:
        return self.first_stage if s == 0 else "bilateral"

    def _vertex_iterations(self, s: int, n_stages: int) -> int:
        if s == n_stages - 1:
            return self.stage_vertex_iterations if self.final_vertex_iterations is None else self.final_vertex_iterations
        return self.stage_vertex_iterations

    # ------------------------------------------------------------------
    @staticmethod
    def _check_pairs(pairs) -> list:
        out = []
        for i, item in enumerate(pairs):
            try:
                Vn, Vc, F = item
            except (TypeError, ValueError):
                raise MeshValidationError(f"pairs[{i}] must be a (V_noisy, V_clean, F) triple") from None
            Vn, F = check_mesh(Vn, F, v_name=f"pairs[{i}] V_noisy", f_name=f"pairs[{i}] F")
            Vc = check_vertices(Vc, name=f"pairs[{i}] V_clean")
            if Vc.shape != Vn.shape:
                raise MeshValidationError(f"pairs[{i}]: V_clean has shape {Vc.shape}, V_noisy has shape {Vn.shape}")
            out.append((Vn, Vc, F))
        if not out:
            raise MeshValidationError("pairs is empty: fit needs at least one (V_noisy, V_clean, F) triple")
        return out

    def _predict_stage(self, stage: dict, desc) -> np.ndarray:
        # Descriptors of a validated mesh are finite by construction: no second validation here.
        # Row chunks bound the float64 copy (a 1M-face descriptor is 0.5 GB in float64), and run in threads.
        from .normal_filters import filter_pool, filter_threads

        m = desc.features.shape[0]
        local = np.zeros((m, 3))

        def chunk(a):
            X = desc.features[a : a + size].astype(np.float64)
            labels = stage["clusterer"].nearest(X)
            for l, reg in enumerate(stage["regressors"]):
                sel = np.flatnonzero(labels == l)
                if sel.size:
                    local[a + sel] = reg.predict_trusted(X[sel])

        # Fixed chunks, whatever the thread count: a product's last bits follow its row count.
        size = _PREDICT_CHUNK
        starts = range(0, m, size)
        n = min(filter_threads(), len(starts))
        with single_thread_blas():  # the same bits for any BLAS thread count (docs/cluster.md)
            if n > 1:  # chunks are independent: threads (numpy's products release the GIL)
                list(filter_pool(n).map(chunk, starts))
            else:
                for a in starts:
                    chunk(a)
        return to_world(desc.frames, local)

    def fit(self, pairs, *, progress: bool = False) -> "CascadeDenoiser":
        """Train the cascade on noisy/clean pairs.

        Parameters
        ----------
        pairs : iterable of (V_noisy (n,3), V_clean (n,3), F (m,3))
            Training meshes: a noisy mesh and its ground truth with identical connectivity.
        progress : bool
            Show tqdm progress bars (on stderr).

        Returns
        -------
        self

        Raises
        ------
        MeshValidationError
            On invalid pairs or hyper-parameters.
        """
        config = self.check_params()
        pairs = self._check_pairs(pairs)
        rng = np.random.default_rng(self.random_state)
        t0 = time.perf_counter()
        states = []
        for Vn, Vc, F in pairs:
            ctx = MeshContext(F, Vn.shape[0])
            gt, gt_ok = unit_face_normals(Vc, ctx.F)
            states.append(
                dict(
                    ctx=ctx,
                    V=Vn,
                    N=unit_face_normals(Vn, ctx.F)[0],
                    gt=gt,
                    ok=gt_ok,
                    scale=mean_centroid_distance(Vn, ctx.F, context=ctx),
                )
            )
        stages, records = [], []
        for s in range(self.n_stages):
            kind = self._stage_kind(s)
            X, Y, descs = [], [], []
            for st in _progress(states, progress, desc=f"stage {s + 1} descriptors", leave=False):
                d = compute_descriptors(
                    st["V"], st["ctx"].F, st["N"], kind=kind, config=config, context=st["ctx"], scale=st["scale"]
                )
                descs.append(d)
                cand = np.flatnonzero(st["ok"])
                if cand.size > self.max_faces_per_mesh:
                    cand = rng.choice(cand, self.max_faces_per_mesh, replace=False)
                X.append(d.features[cand])
                Y.append(to_local(d.frames[cand], st["gt"][cand]))
            X, Y = np.concatenate(X), np.concatenate(Y)
            k = min(self.n_clusters, X.shape[0])
            clusterer = FaceClusterer(n_clusters=k, random_state=int(rng.integers(2**31))).fit(X)
            labels = clusterer.predict(X)
            regs, rec = [], []
            for l in _progress(range(k), progress, desc=f"stage {s + 1} clusters", leave=False):
                idx = np.flatnonzero(labels == l)
                if idx.size > self.max_samples_per_cluster:
                    idx = rng.choice(idx, self.max_samples_per_cluster, replace=False)
                if idx.size == 0:  # an empty cluster: fit on everything so predict stays defined
                    idx = np.arange(X.shape[0])
                reg = RNNRegressor(**self.regressor_params(), random_state=int(rng.integers(2**31)))
                reg.fit(X[idx], Y[idx])
                regs.append(reg)
                rec.append({"cluster": l, "size": int((labels == l).sum()), **reg.training_record_})
            stage = {"kind": kind, "clusterer": clusterer, "regressors": regs}
            stages.append(stage)
            its = self._vertex_iterations(s, self.n_stages)
            err_in, err_out = [], []
            for st, d in zip(states, descs):
                Np = self._predict_stage(stage, d)
                err_in.append(unit_angles(st["N"], st["gt"])[st["ok"]])
                err_out.append(unit_angles(Np, st["gt"])[st["ok"]])
                if s < self.n_stages - 1:
                    if its:
                        st["V"] = update_vertices(st["V"], st["ctx"].F, Np, iterations=its, context=st["ctx"])
                    st["N"] = Np if self.stage_input == "predicted" else unit_face_normals(st["V"], st["ctx"].F)[0]
            records.append(
                {
                    "stage": s + 1,
                    "kind": kind,
                    "n_samples": int(X.shape[0]),
                    "input_mae_deg": float(np.concatenate(err_in).mean()),
                    "output_mae_deg": float(np.concatenate(err_out).mean()),
                    "clusters": rec,
                }
            )
            log.info("stage %d: training MAE %.3f -> %.3f deg", s + 1, records[-1]["input_mae_deg"], records[-1]["output_mae_deg"])
        self.stages_ = stages
        self.descriptor_config_ = config
        self.training_record_ = {
            "n_pairs": len(pairs),
            "n_faces": int(sum(p[2].shape[0] for p in pairs)),
            "fit_seconds": round(time.perf_counter() - t0, 2),
            "stages": records,
        }
        return self

    # ------------------------------------------------------------------
    # The stage API: what an orchestrator (the mixture, the stage filters) runs a cascade with.
    # Every method takes a mesh already validated once at a public entry: ``ctx`` a
    # :class:`~meshlab_rnn.geometry.MeshContext` and ``V`` (n, 3) float64 a vertex array it trusts
    # (``MeshContext.entry``); none of them checks its arrays again.
    def active_stage_count(self) -> int:
        """The stages inference runs: the fitted ones, cut to :attr:`active_stages`.

        Raises
        ------
        meshlab_rnn.NotFittedError
            Before :meth:`fit` or :meth:`load`.
        """
        self._check_fitted()
        n = len(self.stages_)
        return n if self.active_stages is None else min(int(self.active_stages), n)

    def final_update(self, V, normals, ctx, *, fidelity: float | None = None, cap: int | None = None,
                     original=None) -> np.ndarray:
        """The model's final vertex update from the stages' mesh ``V`` to the face normals ``normals``.

        Parameters
        ----------
        V : numpy.ndarray, shape (n, 3)
            The anchor: the last stage's input mesh (or a blend of them), trusted by ``ctx``.
        normals : numpy.ndarray, shape (m, 3)
            Unit face normals to fit.
        ctx : MeshContext
        fidelity : float, optional
            Overrides the model's fidelity (the light-noise stop's); set, the update is the solve.
        cap : int, optional
            The caller's ``vertex_iterations``: Eq 13 steps, or the cap on the solve's
            conjugate-gradient iterations; 0 skips the update; None: the model's own.
        original : numpy.ndarray, shape (n, 3), optional
            The user's mesh: the self-check compares with it, the sliver share is read from it and
            every fallback returns it. None: ``V``.

        Returns
        -------
        numpy.ndarray, shape (n, 3)
            The new positions; ``V`` itself when the update is skipped.

        Raises
        ------
        MeshValidationError
            On a bad ``fidelity`` or ``cap`` (:func:`~meshlab_rnn.vertex_update.solve_vertices`' checks).
        """
        its = self._vertex_iterations(0, 1)  # the last stage's: the final iteration count
        if self.vertex_update == "solve" or fidelity is not None:
            if cap == 0:
                return V
            # Anchored to the stage's input mesh. The block-preconditioned solver converges
            # as fast from V as from Eq 13 steps, so it needs no warm start.
            fid = self.fidelity if fidelity is None else fidelity
            kw = {} if cap is None else {"max_iterations": cap}
            # keywords only when set: today's call, to the bit, otherwise
            ref = V if original is None else original
            if original is not None:  # what any fallback returns (a non-finite solve too): the user's mesh
                kw["original"] = original
            if self.edge_weight and (not self.edge_weight_above or sliver_share(ref, ctx) >= self.edge_weight_above):
                kw["edge_weight"] = self.edge_weight
            if self.self_check is not None:
                kw.update(self_check=self.self_check, original=ref)
                if self.fallback != "input":
                    kw["fallback"] = self.fallback
            if self.detail_check or (self.detail_check is None and self.self_check is not None):
                kw.update(detail_check=True, original=ref)
            return solve_vertices(V, ctx.F, normals, fidelity=fid, robust=self.robust, context=ctx, **kw)
        its = its if cap is None else cap
        return update_vertices(V, ctx.F, normals, iterations=its, context=ctx) if its else V

    def _is_light(self, V, ctx) -> bool:
        if self.light_below is None:
            return False
        angle = noise_angle(V, ctx)
        log.info("noise estimate %.2f deg (light below %.2f)", angle, self.light_below)
        return angle < self.light_below

    def first_chains(self) -> tuple[int, list[tuple]]:
        """The range-filter chains the first stage reads from the input's own normals: ``(ring, requests)``.

        Requests as :meth:`~meshlab_rnn.normal_filters.FilterBank.prefetch_chains` takes them, so that
        an orchestrator running several cascades on one mesh computes each chain once.

        Raises
        ------
        meshlab_rnn.NotFittedError
            Before :meth:`fit` or :meth:`load`.
        """
        self._check_fitted()
        cfg = self.descriptor_config_
        kind = self.stages_[0]["kind"]
        return cfg.ring, [(kind, cfg.checkpoints, cfg.sigma_s, sr) for sr in cfg.sigma_r if not math.isinf(sr)]

    def run_stages(self, V, ctx, n_stages: int, *, scale: float | None = None, first: np.ndarray | None = None):
        """Run the first ``n_stages`` stages; yield ``(s, V_s, Np)`` per stage ``s`` (0-based).

        ``V_s`` (n, 3) is stage ``s``'s input mesh and ``Np`` (m, 3) its unit normals. Between
        stages the mesh takes ``stage_vertex_iterations`` Eq 13 steps to ``Np``, and the next stage
        reads ``Np`` (``stage_input="predicted"``) or the new mesh's own normals.

        Parameters
        ----------
        V : numpy.ndarray, shape (n, 3)
            Trusted by ``ctx``.
        ctx : MeshContext
        n_stages : int
            At most :meth:`active_stage_count`.
        scale : float, optional
            The descriptors' length scale (default: ``V``'s mean centroid distance); a run on
            part of a mesh passes the whole mesh's.
        first : numpy.ndarray, shape (m, 3), optional
            The first stage's normals, already computed (then stage 0 computes nothing).

        Yields
        ------
        tuple of (int, numpy.ndarray, numpy.ndarray)
        """
        scale = mean_centroid_distance(V, ctx.F, context=ctx) if scale is None else scale
        N = unit_face_normals(V, ctx.F)[0] if first is None else None
        for s in range(n_stages):
            stage = self.stages_[s]
            if s == 0 and first is not None:
                Np = first
            else:
                d = compute_descriptors(
                    V, ctx.F, N, kind=stage["kind"], config=self.descriptor_config_, context=ctx, scale=scale
                )
                Np = self._predict_stage(stage, d)
                del d  # not kept while the caller works (the mixture runs two cascades' stages in turn)
            yield s, V, Np
            if s < n_stages - 1:
                V, N = self.next_stage_input(V, ctx, Np)

    def predict_stage(self, stage: int, desc) -> np.ndarray:
        """Stage ``stage``'s (0-based) unit normals, shape (m, 3), from a descriptor it reads.

        ``desc`` is a :class:`~meshlab_rnn.descriptors.Descriptors` of this model's
        ``descriptor_config_`` and the stage's kind (:meth:`stage_descriptors`), on a trusted
        mesh. Models that share a descriptor (:meth:`shares_stages`) read the same one: the
        mixture's shared stages compute it once for both (:func:`meshlab_rnn.mixture.run_shared`).

        Raises
        ------
        meshlab_rnn.NotFittedError
            Before :meth:`fit` or :meth:`load`.
        MeshValidationError
            If ``stage`` is not in ``0 .. len(stages_) - 1``, or ``desc`` is not a descriptor of this
            model's configuration.
        """
        self._check_fitted()
        stage = check_int(stage, "stage")
        if stage >= len(self.stages_):
            raise MeshValidationError(f"stage must be below {len(self.stages_)} (this model's stages), got {stage}")
        if not isinstance(desc, Descriptors):
            raise MeshValidationError(f"desc must be a Descriptors (stage_descriptors' result), got {type(desc).__name__}")
        width = self.descriptor_config_.n_features
        if desc.features.ndim != 2 or desc.features.shape[1] != width or desc.frames.shape != (desc.features.shape[0], 3, 3):
            raise MeshValidationError(f"desc.features must have shape (m, {width}) and desc.frames (m, 3, 3) for this "
                                      f"model's descriptor, got {desc.features.shape} and {desc.frames.shape}")
        return self._predict_stage(self.stages_[stage], desc)

    def shares_stages(self, other) -> bool:
        """Whether ``other`` reads the same descriptor at every stage and moves the mesh between them alike.

        The same descriptor configuration, stage count and kinds, and the same step between
        stages (``stage_vertex_iterations``, ``stage_input``): then one descriptor per stage
        serves both models.

        Raises
        ------
        meshlab_rnn.NotFittedError
            If either model is not fitted.
        MeshValidationError
            If ``other`` is not a :class:`CascadeDenoiser`.
        """
        self._check_fitted()
        if not isinstance(other, CascadeDenoiser):
            raise MeshValidationError(f"other must be a CascadeDenoiser, got {type(other).__name__}")
        other._check_fitted()
        return (self.descriptor_config_ == other.descriptor_config_
                and [s["kind"] for s in self.stages_] == [s["kind"] for s in other.stages_]
                and int(self.stage_vertex_iterations) == int(other.stage_vertex_iterations)
                and self.stage_input == other.stage_input)

    def next_stage_input(self, V, ctx, Np):
        """The next stage's ``(mesh, normals)`` after a stage that predicted ``Np`` (m, 3) on ``V`` (n, 3).

        ``V`` is trusted by ``ctx``; the new mesh is too. Between stages the mesh takes
        ``stage_vertex_iterations`` Eq 13 steps to ``Np``, and the next stage reads ``Np``
        (``stage_input="predicted"``) or the new mesh's own normals.
        """
        if self.stage_vertex_iterations:
            V = ctx.trust(update_vertices(V, ctx.F, Np, iterations=self.stage_vertex_iterations, context=ctx))
        return V, (Np if self.stage_input == "predicted" else unit_face_normals(V, ctx.F)[0])

    def stage_descriptors(self, V, ctx, stage: int):
        """The descriptor that stage ``stage`` (1-based) reads: the earlier stages run first.

        Returns a :class:`~meshlab_rnn.descriptors.Descriptors`: ``features`` (m, 3 L) float32 and
        ``frames`` (m, 3, 3).

        The same array :meth:`run_stages` hands that stage's regressor (see
        :func:`meshlab_rnn.descriptors.compute_descriptors`).

        Raises
        ------
        ValueError
            If ``stage`` is not in ``1 .. len(stages_)``.
        meshlab_rnn.NotFittedError
            Before :meth:`fit` or :meth:`load`.
        """
        self._check_fitted()
        stage = check_int(stage, "stage", minimum=1)
        if stage > len(self.stages_):
            raise MeshValidationError(f"stage must be at most {len(self.stages_)} (this model's stages), got {stage}")
        scale = mean_centroid_distance(V, ctx.F, context=ctx)
        V_s, N = V, unit_face_normals(V, ctx.F)[0]
        if stage > 1:
            for _, V_s, Np in self.run_stages(V, ctx, stage - 1, scale=scale):
                pass
            V_s, N = self.next_stage_input(V_s, ctx, Np)
        return compute_descriptors(V_s, ctx.F, N, kind=self.stages_[stage - 1]["kind"],
                                   config=self.descriptor_config_, context=ctx, scale=scale)

    def _run(self, V, F, context, vertex_iterations, *, update_last: bool):
        self._check_fitted()
        ctx, V = MeshContext.entry(V, F, context)  # validated once; every stage's functions accept it as is
        if vertex_iterations is not None:
            vertex_iterations = check_int(vertex_iterations, "vertex_iterations")
        V_s, Np, fidelity = self._last_stage(V, ctx)
        FilterBank.release(ctx)  # the filters are done: free their weights before the solve
        if not update_last:
            return V_s, Np
        return self.final_update(V_s, Np, ctx, fidelity=fidelity, cap=vertex_iterations, original=V), Np

    def _last_stage(self, V, ctx):
        """The active stages on a trusted mesh: ``(V_s, Np, fidelity)``.

        ``V_s`` is the last stage's input mesh, ``Np`` its normals, and ``fidelity``
        the final update's fidelity override (the light-noise stop's), or None.
        """
        stages, fidelity = self.run_active_stages(V, ctx)
        for s, V_s, Np in stages:
            pass
        return V_s, Np, fidelity

    def run_active_stages(self, V, ctx):
        """The stages this mesh runs, as :meth:`run_stages`' generator, and the final update's fidelity override.

        Returns
        -------
        tuple of (generator, float or None)
            See :meth:`stage_plan`.
        """
        n, fidelity = self.stage_plan(V, ctx)
        return self.run_stages(V, ctx, n), fidelity

    def stage_plan(self, V, ctx) -> tuple[int, float | None]:
        """The stages a mesh runs and the final update's fidelity override: ``(n_stages, fidelity or None)``.

        :meth:`active_stage_count` stages, or ``light_stages`` with ``light_fidelity`` when the
        mesh's noise estimate is below ``light_below`` (the light-noise stop).
        """
        n = self.active_stage_count()
        light = self._is_light(V, ctx)
        if light:
            n = min(n, int(self.light_stages))
        return n, (self.light_fidelity if light else None)

    def update_to(self, V, F, normals, *, context: MeshContext | None = None) -> np.ndarray:
        """This model's final vertex update applied to given face normals (for example ground truth).

        With the true normals this bounds what the vertex update can reach
        (the benchmark's oracle row). It is the model's main final update
        (``vertex_update``, ``fidelity``), also for a mesh that the
        light-noise stop would finish with ``light_fidelity``.

        Parameters
        ----------
        V : array_like, shape (n, 3)
        F : array_like, shape (m, 3)
        normals : array_like, shape (m, 3)
            Target unit face normals.
        context : MeshContext, optional

        Returns
        -------
        numpy.ndarray, shape (n, 3)

        Raises
        ------
        MeshValidationError
            On invalid arrays.
        """
        from .validation import check_face_vectors

        ctx = MeshContext.ensure(V, F, context)
        V = ctx.check_vertices(V)
        N = check_face_vectors(normals, ctx.n_faces, name="normals")
        out = self.final_update(V, N, ctx)
        return np.array(out, copy=True) if out is V or not out.flags.writeable else out  # never an alias of V

    def select_stages(self, pairs) -> "CascadeDenoiser":
        """Choose :attr:`active_stages` on validation pairs: the stage count with the lowest final-mesh MAE.

        Every stage count is scored with the model's own final vertex update; a
        later stage is kept only if it lowers the mean over ``pairs``.

        Parameters
        ----------
        pairs : iterable of (V_noisy (n,3), V_clean (n,3), F (m,3))
            Validation meshes (never the training meshes).

        Returns
        -------
        self

        Raises
        ------
        meshlab_rnn.NotFittedError
            Before :meth:`fit` or :meth:`load`.
        MeshValidationError
            On invalid pairs.
        """
        self._check_fitted()
        pairs = self._check_pairs(pairs)
        n = len(self.stages_)
        err = np.zeros((len(pairs), n))
        for p, (Vn, Vc, F) in enumerate(pairs):
            ctx = MeshContext(F, Vn.shape[0])
            gt, ok = unit_face_normals(Vc, ctx.F)
            for s, V_s, Np in self.run_stages(Vn, ctx, n):
                Vd = self.final_update(V_s, Np, ctx)
                err[p, s] = unit_angles(unit_face_normals(Vd, ctx.F)[0], gt)[ok].mean()
        means = err.mean(axis=0)
        best = int(np.argmin(means))  # the first minimum: a later stage must lower the mean to be kept
        self.active_stages = best + 1
        self.stage_selection_ = {"pairs": len(pairs), "mesh_mae_by_stages": [round(float(m), 4) for m in means], "active_stages": best + 1}
        log.info("stage selection: mesh MAE by stage count %s -> %d stages", self.stage_selection_["mesh_mae_by_stages"], best + 1)
        return self

    def predict_normals(self, V, F, *, context: MeshContext | None = None) -> np.ndarray:
        """Denoised unit face normals of the last stage.

        Parameters
        ----------
        V : array_like, shape (n, 3)
        F : array_like, shape (m, 3)
        context : MeshContext, optional

        Returns
        -------
        numpy.ndarray, shape (m, 3)

        Raises
        ------
        meshlab_rnn.NotFittedError
            Before :meth:`fit` or :meth:`load`.
        MeshValidationError
            On invalid arrays.
        """
        return self._run(V, F, context, None, update_last=False)[1]

    def update_inputs(self, V, F, *, context: MeshContext | None = None) -> UpdateInputs:
        """The stages' result that the final vertex update starts from (see :class:`UpdateInputs`).

        ``apply_final_update(model.update_inputs(V, F), V, F)`` is ``model.denoise(V, F)``, to the bit:
        the stage filters chain through it.

        Raises
        ------
        meshlab_rnn.NotFittedError, MeshValidationError
            As :meth:`denoise`.
        """
        self._check_fitted()
        plan = {}

        def run(V2, ctx2):
            V_s, Np, plan["fidelity"] = self._last_stage(V2, ctx2)
            FilterBank.release(ctx2)
            return V_s, Np

        ctx, V = MeshContext.entry(V, F, context)
        anchor, N = in_local_order(V, ctx.F, ctx, run)
        return UpdateInputs(np.array(anchor, copy=True) if anchor is V else anchor, N, plan["fidelity"], self)

    def denoise(
        self,
        V,
        F,
        *,
        context: MeshContext | None = None,
        vertex_iterations: int | None = None,
        return_normals: bool = False,
    ):
        """Denoise a mesh: the cascade, then the model's final vertex update (Eq 13 or the solve).

        Parameters
        ----------
        V : array_like, shape (n, 3)
        F : array_like, shape (m, 3)
        context : MeshContext, optional
        vertex_iterations : int, optional
            The final vertex update's iterations; default the model's own. With
            the Eq 13 update, the number of Eq 13 steps; with the solve (also a
            lightly noisy mesh's), the cap on its conjugate-gradient iterations
            (a solve stopped by the cap is reported as not converged). 0 skips
            the final update in both.
        return_normals : bool
            Also return the last stage's predicted normals.

        Returns
        -------
        V_new : numpy.ndarray, shape (n, 3)
            New vertex positions (``V`` is not modified).
        normals : numpy.ndarray, shape (m, 3)
            Only when ``return_normals``.

        Raises
        ------
        meshlab_rnn.NotFittedError
            Before :meth:`fit` or :meth:`load`.
        MeshValidationError
            On invalid arrays.
        """
        V_new, N = in_local_order(V, F, context, lambda V2, ctx2: self._run(V2, ctx2.F, ctx2, vertex_iterations,
                                                                               update_last=True))
        if V_new is V or not V_new.flags.writeable:  # never the caller's array or a read-only view of it
            V_new = np.array(V_new, copy=True)
        return (V_new, N) if return_normals else V_new


def __getattr__(name):
    # Moved names, importable from here for one release.
    if name == "LOCAL_ORDER_MIN_FACES":
        import warnings

        from . import pipeline

        warnings.warn("meshlab_rnn.cascade.LOCAL_ORDER_MIN_FACES is deprecated: it moved to "
                      "meshlab_rnn.pipeline.LOCAL_ORDER_MIN_FACES (set it there)", DeprecationWarning, stacklevel=2)
        return pipeline.LOCAL_ORDER_MIN_FACES
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
