"""Generic batched finite-horizon discrete LQR tracking (algorithm.md §6).

Problem (per batch element)::

    minimise   sum_{t=0}^{T-1} (x_t - mu_t)^T Q_t (x_t - mu_t)  +  sum_{t=0}^{T-2} u_t^T R u_t
    subject to x_{t+1} = A x_t + B u_t,   x_0 given

so ``x`` has ``T`` states (``x_0`` included; its cost is a constant) and ``u`` has ``T - 1`` controls.
Solved by the backward Riccati recursion in homogeneous coordinates ``x~ = [x; 1]``, which folds the
tracking (linear) term into the matrix recursion so one step is a handful of batched ops:
``P~_t = Q~_t + Hxx - Hux^T Huu^-1 Hux`` with ``H = [A~ B~]^T P~_{t+1} [A~ B~] + diag(0, R)``, a
Cholesky solve for ``Huu`` (no inverses), and a forward roll-out ``u_t = -K~_t x~_t``.

Plain differentiable torch in float64 on the inputs' device; gradients w.r.t. ``mu``, ``Q``, ``R``,
``x0``, ``A``, ``B`` come from autograd. The double-integrator fast paths live in
:mod:`gtn_torch.control.double_integrator`.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import torch

from gtn_torch.control import native
from gtn_torch.errors import GtnInputError

__all__ = ["LqrSolution", "lqr_track"]

# Relative tolerance of the symmetry / semi-definiteness checks (scaled by the largest |entry|):
# matrices built as M M^T or inverted by Cholesky are symmetric to ~1e-15 relative.
SYM_RTOL = 1e-9
# Matrices validated per chunk by :func:`check_symmetric`.
CHECK_CHUNK = 4096


class LqrSolution:
    """Result of :func:`lqr_track` and the double-integrator trackers (read-only).

    Attributes:
        x: ``(..., T, n)`` optimal states, ``x[..., 0, :] = x0``.
        u: ``(..., T-1, m)`` optimal controls.
        K: ``(..., T-1, m, n)`` feedback gains, ``u_t = -K_t x_t + k_t``.
        k: ``(..., T-1, m)`` feed-forward terms.

    ``K`` and ``k`` may be given directly, or as ``gains``: a callable returning ``(K, k)``, run on the first
    access of either (the compiled tracker does this: the gains of 1024 problems over 200 steps are ~120 MB,
    and most callers only need the trajectory).
    """

    __slots__ = ("x", "u", "_K", "_k", "_gains")

    def __init__(
        self,
        x: torch.Tensor,
        u: torch.Tensor,
        K: torch.Tensor | None = None,
        k: torch.Tensor | None = None,
        *,
        gains: Callable[[], tuple[torch.Tensor, torch.Tensor]] | None = None,
    ):
        if (K is None or k is None) and gains is None:
            raise ValueError("LqrSolution: give K and k, or gains")
        for name, value in (("x", x), ("u", u), ("_K", K), ("_k", k), ("_gains", gains)):
            object.__setattr__(self, name, value)

    def __setattr__(self, name, value):
        raise AttributeError(f"LqrSolution is read-only (cannot set {name!r})")

    def _fill(self) -> None:
        K, k = self._gains()
        object.__setattr__(self, "_K", K)
        object.__setattr__(self, "_k", k)
        object.__setattr__(self, "_gains", None)

    @property
    def K(self) -> torch.Tensor:
        if self._K is None:
            self._fill()
        return self._K

    @property
    def k(self) -> torch.Tensor:
        if self._k is None:
            self._fill()
        return self._k

    def __repr__(self) -> str:
        gains = "pending" if self._K is None else f"K={tuple(self._K.shape)}, k={tuple(self._k.shape)}"
        return f"LqrSolution(x={tuple(self.x.shape)}, u={tuple(self.u.shape)}, {gains})"


def _as_f64(name: str, x, ndim_min: int, desc: str) -> torch.Tensor:
    """``x`` as a float64 tensor on its own device; refuses non-numeric input, too few dims, NaN / inf."""
    if not isinstance(x, torch.Tensor):
        try:
            x = torch.as_tensor(x, dtype=torch.float64)
        except (TypeError, ValueError, RuntimeError):
            raise GtnInputError(f"{name}: expected a tensor of shape {desc}, got {type(x).__name__}") from None
    if x.dim() < ndim_min:
        raise GtnInputError(f"{name}: expected shape {desc}, got {tuple(x.shape)}")
    if x.is_complex() or x.dtype == torch.bool:
        raise GtnInputError(f"{name}: expected a real tensor, got dtype {x.dtype}")
    # One reduction instead of isfinite's several passes (large batches); NaN/inf propagate into the sum,
    # and a sum that merely overflows is re-checked elementwise.
    if x.numel() and not bool(torch.isfinite(x.sum())) and not bool(torch.isfinite(x).all()):
        raise GtnInputError(f"{name}: contains NaN or inf")
    return x.to(torch.float64)


def _expect(name: str, x: torch.Tensor, trailing: tuple[int, ...], desc: str) -> None:
    nd = len(trailing)
    if x.dim() < nd or tuple(x.shape[x.dim() - nd :]) != trailing:
        raise GtnInputError(f"{name}: expected shape {desc}, got {tuple(x.shape)}")


def check_positive_scalar(name: str, value, allow_zero: bool = False) -> float:
    """``value`` as a finite float ``> 0`` (``>= 0`` with ``allow_zero``), else :class:`GtnInputError`."""
    if isinstance(value, torch.Tensor):
        if value.numel() != 1:
            raise GtnInputError(f"{name}: expected a scalar, got a tensor of shape {tuple(value.shape)}")
        value = value.item()
    bound = ">= 0" if allow_zero else "> 0"
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise GtnInputError(f"{name}: expected a finite float {bound}, got {value!r}")
    value = float(value)
    if not math.isfinite(value) or value < 0 or (value == 0 and not allow_zero):
        raise GtnInputError(f"{name}: expected a finite float {bound}, got {value!r}")
    return value


def cholesky_fails(M: torch.Tensor, shift: float = 0.0) -> torch.Tensor:
    """``(...,)`` bool: where the Cholesky factorisation of ``M + shift I`` (``M (..., k, k)``) breaks down.

    Column-oriented Cholesky with the batch as the last, contiguous axis: ``k`` steps of elementwise ops
    over all matrices at once instead of one LAPACK call per matrix (~0.2 us each, which dominates for
    the ``batch x T`` small weights of a tracking problem). Only the lower triangle of ``M`` is read.
    """
    k = M.shape[-1]
    flat = M.reshape(-1, k, k)
    Mt = flat.permute(1, 2, 0).contiguous()  # (k, k, K)
    L = torch.zeros_like(Mt)
    ok = torch.ones(flat.shape[0], dtype=torch.bool, device=M.device)
    for j in range(k):
        col = Mt[j:, j] - (L[j:, :j] * L[j, :j]).sum(1) if j else Mt[j:, j].clone()  # (k - j, K)
        col[0] += shift
        ok &= col[0] > 0
        L[j:, j] = col / col[0].clamp_min(torch.finfo(M.dtype).tiny).sqrt()
    return (~ok).reshape(M.shape[:-2])


@torch.no_grad()
def check_symmetric(name: str, M: torch.Tensor, *, definite: str | None = None) -> None:
    """Refuse a batch of square matrices ``M (..., k, k)`` that is not symmetric, or (``definite="semi"``)
    not positive semi-definite, or (``definite="strict"``) not positive definite, naming ``name``.

    Tolerances are relative to the largest entry of each chunk of ``CHECK_CHUNK`` matrices (``SYM_RTOL``),
    so PSD matrices assembled in floating
    point (``L L^T``, a Cholesky inverse) pass and a matrix with a clearly negative eigenvalue fails.
    """
    if M.numel() == 0:
        return
    if definite not in (None, "semi", "strict"):
        raise ValueError(f"definite: expected None, 'semi' or 'strict', got {definite!r}")
    flat = M.reshape(-1, *M.shape[-2:])
    if flat.device.type == "cpu" and flat.shape[-1] <= native.MAX_DIM and native.available():
        _check_symmetric_native(name, flat.to(torch.float64).contiguous(), definite)
        return
    # Chunks keep the temporaries in cache (a whole batch x T stack of weights is tens of MB).
    for i0 in range(0, flat.shape[0], CHECK_CHUNK):
        part = flat[i0 : i0 + CHECK_CHUNK]
        tol = SYM_RTOL * max(float(part.abs().amax()), 1e-300)
        if float((part - part.transpose(-1, -2)).abs().amax()) > tol:
            raise _asym_error(name, tol)
        if definite is None:
            continue
        # Semi-definite: a Cholesky of M + tol I succeeds for PSD M; only the failures need eigenvalues.
        bad = cholesky_fails(part, 0.0 if definite == "strict" else tol)
        if not bool(bad.any()):
            continue
        err = _definite_error(name, definite, part[bad], tol)
        if err is not None:
            raise err


def _asym_error(name: str, tol: float) -> GtnInputError:
    return GtnInputError(f"{name}: expected symmetric matrices, got an asymmetric one (max |M - M^T| > {tol:.3g})")


def _definite_error(name: str, definite: str, part: torch.Tensor, tol: float) -> GtnInputError | None:
    """The error for matrices ``part`` whose Cholesky test failed, or None where they are PSD within ``tol``."""
    lam = float(torch.linalg.eigvalsh(part).min())
    if definite == "strict":
        return GtnInputError(
            f"{name}: expected symmetric positive definite matrices, got one with eigenvalue {lam:.3g}"
        )
    if lam < -tol:
        return GtnInputError(
            f"{name}: expected symmetric positive semi-definite matrices, got one with eigenvalue {lam:.3g}"
        )
    return None


def _check_symmetric_native(name: str, flat: torch.Tensor, definite: str | None) -> None:
    """:func:`check_symmetric` by the compiled scan (same chunks, tolerances and messages)."""
    bad = torch.zeros(flat.shape[0], dtype=torch.uint8)
    start = 0
    while True:
        status, tol, stop = native.check_scan(flat, start, CHECK_CHUNK, SYM_RTOL, definite, bad)
        if status == "ok":
            return
        if status == "asym":
            raise _asym_error(name, tol)
        err = _definite_error(name, definite, flat[bad.bool()], tol)
        if err is not None:
            raise err
        bad.zero_()
        start = stop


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
        :class:`LqrSolution` (float64, on the inputs' device) with batch shape = broadcast of all batch shapes.

    Raises:
        GtnInputError: a wrong shape (named), NaN / inf, an asymmetric or indefinite ``Q`` (named ``Q``),
            an asymmetric or non-PD ``R``, batch shapes that do not broadcast, inputs on different devices.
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
    devices = {t.device for t in (A, B, Q, mu, R, x0)}
    if len(devices) > 1:
        raise GtnInputError(f"lqr_track: A, B, Q, mu, R, x0 must be on one device, got {sorted(map(str, devices))}")
    # Checked here: an indefinite Q otherwise surfaces as a failed Cholesky of R + B^T P B (blaming R).
    check_symmetric("Q", Q, definite="semi")
    check_symmetric("R", R, definite="strict")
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
    Z = torch.zeros(*zb, na, na + m, dtype=dt, device=A.device)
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
        raise GtnInputError("lqr_track: R + B^T P B is not positive definite (numerically singular problem)")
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

