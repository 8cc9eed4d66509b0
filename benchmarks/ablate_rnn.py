"""Stage-1 ablation of the regressor and descriptor on the validation split of the training data.

Descriptors are computed once per descriptor variant; each regressor variant
then fits k-means + one RNN per cluster on the training faces and is scored by
the mean angular error of its predicted normals on the held-out validation
meshes (held-out training objects and CAD shapes, see ``validate.py``). No
benchmark mesh is used.

    python benchmarks/ablate_rnn.py --out docs/ablation_rnn.json
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from validate import build_data  # noqa: E402

from meshlab_rnn.clustering import FaceClusterer  # noqa: E402
from meshlab_rnn.descriptors import DescriptorConfig, compute_descriptors, to_local, to_world  # noqa: E402
from meshlab_rnn.geometry import face_normals  # noqa: E402
from meshlab_rnn.metrics import normal_angular_errors  # noqa: E402
from meshlab_rnn.regression import RNNRegressor  # noqa: E402

DESCRIPTORS = {
    "guided-local": ("guided", DescriptorConfig()),
    "bilateral-local": ("bilateral", DescriptorConfig()),
    "guided-global": ("guided", DescriptorConfig(local_frame=False)),
}
REGRESSORS = [
    dict(reading="full", hidden=10, steps=3),
    dict(reading="full", hidden=10, steps=1),
    dict(reading="full", hidden=10, steps=5),
    dict(reading="full", hidden=5, steps=3),
    dict(reading="full", hidden=20, steps=3),
    dict(reading="scales", hidden=10),
    dict(reading="full", hidden=10, steps=3, loss="norm"),
    dict(reading="full", hidden=10, steps=3, n_clusters=1),
    dict(reading="full", hidden=10, steps=3, n_clusters=8),
]


def featurize(pairs, kind, cfg, rng, max_faces):
    X, Y, full = [], [], []
    for Vn, Vc, F in pairs:
        d = compute_descriptors(Vn, F, kind=kind, config=cfg)
        G = face_normals(Vc, F)
        idx = np.arange(F.shape[0]) if max_faces is None else rng.choice(F.shape[0], min(max_faces, F.shape[0]), replace=False)
        X.append(d.features[idx])
        Y.append(to_local(d.frames[idx], G[idx]))
        full.append((d, G))
    return np.concatenate(X), np.concatenate(Y), full


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--cache", default="/tmp/meshlab_rnn_val_cache.npz")
    ap.add_argument("--out", default=None)
    ap.add_argument("--max-faces", type=int, default=8000)
    ap.add_argument("--descriptors", nargs="+", default=list(DESCRIPTORS))
    ap.add_argument("--regressors", type=int, nargs="+", default=list(range(len(REGRESSORS))))
    args = ap.parse_args()
    ns = argparse.Namespace(cache=args.cache, cad=24, cad_val=6, cad_faces=6000, levels=[0.1, 0.2, 0.3, 0.5, 0.7], noise="gaussian")
    train, val, names = build_data(ns)
    results = []
    for dname in args.descriptors:
        kind, cfg = DESCRIPTORS[dname]
        rng = np.random.default_rng(0)
        t = time.perf_counter()
        X, Y, _ = featurize(train, kind, cfg, rng, args.max_faces)
        _, _, vfull = featurize(val, kind, cfg, rng, None)
        print(f"{dname}: {X.shape} descriptors in {time.perf_counter() - t:.0f}s", file=sys.stderr)
        regs = [0] if dname != "guided-local" else args.regressors
        for ri in regs:
            params = dict(REGRESSORS[ri])
            k = params.pop("n_clusters", 4)
            t = time.perf_counter()
            cl = FaceClusterer(n_clusters=k, random_state=0).fit(X)
            lab = cl.predict(X)
            models = [RNNRegressor(random_state=l, **params).fit(X[lab == l], Y[lab == l]) for l in range(k)]
            errs = []
            for d, G in vfull:
                vl = cl.predict(d.features)
                loc = np.zeros((len(vl), 3))
                for l in range(k):
                    if (vl == l).any():
                        loc[vl == l] = models[l].predict(d.features[vl == l])
                errs.append(float(normal_angular_errors(to_world(d.frames, loc), G).mean()))
            cad = [e for e, n in zip(errs, names) if n.startswith("cad")]
            org = [e for e, n in zip(errs, names) if not n.startswith("cad")]
            res = {"descriptor": dname, "n_clusters": k, **params, "val_mae": round(float(np.mean(errs)), 3),
                   "cad": round(float(np.mean(cad)), 3), "organic": round(float(np.mean(org)), 3),
                   "seconds": round(time.perf_counter() - t, 1)}
            print(json.dumps(res))
            results.append(res)
    if args.out:
        Path(args.out).write_text(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
