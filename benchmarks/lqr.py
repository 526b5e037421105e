"""Benchmark: batched LQR tracking (``track_precisions`` / ``track_gaussians``) against three references.

Run: ``python benchmarks/lqr.py [--threads 1] [--repeats 5] [--quick]``. Prints a table and, as its last
line, a JSON object with ``lqr_1_ms``, ``lqr_1024_ms``, ``numpy_per_problem_ms``, ``lqr_speedup_vs_numpy``,
``batched_numpy_1024_ms``, ``naive_torch_1024_ms``, ``lqr_speedup_vs_batched_numpy`` (``_64_`` with ``--quick``),
``torch_fallback_1024_ms`` (the pure-torch path used where the compiled kernel is unavailable),
``native_vs_torch_rel`` (largest relative difference of x, u, K, k between the two) and ``native_build_s``
(building the kernel into an empty cache). ``track_precisions`` runs under ``torch.no_grad``: inference-mode
tensors have no version counter, so the compiled path would copy its inputs to compute the gains later.
References, all given the precisions ``Q_t`` (so the like-for-like figure is ``track_precisions``):

* the per-problem numpy Riccati loop (``numpy_riccati``), timed on a subset and scaled by the batch;
* a batched numpy Riccati vectorised over the batch (``numpy_riccati_batched``: stacked matmuls and
  ``np.linalg.solve`` per step), the strongest simple numpy form;
* a naive batched torch Riccati (``torch_riccati_naive``: the textbook recursion with ``torch.linalg.solve``).

Each reference's trajectory is compared with ``track_precisions`` in the same run (``max |dx|`` column).
``track_gaussians`` additionally inverts ``batch x T`` covariances (``gaussians_*_ms``).
``lqr_benchmark(quick)`` returns the JSON dict (for ``benchmarks/skill_model.py``).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import tempfile
import time

import numpy as np
import torch

from gtn_torch.control import native
from gtn_torch.control.lqr import double_integrator, track_gaussians, track_precisions
from gtn_torch.control.riccati import check_symmetric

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
    with torch.no_grad():
        if precisions:
            W = torch.linalg.inv(Sigma).contiguous()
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


def numpy_riccati_batched(A, B, Q, mu, R, x0):
    """The recursion of :func:`numpy_riccati` vectorised over the batch: Q (N, T, n, n), mu (N, T, n), x0 (N, n)."""
    N, T, n = mu.shape
    P = Q[:, -1].copy()
    s = (Q[:, -1] @ mu[:, -1, :, None])[..., 0]
    Bt = B.T
    Ks, ks = [None] * (T - 1), [None] * (T - 1)
    for t in range(T - 2, -1, -1):
        BtP = Bt @ P  # (N, m, n)
        Huu = R + BtP @ B
        sol = np.linalg.solve(Huu, np.concatenate([BtP @ A, (Bt @ s[..., None])], -1))
        K, k = sol[..., :n], sol[..., n]
        Ks[t], ks[t] = K, k
        Acl = A - B @ K  # (N, n, n)
        P = Q[:, t] + A.T @ P @ Acl
        P = 0.5 * (P + P.swapaxes(-1, -2))
        s = (Q[:, t] @ mu[:, t, :, None])[..., 0] + (Acl.swapaxes(-1, -2) @ s[..., None])[..., 0]
    x = np.empty((N, T, n))
    x[:, 0] = x0
    for t in range(T - 1):
        u = ks[t] - (Ks[t] @ x[:, t, :, None])[..., 0]
        x[:, t + 1] = x[:, t] @ A.T + u @ Bt
    return x


def torch_riccati_naive(A, B, Q, mu, R, x0):
    """The same recursion in batched torch ops (``torch.linalg.solve``; no structure exploited)."""
    N, T, n = mu.shape
    P = Q[:, -1].clone()
    s = (Q[:, -1] @ mu[:, -1, :, None])[..., 0]
    Bt = B.T
    Ks, ks = [None] * (T - 1), [None] * (T - 1)
    for t in range(T - 2, -1, -1):
        BtP = Bt @ P
        Huu = R + BtP @ B
        sol = torch.linalg.solve(Huu, torch.cat([BtP @ A, (Bt @ s[..., None])], -1))
        K, k = sol[..., :n], sol[..., n]
        Ks[t], ks[t] = K, k
        Acl = A - B @ K
        P = Q[:, t] + A.T @ P @ Acl
        P = 0.5 * (P + P.transpose(-1, -2))
        s = (Q[:, t] @ mu[:, t, :, None])[..., 0] + (Acl.transpose(-1, -2) @ s[..., None])[..., 0]
    xs = [x0]
    for t in range(T - 1):
        u = ks[t] - (Ks[t] @ xs[-1][..., None])[..., 0]
        xs.append(xs[-1] @ A.T + u @ Bt)
    return torch.stack(xs, 1)


def _reference_inputs(batch: int, T: int = T_DEFAULT, d: int = D_DEFAULT):
    """Full-state inputs (A, B, Q (batch, T, 2d, 2d), mu (batch, T, 2d), R, x0) as torch float64."""
    mu, Sigma, x0 = make_problem(batch, T, d)
    A, B = double_integrator(d, DT)
    n = 2 * d
    Q = torch.zeros(batch, T, n, n, dtype=torch.float64)
    Q[..., :d, :d] = torch.linalg.inv(Sigma)
    Q = 0.5 * (Q + Q.transpose(-1, -2))
    mu_full = torch.cat([mu, torch.zeros_like(mu)], -1)
    return A, B, Q, mu_full, R_WEIGHT * torch.eye(d, dtype=torch.float64), x0


def time_batched_references(batch: int, repeats: int = 3) -> dict:
    """Median ms of the batched numpy and naive torch Riccati on ``batch`` problems, and their max
    deviation from ``track_precisions`` on the same problems (a reference that disagrees is not one)."""
    A, B, Q, mu, R, x0 = _reference_inputs(batch)
    d = D_DEFAULT
    with torch.no_grad():
        ours = track_precisions(mu[..., :d], Q[..., :d, :d], x0, DT, R_WEIGHT).x
        Wc = Q[..., :d, :d].contiguous()
        t_check = _median_ms(lambda: check_symmetric("W_pos", Wc, definite="semi"), repeats)
        xt = torch_riccati_naive(A, B, Q, mu, R, x0)
        t_torch = _median_ms(lambda: torch_riccati_naive(A, B, Q, mu, R, x0), repeats)
    An, Bn, Qn, mun, Rn, x0n = (v.numpy() for v in (A, B, Q, mu, R, x0))
    xn = numpy_riccati_batched(An, Bn, Qn, mun, Rn, x0n)
    t_np = _median_ms(lambda: numpy_riccati_batched(An, Bn, Qn, mun, Rn, x0n), repeats)
    return {
        "batched_numpy_ms": t_np,
        "naive_torch_ms": t_torch,
        "input_check_ms": t_check,
        "batched_numpy_dx": float(np.abs(xn - ours.numpy()).max()),
        "naive_torch_dx": float((xt - ours).abs().max()),
    }


def native_vs_torch(batch: int, T: int = T_DEFAULT, d: int = D_DEFAULT) -> float:
    """Largest relative difference (per field, scaled by its max |entry|) of x, u, K, k between the compiled
    kernel and the pure-torch in-place recursion on the benchmark problems."""
    mu, Sigma, x0 = make_problem(batch, T, d)
    W = torch.linalg.inv(Sigma).contiguous()
    with torch.no_grad():
        a = track_precisions(mu, W, x0, DT, R_WEIGHT, backend="native")
        b = track_precisions(mu, W, x0, DT, R_WEIGHT, backend="torch")
    return max(float((getattr(a, f) - getattr(b, f)).abs().max() / getattr(b, f).abs().max()) for f in "xuKk")


def native_build_seconds() -> float:
    """Wall time to build and load the kernel into an empty cache directory (as on a fresh machine)."""
    old = os.environ.get("GTN_KERNEL_CACHE")
    with tempfile.TemporaryDirectory() as tmp:
        os.environ["GTN_KERNEL_CACHE"] = tmp
        try:
            t0 = time.perf_counter()
            ok = native._build() is not None
            dt = time.perf_counter() - t0
        finally:
            if old is None:
                del os.environ["GTN_KERNEL_CACHE"]
            else:
                os.environ["GTN_KERNEL_CACHE"] = old
    return dt if ok else float("nan")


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


def lqr_benchmark(quick: bool = False, repeats: int = 5, threads: int | None = None, all_backends: bool = False):
    """Run the table and the batched references; returns the JSON dict (keys named by the largest batch).

    ``quick``: batch sizes up to 64 and 2 repeats. ``threads``: ``torch.set_num_threads`` (unchanged if None).
    """
    if threads is not None:
        torch.set_num_threads(threads)
    batches = tuple(b for b in BATCHES if b <= 64) if quick else BATCHES
    repeats = 2 if quick else repeats
    backends = ("auto", "native", "torch", "numpy") if all_backends else ("auto",)
    nth = torch.get_num_threads()
    build_s = native_build_seconds()
    print(f"T={T_DEFAULT}, state n={2 * D_DEFAULT}, control m={D_DEFAULT}, float64, torch threads={nth}")
    print(f"compiled kernel: available={native.available()}, build into an empty cache {build_s:.2f} s")
    print("prec = track_precisions (Riccati + roll-out, like the numpy loop); gaussians = track_gaussians")
    rows, np_per = run_table(batches, repeats, 8 if quick else 16, backends)
    big = max(batches)
    ref = time_batched_references(big, repeats=max(1, repeats // 2 + 1))
    ours = rows[big]["prec[auto]"]
    fallback = time_lqr(big, repeats=max(1, repeats // 2 + 1), backend="torch")
    rel = native_vs_torch(big) if native.available() else 0.0
    print(f"(track_precisions includes its symmetric-PSD check of W_pos: {ref['input_check_ms']:.1f} ms of it)")
    print(f"\nbatch {big}: {'method':<34} | {'ms':>9} | {'ours faster':>11} | {'max |dx| vs ours':>16}")
    print(f"{'':>9}  {'track_precisions (ours)':<34} | {ours:>9.1f} | {1.0:>10.1f}x | {'-':>16}")
    refs = (
        ("batched numpy Riccati", "batched_numpy"),
        ("naive batched torch Riccati", "naive_torch"),
    )
    for name, key in refs:
        ms = ref[f"{key}_ms"]
        print(f"{'':>9}  {name:<34} | {ms:>9.1f} | {ms / ours:>10.1f}x | {ref[f'{key}_dx']:>16.2e}")
    loop = np_per * big
    print(f"{'':>9}  {'per-problem numpy loop (scaled)':<34} | {loop:>9.1f} | {loop / ours:>10.1f}x | {'-':>16}")
    name = "pure-torch fallback (ours, no C)"
    print(f"{'':>9}  {name:<34} | {fallback:>9.1f} | {fallback / ours:>10.1f}x | {'-':>16}")
    print(f"compiled vs pure-torch path: max relative difference of x, u, K, k = {rel:.2e}")
    return {
        "lqr_1_ms": round(rows[1]["prec[auto]"], 3),
        f"lqr_{big}_ms": round(ours, 3),
        f"gaussians_{big}_ms": round(rows[big]["gaussians"], 3),
        "numpy_per_problem_ms": round(np_per, 4),
        "lqr_speedup_vs_numpy": round(np_per * big / ours, 2),
        f"batched_numpy_{big}_ms": round(ref["batched_numpy_ms"], 3),
        f"naive_torch_{big}_ms": round(ref["naive_torch_ms"], 3),
        "lqr_speedup_vs_batched_numpy": round(ref["batched_numpy_ms"] / ours, 2),
        "lqr_speedup_vs_naive_torch": round(ref["naive_torch_ms"] / ours, 2),
        f"lqr_{big}_input_check_ms": round(ref["input_check_ms"], 3),
        f"torch_fallback_{big}_ms": round(fallback, 3),
        "native_vs_torch_rel": float(f"{rel:.3g}"),
        "native_build_s": round(build_s, 3),
        "native": native.available(),
        "threads": torch.get_num_threads(),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--quick", action="store_true", help="batch sizes up to 64, 2 repeats")
    parser.add_argument("--all-backends", action="store_true", help="also time the forced torch/numpy paths")
    args = parser.parse_args()
    out = lqr_benchmark(args.quick, args.repeats, args.threads, args.all_backends)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
