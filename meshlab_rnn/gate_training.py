"""Fitting the mixture's per-face gate (the workshop side of :class:`meshlab_rnn.mixture.FaceGate`).

The inference path reads a fitted gate's arrays with numpy alone; only training fits one, with
torch (the ``train`` extra). :class:`TrainableFaceGate` is the gate with its :meth:`~TrainableFaceGate.fit`:
the same parameters and fitted attributes as :class:`~meshlab_rnn.mixture.FaceGate`, so a fitted one
is used, saved and loaded like any gate. The fit minimises what the mixture is for: the mean angle
between the blended normals and the true ones, every training mesh weighing the same, with an early
stop on held-out meshes (whole groups, about a fifth of every stratum).
"""

from __future__ import annotations

import logging

import numpy as np
import scipy.sparse as sp

from .mixture import FaceGate, face_averaging
from .validation import MeshValidationError, check_int

__all__ = ["TrainableFaceGate"]

log = logging.getLogger("meshlab_rnn.mixture")  # the gate's training logged as it always was


class TrainableFaceGate(FaceGate):
    """A :class:`~meshlab_rnn.mixture.FaceGate` that can be fitted (torch, the ``train`` extra).

    Parameters and attributes are those of :class:`~meshlab_rnn.mixture.FaceGate`.
    """

    def fit(self, meshes, *, groups=None, strata=None, mesh_weights=None) -> "TrainableFaceGate":
        """Fit on training meshes with both specialists' normals and the truth.

        Parameters
        ----------
        meshes : sequence of dict
            Each with ``X`` gate features, ``organic``, ``cad``, ``truth`` (m, 3) unit normals of
            the final outputs (what the blend mixes), ``valid`` (m,) bool (faces with a defined
            true normal) and ``context`` (the mesh's :class:`MeshContext`). Either every ``X``
            is (m, k) with all of :attr:`feature_names` (the broadcast layout of
            :func:`~meshlab_rnn.mixture.gate_features`), or every mesh also has ``mesh`` (g,): then
            ``X`` (m, f) holds the per-face features and ``mesh`` the per-mesh ones
            (:func:`~meshlab_rnn.mixture.gate_inputs`), folded into the first layer's bias.
        groups : sequence, optional
            One label per mesh (for example its object): the held-out meshes of the early stop
            are whole groups, about a fifth of the meshes. Default: every mesh its own group.
        strata : sequence, optional
            One label per mesh (for example its object's kind, constant over a group): about a
            fifth of every stratum's meshes are held out, so that the early stop watches every
            kind of mesh (a fifth of the objects drawn at random can be all CAD parts). Default:
            one stratum.
        mesh_weights : sequence of float, optional
            Each mesh's weight in the losses (for example one over its kind's mesh count, so that
            every kind weighs the same). Default: every mesh the same.

        Returns
        -------
        self

        Raises
        ------
        MeshValidationError
            On ``epochs``, ``hidden`` or ``patience`` below 1, fewer than two meshes or groups,
            mismatched shapes, non-finite features, or a held-out loss that is never finite.
        """
        import torch

        folded = self._check_training_data(meshes)
        kf = self.n_face_features if folded else len(self.feature_names)
        Fx, Mx = self._standardise(meshes, folded, kf)
        rng = np.random.default_rng(self.random_state)
        held, of, labels = self._held_out(len(meshes), groups, strata, rng)
        mesh_of = np.repeat(np.arange(len(meshes)), [d["X"].shape[0] for d in meshes])
        w_train, w_held = (torch.as_tensor(w) for w in self._face_weights(meshes, mesh_of, held, mesh_weights))
        errors, params = self._torch_system(meshes, Fx, Mx, kf, folded, mesh_of,
                                            torch.Generator().manual_seed(int(self.random_state)))
        best_step, best_state, history = self._optimise(errors, params, w_train, w_held)
        W1v, b1v, w2v, b2v = (q.numpy() for q in best_state)
        self.W1_, self.b1_, self.w2_, self.b2_ = W1v.copy(), b1v.copy(), w2v.copy(), float(b2v)
        self.mesh_bias_ = folded
        self.held_out_meshes_ = np.flatnonzero(held)
        # both losses at the kept parameters (the best step), so that they compare like with like
        self.fit_record_ = {"meshes": len(meshes), "held_out": int(held.sum()), "groups": len(labels),
                            "held_out_groups": len(set(of[held].tolist())), "steps": len(history),
                            "best_step": best_step, "train_loss_deg": round(history[best_step][0], 4),
                            "held_out_loss_deg": round(history[best_step][1], 4),
                            "last_train_loss_deg": round(history[-1][0], 4)}
        return self

    def _check_training_data(self, meshes) -> bool:
        """Check the options and every mesh's arrays; whether the per-mesh features come apart (``mesh``)."""
        for name in ("epochs", "hidden", "patience"):  # 0 epochs would leave no parameters to keep
            check_int(getattr(self, name), name, minimum=1)
        check_int(self.rounds, "rounds")
        self.check_options()
        if len(meshes) < 2:
            raise MeshValidationError("the gate needs at least two training meshes")
        k = len(self.feature_names)
        folded = "mesh" in meshes[0]
        kf = self.n_face_features if folded else k
        for d in meshes:
            m = d["X"].shape[0]
            if ("mesh" in d) != folded or (folded and np.shape(d["mesh"]) != (k - kf,)):
                raise MeshValidationError(f"every mesh needs its per-mesh features 'mesh' ({k - kf},), or none does")
            if d["X"].shape != (m, kf) or any(d[key].shape != (m, 3) for key in ("organic", "cad", "truth")):
                raise MeshValidationError(f"every mesh needs X (m, {kf}) and organic/cad/truth normals (m, 3)")
            if not np.isfinite(d["X"]).all() or (folded and not np.isfinite(d["mesh"]).all()):
                raise MeshValidationError("X has NaN or inf values")
        return folded

    def _standardise(self, meshes, folded: bool, kf: int):
        """Set ``mean_`` and ``scale_``; the stacked per-face features ``Fx`` (N, kf) and per-mesh ``Mx`` (meshes, g) or None."""
        sizes = np.array([d["X"].shape[0] for d in meshes], dtype=np.float64)
        Fx = np.vstack([d["X"] for d in meshes])
        Mx = None
        if folded:  # the standardisation of the broadcast layout, without the broadcast: per-mesh values weighted by faces
            Mx = np.array([d["mesh"] for d in meshes], dtype=np.float64)
            mean_m = (sizes @ Mx) / sizes.sum()
            sd_m = np.sqrt(np.maximum((sizes @ (Mx - mean_m) ** 2) / sizes.sum(), 0.0))
            mean, sd = np.concatenate([Fx.mean(axis=0), mean_m]), np.concatenate([Fx.std(axis=0), sd_m])
        else:
            mean, sd = Fx.mean(axis=0), Fx.std(axis=0)
        self.mean_ = mean
        self.scale_ = np.where(sd > 1e-12, sd, 1.0)
        return Fx, Mx

    @staticmethod
    def _held_out(n: int, groups, strata, rng):
        """The early stop's held-out meshes ``held`` (n,) bool, each mesh's group index ``of`` (n,), the group labels."""
        if groups is None:
            groups = list(range(n))
        if len(groups) != n:
            raise MeshValidationError(f"groups needs one label per mesh: {len(groups)} for {n} meshes")
        if strata is None:
            strata = [0] * n
        if len(strata) != n:
            raise MeshValidationError(f"strata needs one label per mesh: {len(strata)} for {n} meshes")
        labels = list(dict.fromkeys(groups))
        if len(labels) < 2:
            raise MeshValidationError("the gate's held-out split needs at least two groups of meshes")
        of = np.array([labels.index(x) for x in groups])
        stratum = np.array([list(dict.fromkeys(strata)).index(x) for x in strata])
        held = np.zeros(n, bool)
        for st in range(stratum.max() + 1):
            in_st = stratum == st
            mine = [i for i in rng.permutation(len(labels)) if in_st[of == i].any()]
            target = max(1, int(round(in_st.sum() / 5))) if len(mine) >= 2 else 0
            for i in mine:  # whole groups until a fifth of the stratum's meshes; never all of them
                if (held & in_st).sum() >= target or (~(held | (of == i))).sum() == 0:
                    continue
                held |= of == i
        return held, of, labels

    @staticmethod
    def _face_weights(meshes, mesh_of, held, mesh_weights):
        """Per-face loss weights ``(train, held_out)``, each (N,): every mesh weighs its mesh weight, split over its valid faces."""
        ok = np.concatenate([np.asarray(d["valid"], bool) for d in meshes])
        counts = np.bincount(mesh_of[ok], minlength=len(meshes)).astype(np.float64)
        mw = np.ones(len(meshes)) if mesh_weights is None else np.asarray(mesh_weights, dtype=np.float64)
        if mw.shape != (len(meshes),) or not np.isfinite(mw).all() or (mw <= 0).any():
            raise MeshValidationError("mesh_weights needs one positive weight per mesh")
        w = np.where(ok, mw[mesh_of] / np.maximum(counts[mesh_of], 1.0), 0.0)
        return (np.where(held[mesh_of], 0.0, w) / max(mw[~held].sum(), 1e-300),
                np.where(held[mesh_of], w, 0.0) / max(mw[held].sum(), 1e-300))

    def _torch_system(self, meshes, Fx, Mx, kf: int, folded: bool, mesh_of, g):
        """The blend's per-face errors as a torch function of the gate's parameters: ``(face_errors, params)``.

        All meshes form one block-diagonal system: one product per step instead of a loop over meshes.
        """
        import torch

        blocks = []
        for d in meshes:
            A, deg = face_averaging(d["context"])
            blocks.append(sp.diags(1.0 / deg) @ A)
        A = sp.block_diag(blocks, format="coo")
        S = torch.sparse_coo_tensor(np.vstack([A.row, A.col]), A.data, A.shape, dtype=torch.float64,
                                    check_invariants=True).coalesce()
        cat = lambda key: torch.as_tensor(np.vstack([d[key] for d in meshes]), dtype=torch.float64)  # noqa: E731
        Z = torch.as_tensor((Fx - self.mean_[:kf]) / self.scale_[:kf], dtype=torch.float64)
        Zm = torch.as_tensor((Mx - self.mean_[kf:]) / self.scale_[kf:], dtype=torch.float64) if folded else None
        rows = torch.as_tensor(mesh_of)
        Nc, No, G = cat("cad"), cat("organic"), cat("truth")

        k, h = len(self.feature_names), int(self.hidden)
        W1 = (torch.randn(k, h, generator=g, dtype=torch.float64) / np.sqrt(k)).requires_grad_()
        b1 = torch.zeros(h, dtype=torch.float64, requires_grad=True)
        w2 = (torch.randn(h, generator=g, dtype=torch.float64) / np.sqrt(h)).requires_grad_()
        b2 = torch.zeros((), dtype=torch.float64, requires_grad=True)

        def face_errors():
            if folded:
                z = torch.tanh(Z @ W1[:kf] + (Zm @ W1[kf:] + b1)[rows]) @ w2 + b2
            else:
                z = torch.tanh(Z @ W1 + b1) @ w2 + b2
            for _ in range(int(self.rounds)):
                z = torch.sparse.mm(S, z[:, None])[:, 0]
            p = torch.sigmoid(z)[:, None]
            N = p * Nc + (1 - p) * No
            N = N / N.norm(dim=1, keepdim=True).clamp_min(1e-12)
            return torch.rad2deg(torch.acos((N * G).sum(dim=1).clamp(-1 + 1e-7, 1 - 1e-7)))

        return face_errors, [W1, b1, w2, b2]

    def _optimise(self, face_errors, params, w_train, w_held):
        """Full-batch Adam with the early stop: ``(best_step, best parameters, [(train, held-out) loss per step])``."""
        import torch

        W1, _, w2, _ = params
        opt = torch.optim.Adam(params, lr=self.lr)
        best, best_step, best_state, since, history = np.inf, -1, None, 0, []
        for step in range(int(self.epochs)):
            opt.zero_grad()
            e = face_errors()
            loss = (e * w_train).sum()
            val = float((e.detach() * w_held).sum())  # the held-out meshes' loss at these parameters
            history.append((float(loss.detach()), val))
            if step % 25 == 0:
                log.info("gate step %d: training %.4f deg, held-out %.4f deg", step, history[-1][0], val)
            if val < best - 1e-4:
                best, best_step, since = val, step, 0
                best_state = [q.detach().clone() for q in params]
            else:
                since += 1
                if since >= self.patience:
                    break
            (loss + self.weight_decay * (W1.square().sum() + w2.square().sum())).backward()
            opt.step()
        if best_state is None:  # every held-out loss was NaN: nothing to keep
            raise MeshValidationError("the gate's held-out loss was never finite (NaN normals in the training data?)")
        return best_step, best_state, history
