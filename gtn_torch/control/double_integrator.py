"""Double-integrator LQR tracking of Gaussian sequences: the structured fast paths (algorithm.md §6).

State ``x = [pos (d), vel (d)]``, control = acceleration, ``R = r I``, exact zero-order hold
(:func:`double_integrator`). ``track_gaussians`` / ``track_precisions`` dispatch between implementations
of the same Riccati recursion as :func:`gtn_torch.control.riccati.lqr_track` (``backend="auto"``): the
differentiable torch one whenever an input requires grad; on the CPU without grad the compiled kernel
(:mod:`gtn_torch.control.native`, C vectorised across problems) where it builds; otherwise a no-grad
numpy/LAPACK loop for at most ``NUMPY_MAX_BATCH`` problems (per-op cost ~1 us instead of torch's ~5-8 us)
and a no-grad in-place batched torch one for more. Products with ``A`` and ``B`` are block additions,
never matmuls. Every tensor is made on the inputs' device (float64).
"""

from __future__ import annotations

import math

import numpy as np
import torch
from scipy.linalg import lapack

from gtn_torch.control import native
from gtn_torch.control.riccati import LqrSolution, _as_f64, _expect, check_positive_scalar, check_symmetric
from gtn_torch.errors import GtnInputError

__all__ = [
    "BACKENDS",
    "NUMPY_MAX_BATCH",
    "double_integrator",
    "track_gaussians",
    "track_precisions",
]


def double_integrator(
    dim: int, dt: float, device: torch.device | str | None = None
) -> tuple[torch.Tensor, torch.Tensor]:
    """Exact zero-order-hold discretisation of ``dim`` decoupled double integrators.

    State ``x = [pos (dim), vel (dim)]``, control = acceleration (dim)::

        pos' = pos + dt vel + dt^2/2 u,   vel' = vel + dt u

    Returns:
        ``(A (2 dim, 2 dim), B (2 dim, dim))`` float64 on ``device``.
    """
    if not isinstance(dim, int) or dim < 1:
        raise GtnInputError(f"dim: expected an int >= 1, got {dim!r}")
    dt = check_positive_scalar("dt", dt)
    eye = torch.eye(dim, dtype=torch.float64, device=device)
    z = torch.zeros(dim, dim, dtype=torch.float64, device=device)
    A = torch.cat([torch.cat([eye, dt * eye], 1), torch.cat([z, eye], 1)], 0)
    B = torch.cat([0.5 * dt * dt * eye, dt * eye], 0)
    return A, B


BACKENDS = ("auto", "autograd", "torch", "numpy", "native")
# "auto" picks numpy up to this batch size (no-grad only): its per-op cost is ~1 us against torch's ~5-8 us,
# and it loops over problems, so it loses once the batch amortises torch's dispatch (measured crossover).
NUMPY_MAX_BATCH = 4


def _choose_backend(backend: str, nb: int, tensors) -> str:
    if backend not in BACKENDS:
        raise GtnInputError(f"backend: expected one of {BACKENDS}, got {backend!r}")
    needs_grad = torch.is_grad_enabled() and any(t.requires_grad for t in tensors)
    on_cpu = all(t.device.type == "cpu" for t in tensors)  # numpy / C would move accelerator data to the host
    if backend == "auto":
        if needs_grad:
            return "autograd"
        if on_cpu and native.available():
            return "native"
        return "numpy" if nb <= NUMPY_MAX_BATCH and on_cpu else "torch"
    if needs_grad and backend != "autograd":
        raise GtnInputError(
            f"backend: {backend!r} is not differentiable but an input requires grad; use 'autograd' or 'auto'"
        )
    if backend == "native" and not (on_cpu and native.available()):
        why = "its inputs are not on the CPU" if not on_cpu else "the compiled kernel is unavailable (see native.py)"
        raise GtnInputError(f"backend: 'native' cannot run here: {why}; use 'auto'")
    return backend


def _validate_track_args(mu, M, x0, dt, r, vel_weight, m_name: str, full_state: bool):
    """Checked float64 inputs and the broadcast batch shape; ``d`` is the position dimension."""
    mu_name = "mu" if full_state else "mu_pos"
    mu = _as_f64(mu_name, mu, 2, "(..., T, 2d)" if full_state else "(..., T, d)")
    T, k = mu.shape[-2:]
    if full_state and k % 2:
        raise GtnInputError(f"mu: expected shape (..., T, 2d) over [position, velocity], got {tuple(mu.shape)}")
    d = k // 2 if full_state else k
    M = _as_f64(m_name, M, 3, f"(..., {T}, {k}, {k})")
    _expect(m_name, M, (T, k, k), f"(..., {T}, {k}, {k})")
    x0 = _as_f64("x0", x0, 1, f"(..., {2 * d})" if full_state else f"(..., {d}) or (..., {2 * d})")
    if x0.shape[-1] == d and not full_state:
        x0 = torch.cat([x0, torch.zeros_like(x0)], dim=-1)
    elif x0.shape[-1] != 2 * d:
        want = f"(..., {2 * d})" if full_state else f"(..., {d}) or (..., {2 * d})"
        raise GtnInputError(f"x0: expected shape {want}, got {tuple(x0.shape)}")
    devices = {t.device for t in (mu, M, x0)}
    if len(devices) > 1:
        raise GtnInputError(
            f"track_gaussians: {mu_name}, {m_name}, x0 must be on one device, got {sorted(map(str, devices))}"
        )
    dt = check_positive_scalar("dt", dt)
    r = check_positive_scalar("r", r)
    vel_weight = check_positive_scalar("vel_weight", vel_weight, allow_zero=True)
    try:
        batch = torch.broadcast_shapes(mu.shape[:-2], M.shape[:-3], x0.shape[:-1])
    except RuntimeError:
        raise GtnInputError(
            f"track_gaussians: batch shapes of {mu_name} {tuple(mu.shape[:-2])}, {m_name} "
            f"{tuple(M.shape[:-3])} and x0 {tuple(x0.shape[:-1])} do not broadcast"
        ) from None
    return mu, M, x0, batch, dt, r, vel_weight


def track_gaussians(
    mu_pos: torch.Tensor,
    Sigma_pos: torch.Tensor,
    x0: torch.Tensor,
    dt: float,
    r: float,
    vel_weight: float = 0.0,
    backend: str = "auto",
    *,
    full_state: bool = False,
) -> LqrSolution:
    """Track a Gaussian sequence with a double integrator (the skill-reproduction reference).

    ``Q_t = blockdiag(Sigma_pos_t^-1, vel_weight I)`` (the velocity block is zero by default: the
    model says nothing about velocity, and the control cost already keeps it smooth),
    ``R = r I``, state ``[pos, vel]``, control = acceleration. ``x0`` may be a position (``d``; the
    start velocity is then zero) or a full state (``2 d``).

    With ``full_state=True`` the Gaussians are over the whole state ``[pos, vel]`` (velocity targets):
    ``mu_pos`` is ``(..., T, 2d)``, ``Sigma_pos`` ``(..., T, 2d, 2d)`` (cross-covariances allowed),
    the cost is ``(x_t - mu_t)^T Sigma_t^-1 (x_t - mu_t) + vel_weight |v_t|^2`` (the velocity weight still
    damps towards rest), ``x0`` must be a full state; this runs the
    structured recursion of the ``"autograd"`` backend whatever ``backend`` says.

    Args:
        mu_pos: ``(..., T, d)`` target means (e.g. d = 6: position + rotation vector, 7 with gripper).
        Sigma_pos: ``(..., T, d, d)`` target covariances (SPD).
        x0: ``(..., d)`` or ``(..., 2 d)`` initial position or state.
        dt: time step in seconds (finite, > 0).
        r: control weight (finite, > 0).
        vel_weight: optional small weight on velocity (finite, >= 0).
        backend: ``"auto"`` (default): ``"autograd"`` when grad is enabled and an input requires grad,
            else ``"native"`` on the CPU where the kernel builds, else ``"numpy"`` for at most
            ``NUMPY_MAX_BATCH`` problems on the CPU, else ``"torch"``.
            ``"autograd"``: differentiable torch recursion; ``"native"``: no-grad compiled kernel
            (:mod:`gtn_torch.control.native`; fastest at every batch size; ``K`` and ``k`` computed on
            first access); ``"torch"``: no-grad in-place batched recursion; ``"numpy"``: no-grad
            per-problem numpy/LAPACK loop. All agree to rounding (tested to 1e-9).
        full_state: Gaussians over ``[pos, vel]`` (see above).

    Returns:
        :class:`LqrSolution` (float64, on the inputs' device); ``x[..., :d]`` is the position reference,
        ``x[..., d:]`` velocity.

    Raises:
        GtnInputError: wrong shapes (named), NaN / inf, a covariance that is not SPD, ``dt`` / ``r`` not
            finite and positive, ``vel_weight`` negative.
    """
    mu_pos, Sigma_pos, x0, batch, dt, r, vel_weight = _validate_track_args(
        mu_pos, Sigma_pos, x0, dt, r, vel_weight, "Sigma_pos", full_state
    )
    path = _choose_backend(backend, math.prod(batch), (mu_pos, Sigma_pos, x0))
    if full_state:
        path = "autograd"
    if path == "native":  # the kernel inverts each covariance as it reads it (Cholesky, vectorised)
        return _track(path, mu_pos, Sigma_pos, x0, batch, dt, r, vel_weight, cov=True)
    if path == "autograd":
        L, info = torch.linalg.cholesky_ex(Sigma_pos)
        if bool((info != 0).any()):
            raise GtnInputError("Sigma_pos: not symmetric positive definite")
        eye = torch.eye(Sigma_pos.shape[-1], dtype=torch.float64, device=Sigma_pos.device)
        W = torch.cholesky_solve(eye.expand_as(Sigma_pos), L)
    else:
        with torch.no_grad():
            W = _spd_inverse_dedup(Sigma_pos)
    W = 0.5 * (W + W.transpose(-1, -2))
    return _track(path, mu_pos, W, x0, batch, dt, r, vel_weight)


def track_precisions(
    mu_pos: torch.Tensor,
    W_pos: torch.Tensor,
    x0: torch.Tensor,
    dt: float,
    r: float,
    vel_weight: float = 0.0,
    backend: str = "auto",
    *,
    full_state: bool = False,
) -> LqrSolution:
    """:func:`track_gaussians` given the precisions ``W_pos = Sigma_pos^-1`` instead of covariances.

    Saves the ``(..., T)`` matrix inversions when the caller has the precisions (e.g. one per model
    component: invert ``K`` matrices and index them by the component sequence).

    Args:
        mu_pos: ``(..., T, d)`` targets; W_pos: ``(..., T, d, d)`` symmetric PSD position weights
        (``(..., T, 2d)`` and ``(..., T, 2d, 2d)`` with ``full_state``); x0: ``(..., d)`` or
        ``(..., 2 d)``; dt, r, vel_weight, backend, full_state: as in :func:`track_gaussians`.

    Returns:
        :class:`LqrSolution`.

    Raises:
        GtnInputError: as :func:`track_gaussians`; ``W_pos`` asymmetric or not PSD (named ``W_pos``).
    """
    mu_pos, W_pos, x0, batch, dt, r, vel_weight = _validate_track_args(
        mu_pos, W_pos, x0, dt, r, vel_weight, "W_pos", full_state
    )
    check_symmetric("W_pos", W_pos, definite="semi")
    path = _choose_backend(backend, math.prod(batch), (mu_pos, W_pos, x0))
    if full_state:
        path = "autograd"
    # the kernel symmetrises each weight as it reads it (the same 0.5 (W + W^T))
    W = W_pos if path == "native" else 0.5 * (W_pos + W_pos.transpose(-1, -2))
    return _track(path, mu_pos, W, x0, batch, dt, r, vel_weight)


def _spd_inverse_dedup(Sigma: torch.Tensor) -> torch.Tensor:
    """Inverse of SPD ``(..., T, d, d)`` (no grad), inverting each run of equal consecutive matrices once.

    Sequences from a skill model repeat one covariance per component for many steps, so this
    inverts ~K instead of T matrices; the comparison costs far less than a batched LAPACK call.
    """
    shape = Sigma.shape
    d = shape[-1]
    flat = Sigma.reshape(-1, d, d)
    new = torch.ones(flat.shape[0], dtype=torch.bool, device=flat.device)
    if flat.shape[0] > 1:
        new[1:] = (flat[1:] != flat[:-1]).flatten(1).any(1)
    uniq = flat[new]
    if flat.device.type == "cpu" and d <= native.MAX_DIM and native.available():
        Wu, bad = native.spd_inverse(uniq)  # vectorised across matrices: LAPACK costs ~1 us per 6 x 6
        if bad is not None:
            raise GtnInputError("Sigma_pos: not symmetric positive definite")
    else:
        L, info = torch.linalg.cholesky_ex(uniq)
        if bool((info != 0).any()):
            raise GtnInputError("Sigma_pos: not symmetric positive definite")
        eye = torch.eye(d, dtype=torch.float64, device=flat.device)
        Wu = torch.cholesky_solve(eye.expand_as(uniq), L)
    if uniq.shape[0] == flat.shape[0]:
        return Wu.reshape(shape)
    return Wu[torch.cumsum(new, 0) - 1].reshape(shape)


def _track(path, mu_pos, W, x0, batch, dt, r, vel_weight, cov: bool = False) -> LqrSolution:
    """Flatten the batch and run ``path``; ``cov``: ``W`` holds covariances (``"native"`` only)."""
    T, k = mu_pos.shape[-2:]
    d = x0.shape[-1] // 2  # k == d, or k == 2 d for full-state targets
    nb = math.prod(batch)
    Wf = W.expand(*batch, T, k, k).reshape(nb, T, k, k)
    muf = mu_pos.expand(*batch, T, k).reshape(nb, T, k)
    x0f = x0.expand(*batch, 2 * d).reshape(nb, 2 * d)
    if path == "native" and d <= native.MAX_DIM:
        return _track_native(Wf, muf, x0f, batch, dt, r, vel_weight, cov)
    if path == "native":  # beyond the kernel's stack buffers: the batched torch recursion
        path = "torch"
        with torch.no_grad():
            Wf = _spd_inverse_dedup(Wf) if cov else Wf
        Wf = 0.5 * (Wf + Wf.transpose(-1, -2))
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


def _track_native(W, mu, x0, batch, dt, r, vel_weight, cov) -> LqrSolution:
    """The compiled kernel on ``W (N, T, d, d)`` (covariances with ``cov``), ``mu (N, T, d)``, ``x0 (N, 2d)``;
    gains on first access.

    The gains are recomputed from the inputs when ``K`` or ``k`` is first read, so the inputs are kept: by
    reference with their version counters (an in-place change in between is refused), or copied where
    they cannot be tracked (inference-mode tensors).
    """
    N, T, d, _ = W.shape
    n = 2 * d
    W, mu, x0 = (v.detach().contiguous() for v in (W, mu, x0))
    lib = native.kernel()
    X, U, _, fail = native.di_lqr(W, mu, x0, dt, r, vel_weight, gains=False, lib=lib, cov=cov)
    if fail is not None and fail[0] == "covariance":
        raise GtnInputError("Sigma_pos: not symmetric positive definite")
    if fail is not None:
        raise GtnInputError(
            f"track_gaussians: R + B^T P B is not positive definite for problem {fail[1]} (is the weight PSD?)"
        )
    saved = []
    for v in (W, mu, x0):
        try:
            saved.append((v, v._version))
        except RuntimeError:  # inference tensors have no version counter
            saved.append((v.clone(), None))

    def gains():
        if any(ver is not None and v._version != ver for v, ver in saved):
            raise RuntimeError(
                "LqrSolution: the tracker's inputs were modified in place after the solve; K and k are computed "
                "from them on first access (read them before modifying the inputs, or pass copies)"
            )
        _, _, Kb, _ = native.di_lqr(*(v for v, _ in saved), dt, r, vel_weight, gains=True, lib=lib, cov=cov)
        return Kb[..., :n].reshape(*batch, T - 1, d, n), Kb[..., n].reshape(*batch, T - 1, d)

    return LqrSolution(x=X.reshape(*batch, T, n), u=U.reshape(*batch, T - 1, d), gains=gains)


def _riccati_double_integrator(W, mu, x0, dt, r, vel_weight):
    """Riccati recursion specialised to ``A = [[I, dt I], [0, I]]``, ``B = [c I; dt I]``, ``R = r I``.

    Products with ``A`` and ``B`` are block additions instead of matmuls, so one step costs one
    ``d x d`` Cholesky, one triangular solve and one ``(2d x d)(d x 2d+1)`` product per problem.
    The value function ``x^T P x - 2 s^T x`` is carried as ``[P | s]`` of shape ``(N, 2d, 2d+1)``.

    Args: W ``(N, T, k, k)`` weights on the first ``k`` state entries (``k = d``: position; ``k = 2d``:
    full state), mu ``(N, T, k)``, x0 ``(N, 2d)``.
    Returns: x ``(N, T, 2d)``, u ``(N, T-1, d)``, K ``(N, T-1, d, 2d)``, k ``(N, T-1, d)``.
    """
    N, T, k, _ = W.shape
    n = x0.shape[-1]
    d = n // 2
    c = 0.5 * dt * dt
    f64 = torch.float64
    dev = W.device
    Wmu = (W @ mu.unsqueeze(-1)).squeeze(-1)
    Qa = torch.zeros(T, N, n, n + 1, dtype=f64, device=dev)
    Qa[:, :, :k, :k] = W.transpose(0, 1)
    Qa[:, :, :k, n] = Wmu.transpose(0, 1)
    if vel_weight > 0:
        idx = torch.arange(d, n, device=dev)
        Qa[:, :, idx, idx] += vel_weight
    Rm = r * torch.eye(d, dtype=f64, device=dev)
    P = Qa[T - 1]
    Ls: list[torch.Tensor] = [W] * (T - 1)
    Ys: list[torch.Tensor] = [W] * (T - 1)
    info_bad = torch.zeros((), dtype=torch.bool, device=dev)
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
    dev = W.device
    chunk = TORCH_CHUNK if chunk is None else int(chunk)
    Kb = torch.empty(T - 1, N, d, n + 1, dtype=f64, device=dev)
    X = torch.empty(T, N, n, dtype=f64, device=dev)
    U = torch.empty(T - 1, N, d, dtype=f64, device=dev)
    for i0 in range(0, N, chunk):
        i1 = min(N, i0 + chunk)
        _inplace_chunk(W[i0:i1], mu[i0:i1], x0[i0:i1], dt, r, vel_weight, Kb[:, i0:i1], X[:, i0:i1], U[:, i0:i1])
    return X.transpose(0, 1), U.transpose(0, 1), Kb[..., :n].transpose(0, 1), Kb[..., n].transpose(0, 1)


def _inplace_chunk(W, mu, x0, dt, r, vel_weight, Kb, X, U):
    """One chunk of :func:`_riccati_di_inplace`; writes gains ``Kb (T-1, N, d, 2d+1)``, ``X``, ``U``."""
    N, T, d, _ = W.shape
    n = 2 * d
    f64 = torch.float64
    dev = W.device
    a = 0.5 * dt
    rs = r / (dt * dt)
    Wt = W.transpose(0, 1)  # (T, N, d, d) views: per-step slices without a copy of the whole tensor
    Wmut = torch.matmul(W, mu.unsqueeze(-1)).squeeze(-1).transpose(0, 1)  # (T, N, d): all steps in one call
    P = torch.zeros(N, n, n + 1, dtype=f64, device=dev)
    S = torch.empty(N, n, n + 1, dtype=f64, device=dev)
    G = torch.empty(N, d, n + 1, dtype=f64, device=dev)
    Huu = torch.empty(N, d, d, dtype=f64, device=dev)
    bad = torch.zeros(N, dtype=torch.int32, device=dev)

    def add_cost(M, t):
        M[:, :d, :d].add_(Wt[t])
        M[:, :d, n].add_(Wmut[t])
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
        K = Kb[t]  # written in place: no per-step buffer and copy
        torch.bmm(Hi, G, out=K)  # [Huu^-1 B^T P | Huu^-1 B^T s] in true units
        torch.baddbmm(P, G[:, :, :n].transpose(1, 2), K, alpha=-dt, out=S)
        S[:, :, d:n].add_(S[:, :, :d], alpha=dt)  # S A~ (columns)
        S[:, d:].add_(S[:, :d], alpha=dt)  # A^T S (rows)
        add_cost(S, t)
        K[:, :, d:n].add_(K[:, :, :d], alpha=dt)  # K A~
        P, S = S, P
    if bool(bad.any()):
        raise GtnInputError("track_gaussians: R + B^T P B is singular (is the weight PSD?)")
    Kx, kff = Kb[..., :n], Kb[..., n]
    c = 0.5 * dt * dt
    X[0] = x0
    uu = torch.empty(N, d, 1, dtype=f64, device=dev)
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
    dev = W.device

    def f(a):
        return torch.from_numpy(np.ascontiguousarray(a)).to(dev)

    return f(Xs), f(Us), f(Ks[..., :n]), f(Ks[..., n])
