"""Multi-scale face descriptors (paper Eq 6-7), expressed in a per-face local frame.

A descriptor stacks L filtered normals of a face::

    D_i   = (n_i'(sigma_1), ..., n_i'(sigma_L))      bilateral filter, Eq 3  (stages 2, 3)
    D_g,i = (n_g,i'(sigma_1), ..., n_g,i'(sigma_L))  guided filter, Eq 4-5   (stage 1)

The paper does not list its (sigma_s, sigma_r) pairs. Here the scales come
from a small set of range sigmas, each iterated and read off at several
iteration counts ("checkpoints"): repeated filtering over a 1-ring widens the
spatial support, so one run of 16 iterations yields the normals at 1, 2, 4, 8
and 16 iterations for the price of 16. ``sigma_r = inf`` is the purely
spatial (Gaussian) filter, the most smoothed member. The stage's input normal
itself is the first member (a filter with zero iterations).

**Local frame.** A face's descriptor is rotated into a frame that moves with
the surface, so that a regressor does not have to learn every orientation:
``z`` is a feature-preserving member (the last checkpoint of the largest
finite range sigma; or, optionally, the most smoothed member), ``x`` the in-plane direction along which
neighbouring normals vary most (the middle eigenvector of the normal voting
tensor, which at a sharp edge points across it), its sign fixed by the
skewness of the neighbouring normals along it, and ``y = z x x``. The
regressor predicts the normal in this frame; :func:`to_world` rotates it back.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import asdict, dataclass

import numpy as np
import scipy.sparse as sp

from .coarse import coarse_chain, coarse_levels
from .diffusion import implicit_diffusion
from .geometry import MeshContext, normalize_rows
from .normal_filters import FilterBank, columnwise_product, filter_pool, filter_threads
from .validation import MeshValidationError, check_face_vectors

__all__ = ["DescriptorConfig", "Descriptors", "compute_descriptors", "to_world", "to_local"]

KINDS = ("guided", "bilateral")
_CHUNK = 1 << 16  # rows per chunk of the in-place rotation into the local frame
#: Meshes with fewer neighbourhood entries (about 4k faces) build their local frames in one thread.
_FRAME_THREAD_MIN_NNZ = 50_000
#: Rows per sub-block of the local frames (bounds their float64 temporaries).
_FRAME_ROWS = 1 << 16


def _check_kind(kind) -> None:
    if kind not in KINDS:
        raise MeshValidationError(f"kind must be one of {KINDS}, got {kind!r}")


@dataclass(frozen=True)
class DescriptorConfig:
    """Filter bank of a descriptor.

    Parameters
    ----------
    sigma_r : tuple of float
        Range sigmas; ``math.inf`` means no range term (a Gaussian filter).
    checkpoints : tuple of int
        Increasing iteration counts at which each filter's normals are read off.
    sigma_s : float
        Spatial sigma relative to the mesh scale (mean adjacent-centroid distance).
    ring : int
        Vertex-ring radius of the filter neighbourhood.
    include_input : bool
        Put the stage's input normals first in the descriptor.
    local_frame : bool
        Express the descriptor in the per-face local frame (rotation invariance).
    frame_axis : {"feature", "smooth", "mild", "taubin"}
        The frame's z axis: the feature-preserving member with the largest
        finite ``sigma_r`` at the last checkpoint (default; better on the
        validation split), or the most smoothed member (``sigma_r = inf``), or
        a mildly filtered member (the smallest finite ``sigma_r`` at the middle
        checkpoint), which keeps fine organic detail in the frame, or the
        last Taubin member (needs ``taubin``).
    taubin : tuple of int
        Also stack the face normals of the mesh after these numbers of
        Taubin smoothing steps (uniform Laplacian, lambda 0.5, mu -0.53, as
        PyMeshLab's default). A step beyond the paper: the normal filters
        smooth normals only, while low noise on finely detailed organic
        surfaces is removed best by a gentle low-pass on the positions.
    frame_sigma_s : float
        Spatial sigma (relative to the mesh scale) of the neighbourhood
        weights that orient the local frame's x axis (the voting tensor and
        the skewness sign). 1.0, what every model so far was trained with
        (a model file without the key reads 1.0).
    implicit : tuple of (float, float)
        Also stack, for each ``(sigma_r, t)``, the input normals after one implicit step of
        screened diffusion of time ``t`` (:func:`meshlab_rnn.diffusion.implicit_diffusion`; range
        sigma ``sigma_r``, ``math.inf`` for none): one sparse solve whose reach grows with
        ``sqrt(t)``, as the explicit members' with ``sqrt(checkpoints[-1])`` (issue 30).
        Empty (default): the descriptor of every model so far.
    gaussian_checkpoints : tuple of int
        Further read-offs of the Gaussian member (``sigma_r = inf``, which must be among
        ``sigma_r``) beyond ``checkpoints[-1]``, increasing: reach for the Gaussian chain alone,
        whose passes are linear and cheap, while the range filters stop at ``checkpoints[-1]``
        (issue 30 item 4). Stacked after the other members. Empty (default): the descriptor of
        every model so far.
    coarse : tuple of (int, float, int)
        Also stack, for each ``(level, sigma_r, passes)``, the last checkpoint of the ``sigma_r``
        chain (which must be among ``sigma_r``) corrected by ``passes`` filter passes on the
        faces' ``level``-th level of aggregates (:func:`meshlab_rnn.coarse.coarse_filter`: bilateral
        passes there, Gaussian for ``sigma_r = inf``; the aggregates are built once per descriptor,
        guided by the last checkpoint of the smallest ``sigma_r``'s chain): reach for a few cheap
        passes on a graph six times smaller than the faces' at level 1 (issue 30 item 1). Levels
        1-8, no triple twice; stacked last. Empty (default): the descriptor of every model so far.
    """

    sigma_r: tuple = (0.2, 0.4, math.inf)
    checkpoints: tuple = (1, 2, 4, 8, 16)
    sigma_s: float = 1.0
    ring: int = 1
    include_input: bool = True
    local_frame: bool = True
    frame_axis: str = "feature"
    taubin: tuple = ()
    frame_sigma_s: float = 1.0
    implicit: tuple = ()
    gaussian_checkpoints: tuple = ()
    coarse: tuple = ()

    def __post_init__(self):
        if not self.sigma_r or any((not isinstance(s, (int, float))) or s <= 0 for s in self.sigma_r):
            raise MeshValidationError(f"sigma_r must be positive numbers, got {self.sigma_r!r}")
        cps = tuple(self.checkpoints)
        if not cps or any(int(c) != c or c < 1 for c in cps) or list(cps) != sorted(set(cps)):
            raise MeshValidationError(f"checkpoints must be increasing positive integers, got {self.checkpoints!r}")
        for name in ("sigma_s", "frame_sigma_s"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not value > 0 or math.isinf(value):
                raise MeshValidationError(f"{name} must be a finite number > 0, got {value!r}")
        if math.inf not in self.sigma_r and self.local_frame:
            raise MeshValidationError("the local frame needs math.inf among sigma_r (its x axis and default z axis)")
        if self.frame_axis not in ("smooth", "feature", "mild", "taubin"):
            raise MeshValidationError(f"frame_axis must be 'smooth', 'feature', 'mild' or 'taubin', got {self.frame_axis!r}")
        tb = tuple(self.taubin)
        if any(int(c) != c or c < 1 for c in tb) or list(tb) != sorted(set(tb)):
            raise MeshValidationError(f"taubin must be increasing positive integers, got {self.taubin!r}")
        if self.frame_axis == "taubin" and not tb:
            raise MeshValidationError("frame_axis='taubin' needs taubin steps")
        object.__setattr__(self, "taubin", tuple(int(c) for c in tb))
        if self.frame_axis in ("feature", "mild") and all(math.isinf(s) for s in self.sigma_r):
            raise MeshValidationError(f"frame_axis={self.frame_axis!r} needs a finite sigma_r")
        object.__setattr__(self, "sigma_r", tuple(float(s) for s in self.sigma_r))
        if not isinstance(self.implicit, (tuple, list)):
            raise MeshValidationError(f"implicit must be (sigma_r > 0, finite t > 0) pairs, got {self.implicit!r}")
        implicit = []
        for pair in self.implicit:
            ok = isinstance(pair, (tuple, list)) and len(pair) == 2
            sr, t = pair if ok else (None, None)
            if not ok or any(isinstance(v, bool) or not isinstance(v, (int, float)) or not v > 0 for v in (sr, t)) \
                    or math.isinf(t):
                raise MeshValidationError(f"implicit must be (sigma_r > 0, finite t > 0) pairs, got {pair!r}")
            implicit.append((float(sr), float(t)))
        object.__setattr__(self, "implicit", tuple(implicit))
        object.__setattr__(self, "checkpoints", tuple(int(c) for c in cps))
        gcs = self.gaussian_checkpoints
        if not isinstance(gcs, (tuple, list)) or any(isinstance(c, bool) or not isinstance(c, numbers.Real)
                                                      or not math.isfinite(c) or int(c) != c for c in gcs):
            raise MeshValidationError(f"gaussian_checkpoints must be increasing integers, got {gcs!r}")
        gcs = tuple(int(c) for c in gcs)
        if gcs and (list(gcs) != sorted(set(gcs)) or gcs[0] <= self.checkpoints[-1]):
            raise MeshValidationError(f"gaussian_checkpoints must be increasing and above checkpoints[-1] "
                                      f"({self.checkpoints[-1]}), got {self.gaussian_checkpoints!r}")
        if gcs and math.inf not in self.sigma_r:
            raise MeshValidationError("gaussian_checkpoints needs math.inf among sigma_r (the Gaussian member)")
        object.__setattr__(self, "gaussian_checkpoints", gcs)
        if not isinstance(self.coarse, (tuple, list)):
            raise MeshValidationError(f"coarse must be (level >= 1, sigma_r in sigma_r, passes >= 1) triples, "
                                      f"got {self.coarse!r}")
        coarse = []
        for triple in self.coarse:
            ok = isinstance(triple, (tuple, list)) and len(triple) == 3
            level, sr, passes = triple if ok else (None, None, None)
            ints = all(isinstance(v, numbers.Integral) and not isinstance(v, bool) for v in (level, passes))
            if not (ok and ints and 1 <= level <= 8 and passes >= 1 and isinstance(sr, numbers.Real)
                    and not isinstance(sr, bool) and float(sr) in self.sigma_r):
                raise MeshValidationError(f"coarse must be (1 <= level <= 8, sigma_r in sigma_r, passes >= 1) triples, "
                                          f"got {triple!r}")
            if (int(level), float(sr), int(passes)) in coarse:
                raise MeshValidationError(f"coarse lists {triple!r} twice")
            coarse.append((int(level), float(sr), int(passes)))
        object.__setattr__(self, "coarse", tuple(coarse))

    @property
    def n_normals(self) -> int:
        """L, the number of normals in a descriptor."""
        return (len(self.sigma_r) * len(self.checkpoints) + int(self.include_input) + len(self.taubin)
                + len(self.implicit) + len(self.gaussian_checkpoints) + len(self.coarse))

    def filter_passes(self, kind: str = "bilateral") -> int:
        """The one-ring filter passes one descriptor of this configuration costs, for the range filter ``kind``.

        Per iteration, every range sigma's chain (up to ``checkpoints[-1]``) takes one pass with the
        bilateral filter and two with the guided one (its guidance's spatial pass, then the range
        pass), the Gaussian chain (up to its last read-off) one; a Gaussian pass costs about half a
        range pass (its weights are fixed). Taubin steps, implicit solves and the coarse members
        (their passes on the aggregates, one one-ring spreading per member, the aggregation) are
        not counted.

        Raises
        ------
        MeshValidationError
            If ``kind`` is neither ``"bilateral"`` nor ``"guided"``.
        """
        _check_kind(kind)
        gaussian = math.inf in self.sigma_r
        last = self.checkpoints[-1]
        far = self.gaussian_checkpoints[-1] if self.gaussian_checkpoints else last
        per_range = 2 if kind == "guided" else 1
        return per_range * (len(self.sigma_r) - int(gaussian)) * last + int(gaussian) * far

    @property
    def n_features(self) -> int:
        """3 L, the descriptor length."""
        return 3 * self.n_normals

    def member_names(self, kind: str = "bilateral") -> list[str]:
        """The L normals of a descriptor, in its order: each takes three columns (x, y, z of its frame).

        ``kind`` names the range filter (``"bilateral"``, Eq 6, or ``"guided"``, Eq 7); a member
        without a range term is ``"gaussian"``.

        Raises
        ------
        MeshValidationError
            On an unknown ``kind``.
        """
        _check_kind(kind)
        names = ["input"] if self.include_input else []
        for sr in self.sigma_r:
            what = "gaussian" if math.isinf(sr) else f"{kind} sigma_r={sr:g}"
            names += [f"{what} x{cp}" for cp in self.checkpoints]
        names += [f"taubin x{c}" for c in self.taubin]
        names += [f"implicit sigma_r={sr:g} t={t:g}" for sr, t in self.implicit]
        names += [f"gaussian x{cp}" for cp in self.gaussian_checkpoints]
        names += [f"coarse{lv} {'gaussian' if math.isinf(sr) else f'{kind} sigma_r={sr:g}'} x{k}"
                  for lv, sr, k in self.coarse]
        return names

    def to_dict(self) -> dict:
        """JSON-able form (``inf`` written as the string ``"inf"``)."""
        d = asdict(self)
        d["sigma_r"] = ["inf" if math.isinf(s) else s for s in self.sigma_r]
        d["checkpoints"] = list(self.checkpoints)
        d["taubin"] = list(self.taubin)
        d["implicit"] = [["inf" if math.isinf(sr) else sr, t] for sr, t in self.implicit]
        if not self.implicit:  # the model files of every descriptor without it stay as they were
            del d["implicit"]
        d["gaussian_checkpoints"] = list(self.gaussian_checkpoints)
        if not self.gaussian_checkpoints:  # likewise
            del d["gaussian_checkpoints"]
        d["coarse"] = [[lv, "inf" if math.isinf(sr) else sr, k] for lv, sr, k in self.coarse]
        if not self.coarse:  # likewise
            del d["coarse"]
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "DescriptorConfig":
        """Inverse of :meth:`to_dict`."""
        d = dict(d)
        d["sigma_r"] = tuple(math.inf if s == "inf" else float(s) for s in d["sigma_r"])
        d["checkpoints"] = tuple(d["checkpoints"])
        d.setdefault("frame_axis", "smooth")  # written before the option existed
        d["taubin"] = tuple(d.get("taubin", ()))
        implicit = d.get("implicit", ())
        if isinstance(implicit, (tuple, list)):  # "inf" as written by to_dict; the rest is checked by __post_init__
            implicit = tuple(tuple(math.inf if v == "inf" else v for v in p) if isinstance(p, (tuple, list)) else p
                             for p in implicit)
        d["implicit"] = implicit
        far = d.get("gaussian_checkpoints", ())
        # a list as written by to_dict; anything else is refused by name in __post_init__
        d["gaussian_checkpoints"] = tuple(far) if isinstance(far, (tuple, list)) else far
        coarse = d.get("coarse", ())
        if isinstance(coarse, (tuple, list)):  # "inf" as written by to_dict; the rest is checked by __post_init__
            coarse = tuple(tuple(math.inf if v == "inf" else v for v in t) if isinstance(t, (tuple, list)) else t
                           for t in coarse)
        d["coarse"] = coarse
        return cls(**d)


@dataclass
class Descriptors:
    """Descriptors of every face of one mesh.

    Attributes
    ----------
    features : numpy.ndarray, shape (m, 3 L), float32
        Stacked filtered normals, in the local frame when configured.
    frames : numpy.ndarray, shape (m, 3, 3), float64
        Rows are the frame axes x, y, z (world coordinates); identity rows
        when the local frame is off.
    """

    features: np.ndarray
    frames: np.ndarray


# Unique monomials of the symmetric 2nd and 3rd moment tensors (6 and 10 of 9 and 27
# entries), with their multiplicities: one sparse product per unique entry only.
_PAIRS = [(a, b) for a in range(3) for b in range(a, 3)]
_TRIPLES = [(a, b, c) for a in range(3) for b in range(a, 3) for c in range(b, 3)]
_TRIPLE_COUNT = np.array([6 / (math.factorial(t.count(0)) * math.factorial(t.count(1)) * math.factorial(t.count(2)))
                          for t in _TRIPLES])


def _local_frames(bank: FilterBank, z: np.ndarray, smooth: np.ndarray, raw: np.ndarray, *,
                  sigma_s: float = 1.0) -> np.ndarray:
    m = z.shape[0]
    # Neighbourhood sums sum_j w_ij f(n_j), one sparse product per monomial column f (no (nnz, k)
    # temporaries). The monomials are stored one per row, as columnwise_product's one-vector products read them.
    S = bank.spatial_matrix(sigma_s)
    a, b = np.array(_PAIRS).T
    a3, b3, c3 = np.array(_TRIPLES).T
    smooth_t, raw_t = np.ascontiguousarray(smooth.T), np.ascontiguousarray(raw.T)
    second = np.empty((len(_PAIRS), m))  # one row per monomial, written in place (no fancy-index copies)
    for k, (i, j) in enumerate(_PAIRS):
        np.multiply(smooth_t[i], smooth_t[j], out=second[k])
    third = np.empty((len(_TRIPLES), m))
    for k, (i, j, l) in enumerate(_TRIPLES):
        np.multiply(raw_t[i], raw_t[j], out=third[k])
        third[k] *= raw_t[l]
    del smooth_t, raw_t
    frames = np.empty((m, 3, 3))

    def rows(block):
        # Every step is row by row, so face blocks run in threads (eigh and the sparse products
        # release the GIL) and sub-blocks bound the temporaries, with the same values as one block.
        for r0 in range(block[0], block[1], _FRAME_ROWS):
            r1 = min(r0 + _FRAME_ROWS, block[1])
            Wb = bank.row_block(S, (r0, r1, int(S.indptr[r0]), int(S.indptr[r1])))
            Wb.data = Wb.data.astype(np.float64)  # these rows only: a whole float64 copy is 0.1 GB at 1M faces
            zb = z[r0:r1]
            # Normal voting tensor of (lightly smoothed) neighbouring normals; eigh reads its lower triangle.
            T6 = columnwise_product(Wb, second.T)  # .T of a row-major array: no copy
            T = np.empty((r1 - r0, 3, 3))
            T[:, a, b] = T6
            T[:, b, a] = T6
            del T6
            _, vecs = np.linalg.eigh(T)
            e = vecs[:, :, 1]  # middle eigenvector: across an edge
            x = e - np.einsum("ij,ij->i", e, zb)[:, None] * zb
            x, ok = normalize_rows(x)
            # Degenerate tensors (flat, noise free): any in-plane axis will do; pick one deterministically.
            if not ok.all():
                helper = np.where(np.abs(zb[:, [0]]) < 0.9, np.array([[1.0, 0, 0]]), np.array([[0, 1.0, 0]]))
                alt = normalize_rows(np.cross(zb, helper))[0]
                x[~ok] = alt[~ok]
            # Sign: the skewness sum_j w_ij (n_j . x_i)^3 of the raw neighbouring normals along x is
            # positive; it is the (symmetric) third-moment tensor of the neighbours contracted three times with x_i.
            M3 = columnwise_product(Wb, third.T)
            skew = (M3 * (x[:, a3] * x[:, b3] * x[:, c3])) @ _TRIPLE_COUNT
            x *= np.where(skew < 0, -1.0, 1.0)[:, None]
            frames[r0:r1, 0] = x
            frames[r0:r1, 1] = np.cross(zb, x)
            frames[r0:r1, 2] = zb

    n = filter_threads() if bank.indices.size >= _FRAME_THREAD_MIN_NNZ else 1
    blocks = bank.pair_blocks(n)
    if len(blocks) == 1:
        rows(blocks[0])
    else:
        list(filter_pool(n).map(rows, blocks))
    return frames


def to_local(frames: np.ndarray, vectors: np.ndarray) -> np.ndarray:
    """Express world vectors (m, 3) or (m, k, 3) in the frames (m, 3, 3)."""
    if vectors.ndim == 2:
        return np.einsum("mij,mj->mi", frames, vectors)
    return np.matmul(vectors, frames.transpose(0, 2, 1))  # several times faster than the plain einsum


def to_world(frames: np.ndarray, vectors: np.ndarray) -> np.ndarray:
    """Rotate local vectors (m, 3) back to world coordinates."""
    return np.einsum("mji,mj->mi", frames, vectors)


def _taubin_normals(V: np.ndarray, ctx: MeshContext, steps) -> list:
    """Unit face normals after each count in ``steps`` of Taubin smoothing (uniform weights)."""
    if "umbrella" not in ctx.cache:  # topology only: built once per mesh, shared by the stages
        n = ctx.n_vertices
        e = ctx.edges
        A = sp.coo_matrix((np.ones(2 * len(e)), (np.r_[e[:, 0], e[:, 1]], np.r_[e[:, 1], e[:, 0]])), shape=(n, n)).tocsr()
        deg = np.asarray(A.sum(axis=1)).ravel()
        inv = np.divide(1.0, deg, out=np.zeros(n), where=deg > 0)
        ctx.cache["umbrella"] = (sp.diags(inv) @ A, deg)  # mean of the neighbours
    P, deg = ctx.cache["umbrella"]
    X = np.array(V, dtype=np.float64, copy=True)
    out, done = [], 0
    for target in steps:
        for _ in range(target - done):
            for f in (0.5, -0.53):
                X = X + f * (P @ X - X * (deg > 0)[:, None])
        done = target
        out.append(normalize_rows(np.cross(X[ctx.F[:, 1]] - X[ctx.F[:, 0]], X[ctx.F[:, 2]] - X[ctx.F[:, 0]]))[0])
    return out


def compute_descriptors(
    V,
    F,
    normals=None,
    *,
    kind: str = "bilateral",
    config: DescriptorConfig | None = None,
    context: MeshContext | None = None,
    scale: float | None = None,
) -> Descriptors:
    """Compute the multi-scale descriptor of every face.

    Parameters
    ----------
    V : array_like, shape (n, 3)
        Vertex positions (spatial weights use their centroids and areas).
    F : array_like, shape (m, 3)
        Triangle indices.
    normals : array_like, shape (m, 3), optional
        The stage's input face normals (default: the face normals of ``(V, F)``).
    kind : {"bilateral", "guided"}
        Eq 6 (bilateral) or Eq 7 (guided).
    config : DescriptorConfig, optional
        The filter bank; default ``DescriptorConfig()``.
    context : MeshContext, optional
        Cached topology of ``F``.
    scale : float, optional
        Mesh scale for ``sigma_s``; default the mean adjacent-centroid distance.

    Returns
    -------
    Descriptors

    Raises
    ------
    MeshValidationError
        On invalid arrays, an unknown ``kind`` or a bad config.
    """
    if kind not in KINDS:
        raise MeshValidationError(f"kind must be one of {KINDS}, got {kind!r}")
    config = DescriptorConfig() if config is None else config
    if not isinstance(config, DescriptorConfig):
        raise MeshValidationError(f"config must be a DescriptorConfig, got {type(config).__name__}")
    ctx = MeshContext.ensure(V, F, context)
    bank = FilterBank.for_mesh(V, ctx, ring=config.ring, scale=scale)
    N0 = bank.normals if normals is None else check_face_vectors(normals, ctx.n_faces, name="normals")
    N0 = normalize_rows(N0)[0]
    # From the mesh's own normals, the Gaussian member is the bank's shared chain (same passes, same
    # read-off points) when the checkpoints are powers of two.
    own = np.array_equal(N0, bank.unit_normals)
    shared_chain = own and all(c & (c - 1) == 0 for c in config.checkpoints)

    # The members in descriptor order: references to the chains' arrays (no copies) until the local
    # frames are built; only then the float32 descriptor is filled (see below).
    members = [N0] if config.include_input else []
    zaxis = None
    smooth = None
    finite = [s for s in config.sigma_r if not math.isinf(s)]
    feature_sr = max(finite) if finite else None
    feature_axis = None
    mild_sr = min(finite) if finite else None
    mild_cp = config.checkpoints[len(config.checkpoints) // 2]
    mild_axis = None
    # Every sigma's chain in one fused sweep over the neighbourhood (FilterBank.chains). From the
    # mesh's own normals the range chains are the bank's (kept there when several cascades read
    # this mesh) and the Gaussian member its shared chain, when the checkpoints are powers of two.
    far = config.gaussian_checkpoints
    shared_chain = shared_chain and all(c & (c - 1) == 0 for c in far)
    # A Gaussian chain that reads off beyond the range chains' last checkpoint runs apart (its own,
    # longer, sweep); without such read-offs everything is as before, to the bit.
    fused = [sr for sr in config.sigma_r if not (math.isinf(sr) and (shared_chain or far))]
    # The chains' members are float32, except those the local frame reads (its axes and moments): float64.
    last, inf = config.checkpoints[-1], math.inf
    exact = [(inf, config.checkpoints[0]), (inf, last)] if config.local_frame else []
    if config.local_frame and config.frame_axis == "feature":
        exact.append((feature_sr, last))
    if config.local_frame and config.frame_axis == "mild":
        exact.append((mild_sr, mild_cp))
    chains = dict(zip(fused, bank.chains(kind, config.checkpoints, sigma_s=config.sigma_s, sigma_rs=fused,
                                         normals=None if own else N0, exact=exact)))
    if far and not shared_chain:
        long = bank.chains(kind, config.checkpoints + far, sigma_s=config.sigma_s, sigma_rs=[inf],
                           normals=None if own else N0, exact=[e for e in exact if math.isinf(e[0])])[0]
        chains[inf] = long[: len(config.checkpoints)]
        far_members = long[len(config.checkpoints):]
        del long
    elif far:
        far_members = [bank.gaussian(cp, sigma_s=config.sigma_s) for cp in far]
    else:
        far_members = []
    lasts = {}  # each chain's last checkpoint (references): what the coarse members correct
    for sr in config.sigma_r:
        for c, cp in enumerate(config.checkpoints):
            N = bank.gaussian(cp, sigma_s=config.sigma_s) if sr not in chains else chains[sr][c]
            members.append(N)
            if cp == last and config.coarse:
                lasts[sr] = N
            if sr == feature_sr:
                feature_axis = N
            if sr == mild_sr and cp == mild_cp:
                mild_axis = N
            if math.isinf(sr):
                if smooth is None:
                    smooth = N
                zaxis = N
    del chains
    taubin_axis = None
    if config.taubin:
        taubin = _taubin_normals(V, ctx, config.taubin)
        taubin_axis = taubin[-1]
        # the others only go into the float32 descriptor: rounded now, as it would round them
        members += [N.astype(np.float32) for N in taubin[:-1]] + [taubin_axis]
        del taubin
    for sr, t in config.implicit:  # one sparse solve each, from the stage's input normals (float32, as stored)
        members.append(implicit_diffusion(bank, N0, t=t, sigma_s=config.sigma_s, sigma_r=sr).astype(np.float32))
    members += far_members
    del far_members
    if config.coarse:
        # the aggregates, once per descriptor, guided by the most feature-preserving chain's last checkpoint
        levels = coarse_levels(bank, V, lasts[min(config.sigma_r)], levels=max(lv for lv, _, _ in config.coarse),
                               sigma_s=config.sigma_s)
        done = {}  # one chain per (level, sigma_r), read off at each of its pass counts
        for lv, sr in dict.fromkeys((lv, sr) for lv, sr, _ in config.coarse):
            counts = sorted({k for l2, s2, k in config.coarse if (l2, s2) == (lv, sr)})
            chain = coarse_chain(bank, lasts[sr], levels[lv - 1], sigma_r=sr, checkpoints=counts, sigma_s=config.sigma_s)
            done.update({(lv, sr, k): N.astype(np.float32) for k, N in zip(counts, chain)})
            del chain
        members += [done[c] for c in config.coarse]
        del levels, done
    del lasts
    if config.local_frame:
        z = np.array({"feature": feature_axis, "mild": mild_axis, "smooth": zaxis, "taubin": taubin_axis}[config.frame_axis],
                     dtype=np.float64)  # a float64 member (see exact above)
        # A face whose smoothed normal vanished (isolated degenerate face) falls back to its input normal.
        bad = np.linalg.norm(z, axis=1) < 0.5
        z[bad] = N0[bad]
        z[np.linalg.norm(z, axis=1) < 0.5] = (0.0, 0.0, 1.0)
        frames = _local_frames(bank, z, smooth, N0, sigma_s=config.frame_sigma_s)
        del z
    else:
        frames = np.broadcast_to(np.eye(3), (ctx.n_faces, 3, 3)).copy()
    # Members go straight into one float32 array (the features' type): at 1M faces a float64
    # stack and its rotated copy would be ~0.8 GB of temporaries. Filled after the local frames,
    # so that it and the frames' temporaries (0.3 GB at 1M faces) are never alive together.
    D = np.empty((ctx.n_faces, config.n_normals, 3), np.float32)
    for k, N in enumerate(members):
        D[:, k] = N
    del members, feature_axis, mild_axis, zaxis, smooth, taubin_axis, N
    if config.local_frame:
        for a in range(0, ctx.n_faces, _CHUNK):  # rotate in float64, by row chunks, in place
            D[a : a + _CHUNK] = to_local(frames[a : a + _CHUNK], D[a : a + _CHUNK].astype(np.float64))
    return Descriptors(features=D.reshape(ctx.n_faces, -1), frames=frames)
