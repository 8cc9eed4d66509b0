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

A gate can read the specialists' first stages instead of their last ones
(``FaceGate(stage="first")``, issue 24): it then decides before the later
stages, where the time is, and :func:`run_gated` runs a specialist's later
stages only on the faces the gate gives it (with a halo of face rings), or not
at all: a mesh the gate gives wholly to the CAD specialist costs one specialist
and two first stages. The loss is still on the blend of the final outputs.

The gate is a small network (one layer of tanh units) fitted with torch (on the training side,
:mod:`meshlab_rnn.gate_training`) to minimise the blended normals' mean angle to the truth on training meshes,
every mesh weighing the same. It is stored as plain arrays: inference needs
numpy and scipy only.
"""

from __future__ import annotations

import contextlib
import logging
import threading

import numpy as np
import scipy.sparse as sp

from ._estimator import Estimator
from .metrics import unit_angles
from .geometry import MeshContext
from .mesh_features import FEATURE_NAMES
from .validation import MeshValidationError, check_int

log = logging.getLogger(__name__)

__all__ = ["GATE_FEATURES", "FACE_FEATURES", "GATE_STAGES", "gate_features", "gate_inputs", "all_gate_features", "smooth_on_faces", "FaceGate", "run_specialists", "blend_specialists",
           "final_update", "mix", "run_gated", "run_shared", "dilate_faces", "faces_with_outputs", "hybrid_weights", "clip_weights", "face_averaging", "leading_specialist", "SIDE_BY_SIDE_MAX_FACES", "WHOLE_MESH_FRACTION"]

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
#: The per-face columns of :data:`GATE_FEATURES`; the rest are constant over a mesh.
FACE_FEATURES = GATE_FEATURES[:6]
#: The gate's outputs the mixture can read: its specialists' last stages (the shipped gates until issue 24)
#: or their first stages, which decide before the later stages run and let the mixture skip them.
GATE_STAGES = ("last", "first")
#: Rounds of neighbour averaging of the gate's logits.
SMOOTHING_ROUNDS = 4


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
    a = unit_angles(N[pairs[:, 0]], N[pairs[:, 1]])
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
    X, mesh = gate_inputs(ctx, N_noisy, N_organic, N_cad, route)  # one computation of the features, two layouts
    return np.hstack([X, np.broadcast_to(mesh, (ctx.n_faces, mesh.size))])


def all_gate_features() -> tuple:
    """Every feature a gate can read, in the order of :func:`gate_features`' columns."""
    return tuple(GATE_FEATURES) + tuple(FEATURE_NAMES)


def gate_inputs(ctx: MeshContext, N_noisy, N_organic, N_cad, route, *, features=None) -> tuple[np.ndarray, np.ndarray]:
    """The gate's features split into the per-face columns and the per-mesh ones (never broadcast).

    Parameters
    ----------
    ctx, N_noisy, N_organic, N_cad, route
        As :func:`gate_features` (the normals of whichever stage the gate reads).
    features : sequence of str, optional
        The names to keep, in the order of :func:`all_gate_features` (default: all).

    Returns
    -------
    X : numpy.ndarray, shape (m, f)
        The kept per-face features (:data:`FACE_FEATURES`).
    mesh : numpy.ndarray, shape (g,)
        The kept per-mesh features: face count, boundary fraction, routing features.

    Raises
    ------
    MeshValidationError
        On a name that is no gate feature.
    """
    names = all_gate_features()
    keep = names if features is None else tuple(features)
    unknown = [f for f in keep if f not in names]
    if unknown:
        raise MeshValidationError(f"not a gate feature: {unknown}")
    m = ctx.n_faces
    rough_c, crease_c = _neighbour_stats(N_cad, ctx)
    rough_o, _ = _neighbour_stats(N_organic, ctx)
    face = {
        FACE_FEATURES[0]: lambda: np.log1p(unit_angles(N_cad, N_organic)),
        FACE_FEATURES[1]: lambda: np.log1p(rough_c),
        FACE_FEATURES[2]: lambda: np.log1p(rough_o),
        FACE_FEATURES[3]: lambda: np.log1p(crease_c),
        FACE_FEATURES[4]: lambda: np.log1p(unit_angles(N_noisy, N_cad)),
        FACE_FEATURES[5]: lambda: np.log1p(unit_angles(N_noisy, N_organic)),
    }
    mesh = dict(zip(names[len(FACE_FEATURES):],
                    [np.log10(max(m, 1)), _boundary_fraction(ctx), *np.asarray(route, dtype=np.float64)]))
    X = np.stack([face[f]() for f in keep if f in face], axis=1) if any(f in face for f in keep) else np.zeros((m, 0))
    return X, np.array([mesh[f] for f in keep if f in mesh], dtype=np.float64)


def _boundary_fraction(ctx: MeshContext) -> float:
    # a manifold interior edge is one edge-adjacent pair; a boundary edge is none (open scans)
    n_edges = ctx.edges.shape[0]
    return float(max(n_edges - ctx.edge_adjacent_pairs.shape[0], 0) / max(n_edges, 1))


def clip_weights(p: np.ndarray, threshold: float) -> np.ndarray:
    """CAD weights ``p`` (m,) with those at most ``threshold`` set to 0 and at least ``1 - threshold`` to 1.

    A threshold of 0 returns ``p`` itself: nothing is clipped.
    """
    t = float(threshold)
    if t == 0.0:
        return p
    return np.where(p <= t, 0.0, np.where(p >= 1.0 - t, 1.0, p))


def face_averaging(ctx: MeshContext) -> tuple[sp.csr_matrix, np.ndarray]:
    """The face adjacency with each face its own neighbour, and its row sums: one averaging round is ``(A @ x) / deg``."""
    A = _adjacency(ctx) + sp.identity(ctx.n_faces, format="csr")
    return A, np.asarray(A.sum(axis=1)).ravel()


def smooth_on_faces(x: np.ndarray, ctx: MeshContext, rounds: int = SMOOTHING_ROUNDS) -> np.ndarray:
    """``x`` (m,) averaged with its edge neighbours ``rounds`` times (each face counts once itself)."""
    if rounds <= 0:
        return x
    A, deg = face_averaging(ctx)
    out = x
    for _ in range(rounds):
        out = (A @ out) / deg
    return out


class FaceGate(Estimator):
    """Per-face weight of the CAD specialist in the mixture: a small network, numpy inference.

    ``p = sigmoid(S^r (tanh(Z W1 + b1) w2 + b2))`` with ``Z`` the standardised
    :func:`gate_features` and ``S`` one round of neighbour averaging
    (:func:`smooth_on_faces`). Inference reads its arrays with numpy alone; it is fitted on the
    training side, by :class:`meshlab_rnn.gate_training.TrainableFaceGate` (torch, the ``train``
    extra), to minimise what the mixture is for: the mean angle between the blended
    normals and the true ones, every training mesh weighing the same.

    A gate fitted on per-face features with the per-mesh ones given apart (``mesh``
    in ``fit``, ``mesh_bias_`` True) folds the per-mesh columns into the first
    layer's bias, ``b1 + z_mesh W1_mesh``, instead of broadcasting them to every
    face: the same network, equal to rounding. A gate read from an older file keeps
    the broadcast, bit for bit.

    Parameters
    ----------
    hidden : int
        Hidden tanh units.
    rounds : int
        Rounds of neighbour averaging of the logits.
    epochs : int
        Full-batch Adam steps at most.
    lr : float
        Adam's learning rate.
    weight_decay : float
        L2 penalty on the weights.
    patience : int
        Steps without improvement on the held-out meshes before stopping.
    random_state : int
        Seed of the initialisation and of the held-out split.
    features : sequence of str, optional
        The gate's inputs, in the order of :func:`all_gate_features` (default: all of them).
    stage : str
        Which specialists' outputs the features are computed from: ``"last"`` (their last
        stages) or ``"first"`` (their first stages, before the later stages; see
        :func:`run_specialists`).
    threshold : float
        Only for ``stage="first"``: weights at most ``threshold`` are read as 0 and at least
        ``1 - threshold`` as 1, so a specialist is needed only where the other's weight is
        below ``1 - threshold`` (0: every face blends, nothing is skipped).
    halo : int
        Only for ``stage="first"``: rings of faces around the faces where a specialist is
        needed that its later stages run on too (its filters read neighbours).
    sure : {"blend", "clip"}
        Only for a first-stage gate beside a blending one (a ``skip_gate``): on a face both
        specialists ran on, ``"blend"`` takes the blending gate's weight; ``"clip"`` keeps this
        gate's 0 or 1 where it is sure (:func:`hybrid_weights`).

    Attributes
    ----------
    mean_, scale_ : numpy.ndarray, shape (k,)
        Feature standardisation.
    W1_ : numpy.ndarray, shape (k, hidden)
    b1_ : numpy.ndarray, shape (hidden,)
    w2_ : numpy.ndarray, shape (hidden,)
    b2_ : float
    mesh_bias_ : bool
        Whether the per-mesh columns are folded into the first layer's bias.
    held_out_meshes_ : numpy.ndarray of int
        The meshes the fit held out for the early stop (whole groups).
    fit_record_ : dict
        Steps, meshes, the best step and the training and held-out losses (degrees) at it.
    """

    _fitted_attribute = "W1_"
    _not_fitted_message = "This FaceGate is not fitted yet."

    def __init__(self, *, hidden: int = 16, rounds: int = SMOOTHING_ROUNDS, epochs: int = 300, lr: float = 0.03,
                 weight_decay: float = 1e-4, patience: int = 25, random_state: int = 0, features=None,
                 stage: str = "last", threshold: float = 0.0, halo: int = 2, sure: str = "blend"):
        self.hidden = hidden
        self.rounds = rounds
        self.epochs = epochs
        self.lr = lr
        self.weight_decay = weight_decay
        self.patience = patience
        self.random_state = random_state
        self.features = features
        self.stage = stage
        self.threshold = threshold
        self.halo = halo
        self.sure = sure

    @property
    def feature_names(self) -> tuple:
        """The gate's inputs, in order (every gate feature unless ``features`` names fewer)."""
        return all_gate_features() if self.features is None else tuple(self.features)

    @property
    def n_face_features(self) -> int:
        return sum(f in FACE_FEATURES for f in self.feature_names)

    def check_options(self):
        if self.stage not in GATE_STAGES:
            raise MeshValidationError(f"stage must be one of {GATE_STAGES}, got {self.stage!r}")
        t = self.threshold
        if not isinstance(t, (int, float)) or isinstance(t, bool) or not 0.0 <= float(t) < 0.5:
            raise MeshValidationError(f"threshold must be a number in [0, 0.5), got {t!r}")
        if self.stage == "last" and float(t) != 0.0:
            raise MeshValidationError("threshold needs stage='first': a gate on the last stages decides after they ran")
        check_int(self.halo, "halo")
        if self.sure not in ("blend", "clip"):
            raise MeshValidationError(f"sure must be 'blend' or 'clip', got {self.sure!r}")
        if self.sure != "blend" and self.stage != "first":
            raise MeshValidationError("sure needs stage='first': only a first-stage gate decides which faces are sure")
        names = all_gate_features()
        feats = self.feature_names
        if [f for f in names if f in feats] != list(feats) or len(set(feats)) != len(feats):
            raise MeshValidationError(f"features must be distinct gate features in the order of all_gate_features(), "
                                      f"got {list(feats)}")

    def fit(self, *args, **kwargs):
        """Moved to the training side: :class:`meshlab_rnn.gate_training.TrainableFaceGate` fits a gate.

        Raises
        ------
        AttributeError
            Always, naming the class that fits.
        """
        raise AttributeError("FaceGate.fit moved to the training side: fit a meshlab_rnn.gate_training.TrainableFaceGate "
                             "(same parameters; torch, the 'train' extra)")

    def logits(self, X, mesh=None) -> np.ndarray:
        """Raw per-face logits before the smoothing, shape (n,), numpy only.

        ``X`` (n, k) in the broadcast layout (of :attr:`feature_names`, or of all of
        :func:`all_gate_features`, as :func:`gate_features` gives them), or, with ``mesh`` (g,), the
        per-face features (n, f) and the per-mesh ones, folded into the first layer's bias.
        """
        self._check_fitted()
        X = np.asarray(X, dtype=np.float64)
        names = all_gate_features()
        if mesh is None and X.ndim == 2 and X.shape[1] == len(names) != len(self.feature_names):
            X = X[:, [names.index(f) for f in self.feature_names]]  # every feature given: the gate's columns
        if mesh is None:
            if getattr(self, "mesh_bias_", False):  # the broadcast layout: its per-mesh columns are its first row's
                X, mesh = X[:, :self.n_face_features], X[0, self.n_face_features:] if len(X) else None
                if mesh is None:
                    return np.zeros(0)
            else:
                Z = (X - self.mean_) / self.scale_
                return np.tanh(Z @ self.W1_ + self.b1_) @ self.w2_ + self.b2_
        kf = X.shape[1]
        zm = (np.asarray(mesh, dtype=np.float64) - self.mean_[kf:]) / self.scale_[kf:]
        bias = self.b1_ + zm @ self.W1_[kf:]
        Z = (X - self.mean_[:kf]) / self.scale_[:kf]
        return np.tanh(Z @ self.W1_[:kf] + bias) @ self.w2_ + self.b2_

    def weights(self, X, ctx: MeshContext, mesh=None) -> np.ndarray:
        """Per-face CAD weights in [0, 1], shape (m,): the logits smoothed over the surface, then the sigmoid."""
        z = smooth_on_faces(self.logits(X, mesh), ctx, int(self.rounds))
        return 1.0 / (1.0 + np.exp(-np.clip(z, -60, 60)))

    def weights_for(self, ctx: MeshContext, N_noisy, N_organic, N_cad, route) -> np.ndarray:
        """:meth:`weights` from the normals of the stage the gate reads (see :func:`gate_features`), shape (m,)."""
        if getattr(self, "mesh_bias_", False):
            X, mesh = gate_inputs(ctx, N_noisy, N_organic, N_cad, route, features=self.feature_names)
            return self.weights(X, ctx, mesh)
        return self.weights(gate_features(ctx, N_noisy, N_organic, N_cad, route), ctx)

    def clipped(self, p) -> np.ndarray:
        """``p`` with weights at most :attr:`threshold` set to 0 and at least ``1 - threshold`` to 1."""
        return clip_weights(p, self.threshold)

    def needed(self, p) -> dict:
        """Where each specialist is needed, from the :meth:`clipped` weights ``p`` (m,): ``{"organic": mask, "cad": mask}``.

        The organic specialist is needed where ``p < 1``, the CAD one where ``p > 0``; at
        threshold 0 both are needed everywhere, as :attr:`threshold` promises (nothing
        is skipped), also where the sigmoid of a large logit rounds to exactly 0 or 1
        (``1 / (1 + exp(-37)) == 1.0`` in double precision).

        Parameters
        ----------
        p : numpy.ndarray, shape (m,)

        Returns
        -------
        dict of numpy.ndarray of bool, shape (m,)
        """
        p = np.asarray(p, dtype=np.float64)
        if float(self.threshold) == 0.0:
            return {"organic": np.ones(p.shape, bool), "cad": np.ones(p.shape, bool)}
        return {"organic": p < 1.0, "cad": p > 0.0}

    def to_arrays(self, prefix: str = "gate_") -> dict:
        self._check_fitted()
        return {f"{prefix}mean": self.mean_, f"{prefix}scale": self.scale_, f"{prefix}W1": self.W1_,
                f"{prefix}b1": self.b1_, f"{prefix}w2": self.w2_, f"{prefix}b2": np.array([self.b2_])}

    @classmethod
    def from_arrays(cls, arrays: dict, *, n_features: int, prefix: str = "gate_", mesh_bias: bool = False,
                    **params) -> "FaceGate":
        """A fitted gate from :meth:`to_arrays`' arrays.

        Raises
        ------
        ModelError
            On arrays of the wrong shapes or with NaN/inf, or invalid ``params``.
        """
        from .cascade import ModelError

        g = cls(**params)
        try:
            g.check_options()
        except MeshValidationError as exc:
            raise ModelError(f"gate settings: {exc}") from None
        if len(g.feature_names) != n_features:
            raise ModelError("the gate's feature list does not match its feature count")
        try:
            g.mean_, g.scale_, g.W1_, g.b1_, g.w2_ = (np.asarray(arrays[f"{prefix}{n}"], dtype=np.float64)
                                                      for n in ("mean", "scale", "W1", "b1", "w2"))
            g.b2_ = float(np.asarray(arrays[f"{prefix}b2"], dtype=np.float64).ravel()[0])
        except KeyError as exc:
            raise ModelError(f"gate array {exc} is missing") from None
        h = g.W1_.shape[1] if g.W1_.ndim == 2 else -1
        if (g.mean_.shape != (n_features,) or g.scale_.shape != (n_features,) or g.W1_.shape != (n_features, h)
                or g.b1_.shape != (h,) or g.w2_.shape != (h,)):
            raise ModelError("gate arrays do not match the gate's feature count")
        if not all(np.isfinite(a).all() for a in (g.mean_, g.scale_, g.W1_, g.b1_, g.w2_)) or not np.isfinite(g.b2_):
            raise ModelError("gate arrays hold NaN or inf")
        g.hidden = h
        g.mesh_bias_ = bool(mesh_bias)
        return g


# ---------------------------------------------------------------------------
# the mixture's orchestration: both specialists on one trusted mesh, the blend, the final update
# (a RoutedDenoiser's ``_specialists``, ``_blend``, ``_final`` and ``_mix`` call these)
# ---------------------------------------------------------------------------

#: Meshes of up to this many faces run a mixture's two specialists side by side (two threads); larger
#: ones one after the other, which holds one specialist's filter bank and stage data at a time, not two.
SIDE_BY_SIDE_MAX_FACES = 400_000


def _side_by_side(names, threads: int, fn) -> dict:
    """``{name: fn(name)}`` for two specialists in two threads, each with half of the filter threads.

    The one still running when the other is done gets them all (:func:`thread_share`).
    """
    from concurrent.futures import ThreadPoolExecutor

    from .normal_filters import thread_share

    running = {name: True for name in names}

    def share():  # half the threads each; all of them to the one left running
        return max(1, threads // max(1, sum(running.values())))

    def run(name):
        try:
            with thread_share(share):
                return fn(name)
        finally:
            running[name] = False

    with ThreadPoolExecutor(max_workers=2, thread_name_prefix="meshlab-rnn-specialist") as pool:
        futures = {name: pool.submit(run, name) for name in names}
        return {name: futures[name].result() for name in names}


def run_specialists(model, V, ctx, route_features):
    """Routing features and both specialists' last stages on a trusted mesh: ``(feats, proba, out)``.

    The specialists' first stages read the same filter chains of the input
    mesh: they are computed once, two chains side by side. Then, with two or
    more filter threads and up to :data:`SIDE_BY_SIDE_MAX_FACES` faces, the two
    specialists run side by side in two threads, each with half of the filter
    threads (the one still running when the other is done gets them all). Every
    BLAS product runs with one thread meanwhile, so the result is the same, to
    the bit, whichever way they ran.
    """
    from ._blas import single_thread_blas
    from .normal_filters import FilterBank, filter_threads

    names = ("organic", "cad")
    threads = filter_threads()
    side_by_side = threads >= 2 and ctx.n_faces <= SIDE_BY_SIDE_MAX_FACES
    try:
        with single_thread_blas():
            feats = route_features(V, ctx)
            proba = {c: float(q) for c, q in zip(model.router.classes_, model.router.predict_proba_features(feats)[0])}
            banks, _ = _pin_first_chains(model, V, ctx, names, threads)
            if not side_by_side:
                # Both first stages, then the input's banks and chains go, then the later stages:
                # one specialist's later banks never sit beside the input's.
                runs = {name: model.experts[name].run_active_stages(V, ctx) for name in names}
                last = {name: next(runs[name][0]) for name in names}
                FilterBank.release(ctx)
                for bank in banks:
                    bank.drop_chains()
                del banks, bank  # the loop variable too: it would keep the last bank's weights alive
                for name in names:
                    for last[name] in runs[name][0]:
                        pass
                    FilterBank.release(ctx)  # this specialist's last bank, before the other builds its own
                out = {name: (last[name][1], last[name][2], runs[name][1]) for name in names}
            else:
                # the topology the stages read, built once here rather than raced for by the threads
                ctx.edges, ctx.edge_adjacent_pairs, ctx.vertex_blocks  # noqa: B018

                readers = {"left": len(names)}
                lock = threading.Lock()

                def first_done():  # the last first stage frees the input's banks and chains, not the end of the run
                    with lock:
                        readers["left"] -= 1
                        if readers["left"] == 0:
                            _release_input(ctx, V, banks)

                def run(name):
                    stages, fidelity = model.experts[name].run_active_stages(V, ctx)
                    for s, V_s, Np in stages:
                        if s == 0:
                            first_done()
                    return V_s, Np, fidelity

                out = _side_by_side(names, threads, run)
    finally:
        FilterBank.release(ctx)
    return feats, proba, out

#: A specialist whose later stages are needed on more than this fraction of the faces (with the halo)
#: runs them on the whole mesh: a sub-mesh that is most of the mesh saves little and costs a copy.
WHOLE_MESH_FRACTION = 0.6


def _release_input(ctx, V, banks: list) -> None:
    """Free the input mesh's banks and chains, and only them: a later stage's bank, cached beside them, stays.

    ``banks`` (the pinned ones) is emptied, so that no reference here keeps their weights alive.
    """
    from .normal_filters import FilterBank

    FilterBank.release_pinned(ctx, V)  # the router's bank of the input mesh too, not a later stage's
    for bank in banks:
        bank.drop_chains()
    banks.clear()


def _pin_first_chains(model, V, ctx, names, threads):
    """Pin the input mesh's banks and compute both first stages' filter chains once: the banks."""
    from .geometry import mean_centroid_distance
    from .normal_filters import FilterBank

    scale = mean_centroid_distance(V, ctx.F, context=ctx)  # as the cascades' stages name it
    chains: dict[int, list] = {}
    for name in names:
        ring, requests = model.experts[name].first_chains()
        chains.setdefault(ring, []).extend(requests)
    banks = [FilterBank.pin(V, ctx, ring=ring, scale=scale) for ring in chains]
    for bank, requests in zip(banks, chains.values()):
        bank.prefetch_chains(requests, threads=threads)
    return banks, scale


def dilate_faces(ctx: MeshContext, faces: np.ndarray, rings: int) -> np.ndarray:
    """``faces`` (m,) bool grown by ``rings`` rings of faces that share a vertex with it, shape (m,)."""
    out = np.asarray(faces, bool).copy()
    F = ctx.F
    for _ in range(int(rings)):
        touched = np.zeros(ctx.n_vertices, bool)
        touched[F[out].ravel()] = True
        grown = touched[F].any(axis=1)
        if (grown == out).all():
            break
        out = grown
    return out


def faces_with_outputs(ctx: MeshContext, needed: np.ndarray, stages: int, halo: int) -> np.ndarray:
    """The faces where a specialist's last-stage output exists under :func:`run_gated`, shape (m,) bool.

    A one-stage specialist (the light-noise stop) has it everywhere; one needed nowhere, nowhere;
    one whose needed faces grown by ``halo`` rings are more than :data:`WHOLE_MESH_FRACTION` of the
    mesh runs on the whole mesh, so everywhere; otherwise on its needed faces (the halo's outer
    faces only serve its filters).
    """
    needed = np.asarray(needed, bool)
    if stages <= 1:
        return np.ones(ctx.n_faces, bool)
    if not needed.any():
        return needed.copy()
    if dilate_faces(ctx, needed, halo).mean() > WHOLE_MESH_FRACTION:
        return np.ones(ctx.n_faces, bool)
    return needed.copy()


def hybrid_weights(p: np.ndarray, q: np.ndarray, ran_organic: np.ndarray, ran_cad: np.ndarray, *,
                   sure: str = "blend") -> np.ndarray:
    """The CAD weights of a mixture whose first-stage gate decided what ran: shape (m,).

    ``q`` (the last-stage gate's weights) where both specialists' outputs exist, 1 where only the
    CAD one's does, 0 where only the organic one's; ``p`` (the first-stage gate's clipped weights) is
    kept only where neither does (which :func:`run_gated` never leaves). With ``sure="blend"`` a face
    both specialists ran on keeps its blend, whatever the first-stage gate said; with ``"clip"`` a
    face where the first-stage gate is sure (``p`` 0 or 1) keeps ``p`` even where both ran.
    """
    both = ran_organic & ran_cad
    if sure == "clip":
        both &= (p > 0.0) & (p < 1.0)
    elif sure != "blend":
        raise MeshValidationError(f"sure must be 'blend' or 'clip', got {sure!r}")
    return np.where(both, q, np.where(ran_cad & ~ran_organic, 1.0, np.where(ran_organic & ~ran_cad, 0.0, p)))


def _sub_mesh(ctx: MeshContext, V, faces: np.ndarray):
    """The faces ``faces`` (bool) as their own mesh: ``(ctx_sub, V_sub, vertices)``, vertices in ascending order."""
    from .geometry import face_subset

    F, vertices = face_subset(ctx.F, faces)
    sub = MeshContext(F, vertices.size)
    return sub, sub.trust(np.ascontiguousarray(V[vertices])), vertices


def _later_stages(expert, V, ctx, scale, first, n, needed, halo):
    """One specialist's later stages where ``needed``: ``(V_s, Np, faces run)``, whole mesh or a sub-mesh.

    ``first`` is the whole mesh's ``(generator, (0, V, Np0))``: its generator continues on the whole
    mesh; on a sub-mesh the stages restart from ``Np0`` there, and every face outside keeps its
    first-stage normal, every vertex outside its input position (the blend gives them no weight).
    """
    from .normal_filters import FilterBank

    gen, (_, V0, N0) = first
    region = dilate_faces(ctx, needed, halo)
    if region.mean() > WHOLE_MESH_FRACTION:
        V_s, Np = V0, N0
        for _, V_s, Np in gen:
            pass
        FilterBank.release(ctx)  # this specialist's last bank, before the other builds its own
        return V_s, Np, ctx.n_faces
    gen.close()
    sub, V_sub, vertices = _sub_mesh(ctx, V0, region)
    for _, V_s_sub, Np_sub in expert.run_stages(V_sub, sub, n, scale=scale, first=np.ascontiguousarray(N0[region])):
        pass
    FilterBank.release(sub)
    V_s = np.array(V0, copy=True)
    V_s[vertices] = V_s_sub
    Np = np.array(N0, copy=True)
    Np[region] = Np_sub
    return ctx.trust(V_s), Np, int(region.sum())


def run_gated(model, V, ctx, route_features, *, gate=None):
    """The mixture with a first-stage gate: ``(feats, proba, out, p, later, ran)``; only the needed later stages run.

    Both specialists' first stages run on the whole mesh (their filter chains computed once), then
    the gate reads them: ``p`` are its weights, clipped by its threshold ``t`` (at most ``t``: 0, at
    least ``1 - t``: 1), so that the organic specialist is needed only on faces with ``p < 1`` and
    the CAD one on faces with ``p > 0``. A specialist needed nowhere runs no later stage (its
    first-stage output stands in, with no weight); one needed on part of the mesh runs them on the
    needed faces grown by the gate's ``halo`` rings (its filters read neighbours), or on the whole
    mesh when that is more than :data:`WHOLE_MESH_FRACTION` of it. ``later`` is the faces each
    specialist's later stages ran on (0 for a one-stage or a skipped specialist), ``ran`` the faces
    where each one's last-stage output exists (:func:`faces_with_outputs`). With two or more
    filter threads, two specialists that both run later stages run them side by side, as
    :func:`run_specialists` does, to the same bits. ``gate`` is the first-stage gate that decides
    (default: the model's ``skip_gate``, or its ``gate``).
    """
    from ._blas import single_thread_blas
    from .geometry import unit_face_normals
    from .normal_filters import FilterBank, filter_threads

    names = ("organic", "cad")
    threads = filter_threads()
    if gate is None:
        gate = getattr(model, "skip_gate", None) or model.gate
    try:
        with single_thread_blas():
            feats = route_features(V, ctx)
            proba = {c: float(q) for c, q in zip(model.router.classes_, model.router.predict_proba_features(feats)[0])}
            banks, scale = _pin_first_chains(model, V, ctx, names, threads)
            plan = {name: model.experts[name].stage_plan(V, ctx) for name in names}  # (stages, fidelity)
            first = {}
            for name in names:
                gen = model.experts[name].run_stages(V, ctx, plan[name][0])
                first[name] = (gen, next(gen))
            # the input's banks and chains have no reader left: both first stages are done
            FilterBank.release(ctx)
            for bank in banks:
                bank.drop_chains()
            del banks
            N0 = unit_face_normals(V, ctx.F)[0]
            p = gate.clipped(gate.weights_for(ctx, N0, first["organic"][1][2], first["cad"][1][2], feats))
            needed = gate.needed(p)
            ran = {name: faces_with_outputs(ctx, needed[name], plan[name][0], gate.halo) for name in names}
            todo = [name for name in names if plan[name][0] > 1 and needed[name].any()]
            out, later = {}, {name: 0 for name in names}
            for name in names:
                if name not in todo:
                    first[name][0].close()
                    out[name] = (first[name][1][1], first[name][1][2], plan[name][1])
            ctx.edges, ctx.edge_adjacent_pairs, ctx.vertex_blocks  # noqa: B018 - built once, not raced for

            def one(name):
                V_s, Np, faces = _later_stages(model.experts[name], V, ctx, scale, first[name], plan[name][0],
                                               needed[name], gate.halo)
                return (V_s, Np, plan[name][1]), faces

            if len(todo) == 2 and threads >= 2 and ctx.n_faces <= SIDE_BY_SIDE_MAX_FACES:
                done = _side_by_side(todo, threads, one)
            else:
                done = {name: one(name) for name in todo}
            for name, (o, faces) in done.items():
                out[name], later[name] = o, faces
    finally:
        FilterBank.release(ctx)
    log.info("first-stage gate (t=%g): later stages on %s faces of %d", gate.threshold,
             ", ".join(f"{k} {v}" for k, v in later.items()), ctx.n_faces)
    return feats, proba, out, p, later, ran


def _blend_normals(No: np.ndarray, Nc: np.ndarray, p: np.ndarray) -> np.ndarray:
    """``normalise(p n_cad + (1 - p) n_organic)`` per face, shape (m, 3)."""
    N = p[:, None] * Nc + (1.0 - p[:, None]) * No
    N /= np.maximum(np.linalg.norm(N, axis=1, keepdims=True), 1e-300)
    return N


def run_shared(model, V, ctx, route_features, *, describe: int | None = None):
    """The mixture of specialists that share their stages: ``(feats, proba, out, p)`` on a trusted mesh.

    Issue 30: specialists that read the same descriptor (:meth:`CascadeDenoiser.shares_stages
    <meshlab_rnn.cascade.CascadeDenoiser.shares_stages>`) cost one cascade, not two. Each stage
    computes its descriptor once, from the blend of the previous stage; both specialists'
    regressors read it; the first-stage gate's weights ``p`` (m,), from the first stage's two
    outputs, blend every stage's normals, and the next stage filters the blend. A specialist whose
    own plan ends earlier (the light-noise stop of an organic specialist) keeps its last output in
    the blends after it, and its last stage's input mesh is its anchor, as when the specialists run
    apart. ``out`` has each specialist's ``(V_s, N, fidelity)``: its last stage's input mesh, its
    last normals and the fidelity override of its plan, so that :func:`blend_specialists` finishes
    as for a mixture that ran them apart.

    With ``describe`` (a 1-based stage, at most the specialists' stage count) the earlier stages
    run as above and the :class:`~meshlab_rnn.descriptors.Descriptors` that stage reads is
    returned instead (whatever the light-noise stop would have run).

    Raises
    ------
    MeshValidationError
        If ``describe`` is not a stage of the specialists.
    """
    from ._blas import single_thread_blas
    from .descriptors import compute_descriptors
    from .geometry import mean_centroid_distance, unit_face_normals
    from .normal_filters import FilterBank

    names = ("organic", "cad")
    experts = [model.experts[name] for name in names]
    if describe is not None:
        describe = check_int(describe, "describe", minimum=1)
        if describe > len(experts[0].stages_):
            raise MeshValidationError(f"describe must be at most {len(experts[0].stages_)} (the specialists' stages), "
                                      f"got {describe}")
    try:
        with single_thread_blas():
            feats = route_features(V, ctx)
            proba = {c: float(q) for c, q in zip(model.router.classes_, model.router.predict_proba_features(feats)[0])}
            plans = [e.stage_plan(V, ctx) for e in experts]  # (stages, fidelity), the light-noise stop's
            counts = [n for n, _ in plans] if describe is None else [describe, describe]
            scale = mean_centroid_distance(V, ctx.F, context=ctx)
            N0 = unit_face_normals(V, ctx.F)[0]
            V_s, N, p = V, N0, None
            last = [None, None]  # each specialist's (V_s, normals) of its last stage so far
            config = experts[0].descriptor_config_
            for s in range(max(counts)):
                d = compute_descriptors(V_s, ctx.F, N, kind=experts[0].stages_[s]["kind"], config=config,
                                        context=ctx, scale=scale)
                if describe == s + 1:
                    return d
                for k, e in enumerate(experts):
                    if s < counts[k]:
                        last[k] = (V_s, e.predict_stage(s, d))
                del d
                (_, No), (_, Nc) = last
                if p is None:
                    p = model.gate.weights_for(ctx, N0, No, Nc, feats)
                if s + 1 < max(counts):
                    Np = _blend_normals(No, Nc, p)
                    FilterBank.release(ctx)  # this stage's filters are done; the next reads a new mesh
                    V_s, N = experts[0].next_stage_input(V_s, ctx, Np)  # both step alike (shares_stages)
    finally:
        FilterBank.release(ctx)
    out = {name: (last[k][0], last[k][1], plans[k][1]) for k, name in enumerate(names)}
    log.info("shared stages: %s", ", ".join(f"{name} {n}" for name, n in zip(names, counts)))
    return feats, proba, out, p


def blend_specialists(model, V, ctx, out, p):
    """Blend the specialists' normals with per-face CAD weights ``p``: ``(V_anchor, N, fidelity, share_cad)``."""
    from .geometry import triangle_areas

    (Vo, No, fo), (Vc, Nc, fc) = out["organic"], out["cad"]
    N = _blend_normals(No, Nc, p)
    # each vertex's anchor mixes the specialists' meshes by the mean weight of its faces
    pv = np.bincount(ctx.F.ravel(), weights=np.repeat(p, 3), minlength=V.shape[0])
    pv /= np.maximum(np.bincount(ctx.F.ravel(), minlength=V.shape[0]), 1)
    V_anchor = pv[:, None] * Vc + (1.0 - pv[:, None]) * Vo
    area = triangle_areas(V, ctx.F)  # trusted V and F
    share_cad = float((p * area).sum() / max(area.sum(), 1e-300))
    fo, fc = (f if f is not None else (m.fidelity if m.vertex_update == "solve" else None)
              for f, m in ((fo, model.experts["organic"]), (fc, model.experts["cad"])))
    if fo is not None and fc is not None:  # both solve: the fidelity in between, by surface share
        fidelity = float(np.exp(share_cad * np.log(fc) + (1.0 - share_cad) * np.log(fo)))
    else:  # the leading specialist's own update (None: its Eq 13 iterations)
        fidelity = fc if share_cad >= 0.5 else fo
    return ctx.trust(V_anchor), N, fidelity, share_cad

def leading_specialist(share_cad: float) -> str:
    """The specialist whose final update the mixture runs: the one with the larger share of the surface (CAD on a tie)."""
    return "cad" if share_cad >= 0.5 else "organic"


def final_update(model, V_anchor, N, ctx, fidelity, share_cad, vertex_iterations=None, original=None):
    # ``original``: the input mesh, for the leading specialist's self-check and sliver share (None: V_anchor)
    lead = model.experts[leading_specialist(share_cad)]
    cap = None if vertex_iterations is None else check_int(vertex_iterations, "vertex_iterations")
    out = lead.final_update(V_anchor, N, ctx, fidelity=fidelity, cap=cap, original=original)
    return np.array(out, copy=True)

_routes = threading.local()


@contextlib.contextmanager
def route_reports():
    """Collect how a model of specialists handled each mesh denoised in this thread inside the block.

    A cached model is shared by the threads of a Dask worker, so an attribute set
    on it (``last_route_``) is whatever the last thread wrote; the filters and the
    batch take each mesh's route from here instead, as :func:`meshlab_rnn.vertex_update.solve_reports`
    does for the solve, without changing what the models return.

    Yields
    ------
    list of dict
        Filled as meshes are routed: ``mode``, ``expert``, ``share``, ``proba``.
    """
    outer = getattr(_routes, "stack", None)
    _routes.stack = collected = []
    try:
        yield collected
    finally:
        _routes.stack = outer
        if outer is not None:
            outer.extend(collected)


def record_route(model, route: dict) -> None:
    """Report a mesh's route to this thread's :func:`route_reports` blocks (and as ``model.last_route_``)."""
    model.last_route_ = route  # kept for interactive use; not thread-safe on a shared model
    stack = getattr(_routes, "stack", None)
    if stack is not None:
        stack.append(route)


def mix(model, V, ctx, route_features):
    """The mixture's blend on a trusted mesh: ``(V_anchor, N, fidelity, share_cad)``; sets :attr:`last_route_`."""
    from .geometry import unit_face_normals
    
    extra = {}
    decider = getattr(model, "skip_gate", None) or (model.gate if model.gate.stage == "first" else None)
    if getattr(model, "stages", "separate") == "shared":
        feats, proba, out, p = run_shared(model, V, ctx, route_features)
        extra = {"stages": "shared"}
    elif decider is not None:
        feats, proba, out, p, later, ran = run_gated(model, V, ctx, route_features, gate=decider)
        extra = {"later_stage_faces": later, "faces": int(ctx.n_faces)}
        if decider is not model.gate:  # the last-stage gate blends the faces where both specialists ran
            N0 = unit_face_normals(V, ctx.F)[0]
            q = model.gate.weights_for(ctx, N0, out["organic"][1], out["cad"][1], feats)
            p = hybrid_weights(p, q, ran["organic"], ran["cad"], sure=decider.sure)
    else:
        feats, proba, out = run_specialists(model, V, ctx, route_features)
        N0 = unit_face_normals(V, ctx.F)[0]
        p = model.gate.weights_for(ctx, N0, out["organic"][1], out["cad"][1], feats)
    V_anchor, N, fidelity, share_cad = blend_specialists(model, V, ctx, out, p)
    share = {"organic": 1.0 - share_cad, "cad": share_cad}
    record_route(model, {"mode": "mixture", "expert": max(share, key=share.get), "share": share, "proba": proba,
                         **extra})
    log.info("mixture: cad %.0f%% of the surface, organic %.0f%% (router: %s)", 100 * share_cad, 100 * (1 - share_cad),
             ", ".join(f"{k} {v:.2f}" for k, v in proba.items()))
    return V_anchor, N, fidelity, share_cad
