"""LQR tracking against the batch least-squares solution, finite differences and per-problem runs."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from gtn_torch.control.lqr import double_integrator, lqr_track, track_gaussians
from gtn_torch.errors import GtnInputError

f64 = torch.float64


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
    with pytest.raises(GtnInputError, match="not positive definite"):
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
