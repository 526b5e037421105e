"""Benchmark: batched LQR tracking (``track_precisions`` / ``track_gaussians``) vs a per-problem numpy loop.

Run: ``python benchmarks/lqr.py [--threads 1] [--repeats 5] [--quick]``. Prints a table and, as its last
line, a JSON object with ``lqr_1_ms``, ``lqr_1024_ms``, ``numpy_per_problem_ms``, ``lqr_speedup_vs_numpy``
(and per-backend figures). The numpy reference is the straightforward per-problem Riccati loop given the
precisions ``Q_t``, so the like-for-like torch figure is ``track_precisions`` (``lqr_*_ms``);
``track_gaussians`` additionally inverts ``batch x T`` covariances (``gaussians_*_ms``).
The timing functions are importable (``make_problem``, ``time_lqr``, ``time_numpy_per_problem``, ``run_table``).
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import numpy as np
import torch

from gtn_torch.control.lqr import double_integrator, track_gaussians, track_precisions

T_DEFAULT, D_DEFAULT, DT, R_WEIGHT = 200, 6, 0.01, 1e-4
BATCHES = (1, 4, 16, 64, 256, 1024)


def make_problem(batch: int, T: int = T_DEFAULT, d: int = D_DEFAULT, seed: int = 0):
    """Random Gaussian tracking problems: mu_pos (batch, T, d), Sigma_pos (batch, T, d, d), x0 (batch, 2d)."""
    gen = torch.Generator().manual_seed(seed)
    mu = 0.1 * torch.randn(batch, T, d, generator=gen, dtype=torch.float64).cumsum(1) / T**0.5
    M = torch.randn(batch, T, d, d, generator=gen, dtype=torch.float64)
    Sigma = 1e-4 * (M @ M.transpose(-1, -2)) + 1e-4 * torch.eye(d, dtype=torch.float64)
    x0 = torch.cat([mu[:, 0], torch.zeros(batch, d, dtype=torch.float64)], dim=-1)
    return mu, Sigma, x0


def _median_ms(fn, repeats: int) -> float:
    fn()  # warm-up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(times)


def time_lqr(
    batch: int,
    T: int = T_DEFAULT,
    d: int = D_DEFAULT,
    repeats: int = 5,
    backend: str = "auto",
    precisions: bool = True,
) -> float:
    """Median wall time [ms] of one batched solve on ``batch`` problems (no grad).

    ``precisions=True`` times ``track_precisions`` (Riccati + roll-out, as the numpy reference);
    ``False`` times ``track_gaussians`` (also inverts the ``batch x T`` random covariances).
    """
    mu, Sigma, x0 = make_problem(batch, T, d)
    with torch.inference_mode():
        if precisions:
            W = torch.linalg.inv(Sigma)
            return _median_ms(lambda: track_precisions(mu, W, x0, DT, R_WEIGHT, backend=backend), repeats)
        return _median_ms(lambda: track_gaussians(mu, Sigma, x0, DT, R_WEIGHT, backend=backend), repeats)


def numpy_riccati(A, B, Q, mu, R, x0):
    """Straightforward per-problem finite-horizon tracking LQR in numpy (same cost as lqr_track)."""
    T = mu.shape[0]
    P, s = Q[-1], Q[-1] @ mu[-1]
    Ks, ks = [None] * (T - 1), [None] * (T - 1)
    for t in range(T - 2, -1, -1):
        BtP = B.T @ P
        Huu = R + BtP @ B
        K = np.linalg.solve(Huu, BtP @ A)
        k = np.linalg.solve(Huu, B.T @ s)
        Ks[t], ks[t] = K, k
        Acl = A - B @ K
        P = Q[t] + A.T @ P @ Acl
        P = 0.5 * (P + P.T)
        s = Q[t] @ mu[t] + Acl.T @ s
    x = np.empty((T, A.shape[0]))
    x[0] = x0
    for t in range(T - 1):
        u = ks[t] - Ks[t] @ x[t]
        x[t + 1] = A @ x[t] + B @ u
    return x


def time_numpy_per_problem(n_problems: int, T: int = T_DEFAULT, d: int = D_DEFAULT, repeats: int = 3) -> float:
    """Median over repeats of the mean time per problem [ms] of the numpy loop on ``n_problems``."""
    mu, Sigma, x0 = make_problem(n_problems, T, d)
    A, B = (v.numpy() for v in double_integrator(d, DT))
    W = np.linalg.inv(Sigma.numpy())
    n = 2 * d
    Q = np.zeros((n_problems, T, n, n))
    Q[..., :d, :d] = W
    mu_full = np.concatenate([mu.numpy(), np.zeros_like(mu.numpy())], axis=-1)
    R = R_WEIGHT * np.eye(d)
    x0n = x0.numpy()

    def run():
        for i in range(n_problems):
            numpy_riccati(A, B, Q[i], mu_full[i], R, x0n[i])

    return _median_ms(run, repeats) / n_problems


def run_table(batches=BATCHES, repeats: int = 5, numpy_subset: int = 16, backends=("auto",), gaussians=True):
    """Time every batch size; prints a table; returns (rows {batch: {name: ms}}, numpy ms per problem)."""
    np_per = time_numpy_per_problem(numpy_subset, repeats=max(1, repeats // 2))
    cols = [f"prec[{b}]" for b in backends] + (["gaussians"] if gaussians else [])
    print(f"{'batch':>6} | " + " | ".join(f"{c:>13}" for c in cols) + f" | {'numpy [ms]':>11} | {'speedup':>7}")
    print("-" * (34 + 16 * len(cols)))
    rows = {}
    for batch in batches:
        row = {}
        for b in backends:
            if b == "numpy" and batch > 64:
                continue  # a per-problem loop: linear in batch, nothing new to learn beyond 64
            row[f"prec[{b}]"] = time_lqr(batch, repeats=repeats, backend=b, precisions=True)
        if gaussians:
            row["gaussians"] = time_lqr(batch, repeats=repeats, backend="auto", precisions=False)
        rows[batch] = row
        np_total = np_per * batch
        mark = "*" if batch > numpy_subset else " "
        best = row[f"prec[{backends[0]}]"]
        cells = " | ".join(f"{row[c]:>13.2f}" if c in row else f"{'-':>13}" for c in cols)
        print(f"{batch:>6} | {cells} | {np_total:>10.1f}{mark} | {np_total / best:>6.1f}x")
    print(f"* numpy loop timed on {numpy_subset} problems; larger batches extrapolated (x batch)")
    return rows, np_per


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--numpy-subset", type=int, default=16, help="problems timed for the numpy loop")
    parser.add_argument("--quick", action="store_true", help="batch sizes up to 64, 2 repeats")
    parser.add_argument("--all-backends", action="store_true", help="also time the forced torch/numpy paths")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    batches = tuple(b for b in BATCHES if b <= 64) if args.quick else BATCHES
    repeats = 2 if args.quick else args.repeats
    backends = ("auto", "torch", "numpy") if args.all_backends else ("auto",)
    print(f"T={T_DEFAULT}, state n={2 * D_DEFAULT}, control m={D_DEFAULT}, float64, torch threads={args.threads}")
    print("prec = track_precisions (Riccati + roll-out, like the numpy loop); gaussians = track_gaussians")
    rows, np_per = run_table(batches, repeats, args.numpy_subset, backends)
    big = max(batches)
    out = {
        "lqr_1_ms": round(rows[1]["prec[auto]"], 3),
        f"lqr_{big}_ms": round(rows[big]["prec[auto]"], 3),
        f"gaussians_{big}_ms": round(rows[big]["gaussians"], 3),
        "numpy_per_problem_ms": round(np_per, 4),
        "lqr_speedup_vs_numpy": round(np_per * big / rows[big]["prec[auto]"], 2),
        "threads": args.threads,
    }
    print(json.dumps(out))


if __name__ == "__main__":
    main()
