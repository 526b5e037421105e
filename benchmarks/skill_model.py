"""Benchmark: learning and using one skill model at the paper's sizes, each beside a plain numpy/scipy reference.

Data: ``make_reaching_dataset`` with branches ("top", "side", "front"), 2 demos per branch (6 demos),
T = 200, P = 2 frames (start pose, object), observations position + orientation + gripper.

Measured (median wall ms, plus process CPU ms because the development machine is shared):

* fit: ``TPHSMM.fit`` vs scikit-learn ``GaussianMixture`` (full covariances, K x branches components) on the
  same observations stacked over frames — a plain EM reference, not the same model; a cProfile of one
  fit splits its time into set-up, E-steps and M-steps;
* retrieve: ``gtn_torch.skills.retrieval.retrieve`` (product of Gaussians + Viterbi + LQR) vs numpy
  (per-component product of the frames' Gaussians in information form + the per-problem numpy Riccati
  on the Gaussian sequence given by the mean durations);
* batched LQR throughput 1..1024 (``benchmarks/lqr.py``) vs the per-problem numpy loop.

Run: ``python benchmarks/skill_model.py [--quick] [--threads 1]``. The LAST line is one JSON object with
fit_ms, retrieve_ms, the reference figures and every key of ``lqr_benchmark`` (lqr_1024_ms or lqr_64_ms with
--quick, lqr_speedup_vs_numpy, lqr_speedup_vs_batched_numpy, ...).
"""

from __future__ import annotations

import argparse
import cProfile
import json
import os
import pstats
import statistics
import sys
import time

import numpy as np
import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import lqr as lqr_bench  # noqa: E402

from gtn_torch.skills.retrieval import retrieve  # noqa: E402
from gtn_torch.skills.synthetic import make_reaching_dataset  # noqa: E402
from gtn_torch.skills.tp_hsmm import TPHSMM  # noqa: E402


def _timed(fn, repeats: int):
    """(median wall ms, median CPU ms, last result) over ``repeats`` runs after one warm-up."""
    out = fn()
    wall, cpu = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        out = fn()
        wall.append((time.perf_counter() - t0) * 1e3)
        cpu.append((time.process_time() - c0) * 1e3)
    return statistics.median(wall), statistics.median(cpu), out


# ------------------------------------------------------------------------------------------ fit
def fit_profile(ds) -> dict:
    """cProfile one ``TPHSMM.fit``: total, E-step, M-step, segment posterior, set-up (rest), per iteration."""
    prof = cProfile.Profile()
    prof.enable()
    model = TPHSMM.fit(ds.demos, ds.spec, ds.manifold)
    prof.disable()
    st = pstats.Stats(prof)
    total = sum(v[2] for v in st.stats.values()) * 1e3  # sum of tottime = profiled total

    def cum(name):
        return sum(v[3] for k, v in st.stats.items() if k[2] == name) * 1e3

    n_iter = int(model.fit_info.get("n_iter", 0))
    e, m = cum("e_step"), cum("m_step")
    top = sorted(st.stats.items(), key=lambda kv: -kv[1][2])[:8]
    return {
        "profiled_total_ms": round(total, 2),
        "n_iter": n_iter,
        "e_step_ms": round(e, 2),
        "m_step_ms": round(m, 2),
        "segment_posterior_ms": round(cum("segment_posterior") + cum("_segment_posterior_kt"), 2),
        "validate_demos_ms": round(cum("validate_demos"), 2),
        "setup_and_rest_ms": round(total - e - m, 2),
        "per_iter_ms": round((e + m) / max(n_iter, 1), 3),
        "top_tottime": [(f"{k[2]} ({os.path.basename(k[0])}:{k[1]})", round(v[2] * 1e3, 2), v[1]) for k, v in top],
    }


def sklearn_reference(ds, n_components: int, repeats: int):
    """GaussianMixture (full covariances) on the demos' observations in every frame, stacked: (sum T, P*E)."""
    from sklearn.mixture import GaussianMixture

    from gtn_torch.geometry.frames import Frames

    parts = []
    for demo in ds.demos:
        f = demo.frames if isinstance(demo.frames, Frames) else Frames.from_poses(demo.frames, ds.manifold)
        loc = f.world_to_local(demo.observations)  # (P, T, E)
        parts.append(loc.transpose(0, 1).reshape(loc.shape[1], -1).numpy())
    X = np.concatenate(parts, 0)

    def run():
        return GaussianMixture(n_components, covariance_type="full", reg_covar=1e-5, random_state=0).fit(X)

    wall, cpu, gm = _timed(run, repeats)
    return wall, cpu, int(gm.n_iter_), X.shape


# ------------------------------------------------------------------------------------ retrieval
def _qmul(a, b):
    w1, x1, y1, z1 = np.moveaxis(a, -1, 0)
    w2, x2, y2, z2 = np.moveaxis(b, -1, 0)
    return np.stack(
        [w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
         w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2], -1
    )


def _qrot(q):
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack(
        [np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
         np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
         np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1)], -2
    )


def _qlog(q):
    q = q * np.sign(q[..., :1] + 1e-300)
    v = q[..., 1:]
    s = np.linalg.norm(v, axis=-1, keepdims=True)
    ang = 2 * np.arctan2(s, q[..., :1])
    return np.where(s > 1e-12, ang * v / np.maximum(s, 1e-300), 2 * v)


def numpy_retrieve(mu_loc, S_loc, frames, start, dur_mean, dt, r):
    """Plain numpy reference of retrieval: product over frames (information form, tangent at the start,
    first-order: no covariance transport), component sequence from the mean durations, numpy Riccati.

    mu_loc (K, P, 8), S_loc (K, P, 7, 7), frames (P, 7), start (8,), dur_mean (K,). Returns x (T, 14).
    """
    K, P, _ = mu_loc.shape
    Rf = _qrot(frames[:, 3:7])  # (P, 3, 3)
    J = np.tile(np.eye(7), (P, 1, 1))
    J[:, :3, :3] = Rf
    pos = np.einsum("pij,kpj->kpi", Rf, mu_loc[..., :3]) + frames[None, :, :3]
    quat = _qmul(np.broadcast_to(frames[None, :, 3:7], (K, P, 4)), mu_loc[..., 3:7])
    q0c = start[3:7] * np.array([1.0, -1.0, -1.0, -1.0])
    u = np.concatenate([pos - start[:3], _qlog(_qmul(np.broadcast_to(q0c, quat.shape), quat)),
                        mu_loc[..., 7:] - start[7:]], -1)  # (K, P, 7) in the tangent at the start
    Sw = J[None] @ S_loc @ J[None].transpose(0, 1, 3, 2)
    Lam_p = np.linalg.inv(Sw)
    Lam = Lam_p.sum(1)
    Sig = np.linalg.inv(Lam)
    mu = np.einsum("kij,kj->ki", Sig, np.einsum("kpij,kpj->ki", Lam_p, u))
    steps = np.maximum(1, np.round(dur_mean).astype(int))
    comp = np.repeat(np.arange(K), steps)
    T, d = comp.shape[0], 7
    A, B = (v.numpy() for v in lqr_bench.double_integrator(d, dt))
    Q = np.zeros((T, 2 * d, 2 * d))
    Q[:, :d, :d] = np.linalg.inv(Sig)[comp]
    mu_full = np.concatenate([mu[comp], np.zeros((T, d))], -1)
    return lqr_bench.numpy_riccati(A, B, Q, mu_full, r * np.eye(d), np.zeros(2 * d))


# ----------------------------------------------------------------------------------------- main
def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--quick", action="store_true", help="fewer repeats, LQR batches up to 64 (< 30 s)")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    rep = 2 if args.quick else 7
    control_cost = 1e-5  # retrieve's default

    ds = make_reaching_dataset(n_demos=6, n_test=1, T=200, branches=("top", "side", "front"), seed=0)
    K, B = ds.spec.components_per_branch, len(ds.spec.branches)
    print(f"skill 'reach': {len(ds.demos)} demos, {B} branches x K={K}, T~200, P={ds.spec.n_frames} frames, "
          f"E={ds.manifold.embed_dim} (tangent {ds.manifold.tangent_dim}), torch threads={args.threads}, "
          f"load avg {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")

    fit_wall, fit_cpu, model = _timed(lambda: TPHSMM.fit(ds.demos, ds.spec, ds.manifold), rep)
    sk_wall, sk_cpu, sk_iter, sk_shape = sklearn_reference(ds, K * B, rep)
    prof = fit_profile(ds)

    frames, branch = ds.test_frames[0], ds.test_branches[0]
    start = torch.cat([frames[0], torch.zeros(1, dtype=torch.float64)])
    ret_wall, ret_cpu, ret = _timed(lambda: retrieve(model, branch, frames, start), rep * 2)
    b = model.branch_index(branch)
    np_args = (model.mu[b].numpy(), model.Sigma[b].numpy(), frames.numpy(), start.numpy(),
               model.duration_mean(b).numpy(), model.dt_s, control_cost)
    npr_wall, npr_cpu, _ = _timed(lambda: numpy_retrieve(*np_args), rep * 2)

    print()
    print(f"{'task':<34} | {'gtn_torch wall/cpu [ms]':>24} | {'reference wall/cpu [ms]':>24} | reference")
    print("-" * 118)
    print(f"{'fit one skill model':<34} | {fit_wall:>11.1f} /{fit_cpu:>10.1f} | {sk_wall:>11.1f} /{sk_cpu:>10.1f} | "
          f"sklearn GaussianMixture K={K * B}, X{sk_shape}, {sk_iter} iters")
    print(f"{'retrieve one reference (T=' + str(ret.observations.shape[0]) + ')':<34} | {ret_wall:>11.2f} /"
          f"{ret_cpu:>10.2f} | {npr_wall:>11.2f} /{npr_cpu:>10.2f} | numpy product + numpy Riccati (no Viterbi)")
    print()
    print(f"fit profile (cProfile, one fit; {prof['n_iter']} EM iterations, {prof['per_iter_ms']} ms/iter):")
    for key in ("profiled_total_ms", "e_step_ms", "segment_posterior_ms", "m_step_ms", "validate_demos_ms",
                "setup_and_rest_ms"):
        print(f"  {key:<22} {prof[key]:>8.2f}")
    print("  top self time: " + "; ".join(f"{n} {t} ms x{c}" for n, t, c in prof["top_tottime"][:6]))
    print()

    print("batched LQR (T=200, d=6, n=12, m=6; benchmarks/lqr.py's lqr_benchmark):")
    lqr = lqr_bench.lqr_benchmark(args.quick)
    print()
    out = {
        "fit_ms": round(fit_wall, 2),
        "fit_cpu_ms": round(fit_cpu, 2),
        "fit_n_iter": prof["n_iter"],
        "fit_per_iter_ms": prof["per_iter_ms"],
        "fit_setup_ms": prof["setup_and_rest_ms"],
        "sklearn_gmm_fit_ms": round(sk_wall, 2),
        "retrieve_ms": round(ret_wall, 3),
        "retrieve_cpu_ms": round(ret_cpu, 3),
        "numpy_retrieve_ms": round(npr_wall, 3),
        **{k: v for k, v in lqr.items() if k != "threads"},
        "quick": bool(args.quick),
        "threads": args.threads,
        "load_avg": round(os.getloadavg()[0], 2),
    }
    print(json.dumps(out))


if __name__ == "__main__":
    main()
