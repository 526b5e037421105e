"""LQR tracking against the batch least-squares solution, finite differences and per-problem runs."""

from __future__ import annotations

import os
import shutil

import numpy as np
import pytest
import torch

from gtn_torch.control import native
from gtn_torch.control.lqr import double_integrator, lqr_track, track_gaussians
from gtn_torch.errors import GtnInputError

f64 = torch.float64
# The compiled kernel is built wherever a C compiler exists (a failed build is then a test failure); without
# one (or with GTN_NATIVE=0) the pure-torch paths are what "auto" runs, and the kernel's own tests skip.
HAVE_CC = os.environ.get("GTN_NATIVE", "1") != "0" and any(
    shutil.which(c) for c in filter(None, (os.environ.get("CC"), "cc", "gcc", "clang"))
)
FAST = ("torch", "numpy", "native") if HAVE_CC else ("torch", "numpy")
needs_kernel = pytest.mark.skipif(not HAVE_CC, reason="no C compiler (or GTN_NATIVE=0): no compiled kernel")


def _spd(gen, *shape, eps=0.1):
    M = torch.randn(*shape, generator=gen, dtype=f64)
    return M @ M.transpose(-1, -2) + eps * torch.eye(shape[-1], dtype=f64)


def _random_problem(gen, n=3, m=2, T=6, batch=()):
    A = torch.eye(n, dtype=f64) + 0.3 * torch.randn(n, n, generator=gen, dtype=f64)
    B = torch.randn(n, m, generator=gen, dtype=f64)
    Q = _spd(gen, *batch, T, n, n)
    mu = torch.randn(*batch, T, n, generator=gen, dtype=f64)
    R = _spd(gen, m, m, eps=0.5)
    x0 = torch.randn(*batch, n, generator=gen, dtype=f64)
    return A, B, Q, mu, R, x0


def least_squares(A, B, Q, mu, R, x0):
    """Stack x = Sx x0 + Su u and solve the normal equations of the quadratic cost (numpy)."""
    A, B, Q, mu, R, x0 = (np.asarray(v.detach(), dtype=np.float64) for v in (A, B, Q, mu, R, x0))
    n, m = B.shape
    T = mu.shape[0]
    Sx = np.zeros((T * n, n))
    Su = np.zeros((T * n, (T - 1) * m))
    Ak = np.eye(n)
    for t in range(T):
        Sx[t * n : (t + 1) * n] = Ak
        Ak = A @ Ak
        for s in range(t):
            Su[t * n : (t + 1) * n, s * m : (s + 1) * m] = np.linalg.matrix_power(A, t - 1 - s) @ B
    Qb = np.zeros((T * n, T * n))
    for t in range(T):
        Qb[t * n : (t + 1) * n, t * n : (t + 1) * n] = Q[t]
    Rb = np.kron(np.eye(T - 1), R)
    rhs = Su.T @ Qb @ (mu.reshape(-1) - Sx @ x0)
    u = np.linalg.solve(Su.T @ Qb @ Su + Rb, rhs)
    x = (Sx @ x0 + Su @ u).reshape(T, n)
    return x, u.reshape(T - 1, m)


@pytest.mark.parametrize("seed", range(5))
def test_matches_least_squares(seed):
    gen = torch.Generator().manual_seed(seed)
    prob = _random_problem(gen, n=2 + seed % 3, m=1 + seed % 2, T=3 + seed)
    sol = lqr_track(*prob)
    x_ref, u_ref = least_squares(*prob)
    scale = max(1.0, np.abs(x_ref).max(), np.abs(u_ref).max())
    np.testing.assert_allclose(sol.x.numpy(), x_ref, atol=1e-9 * scale, rtol=0)
    np.testing.assert_allclose(sol.u.numpy(), u_ref, atol=1e-9 * scale, rtol=0)
    assert torch.equal(sol.x[0], prob[5])
    # the gains reproduce the controls along the optimal trajectory
    u_fb = sol.k - (sol.K @ sol.x[:-1].unsqueeze(-1)).squeeze(-1)
    torch.testing.assert_close(u_fb, sol.u, atol=1e-10, rtol=0)


def test_batch_shapes_equal_per_problem():
    gen = torch.Generator().manual_seed(7)
    A, B, Q, mu, R, x0 = _random_problem(gen, n=4, m=2, T=5, batch=(2, 3))
    Ab = A + 0.05 * torch.randn(2, 3, 4, 4, generator=gen, dtype=f64)  # batched dynamics too
    sol = lqr_track(Ab, B, Q, mu, R, x0)
    assert sol.x.shape == (2, 3, 5, 4) and sol.u.shape == (2, 3, 4, 2)
    assert sol.K.shape == (2, 3, 4, 2, 4) and sol.k.shape == (2, 3, 4, 2)
    for i in range(2):
        for j in range(3):
            one = lqr_track(Ab[i, j], B, Q[i, j], mu[i, j], R, x0[i, j])
            torch.testing.assert_close(sol.x[i, j], one.x, atol=1e-12, rtol=1e-12)
            torch.testing.assert_close(sol.u[i, j], one.u, atol=1e-12, rtol=1e-12)
            x_ref, _ = least_squares(Ab[i, j], B, Q[i, j], mu[i, j], R, x0[i, j])
            np.testing.assert_allclose(one.x.numpy(), x_ref, atol=1e-9)


def test_gradcheck_mu_Q_x0():
    gen = torch.Generator().manual_seed(3)
    A, B, Q, mu, R, x0 = _random_problem(gen, n=2, m=1, T=4)
    Lq = torch.randn(4, 2, 2, generator=gen, dtype=f64).requires_grad_()
    mu = mu.requires_grad_()
    x0 = x0.requires_grad_()

    def f(mu, Lq, x0):
        Qs = Lq @ Lq.transpose(-1, -2) + 0.1 * torch.eye(2, dtype=f64)  # symmetric PSD parametrisation
        sol = lqr_track(A, B, Qs, mu, R, x0)
        return sol.x, sol.u

    assert torch.autograd.gradcheck(f, (mu, Lq, x0), eps=1e-6, atol=1e-7)


def test_track_gaussians_matches_generic_and_least_squares():
    gen = torch.Generator().manual_seed(11)
    d, T, dt, r = 3, 12, 0.05, 1e-2
    mu_pos = torch.randn(2, T, d, generator=gen, dtype=f64)
    Sigma = _spd(gen, 2, T, d, d, eps=0.05)
    x0 = torch.randn(2, 2 * d, generator=gen, dtype=f64)
    for vel_weight in (0.0, 0.3):
        sol = track_gaussians(mu_pos, Sigma, x0, dt, r, vel_weight=vel_weight)
        A, B = double_integrator(d, dt)
        Q = torch.zeros(2, T, 2 * d, 2 * d, dtype=f64)
        Q[..., :d, :d] = torch.linalg.inv(Sigma)
        Q[..., d:, d:] = vel_weight * torch.eye(d, dtype=f64)
        mu = torch.cat([mu_pos, torch.zeros_like(mu_pos)], dim=-1)
        ref = lqr_track(A, B, Q, mu, r * torch.eye(d, dtype=f64), x0)
        torch.testing.assert_close(sol.x, ref.x, atol=1e-10, rtol=1e-10)
        torch.testing.assert_close(sol.u, ref.u, atol=1e-8, rtol=1e-10)
        torch.testing.assert_close(sol.K, ref.K, atol=1e-8, rtol=1e-10)
        for b in range(2):
            x_ref, u_ref = least_squares(A, B, Q[b], mu[b], r * torch.eye(d, dtype=f64), x0[b])
            np.testing.assert_allclose(sol.x[b].numpy(), x_ref, atol=1e-9)


def test_track_gaussians_position_start_and_tracking():
    """x0 given as a position starts at rest; a tight, constant target is reached."""
    d, T = 2, 100
    goal = torch.tensor([0.3, -0.2], dtype=f64)
    mu_pos = goal.expand(T, d)
    Sigma = (1e-4 * torch.eye(d, dtype=f64)).expand(T, d, d)
    sol = track_gaussians(mu_pos, Sigma, torch.zeros(d, dtype=f64), dt=0.02, r=1e-3)
    assert torch.equal(sol.x[0], torch.zeros(2 * d, dtype=f64))
    assert torch.linalg.norm(sol.x[-1, :d] - goal) < 1e-2


def test_double_integrator_dynamics():
    A, B = double_integrator(2, 0.1)
    x = torch.tensor([1.0, 2.0, 0.5, -1.0], dtype=f64)
    u = torch.tensor([2.0, 0.0], dtype=f64)
    nxt = A @ x + B @ u
    # constant acceleration: p + v dt + a dt^2 / 2, v + a dt
    torch.testing.assert_close(nxt, torch.tensor([1.0 + 0.05 + 0.01, 2.0 - 0.1, 0.7, -1.0], dtype=f64))


def test_bad_inputs():
    gen = torch.Generator().manual_seed(0)
    A, B, Q, mu, R, x0 = _random_problem(gen, n=3, m=2, T=5)
    with pytest.raises(GtnInputError, match=r"B: expected shape \(\.\.\., 3, m\)"):
        lqr_track(A, torch.zeros(4, 2), Q, mu, R, x0)
    with pytest.raises(GtnInputError, match="Q: expected shape"):
        lqr_track(A, B, Q[:4], mu, R, x0)
    with pytest.raises(GtnInputError, match="R: expected shape"):
        lqr_track(A, B, Q, mu, torch.eye(3), x0)
    with pytest.raises(GtnInputError, match="x0"):
        lqr_track(A, B, Q, mu, R, x0[:2])
    with pytest.raises(GtnInputError, match="T >= 2"):
        lqr_track(A, B, Q[:1], mu[:1], R, x0)
    bad = mu.clone()
    bad[1, 1] = float("nan")
    with pytest.raises(GtnInputError, match="mu: contains NaN"):
        lqr_track(A, B, Q, bad, R, x0)
    with pytest.raises(GtnInputError, match="do not broadcast"):
        lqr_track(A, B, Q.expand(2, 5, 3, 3), mu.expand(3, 5, 3), R, x0)
    with pytest.raises(GtnInputError, match="R: expected symmetric positive definite"):
        lqr_track(A, B, Q, mu, -torch.eye(2, dtype=f64), x0)
    with pytest.raises(GtnInputError, match="Sigma_pos"):
        track_gaussians(mu[..., :2], -torch.eye(2, dtype=f64).expand(5, 2, 2), x0[:2], 0.1, 1.0)
    with pytest.raises(GtnInputError, match="x0"):
        track_gaussians(mu[..., :2], torch.eye(2, dtype=f64).expand(5, 2, 2), x0, 0.1, 1.0)


def test_gradcheck_track_gaussians():
    gen = torch.Generator().manual_seed(5)
    mu = torch.randn(4, 2, generator=gen, dtype=f64).requires_grad_()
    L = torch.randn(4, 2, 2, generator=gen, dtype=f64).requires_grad_()
    x0 = torch.randn(4, generator=gen, dtype=f64).requires_grad_()

    def f(mu, L, x0):
        Sigma = L @ L.transpose(-1, -2) + 0.1 * torch.eye(2, dtype=f64)
        return track_gaussians(mu, Sigma, x0, 0.1, 0.1, vel_weight=0.2).x

    assert torch.autograd.gradcheck(f, (mu, L, x0), eps=1e-6, atol=1e-7)


# ---------------------------------------------------------------------------- fast no-grad backends
from gtn_torch.control.lqr import NUMPY_MAX_BATCH, track_precisions  # noqa: E402


def _gaussian_problem(gen, batch, T, d, scale=1.0):
    mu = scale * torch.randn(*batch, T, d, generator=gen, dtype=f64).cumsum(-2) / T**0.5
    Sigma = scale**2 * _spd(gen, *batch, T, d, d, eps=0.05)
    x0 = torch.randn(*batch, 2 * d, generator=gen, dtype=f64)
    return mu, Sigma, x0


def _assert_same_solution(a, b, tol):
    for name in ("x", "u", "K", "k"):
        va, vb = getattr(a, name), getattr(b, name)
        assert va.shape == vb.shape, name
        scale = max(1.0, float(vb.abs().max()))
        assert float((va - vb).abs().max()) <= tol * scale, name


@pytest.mark.parametrize("vel_weight", [0.0, 0.3])
def test_backends_agree_and_match_least_squares(vel_weight):
    gen = torch.Generator().manual_seed(21)
    d, T, dt, r = 3, 9, 0.05, 1e-2
    mu, Sigma, x0 = _gaussian_problem(gen, (2, 3), T, d)
    ref = track_gaussians(mu, Sigma, x0, dt, r, vel_weight, backend="autograd")
    for backend in (*FAST, "auto"):
        sol = track_gaussians(mu, Sigma, x0, dt, r, vel_weight, backend=backend)
        _assert_same_solution(sol, ref, 1e-9)
    A, B = double_integrator(d, dt)
    sol = track_gaussians(mu, Sigma, x0, dt, r, vel_weight, backend="torch")
    for i in range(2):
        for j in range(3):
            Q = torch.zeros(T, 2 * d, 2 * d, dtype=f64)
            Q[:, :d, :d] = torch.linalg.inv(Sigma[i, j])
            Q[:, d:, d:] = vel_weight * torch.eye(d, dtype=f64)
            muf = torch.cat([mu[i, j], torch.zeros_like(mu[i, j])], -1)
            x_ref, u_ref = least_squares(A, B, Q, muf, r * torch.eye(d, dtype=f64), x0[i, j])
            np.testing.assert_allclose(sol.x[i, j].numpy(), x_ref, atol=1e-9)
            np.testing.assert_allclose(sol.u[i, j].numpy(), u_ref, atol=1e-9 * max(1.0, np.abs(u_ref).max()))


def test_backends_agree_on_benchmark_sized_problem():
    """T = 200, d = 6, tight covariances and a tiny control cost (as in retrieval): the regime where an
    unsymmetrised Schur update drifts exponentially."""
    gen = torch.Generator().manual_seed(4)
    d, T, dt, r = 6, 200, 0.01, 1e-4
    mu, Sigma, x0 = _gaussian_problem(gen, (3,), T, d, scale=0.01)
    ref = track_gaussians(mu, Sigma, x0, dt, r, backend="autograd")
    for backend in FAST:
        _assert_same_solution(track_gaussians(mu, Sigma, x0, dt, r, backend=backend), ref, 1e-9)
    # and the generic homogeneous Riccati agrees on the trajectory (this problem is ill-conditioned,
    # cond ~ 1e8, so two different recursions agree to ~1e-8, not to 1e-12)
    A, B = double_integrator(d, dt)
    Q = torch.zeros(3, T, 2 * d, 2 * d, dtype=f64)
    Q[..., :d, :d] = torch.linalg.inv(Sigma)
    gen_sol = lqr_track(A, B, Q, torch.cat([mu, torch.zeros_like(mu)], -1), r * torch.eye(d, dtype=f64), x0)
    torch.testing.assert_close(ref.x, gen_sol.x, atol=1e-7, rtol=0)


def test_piecewise_constant_covariances_deduplicated():
    """Component sequences repeat covariances; the no-grad paths invert each run once."""
    gen = torch.Generator().manual_seed(8)
    d, T, K = 3, 30, 4
    mu_k = torch.randn(K, d, generator=gen, dtype=f64)
    S_k = _spd(gen, K, d, d, eps=0.05)
    comp = torch.sort(torch.randint(0, K, (T,), generator=gen)).values
    x0 = torch.zeros(d, dtype=f64)
    ref = track_gaussians(mu_k[comp], S_k[comp], x0, 0.02, 1e-3, backend="autograd")
    for backend in FAST:
        _assert_same_solution(track_gaussians(mu_k[comp], S_k[comp], x0, 0.02, 1e-3, backend=backend), ref, 1e-9)
    # precisions given directly (invert K matrices, index by component) give the same solution
    W_k = torch.linalg.inv(S_k)
    _assert_same_solution(track_precisions(mu_k[comp], W_k[comp], x0, 0.02, 1e-3), ref, 1e-9)


def test_auto_dispatch_and_gradients():
    gen = torch.Generator().manual_seed(2)
    d, T = 2, 6
    mu, Sigma, x0 = _gaussian_problem(gen, (NUMPY_MAX_BATCH + 1,), T, d)
    small = (mu[:1], Sigma[:1], x0[:1])
    with torch.no_grad():  # on the CPU without grad, "auto" is the compiled kernel where it builds
        assert native.available() == HAVE_CC
        for args, fallback in ((small, "numpy"), ((mu, Sigma, x0), "torch")):
            want = track_gaussians(*args, 0.1, 0.1, backend="native" if HAVE_CC else fallback).x
            assert torch.equal(track_gaussians(*args, 0.1, 0.1).x, want)
    # an input that requires grad selects the autograd path; its gradient equals finite differences
    mu_g = mu[:1].clone().requires_grad_()
    sol = track_gaussians(mu_g, Sigma[:1], x0[:1], 0.1, 0.1)
    assert sol.x.requires_grad
    (g,) = torch.autograd.grad(sol.x[..., -1, :d].sum(), mu_g)
    eps = 1e-6
    fd = torch.zeros_like(mu_g)
    for idx in np.ndindex(*mu_g.shape):
        mp, mm = mu[:1].clone(), mu[:1].clone()
        mp[idx] += eps
        mm[idx] -= eps
        fp = track_gaussians(mp, Sigma[:1], x0[:1], 0.1, 0.1, backend="numpy").x[..., -1, :d].sum()
        fm = track_gaussians(mm, Sigma[:1], x0[:1], 0.1, 0.1, backend="numpy").x[..., -1, :d].sum()
        fd[idx] = (fp - fm) / (2 * eps)
    torch.testing.assert_close(g, fd, atol=1e-6, rtol=1e-6)
    with pytest.raises(GtnInputError, match="not differentiable"):
        track_gaussians(mu_g, Sigma[:1], x0[:1], 0.1, 0.1, backend="torch")
    with pytest.raises(GtnInputError, match="backend: expected one of"):
        track_gaussians(*small, 0.1, 0.1, backend="cuda")


def test_fast_paths_reject_bad_input():
    gen = torch.Generator().manual_seed(3)
    mu, Sigma, x0 = _gaussian_problem(gen, (6,), 5, 2)
    bad = Sigma.clone()
    bad[4, 2] = -bad[4, 2]
    for backend in FAST:
        with pytest.raises(GtnInputError, match="Sigma_pos: not symmetric positive definite"):
            track_gaussians(mu, bad, x0, 0.1, 0.1, backend=backend)
    nan_mu = mu.clone()
    nan_mu[3, 1, 0] = float("nan")
    with pytest.raises(GtnInputError, match="mu_pos: contains NaN"):
        track_gaussians(nan_mu, Sigma, x0, 0.1, 0.1)
    huge = mu.clone()
    huge[0, 0, 0], huge[0, 1, 0] = 1e308, 1e308  # the sum overflows but every entry is finite
    track_gaussians(huge[:1, :, :], Sigma[:1], x0[:1], 0.1, 0.1)  # runs (result is not checked)
    W = torch.linalg.inv(Sigma)
    with pytest.raises(GtnInputError, match="W_pos: expected symmetric positive semi-definite"):
        track_precisions(mu, -W, x0, 0.1, 0.1)


# ---------------------------------------------------------------------------- input checks (issue 13)
def test_indefinite_or_asymmetric_weights_are_named():
    gen = torch.Generator().manual_seed(12)
    A, B, Q, mu, R, x0 = _random_problem(gen, n=3, m=2, T=5)
    Qbad = Q.clone()
    Qbad[2] = torch.diag(torch.tensor([1.0, -0.5, 2.0], dtype=f64))  # symmetric, indefinite
    with pytest.raises(GtnInputError, match="^Q: expected symmetric positive semi-definite.*eigenvalue -0.5"):
        lqr_track(A, B, Qbad, mu, R, x0)
    Qasym = Q.clone()
    Qasym[1, 0, 2] += 0.1
    with pytest.raises(GtnInputError, match="^Q: expected symmetric matrices"):
        lqr_track(A, B, Qasym, mu, R, x0)
    Rasym = R.clone()
    Rasym[0, 1] += 0.1
    with pytest.raises(GtnInputError, match="^R: expected symmetric matrices"):
        lqr_track(A, B, Q, mu, Rasym, x0)
    # PSD but singular Q (a zero block, as in position-only tracking) is fine, and rounding-level asymmetry too
    Qpsd = Q.clone()
    Qpsd[:, :, 2] = 0.0
    Qpsd[:, 2, :] = 0.0
    Qpsd[0, 0, 1] += 1e-14
    lqr_track(A, B, Qpsd, mu, R, x0)
    W = torch.linalg.inv(_spd(gen, 5, 2, 2))
    W[3] = torch.tensor([[1.0, 2.0], [2.0, 1.0]], dtype=f64)  # positive diagonal, eigenvalue -1
    with pytest.raises(GtnInputError, match="^W_pos: expected symmetric positive semi-definite"):
        track_precisions(mu[..., :2], W, x0[:2], 0.1, 1.0)


@pytest.mark.parametrize("dt", [0.0, -0.01, float("nan"), float("inf"), "0.1", True])
def test_bad_time_step_refused(dt):
    mu = torch.zeros(5, 2, dtype=f64)
    Sigma = torch.eye(2, dtype=f64).expand(5, 2, 2)
    with pytest.raises(GtnInputError, match="^dt: expected a finite float > 0"):
        track_gaussians(mu, Sigma, torch.zeros(2, dtype=f64), dt, 1.0)
    with pytest.raises(GtnInputError, match="^dt: expected a finite float > 0"):
        double_integrator(2, dt)


def test_bad_weights_refused():
    mu = torch.zeros(5, 2, dtype=f64)
    Sigma = torch.eye(2, dtype=f64).expand(5, 2, 2)
    x0 = torch.zeros(2, dtype=f64)
    for r in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(GtnInputError, match="^r: expected a finite float > 0"):
            track_gaussians(mu, Sigma, x0, 0.1, r)
    for vw in (-0.1, float("nan")):
        with pytest.raises(GtnInputError, match="^vel_weight: expected a finite float >= 0"):
            track_gaussians(mu, Sigma, x0, 0.1, 1.0, vel_weight=vw)
    with pytest.raises(GtnInputError, match=r"^Sigma_pos: expected shape \(\.\.\., 5, 2, 2\)"):
        track_gaussians(mu, Sigma[:, :1], x0, 0.1, 1.0)


# ---------------------------------------------------------------------------- velocity targets
@pytest.mark.parametrize("backend", ["auto", *FAST])
def test_full_state_targets_match_least_squares(backend):
    """Gaussians over [position, velocity] (cross-covariances included) against the dense KKT solution."""
    gen = torch.Generator().manual_seed(31)
    d, T, dt, r, vw = 2, 8, 0.05, 1e-2, 0.2
    mu = torch.randn(2, T, 2 * d, generator=gen, dtype=f64)
    Sigma = _spd(gen, 2, T, 2 * d, 2 * d, eps=0.05)
    x0 = torch.randn(2, 2 * d, generator=gen, dtype=f64)
    sol = track_gaussians(mu, Sigma, x0, dt, r, vel_weight=vw, backend=backend, full_state=True)
    sol_w = track_precisions(mu, torch.linalg.inv(Sigma), x0, dt, r, vel_weight=vw, full_state=True)
    A, B = double_integrator(d, dt)
    for b in range(2):
        # cost (x - mu)^T Sigma^-1 (x - mu) + vw |v|^2 = (x - mu_eff)^T Q (x - mu_eff) + const
        W = torch.linalg.inv(Sigma[b])
        Q = W.clone()
        Q[:, d:, d:] += vw * torch.eye(d, dtype=f64)
        mu_eff = torch.linalg.solve(Q, (W @ mu[b].unsqueeze(-1))).squeeze(-1)
        x_ref, u_ref = least_squares(A, B, Q, mu_eff, r * torch.eye(d, dtype=f64), x0[b])
        np.testing.assert_allclose(sol.x[b].numpy(), x_ref, atol=1e-9)
        np.testing.assert_allclose(sol.u[b].numpy(), u_ref, atol=1e-8 * max(1.0, np.abs(u_ref).max()))
        np.testing.assert_allclose(sol_w.x[b].numpy(), x_ref, atol=1e-9)
    # a velocity target changes the answer (it is not ignored)
    mu2 = mu.clone()
    mu2[..., d:] += 1.0
    moved = track_gaussians(mu2, Sigma, x0, dt, r, vel_weight=vw, full_state=True)
    assert float((moved.x - sol.x).abs().max()) > 1e-3
    with pytest.raises(GtnInputError, match=r"^x0: expected shape \(\.\.\., 4\)"):
        track_gaussians(mu, Sigma, x0[:, :d], dt, r, full_state=True)


def test_full_state_gradcheck():
    gen = torch.Generator().manual_seed(6)
    mu = torch.randn(4, 4, generator=gen, dtype=f64).requires_grad_()
    L = torch.randn(4, 4, 4, generator=gen, dtype=f64).requires_grad_()
    x0 = torch.randn(4, generator=gen, dtype=f64)

    def f(mu, L):
        Sigma = L @ L.transpose(-1, -2) + 0.1 * torch.eye(4, dtype=f64)
        return track_gaussians(mu, Sigma, x0, 0.1, 0.1, full_state=True).x

    assert torch.autograd.gradcheck(f, (mu, L), eps=1e-6, atol=1e-7)


# ---------------------------------------------------------------------------- the nn.Module
def test_lqr_tracker_module():
    from gtn_torch.control import LqrTracker

    gen = torch.Generator().manual_seed(9)
    mu, Sigma, x0 = _gaussian_problem(gen, (3,), 7, 2)
    trk = LqrTracker(dt=0.05, r=1e-2, vel_weight=0.1)
    assert isinstance(trk, torch.nn.Module)
    ref = track_gaussians(mu, Sigma, x0, 0.05, 1e-2, vel_weight=0.1)
    _assert_same_solution(trk(mu, Sigma, x0), ref, 1e-12)
    _assert_same_solution(trk(mu, x0=x0, precision=torch.linalg.inv(Sigma)), ref, 1e-9)
    other = LqrTracker()
    other.load_state_dict(trk.state_dict())
    assert other.dt == pytest.approx(0.05) and other.r == pytest.approx(1e-2)
    _assert_same_solution(other(mu, Sigma, x0), ref, 1e-12)
    assert set(trk.state_dict()) == {"log_dt", "log_r", "vel_weight"}
    with pytest.raises(GtnInputError, match="^dt: expected a finite float > 0"):
        LqrTracker(dt=0.0)
    with pytest.raises(GtnInputError, match="exactly one of Sigma"):
        trk(mu, Sigma, x0, precision=Sigma)


def test_controller_config_instantiates():
    from pathlib import Path

    import yaml
    from hydra.utils import instantiate

    from gtn_torch.control import LqrTracker

    cfg = yaml.safe_load((Path(__file__).parents[1] / "configs/controller/lqr.yaml").read_text())
    trk = instantiate(cfg)
    assert isinstance(trk, LqrTracker) and trk.dt == pytest.approx(cfg["dt"]) and trk.r == pytest.approx(cfg["r"])


def test_old_import_paths():
    import gtn_torch.control as c
    import gtn_torch.control.lqr as old

    for name in ("lqr_track", "track_gaussians", "track_precisions", "double_integrator", "LqrSolution"):
        assert getattr(c, name) is getattr(old, name)


@pytest.mark.parametrize("k", [1, 2, 6, 7])
def test_vectorised_cholesky_check_matches_lapack(k):
    from gtn_torch.control.riccati import cholesky_fails

    gen = torch.Generator().manual_seed(k)
    M = torch.randn(3000, k, k, generator=gen, dtype=f64)
    M = M + M.transpose(-1, -2) + 0.8 * k * torch.eye(k, dtype=f64)  # about half of them indefinite
    ref = torch.linalg.cholesky_ex(M)[1] != 0
    assert 100 < int(ref.sum()) < 2900
    assert torch.equal(cholesky_fails(M), ref)
    assert torch.equal(cholesky_fails(M.reshape(30, 100, k, k)), ref.reshape(30, 100))


# ---------------------------------------------------------------------------- the compiled kernel
@needs_kernel
@pytest.mark.parametrize("d", [1, 2, 3, 4, 6, 7])
def test_native_kernel_matches_torch_paths_for_every_dimension(d):
    """Specialised (d = 1, 2, 3, 6, 7) and generic (d = 4) builds, a batch that is not a multiple of the
    8 SIMD lanes, broadcast weights, velocity weight: the same solution as the in-place torch and the
    differentiable recursions, gains included."""
    gen = torch.Generator().manual_seed(40 + d)
    T, dt, r = 12, 0.02, 1e-3
    mu, Sigma, x0 = _gaussian_problem(gen, (11,), T, d, scale=0.1)
    W = torch.linalg.inv(Sigma)
    for vw in (0.0, 0.4):
        ref = track_precisions(mu, W, x0, dt, r, vw, backend="autograd")
        _assert_same_solution(track_precisions(mu, W, x0, dt, r, vw, backend="native"), ref, 1e-9)
        _assert_same_solution(track_precisions(mu, W, x0, dt, r, vw, backend="torch"), ref, 1e-9)
        # covariances are inverted inside the kernel (vectorised Cholesky) on this path
        ref_g = track_gaussians(mu, Sigma, x0, dt, r, vw, backend="autograd")
        _assert_same_solution(track_gaussians(mu, Sigma, x0, dt, r, vw, backend="native"), ref_g, 1e-9)
    shared = track_precisions(mu[:3], W[0], x0[:3, :d], dt, r, backend="native")  # W (T, d, d) for all problems
    _assert_same_solution(shared, track_precisions(mu[:3], W[0], x0[:3, :d], dt, r, backend="numpy"), 1e-9)


@needs_kernel
def test_native_gains_are_lazy_and_refuse_modified_inputs():
    gen = torch.Generator().manual_seed(50)
    mu, Sigma, x0 = _gaussian_problem(gen, (9,), 10, 3)
    W = torch.linalg.inv(Sigma)
    ref = track_precisions(mu, W, x0, 0.05, 1e-2, backend="numpy")
    sol = track_precisions(mu, W, x0, 0.05, 1e-2, backend="native")
    assert "pending" in repr(sol)
    _assert_same_solution(sol, ref, 1e-9)  # reading K computes the gains once
    assert "pending" not in repr(sol) and sol.K is sol.K
    with pytest.raises(AttributeError, match="read-only"):
        sol.x = sol.u
    # a contiguous input is kept by reference: an in-place change before K is read is refused ...
    Wc = W.contiguous() if not W.is_contiguous() else W.clone()
    later = track_precisions(mu, Wc, x0, 0.05, 1e-2, backend="native")
    Wc.mul_(2.0)
    with pytest.raises(RuntimeError, match="modified in place"):
        _ = later.K
    # ... a strided one (linalg.inv returns column-major batches) was copied, so its gains stay right
    Wt = W.transpose(-1, -2).clone().transpose(-1, -2)
    assert not Wt.is_contiguous()
    copied = track_precisions(mu, Wt, x0, 0.05, 1e-2, backend="native")
    Wt.mul_(2.0)
    _assert_same_solution(copied, ref, 1e-9)
    # inference tensors cannot be tracked, so the solve keeps a copy
    with torch.inference_mode():
        Wi, mui = W.clone(), mu.clone()
        sol = track_precisions(mui, Wi, x0, 0.05, 1e-2, backend="native")
        ref = track_precisions(mui, Wi, x0, 0.05, 1e-2, backend="numpy")
        Wi.zero_()
        _assert_same_solution(sol, ref, 1e-9)


@needs_kernel
def test_fallback_when_the_kernel_is_unavailable(monkeypatch):
    """Without the kernel (no compiler, GTN_NATIVE=0), "auto" runs the pure-torch paths to the same result,
    and a forced "native" is refused by name."""
    gen = torch.Generator().manual_seed(51)
    mu, Sigma, x0 = _gaussian_problem(gen, (NUMPY_MAX_BATCH + 3,), 8, 2)
    with_kernel = track_gaussians(mu, Sigma, x0, 0.05, 1e-2)
    monkeypatch.setitem(native._state, "lib", None)
    assert not native.available()
    without = track_gaussians(mu, Sigma, x0, 0.05, 1e-2)
    assert torch.equal(without.x, track_gaussians(mu, Sigma, x0, 0.05, 1e-2, backend="torch").x)
    _assert_same_solution(without, with_kernel, 1e-9)
    with pytest.raises(GtnInputError, match="'native' cannot run here"):
        track_gaussians(mu, Sigma, x0, 0.05, 1e-2, backend="native")


@needs_kernel
def test_native_and_torch_input_checks_agree(monkeypatch):
    """The compiled symmetric / PSD scan against the torch one (riccati.check_symmetric's two paths): the same
    verdicts and messages over chunks, including a singular PSD matrix, rounding-level asymmetry, an indefinite
    matrix in the last chunk, and a negative eigenvalue within the tolerance before a real one."""
    from gtn_torch.control import riccati

    monkeypatch.setattr(riccati, "CHECK_CHUNK", 7)
    gen = torch.Generator().manual_seed(52)
    M = _spd(gen, 40, 6, 6, eps=0.0)
    M[3] = 0.0
    M[3, 0, 0] = 1.0  # PSD, singular
    M[5, 0, 1] += 1e-14
    cases = {"ok": M}
    ind = M.clone()
    ind[38] = torch.diag(torch.tensor([1.0, 2.0, -0.5, 1.0, 1.0, 1.0], dtype=f64))
    cases["indefinite"] = ind
    tiny = ind.clone()
    tiny[9] = torch.diag(torch.tensor([1.0, -1e-12, 1.0, 1.0, 1.0, 1.0], dtype=f64))  # passes "semi" within tol
    cases["tiny_then_indefinite"] = tiny
    asym = M.clone()
    asym[20, 4, 1] += 0.01
    cases["asym"] = asym

    def verdict(X, definite):
        try:
            riccati.check_symmetric("Q", X, definite=definite)
            return "ok"
        except GtnInputError as e:
            return str(e)

    for name, X in cases.items():
        for definite in (None, "semi", "strict"):
            got = verdict(X, definite)
            with monkeypatch.context() as m:
                m.setitem(native._state, "lib", None)
                want = verdict(X, definite)
            assert got == want, (name, definite)
    assert verdict(cases["indefinite"], "semi").startswith("Q: expected symmetric positive semi-definite")
    assert "eigenvalue -0.5" in verdict(cases["tiny_then_indefinite"], "semi")
    assert verdict(cases["ok"], "semi") == "ok" and "definite" in verdict(cases["ok"], "strict")


@needs_kernel
@pytest.mark.parametrize("k", [1, 3, 4, 6, 7])
def test_native_spd_inverse_matches_lapack(k):
    gen = torch.Generator().manual_seed(60 + k)
    M = _spd(gen, 21, k, k, eps=0.05)  # 21: not a multiple of the SIMD lanes
    inv, bad = native.spd_inverse(M)
    assert bad is None
    torch.testing.assert_close(inv, torch.linalg.inv(M), atol=1e-10 * float(torch.linalg.inv(M).abs().max()), rtol=0)
    assert torch.equal(inv, inv.transpose(-1, -2))
    M[13] = -M[13]
    assert native.spd_inverse(M) == (None, 13)


def test_dimensions_beyond_the_kernel_take_the_torch_path():
    gen = torch.Generator().manual_seed(70)
    d = native.MAX_DIM + 1
    mu, Sigma, x0 = _gaussian_problem(gen, (3,), 5, d, scale=0.1)
    ref = track_gaussians(mu, Sigma, x0, 0.05, 1e-2, backend="autograd")
    _assert_same_solution(track_gaussians(mu, Sigma, x0, 0.05, 1e-2), ref, 1e-9)
    _assert_same_solution(track_precisions(mu, torch.linalg.inv(Sigma), x0, 0.05, 1e-2), ref, 1e-9)
