"""Refit and decision times of the Bayesian selector at the feature lengths of the GTN nodes (no simulator).

A node's edge feature has 66-80 coordinates at a skill's node and 262 at the bin-sorting start node (every
skill's view of the current state); a node holds 5-40 answers. The refit (MAP weights by Newton, the Laplace
covariance, ARD's fixed point) solves with the Hessian; with fewer answers than coordinates its n x n
Woodbury form replaces the D x D one. Both are timed in the same run, on the same synthetic data (blocks of
13 coordinates, three classes decided by one block), and must give the same weights.

Run: ``python benchmarks/selector_refit.py [--repeats 5]``; the last line is JSON.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import torch

import gtn_torch.selectors.bayesian as bayesian
from gtn_torch.selectors import BayesianLogisticSelector


def node_data(seed: int, n: int, d: int) -> tuple[np.ndarray, list[str], list[list]]:
    rng = np.random.default_rng(seed)
    n_blocks = d // 13
    blocks = [[f"frame{b}", 13] for b in range(n_blocks)] + ([["rest", d - 13 * n_blocks]] if d % 13 else [])
    labels = np.arange(n) % 3
    X = rng.normal(size=(n, d)) * 0.1
    X[:, 13 * int(rng.integers(n_blocks))] += 0.3 * labels
    return X, [f"c{k}" for k in labels], blocks


def timed_refit(
    X: np.ndarray, y: list[str], blocks: list[list], dual: bool, repeats: int
) -> tuple[float, float, torch.Tensor]:
    """Median refit and decision ms of an edge selector (the configs' settings) taught ``(X, y)``."""
    original = bayesian._use_dual
    bayesian._use_dual = lambda Z, _dual: dual  # the benchmark's switch between the two forms
    try:
        sel = BayesianLogisticSelector(blocks=blocks, scaled_prior=True, open_set=True)
        for x, label in zip(X, y):
            sel.add_sample(x, label)
        refits, decisions = [], []
        for _ in range(repeats):
            t0 = time.perf_counter()
            sel.refit()
            refits.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            sel.predict_proba(X[0])
            decisions.append(time.perf_counter() - t0)
        return 1e3 * float(np.median(refits)), 1e3 * float(np.median(decisions)), sel.W.clone()
    finally:
        bayesian._use_dual = original


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    torch.set_num_threads(1)
    rows = []
    print(f"{'D':>4} {'n':>4} {'refit D x D [ms]':>17} {'refit n x n [ms]':>17} {'ratio':>6} {'decide [ms]':>12}")
    for d in (66, 262):
        for n in (5, 10, 20, 40):
            X, y, blocks = node_data(d + n, n, d)
            primal_ms, decide_ms, W_primal = timed_refit(X, y, blocks, False, args.repeats)
            dual_ms, _, W_dual = timed_refit(X, y, blocks, True, args.repeats)
            gap = float((W_primal - W_dual).abs().max())
            rows.append({"D": d, "n": n, "refit_ms_primal": primal_ms, "refit_ms_dual": dual_ms,
                         "decision_ms": decide_ms, "max_weight_gap": gap})
            print(f"{d:>4} {n:>4} {primal_ms:>17.1f} {dual_ms:>17.1f} {primal_ms / dual_ms:>6.1f} {decide_ms:>12.2f}"
                  f"   (weights agree to {gap:.1e})")
    print(json.dumps({"benchmark": "selector_refit", "repeats": args.repeats, "rows": rows}))


if __name__ == "__main__":
    main()
