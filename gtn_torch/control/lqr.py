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

``track_gaussians`` / ``track_precisions`` (double integrator, ``R = r I``) dispatch between three
implementations of the same recursion (``backend="auto"``): the differentiable torch one whenever an
input requires grad, a no-grad numpy/LAPACK loop for at most ``NUMPY_MAX_BATCH`` problems (per-op cost
~1 us instead of torch's ~5-8 us), and a no-grad in-place batched torch one otherwise.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import torch
from scipy.linalg import lapack

from gtn_torch.errors import GtnInputError

__all__ = [
    "BACKENDS",
    "NUMPY_MAX_BATCH",
    "LqrSolution",
    "double_integrator",
    "lqr_track",
    "track_gaussians",
    "track_precisions",
]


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
    # One reduction instead of isfinite's several passes (large batches); NaN/inf propagate into the sum,
    # and a sum that merely overflows is re-checked elementwise.
    if x.numel() and not bool(torch.isfinite(x.sum())) and not bool(torch.isfinite(x).all()):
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


BACKENDS = ("auto", "autograd", "torch", "numpy")
# "auto" picks numpy up to this batch size (no-grad only): its per-op cost is ~1 us against torch's ~5-8 us,
# and it loops over problems, so it loses once the batch amortises torch's dispatch (measured crossover).
NUMPY_MAX_BATCH = 4


def _choose_backend(backend: str, nb: int, tensors) -> str:
    if backend not in BACKENDS:
        raise GtnInputError(f"backend: expected one of {BACKENDS}, got {backend!r}")
    needs_grad = torch.is_grad_enabled() and any(t.requires_grad for t in tensors)
    if backend == "auto":
        if needs_grad:
            return "autograd"
        return "numpy" if nb <= NUMPY_MAX_BATCH else "torch"
    if needs_grad and backend != "autograd":
        raise GtnInputError(
            f"backend: {backend!r} is not differentiable but an input requires grad; use 'autograd' or 'auto'"
        )
    return backend


def _validate_track_args(mu_pos, M, x0, r, vel_weight, m_name: str):
    mu_pos = _as_f64("mu_pos", mu_pos, 2, "(..., T, d)")
    T, d = mu_pos.shape[-2:]
    M = _as_f64(m_name, M, 3, f"(..., {T}, {d}, {d})")
    _expect(m_name, M, (T, d, d), f"(..., {T}, {d}, {d})")
    x0 = _as_f64("x0", x0, 1, f"(..., {d}) or (..., {2 * d})")
    if x0.shape[-1] == d:
        x0 = torch.cat([x0, torch.zeros_like(x0)], dim=-1)
    elif x0.shape[-1] != 2 * d:
        raise GtnInputError(f"x0: expected shape (..., {d}) or (..., {2 * d}), got {tuple(x0.shape)}")
    if not (isinstance(r, (int, float)) and r > 0):
        raise GtnInputError(f"r: expected a float > 0, got {r!r}")
    if not (isinstance(vel_weight, (int, float)) and vel_weight >= 0):
        raise GtnInputError(f"vel_weight: expected a float >= 0, got {vel_weight!r}")
    try:
        batch = torch.broadcast_shapes(mu_pos.shape[:-2], M.shape[:-3], x0.shape[:-1])
    except RuntimeError:
        raise GtnInputError(
            f"track_gaussians: batch shapes of mu_pos {tuple(mu_pos.shape[:-2])}, {m_name} "
            f"{tuple(M.shape[:-3])} and x0 {tuple(x0.shape[:-1])} do not broadcast"
        ) from None
    return mu_pos, M, x0, batch


def track_gaussians(
    mu_pos: torch.Tensor,
    Sigma_pos: torch.Tensor,
    x0: torch.Tensor,
    dt: float,
    r: float,
    vel_weight: float = 0.0,
    backend: str = "auto",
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
        backend: ``"auto"`` (default): ``"autograd"`` when grad is enabled and an input requires grad,
            else ``"numpy"`` for at most ``NUMPY_MAX_BATCH`` problems, else ``"torch"``.
            ``"autograd"``: differentiable torch recursion; ``"torch"``: no-grad in-place batched
            recursion (fastest for large batches); ``"numpy"``: no-grad per-problem numpy/LAPACK loop
            (fastest for a few problems). All three agree to rounding (tested to 1e-9).

    Returns:
        :class:`LqrSolution`; ``x[..., :d]`` is the position reference, ``x[..., d:]`` velocity.
    """
    mu_pos, Sigma_pos, x0, batch = _validate_track_args(mu_pos, Sigma_pos, x0, r, vel_weight, "Sigma_pos")
    path = _choose_backend(backend, math.prod(batch), (mu_pos, Sigma_pos, x0))
    if path == "autograd":
        L, info = torch.linalg.cholesky_ex(Sigma_pos)
        if bool((info != 0).any()):
            raise GtnInputError("Sigma_pos: not symmetric positive definite")
        eye = torch.eye(Sigma_pos.shape[-1], dtype=torch.float64)
        W = torch.cholesky_solve(eye.expand_as(Sigma_pos), L)
    else:
        with torch.no_grad():
            W = _spd_inverse_dedup(Sigma_pos)
    W = 0.5 * (W + W.transpose(-1, -2))
    return _track(path, mu_pos, W, x0, batch, float(dt), float(r), float(vel_weight))


def track_precisions(
    mu_pos: torch.Tensor,
    W_pos: torch.Tensor,
    x0: torch.Tensor,
    dt: float,
    r: float,
    vel_weight: float = 0.0,
    backend: str = "auto",
) -> LqrSolution:
    """:func:`track_gaussians` given the precisions ``W_pos = Sigma_pos^-1`` instead of covariances.

    Saves the ``(..., T)`` matrix inversions when the caller has the precisions (e.g. one per model
    component: invert ``K`` matrices and index them by the component sequence).

    Args:
        mu_pos: ``(..., T, d)`` targets; W_pos: ``(..., T, d, d)`` symmetric PSD position weights;
        x0: ``(..., d)`` or ``(..., 2 d)``; dt, r, vel_weight, backend: as in :func:`track_gaussians`.

    Returns:
        :class:`LqrSolution`.
    """
    mu_pos, W_pos, x0, batch = _validate_track_args(mu_pos, W_pos, x0, r, vel_weight, "W_pos")
    if bool((W_pos.diagonal(dim1=-2, dim2=-1) < 0).any()):
        raise GtnInputError("W_pos: not positive semi-definite (negative diagonal entries)")
    path = _choose_backend(backend, math.prod(batch), (mu_pos, W_pos, x0))
    W = 0.5 * (W_pos + W_pos.transpose(-1, -2))
    return _track(path, mu_pos, W, x0, batch, float(dt), float(r), float(vel_weight))


def _spd_inverse_dedup(Sigma: torch.Tensor) -> torch.Tensor:
    """Inverse of SPD ``(..., T, d, d)`` (no grad), inverting each run of equal consecutive matrices once.

    Sequences from a skill model repeat one covariance per component for many steps, so this
    inverts ~K instead of T matrices; the comparison costs far less than a batched LAPACK call.
    """
    shape = Sigma.shape
    d = shape[-1]
    flat = Sigma.reshape(-1, d, d)
    new = torch.ones(flat.shape[0], dtype=torch.bool)
    if flat.shape[0] > 1:
        new[1:] = (flat[1:] != flat[:-1]).flatten(1).any(1)
    uniq = flat[new]
    L, info = torch.linalg.cholesky_ex(uniq)
    if bool((info != 0).any()):
        raise GtnInputError("Sigma_pos: not symmetric positive definite")
    if uniq.shape[0] == flat.shape[0]:
        return torch.cholesky_solve(torch.eye(d, dtype=torch.float64).expand_as(uniq), L).reshape(shape)
    Wu = torch.cholesky_solve(torch.eye(d, dtype=torch.float64).expand_as(uniq), L)
    return Wu[torch.cumsum(new, 0) - 1].reshape(shape)


def _track(path, mu_pos, W, x0, batch, dt, r, vel_weight) -> LqrSolution:
    T, d = mu_pos.shape[-2:]
    nb = math.prod(batch)
    Wf = W.expand(*batch, T, d, d).reshape(nb, T, d, d)
    muf = mu_pos.expand(*batch, T, d).reshape(nb, T, d)
    x0f = x0.expand(*batch, 2 * d).reshape(nb, 2 * d)
    if path == "autograd":
        X, U, K, k = _riccati_double_integrator(Wf, muf, x0f, dt, r, vel_weight)
    elif path == "torch":
        X, U, K, k = _riccati_di_inplace(Wf, muf, x0f, dt, r, vel_weight)
    else:
        X, U, K, k = _riccati_di_numpy(Wf, muf, x0f, dt, r, vel_weight)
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


# Batch chunk of the in-place path: per step it touches ~4 buffers of (chunk, 2d, 2d+1) doubles, which
# should stay in the core's L2 cache; 1024 problems in one chunk ran ~1.5x slower than 4 chunks of 256.
TORCH_CHUNK = 256


@torch.no_grad()
def _riccati_di_inplace(W, mu, x0, dt, r, vel_weight, chunk: int | None = None):
    """No-grad batched form of :func:`_riccati_double_integrator`: preallocated buffers, in-place ops.

    Scaled inputs ``B' = B / dt = [dt/2 I; I]`` make ``G' = B'^T [P | s]`` one add; ``Huu' = Huu / dt^2``
    is inverted by one batched LU (``inv_ex``; the cheapest batched LAPACK call here) and symmetrised —
    without that the rounding asymmetry of ``Gx^T Huu^-1 G`` grows ~2x per step and ruins ``P`` within
    ~40 steps. The Schur complement is taken before the ``A`` transform:
    ``[P | s]_t = Q~_t + A^T ([P | s] - Gx^T Huu^-1 G) A~``, so ``A`` is applied once, as two block adds.
    Gains are written straight into one ``(T-1, N, d, 2d+1)`` buffer (no per-step lists and stacking);
    the batch is processed in chunks of ``chunk`` (default ``TORCH_CHUNK``) problems to stay in cache.

    Args / returns: as :func:`_riccati_double_integrator` (returned K, k are views of one buffer).
    """
    N, T, d, _ = W.shape
    n = 2 * d
    f64 = torch.float64
    chunk = TORCH_CHUNK if chunk is None else int(chunk)
    Kb = torch.empty(T - 1, N, d, n + 1, dtype=f64)
    X = torch.empty(T, N, n, dtype=f64)
    U = torch.empty(T - 1, N, d, dtype=f64)
    for i0 in range(0, N, chunk):
        i1 = min(N, i0 + chunk)
        _inplace_chunk(W[i0:i1], mu[i0:i1], x0[i0:i1], dt, r, vel_weight, Kb[:, i0:i1], X[:, i0:i1], U[:, i0:i1])
    return X.transpose(0, 1), U.transpose(0, 1), Kb[..., :n].transpose(0, 1), Kb[..., n].transpose(0, 1)


def _inplace_chunk(W, mu, x0, dt, r, vel_weight, Kb, X, U):
    """One chunk of :func:`_riccati_di_inplace`; writes gains ``Kb (T-1, N, d, 2d+1)``, ``X``, ``U``."""
    N, T, d, _ = W.shape
    n = 2 * d
    f64 = torch.float64
    a = 0.5 * dt
    rs = r / (dt * dt)
    Wt = W.transpose(0, 1)  # (T, N, d, d) views: per-step slices without a copy of the whole tensor
    mut = mu.transpose(0, 1).unsqueeze(-1)  # (T, N, d, 1)
    P = torch.zeros(N, n, n + 1, dtype=f64)
    S = torch.empty(N, n, n + 1, dtype=f64)
    G = torch.empty(N, d, n + 1, dtype=f64)
    Huu = torch.empty(N, d, d, dtype=f64)
    Wmu = torch.empty(N, d, 1, dtype=f64)
    K = torch.empty(N, d, n + 1, dtype=f64)
    bad = torch.zeros(N, dtype=torch.int32)

    def add_cost(M, t):
        M[:, :d, :d].add_(Wt[t])
        torch.bmm(Wt[t], mut[t], out=Wmu)
        M[:, :d, n].add_(Wmu[..., 0])
        if vel_weight > 0:
            M[:, d:n, d:n].diagonal(dim1=1, dim2=2).add_(vel_weight)

    add_cost(P, T - 1)
    for t in range(T - 2, -1, -1):
        torch.add(P[:, d:], P[:, :d], alpha=a, out=G)  # B'^T [P | s]
        torch.add(G[:, :, d:n], G[:, :, :d], alpha=a, out=Huu)  # B'^T P B'
        Huu.diagonal(dim1=1, dim2=2).add_(rs)
        Hi, info = torch.linalg.inv_ex(Huu)
        bad |= info
        Hi = torch.add(Hi, Hi.transpose(1, 2)).mul_(0.5 / dt)  # symmetric (Huu^-1 B^T / dt scale folded in)
        torch.bmm(Hi, G, out=K)  # [Huu^-1 B^T P | Huu^-1 B^T s] in true units
        torch.baddbmm(P, G[:, :, :n].transpose(1, 2), K, alpha=-dt, out=S)
        S[:, :, d:n].add_(S[:, :, :d], alpha=dt)  # S A~ (columns)
        S[:, d:].add_(S[:, :d], alpha=dt)  # A^T S (rows)
        add_cost(S, t)
        K[:, :, d:n].add_(K[:, :, :d], alpha=dt)  # K A~
        Kb[t] = K
        P, S = S, P
    if bool(bad.any()):
        raise GtnInputError("track_gaussians: R + B^T P B is singular (is the weight PSD?)")
    Kx, kff = Kb[..., :n], Kb[..., n]
    c = 0.5 * dt * dt
    X[0] = x0
    uu = torch.empty(N, d, 1, dtype=f64)
    for t in range(T - 1):
        x, xn = X[t], X[t + 1]
        torch.baddbmm(kff[t].unsqueeze(-1), Kx[t], x.unsqueeze(-1), alpha=-1.0, out=uu)
        u = uu[..., 0]
        U[t] = u
        torch.add(x[:, :d], x[:, d:], alpha=dt, out=xn[:, :d])
        xn[:, :d].add_(u, alpha=c)
        torch.add(x[:, d:], u, alpha=dt, out=xn[:, d:])


def _riccati_di_numpy(W, mu, x0, dt, r, vel_weight):
    """No-grad per-problem numpy/LAPACK form of :func:`_riccati_double_integrator` (for small batches).

    One step is ~10 calls on 2-D arrays (~1 us each) and one LAPACK ``dposv`` (Cholesky solve of
    ``Huu' G'``); the closed-loop roll-out is one 13x13 mat-vec per step in homogeneous coordinates.
    Cholesky keeps ``Gx^T Huu^-1 Gx`` symmetric to rounding, so no explicit symmetrisation is needed.

    Args / returns: as :func:`_riccati_double_integrator` (tensors in, tensors out).
    """
    N, T, d, _ = W.shape
    n = 2 * d
    a = 0.5 * dt
    Wn, mun, x0n = (v.detach().cpu().numpy() for v in (W, mu, x0))
    eye = np.eye(d)
    Bt = np.concatenate([a * eye, eye], 1)  # B'^T = (B / dt)^T: (d, n)
    Btt = np.ascontiguousarray(Bt.T)
    At = np.eye(n)
    At[d:, :d] = dt * eye  # A^T
    Aa = np.eye(n + 1)
    Aa[:d, d:n] = dt * eye  # A~ = blockdiag(A, 1)
    rI = (r / (dt * dt)) * eye
    c = 0.5 * dt * dt
    vi = np.arange(d, n)
    Xs = np.empty((N, T, n))
    Us = np.empty((N, T - 1, d))
    Ks = np.empty((N, T - 1, d, n + 1))
    for i in range(N):
        Qa = np.zeros((T, n, n + 1))
        Qa[:, :d, :d] = Wn[i]
        Qa[:, :d, n] = np.matmul(Wn[i], mun[i][..., None])[..., 0]
        if vel_weight > 0:
            Qa[:, vi, vi] = vel_weight
        Kb = Ks[i]
        P = Qa[T - 1]
        for t in range(T - 2, -1, -1):
            G = Bt @ P
            Gx = G[:, :n]
            _, K, info = lapack.dposv(Gx @ Btt + rI, G)
            if info != 0:
                raise GtnInputError("track_gaussians: R + B^T P B is not positive definite (is the weight PSD?)")
            P = Qa[t] + At @ (P - Gx.T @ K) @ Aa
            Kb[t] = K
        Kb = Kb @ Aa
        Kb *= 1.0 / dt
        Ks[i] = Kb
        # Closed loop in homogeneous coordinates: x~_{t+1} = F_t x~_t, F_t = A~ + B~ [-Kx | k].
        BK = np.concatenate([-Kb[..., :n], Kb[..., n:]], -1)  # u_t = BK_t x~_t
        F = np.zeros((T - 1, n + 1, n + 1))
        F[:, :d] = c * BK
        F[:, d:n] = dt * BK
        F += Aa
        X = np.empty((T, n + 1))
        X[0, :n] = x0n[i]
        X[0, n] = 1.0
        for t in range(T - 1):
            X[t + 1] = F[t] @ X[t]
        Xs[i] = X[:, :n]
        Us[i] = (BK @ X[:-1, :, None])[..., 0]
    f = torch.from_numpy
    return f(Xs), f(Us), f(np.ascontiguousarray(Ks[..., :n])), f(np.ascontiguousarray(Ks[..., n]))
