"""Offline calibration check of the selectors on synthetic decision streams (no simulator; < 1 min).

A stream mimics one GTN node: the feature has named blocks (per frame a translation (3) and a quaternion
(4), then a categorical fact), the answer depends on one fact and on the side of one coordinate of one
frame; all other blocks are noise. Each selector sees the stream online (prequential: predict the next
decision, then learn its answer), so every decision is made with 0..n-1 answers, as in Alg. 1. Over many
streams it reports, per selector: the expected calibration error (10 bins), the share of decisions that
would ask (confidence <= 0.8), confident-but-wrong decisions (confidence > 0.8 and wrong) and decision /
refit times. Run: ``python benchmarks/selector_calibration.py [--streams 40] [--length 25]``; the last line
is JSON.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import torch

from gtn_torch.selectors import BayesianLogisticSelector, LogisticSelector, expected_calibration_error


def stream(seed: int, length: int, n_frames: int = 4, n_classes: int = 3):
    """(length, d) features, labels, block layout: classes by a fact and by the side of one coordinate."""
    rng = np.random.default_rng(seed)
    blocks, cols = [], []
    for f in range(n_frames):
        blocks += [(f"frame{f}/translation", 3), (f"frame{f}/rotation", 4)]
        t = rng.normal(size=(length, 3)) * 0.1 + rng.normal(size=3) * 0.3
        q = rng.normal(size=(length, 4)) * 0.05 + np.array([1.0, 0, 0, 0])
        cols += [t, q / np.linalg.norm(q, axis=1, keepdims=True)]
    fact = rng.integers(0, 2, length)
    blocks.append(("fact/state", 2))
    cols.append(np.eye(2)[fact])
    X = np.concatenate(cols, axis=1)
    rel = rng.integers(0, n_frames) * 7 + rng.integers(0, 3)  # one translation coordinate decides
    side = X[:, rel] > np.median(X[:, rel])
    labels = np.where(fact == 1, 2, side.astype(int)) if n_classes == 3 else side.astype(int)
    return X, [f"c{k}" for k in labels], blocks


VARIANTS = {
    "logistic_l2_0.1": lambda blocks: LogisticSelector(l2=0.1),  # configs/selector/logistic.yaml
    "bayes": lambda blocks: BayesianLogisticSelector(blocks=blocks),  # configs/selector/bayesian.yaml
    "bayes_no_ard": lambda blocks: BayesianLogisticSelector(blocks=blocks, ard=False),
    "bayes_ovr_combine": lambda blocks: BayesianLogisticSelector(blocks=blocks, combine="ovr"),
}


def run(n_streams: int, length: int, bound: float = 0.8) -> dict:
    out = {}
    for name, make in VARIANTS.items():
        conf, ok, t_dec, t_fit = [], [], [], []
        for s in range(n_streams):
            X, y, blocks = stream(s, length)
            sel = make(blocks)
            for m in range(length):
                x = torch.tensor(X[m])
                if sel.n_samples:
                    t0 = time.perf_counter()
                    p = sel.predict_proba(x)
                    t_dec.append(time.perf_counter() - t0)
                    k = int(torch.argmax(p))
                    conf.append(float(p[k]))
                    ok.append(sel.classes[k] == y[m])
                t0 = time.perf_counter()
                sel.add_sample(x, y[m])
                t_fit.append(time.perf_counter() - t0)
        c, a = np.array(conf), np.array(ok, dtype=float)
        out[name] = {
            "ece": expected_calibration_error(c, a),
            "accuracy": float(a.mean()),
            "would_ask": float((c <= bound).mean()),
            "confident_wrong": float(((c > bound) & (a == 0)).mean()),
            "decisions": len(c),
            "decision_ms": 1e3 * float(np.median(t_dec)),
            "refit_ms": 1e3 * float(np.median(t_fit)),
        }
        r = out[name]
        print(f"{name:18s} ECE {r['ece']:.3f}  acc {r['accuracy']:.3f}  would-ask {r['would_ask']:.3f}  "
              f"confident-wrong {r['confident_wrong']:.3f}  decision {r['decision_ms']:.2f} ms  "
              f"refit {r['refit_ms']:.2f} ms")
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--streams", type=int, default=40)
    ap.add_argument("--length", type=int, default=25)
    ap.add_argument("--bayes", type=json.loads, default=None, help="extra BayesianLogisticSelector kwargs (JSON)")
    args = ap.parse_args()
    if args.bayes:
        VARIANTS["bayes_custom"] = lambda blocks: BayesianLogisticSelector(blocks=blocks, **args.bayes)
    torch.set_num_threads(1)
    print(json.dumps(run(args.streams, args.length)))


if __name__ == "__main__":
    main()
