"""Batched finite-horizon discrete LQR tracking of a Gaussian target sequence (algorithm.md §6).

Problem (per batch element)::

    minimise   sum_{t=0}^{T-1} (x_t - mu_t)^T Q_t (x_t - mu_t)  +  sum_{t=0}^{T-2} u_t^T R u_t
    subject to x_{t+1} = A x_t + B u_t,   x_0 given

so ``x`` has ``T`` states (``x_0`` included; its cost is a constant) and ``u`` has ``T - 1`` controls.
Solved by the backward Riccati recursion in homogeneous coordinates ``x~ = [x; 1]``, which folds the
tracking (linear) term into the matrix recursion so one step is a handful of batched ops:
``P~_t = Q~_t + Hxx - Hux^T Huu^-1 Hux`` with ``H = [A~ B~]^T P~_{t+1} [A~ B~] + diag(0, R)``, a
Cholesky solve for ``Huu`` (no inverses), and a forward roll-out ``u_t = -K~_t x~_t``.

Everything is plain differentiable torch (float64); gradients w.r.t. ``mu``, ``Q``, ``R``, ``x0``,
``A``, ``B`` come from autograd.
"""

from __future__ import annotations

import dataclasses
import math

import torch

from gtn_torch.errors import GtnInputError

__all__ = ["LqrSolution", "double_integrator", "lqr_track", "track_gaussians"]


@dataclasses.dataclass(frozen=True)
class LqrSolution:
    """Result of :func:`lqr_track`.

    Attributes:
        x: ``(..., T, n)`` optimal states, ``x[..., 0, :] = x0``.
        u: ``(..., T-1, m)`` optimal controls.
        K: ``(..., T-1, m, n)`` feedback gains, ``u_t = -K_t x_t + k_t``.
        k: ``(..., T-1, m)`` feed-forward terms.
    """

    x: torch.Tensor
    u: torch.Tensor
    K: torch.Tensor
    k: torch.Tensor


def _as_f64(name: str, x, ndim_min: int, desc: str) -> torch.Tensor:
    if not isinstance(x, torch.Tensor):
        try:
            x = torch.as_tensor(x, dtype=torch.float64)
        except (TypeError, ValueError, RuntimeError):
            raise GtnInputError(f"{name}: expected a tensor of shape {desc}, got {type(x).__name__}") from None
    if x.dim() < ndim_min:
        raise GtnInputError(f"{name}: expected shape {desc}, got {tuple(x.shape)}")
    if not torch.isfinite(x).all():
        raise GtnInputError(f"{name}: contains NaN or inf")
    return x.to(torch.float64)


def _expect(name: str, x: torch.Tensor, trailing: tuple[int, ...], desc: str) -> None:
    nd = len(trailing)
    if x.dim() < nd or tuple(x.shape[x.dim() - nd :]) != trailing:
        raise GtnInputError(f"{name}: expected shape {desc}, got {tuple(x.shape)}")


def lqr_track(
    A: torch.Tensor,
    B: torch.Tensor,
    Q: torch.Tensor,
    mu: torch.Tensor,
    R: torch.Tensor,
    x0: torch.Tensor,
) -> LqrSolution:
    """Finite-horizon LQR tracking, batched over any leading shape (see the module docstring).

    Args:
        A: ``(n, n)`` or ``(..., n, n)`` dynamics.
        B: ``(n, m)`` or ``(..., n, m)`` input matrix.
        Q: ``(..., T, n, n)`` symmetric PSD state weights (``T >= 2``).
        mu: ``(..., T, n)`` targets.
        R: ``(m, m)`` or ``(..., m, m)`` symmetric PD control weight.
        x0: ``(..., n)`` initial state.

    Returns:
        :class:`LqrSolution` with batch shape = broadcast of all batch shapes.
    """
    A = _as_f64("A", A, 2, "(..., n, n)")
    n = A.shape[-1]
    _expect("A", A, (n, n), "(..., n, n)")
    B = _as_f64("B", B, 2, f"(..., {n}, m)")
    m = B.shape[-1]
    _expect("B", B, (n, m), f"(..., {n}, m)")
    mu = _as_f64("mu", mu, 2, f"(..., T, {n})")
    T = mu.shape[-2]
    _expect("mu", mu, (T, n), f"(..., T, {n})")
    if T < 2:
        raise GtnInputError(f"mu: expected a horizon T >= 2, got shape {tuple(mu.shape)}")
    Q = _as_f64("Q", Q, 3, f"(..., {T}, {n}, {n})")
    _expect("Q", Q, (T, n, n), f"(..., {T}, {n}, {n})")
    R = _as_f64("R", R, 2, f"(..., {m}, {m})")
    _expect("R", R, (m, m), f"(..., {m}, {m})")
    x0 = _as_f64("x0", x0, 1, f"(..., {n})")
    _expect("x0", x0, (n,), f"(..., {n})")
    try:
        batch = torch.broadcast_shapes(
            A.shape[:-2], B.shape[:-2], Q.shape[:-3], mu.shape[:-2], R.shape[:-2], x0.shape[:-1]
        )
    except RuntimeError:
        raise GtnInputError(
            "lqr_track: batch shapes of A, B, Q, mu, R, x0 do not broadcast: "
            f"{[tuple(s) for s in (A.shape[:-2], B.shape[:-2], Q.shape[:-3], mu.shape[:-2], R.shape[:-2])]}"
            f", {tuple(x0.shape[:-1])}"
        ) from None
    return _riccati_homogeneous(A, B, Q, mu, R, x0, batch)


def _riccati_homogeneous(A, B, Q, mu, R, x0, batch) -> LqrSolution:
    n, m, T = A.shape[-1], B.shape[-1], mu.shape[-2]
    nb = math.prod(batch)
    na = n + 1
    dt = torch.float64

    # Shared (unbatched) A, B, R stay unbatched so matmuls against them are single large GEMMs.
    def flat(x, core):
        if x.dim() == len(core):
            return x
        return x.expand(*batch, *core).reshape(nb, *core)

    A_ = flat(A, (n, n))
    B_ = flat(B, (n, m))
    R_ = flat(R, (m, m))
    Qf = Q.expand(*batch, T, n, n).reshape(nb, T, n, n)
    muf = mu.expand(*batch, T, n).reshape(nb, T, n)
    x0f = x0.expand(*batch, n).reshape(nb, n)

    # Homogeneous cost: (x - mu)^T Q (x - mu) = [x;1]^T [[Q, -Q mu], [-mu^T Q, mu^T Q mu]] [x;1]
    qmu = (Qf @ muf.unsqueeze(-1)).squeeze(-1)  # (nb, T, n)
    Qa = torch.cat(
        [
            torch.cat([Qf, -qmu.unsqueeze(-1)], dim=-1),
            torch.cat([-qmu.unsqueeze(-2), (muf * qmu).sum(-1)[..., None, None]], dim=-1),
        ],
        dim=-2,
    )  # (nb, T, n+1, n+1)
    # Z = [A~ B~] with A~ = blockdiag(A, 1), B~ = [B; 0]; unbatched when A and B are shared.
    zb = torch.broadcast_shapes(A_.shape[:-2], B_.shape[:-2])
    Z = torch.zeros(*zb, na, na + m, dtype=dt)
    Z[..., :n, :n] = A_
    Z[..., n, n] = 1.0
    Z[..., :n, na:] = B_

    gains = []
    P = Qa[:, T - 1]
    info_bad = None
    for t in range(T - 2, -1, -1):
        # P symmetric: Z^T P Z = (P Z)^T Z; with shared Z both products are single GEMMs.
        PZ = P @ Z  # (nb, na, na+m)
        H = PZ.transpose(-1, -2) @ Z  # (nb, na+m, na+m)
        Huu = H[:, na:, na:] + R_
        Hux = H[:, na:, :na]
        L, info = torch.linalg.cholesky_ex(Huu)
        info_bad = info if info_bad is None else info_bad | info
        Kt = torch.cholesky_solve(Hux, L)  # (nb, m, na)
        gains.append(Kt)
        P = torch.baddbmm(Qa[:, t] + H[:, :na, :na], Hux.transpose(-1, -2), Kt, alpha=-1.0)
    if bool((info_bad != 0).any()):
        raise GtnInputError("lqr_track: R + B^T P B is not positive definite (is R symmetric PD?)")
    gains.reverse()
    Kall = torch.stack(gains, dim=1)  # (nb, T-1, m, na)

    # Forward roll-out: x_{t+1} = A x_t + B u_t, u_t = -K~_t [x_t; 1]
    xs = [x0f]
    us = []
    x = x0f
    Kx = Kall[..., :n]
    kff = -Kall[..., n]
    for t in range(T - 1):
        u = kff[:, t] - (Kx[:, t] @ x.unsqueeze(-1)).squeeze(-1)
        x = (A_ @ x.unsqueeze(-1)).squeeze(-1) + (B_ @ u.unsqueeze(-1)).squeeze(-1)
        xs.append(x)
        us.append(u)
    X = torch.stack(xs, dim=1).reshape(*batch, T, n)
    U = torch.stack(us, dim=1).reshape(*batch, T - 1, m)
    return LqrSolution(
        x=X, u=U, K=Kx.reshape(*batch, T - 1, m, n), k=kff.reshape(*batch, T - 1, m)
    )


def double_integrator(dim: int, dt: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Exact zero-order-hold discretisation of ``dim`` decoupled double integrators.

    State ``x = [pos (dim), vel (dim)]``, control = acceleration (dim)::

        pos' = pos + dt vel + dt^2/2 u,   vel' = vel + dt u

    Returns:
        ``(A (2 dim, 2 dim), B (2 dim, dim))`` float64.
    """
    if not isinstance(dim, int) or dim < 1:
        raise GtnInputError(f"dim: expected an int >= 1, got {dim!r}")
    if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
        raise GtnInputError(f"dt: expected a finite float > 0, got {dt!r}")
    eye = torch.eye(dim, dtype=torch.float64)
    z = torch.zeros(dim, dim, dtype=torch.float64)
    A = torch.cat([torch.cat([eye, dt * eye], 1), torch.cat([z, eye], 1)], 0)
    B = torch.cat([0.5 * dt * dt * eye, dt * eye], 0)
    return A, B


def track_gaussians(
    mu_pos: torch.Tensor,
    Sigma_pos: torch.Tensor,
    x0: torch.Tensor,
    dt: float,
    r: float,
    vel_weight: float = 0.0,
) -> LqrSolution:
    """Track a Gaussian sequence with a double integrator (the skill-reproduction reference).

    ``Q_t = blockdiag(Sigma_pos_t^-1, vel_weight I)`` (the velocity block is zero by default: the
    model says nothing about velocity, and the control cost already keeps it smooth),
    ``R = r I``, state ``[pos, vel]``, control = acceleration. ``x0`` may be a position (``d``; the
    start velocity is then zero) or a full state (``2 d``).

    Args:
        mu_pos: ``(..., T, d)`` target means (e.g. d = 6: position + rotation vector, 7 with gripper).
        Sigma_pos: ``(..., T, d, d)`` target covariances (SPD).
        x0: ``(..., d)`` or ``(..., 2 d)`` initial position or state.
        dt: time step in seconds.
        r: control weight (> 0).
        vel_weight: optional small weight on velocity (>= 0).

    Returns:
        :class:`LqrSolution`; ``x[..., :d]`` is the position reference, ``x[..., d:]`` velocity.
    """
    mu_pos = _as_f64("mu_pos", mu_pos, 2, "(..., T, d)")
    T, d = mu_pos.shape[-2:]
    Sigma_pos = _as_f64("Sigma_pos", Sigma_pos, 3, f"(..., {T}, {d}, {d})")
    _expect("Sigma_pos", Sigma_pos, (T, d, d), f"(..., {T}, {d}, {d})")
    x0 = _as_f64("x0", x0, 1, f"(..., {d}) or (..., {2 * d})")
    if x0.shape[-1] == d:
        x0 = torch.cat([x0, torch.zeros_like(x0)], dim=-1)
    elif x0.shape[-1] != 2 * d:
        raise GtnInputError(f"x0: expected shape (..., {d}) or (..., {2 * d}), got {tuple(x0.shape)}")
    if not (isinstance(r, (int, float)) and r > 0):
        raise GtnInputError(f"r: expected a float > 0, got {r!r}")
    if not (isinstance(vel_weight, (int, float)) and vel_weight >= 0):
        raise GtnInputError(f"vel_weight: expected a float >= 0, got {vel_weight!r}")
    L, info = torch.linalg.cholesky_ex(Sigma_pos)
    if bool((info != 0).any()):
        raise GtnInputError("Sigma_pos: not symmetric positive definite")
    eye = torch.eye(d, dtype=torch.float64)
    W = torch.cholesky_solve(eye.expand_as(Sigma_pos), L)
    W = 0.5 * (W + W.transpose(-1, -2))
    try:
        batch = torch.broadcast_shapes(mu_pos.shape[:-2], Sigma_pos.shape[:-3], x0.shape[:-1])
    except RuntimeError:
        raise GtnInputError(
            f"track_gaussians: batch shapes of mu_pos {tuple(mu_pos.shape[:-2])}, Sigma_pos "
            f"{tuple(Sigma_pos.shape[:-3])} and x0 {tuple(x0.shape[:-1])} do not broadcast"
        ) from None
    nb = math.prod(batch)
    Wf = W.expand(*batch, T, d, d).reshape(nb, T, d, d)
    muf = mu_pos.expand(*batch, T, d).reshape(nb, T, d)
    x0f = x0.expand(*batch, 2 * d).reshape(nb, 2 * d)
    X, U, K, k = _riccati_double_integrator(Wf, muf, x0f, float(dt), float(r), float(vel_weight))
    return LqrSolution(
        x=X.reshape(*batch, T, 2 * d),
        u=U.reshape(*batch, T - 1, d),
        K=K.reshape(*batch, T - 1, d, 2 * d),
        k=k.reshape(*batch, T - 1, d),
    )


def _riccati_double_integrator(W, mu, x0, dt, r, vel_weight):
    """Riccati recursion specialised to ``A = [[I, dt I], [0, I]]``, ``B = [c I; dt I]``, ``R = r I``.

    Products with ``A`` and ``B`` are block additions instead of matmuls, so one step costs one
    ``d x d`` Cholesky, one triangular solve and one ``(2d x d)(d x 2d+1)`` product per problem.
    The value function ``x^T P x - 2 s^T x`` is carried as ``[P | s]`` of shape ``(N, 2d, 2d+1)``.

    Args: W ``(N, T, d, d)`` position weights, mu ``(N, T, d)``, x0 ``(N, 2d)``.
    Returns: x ``(N, T, 2d)``, u ``(N, T-1, d)``, K ``(N, T-1, d, 2d)``, k ``(N, T-1, d)``.
    """
    N, T, d, _ = W.shape
    n = 2 * d
    c = 0.5 * dt * dt
    f64 = torch.float64
    Wmu = (W @ mu.unsqueeze(-1)).squeeze(-1)
    Qa = torch.zeros(T, N, n, n + 1, dtype=f64)
    Qa[:, :, :d, :d] = W.transpose(0, 1)
    Qa[:, :, :d, n] = Wmu.transpose(0, 1)
    if vel_weight > 0:
        idx = torch.arange(d, n)
        Qa[:, :, idx, idx] = vel_weight
    Rm = r * torch.eye(d, dtype=f64)
    P = Qa[T - 1]
    Ls: list[torch.Tensor] = [torch.empty(0)] * (T - 1)
    Ys: list[torch.Tensor] = [torch.empty(0)] * (T - 1)
    info_bad = torch.zeros((), dtype=torch.bool)
    for t in range(T - 2, -1, -1):
        G = torch.add(c * P[:, :d], P[:, d:], alpha=dt)  # B^T [P | s]: (N, d, n+1)
        Huu = torch.add(c * G[:, :, :d], G[:, :, d:n], alpha=dt) + Rm  # R + B^T P B
        Hux = G.clone()  # B^T [P | s] A~: in-place block adds on a fresh copy beat torch.cat here
        Hux[:, :, d:n].add_(G[:, :, :d], alpha=dt)
        L, info = torch.linalg.cholesky_ex(Huu)
        info_bad = info_bad | (info != 0).any()
        Y = torch.linalg.solve_triangular(L, Hux, upper=False)  # L^-1 [B^T P A | B^T s]
        Ls[t], Ys[t] = L, Y
        # A^T [P | s] A (A acts on the state columns only)
        H = P + Qa[t]
        H[:, :, d:n].add_(P[:, :, :d], alpha=dt)
        H[:, d:].add_(H[:, :d] - Qa[t, :, :d], alpha=dt)
        P = torch.baddbmm(H, Y[:, :, :n].transpose(1, 2), Y, alpha=-1.0)
    if bool(info_bad):
        raise GtnInputError("track_gaussians: R + B^T P B is not positive definite")
    # Gains for all steps in one batched solve: [K | k] = L^-T Y
    Lall = torch.stack(Ls, dim=1)  # (N, T-1, d, d)
    Kall = torch.linalg.solve_triangular(Lall.transpose(-1, -2), torch.stack(Ys, dim=1), upper=True)
    Kx, kff = Kall[..., :n], Kall[..., n]
    xs = [x0]
    us = []
    x = x0
    for t in range(T - 1):
        u = kff[:, t] - (Kx[:, t] @ x.unsqueeze(-1)).squeeze(-1)
        p, v = x[:, :d], x[:, d:]
        x = torch.cat([p + dt * v + c * u, v + dt * u], dim=1)
        xs.append(x)
        us.append(u)
    return torch.stack(xs, dim=1), torch.stack(us, dim=1), Kx, kff
