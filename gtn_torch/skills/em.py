"""EM for the task-parameterised HSMM, as small free functions beside :class:`~gtn_torch.skills.tp_hsmm.TPHSMM`.

Learning (``TPHSMM.fit`` = :func:`prepare` -> :func:`initial_responsibilities` -> :func:`initial_means` ->
:func:`m_step` -> (:func:`e_step`, :func:`m_step`)* -> :func:`durations`), chosen because a left-to-right
chain with no skips visits each component in exactly one contiguous segment:

* E-step: the exact posterior over all segmentations of a demo into ``K`` non-empty consecutive
  segments (a left-to-right segment model with a uniform prior over segmentations, i.e. an HSMM whose
  duration prior is flat). Forward and backward sums over segment boundaries are ``logcumsumexp``
  over time, so the recursion runs over the K components only and is vectorised over demos and
  time (and is exact, not a Viterbi approximation). The responsibilities ``gamma[n, t, k]`` follow
  from the marginals of the segment start times.
* M-step: weighted tangent-space Gaussians per (branch, component, frame): Karcher mean on the
  manifold (weighted mean on Euclidean blocks), covariance of the log maps at that mean, shrunk
  towards a diagonal target by ``shrinkage`` (few-demo estimator, see ``TPHSMM.fit``), plus the
  regularisation variance ``reg`` on the diagonal (the same at initialisation and every M-step).
  The target is isotropic per block on quaternion and position blocks (one unit, rad^2 or m^2) and the
  coordinates' own variances on other Euclidean blocks, so a block that mixes units (e.g. [position,
  velocity]) is never averaged across them.
* Initialisation: each demo split into ``K`` equal time bins (hard responsibilities), then one M-step.
* Durations: after EM, the expected length of segment ``k`` in demo ``n`` is ``sum_t gamma[n,t,k]``
  (exact, since each component is one segment). ``dur_mean`` is its mean over the branch's demos;
  ``dur_std = max(std over demos, duration_std_min, duration_std_rel * dur_mean)`` because two demos
  per branch cannot estimate a spread.

Objective and stopping rule: the monitored objective is ``sum_n log p(X_n)`` under the uniform segmentation
prior (``log sum_segmentations prod_t b(x_t) - log C(T_n - 1, K - 1)``); with ``reg = 0``, ``shrinkage = 0``
and Euclidean blocks EM never decreases it. Shrinkage, the lever arm and one Karcher step per M-step make
each M-step a regularised (not the exact) maximiser, so the objective may fall a little on the way to the
fixed point. Stopping rule (``fit_info["stop_reason"]``): ``"converged"`` when the objective changes by less
than ``tol`` nats per observed step (either sign) between two E-steps, the only case with ``converged = True``;
``"objective_decreased"`` when it falls by more (the regularised iteration has passed its best objective: it
stops there, keeping the last M-step's parameters, and reports ``converged = False``); ``"max_iter"`` when the
cap runs out first (a RuntimeWarning, ``converged = False``).
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from collections.abc import Sequence

import torch

from gtn_torch.errors import GtnInputError
from gtn_torch.geometry.frames import Frames
from gtn_torch.geometry.manifold import Euclidean, Manifold, Quaternion
from gtn_torch.skills.demos import SkillDemo, validate_demos
from gtn_torch.skills.spec import SkillSpec

__all__ = [
    "EMData",
    "EMResult",
    "durations",
    "e_step",
    "gaussian_logpdf_chol",
    "initial_means",
    "initial_responsibilities",
    "m_step",
    "prepare",
    "run_em",
    "safe_cholesky",
    "segment_posterior",
]

_LOG2PI = math.log(2.0 * math.pi)


# ---------------------------------------------------------------------------------------------- numerics
def safe_cholesky(S: torch.Tensor, max_tries: int = 10) -> torch.Tensor:
    """Cholesky factor of symmetric PSD matrices with jitter retry; S: (..., d, d) -> lower (..., d, d).

    Matrices that fail get ``jitter * I`` added, starting at ``1e-12 * max(mean diagonal, 1e-12)`` and
    growing 10x per try, only where needed. Raises GtnInputError if still failing or non-finite.
    """
    if not torch.isfinite(S).all():
        raise GtnInputError("covariance has non-finite entries (NaN/inf)")
    S = 0.5 * (S + S.transpose(-1, -2))
    L, info = torch.linalg.cholesky_ex(S)
    if not (info > 0).any():
        return L
    d = S.shape[-1]
    eye = torch.eye(d, dtype=S.dtype, device=S.device)
    scale = S.diagonal(dim1=-2, dim2=-1).abs().mean(-1).clamp_min(1e-12)[..., None, None]
    jitter = 1e-12 * scale
    bad = (info > 0)[..., None, None]
    for _ in range(max_tries):
        L2, info2 = torch.linalg.cholesky_ex(S + torch.where(bad, jitter, 0.0) * eye)
        L = torch.where(bad, L2, L)
        bad = bad & (info2 > 0)[..., None, None]
        if not bad.any():
            return L
        jitter = jitter * 10.0
    raise GtnInputError(f"covariance is not positive definite even with jitter {jitter.max().item():.3g}")


def gaussian_logpdf_chol(u: torch.Tensor, L: torch.Tensor) -> torch.Tensor:
    """log N(u | 0, L L^T); u: (..., M, d) tangent vectors, L: (..., d, d) lower factor -> (..., M)."""
    d = L.shape[-1]
    # Invert the small factor once and multiply: much faster than a triangular solve per batch of M.
    eye = torch.eye(d, dtype=L.dtype, device=L.device).expand(L.shape)
    Linv = torch.linalg.solve_triangular(L, eye, upper=False)
    z = u @ Linv.transpose(-1, -2)  # (..., M, d)
    half_logdet = torch.log(L.diagonal(dim1=-2, dim2=-1)).sum(-1)  # (...)
    return -0.5 * (z * z).sum(-1) - half_logdet[..., None] - 0.5 * d * _LOG2PI


def _rev_logcumsumexp(x: torch.Tensor, dim: int) -> torch.Tensor:
    return torch.logcumsumexp(x.flip(dim), dim).flip(dim)


def segment_posterior(logb: torch.Tensor, lengths: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Exact posterior of a left-to-right chain whose K components each emit one non-empty segment.

    Every segmentation of a demo's ``T_n`` steps into K consecutive non-empty segments is equally
    likely a priori. Forward ``A[e, k]`` (segment k ends before step e) and backward ``Bw[s, k]``
    (segment k starts at step s) are sums over segment boundaries, computed with (reverse)
    ``logcumsumexp`` over time for each k in turn.

    Args:
        logb: (N, T, K) log emission of each (padded) step under each component.
        lengths: (N,) long, the real lengths T_n <= T (steps >= T_n are padding and ignored); T_n >= K.

    Returns:
        gamma: (N, T, K) posterior probability that step t belongs to component k (rows of padding
            steps are meaningless; mask them); log_evidence: (N,) ``log sum_seg prod_t b``
            (without the prior constant).
    """
    N, T, K = logb.shape
    dev, dt = logb.device, logb.dtype
    ninf = torch.tensor(-math.inf, dtype=dt, device=dev)
    t_idx = torch.arange(T, device=dev)
    real = t_idx[None, :] < lengths[:, None]  # (N, T)
    # Padding steps emit nothing (log 1) so cumulative sums stay finite; boundaries enforce T_n.
    lb = torch.where(real[..., None], logb, torch.zeros((), dtype=dt, device=dev))
    C = torch.cat([torch.zeros(N, 1, K, dtype=dt, device=dev), lb.cumsum(1)], 1)  # (N, T+1, K)
    s_idx = torch.arange(T + 1, device=dev)

    # Forward: A[:, e, k] = log sum over segmentations of steps [0, e) into components 0..k.
    A = []
    a = torch.where(s_idx[None] >= 1, C[:, :, 0], ninf)  # (N, T+1)
    A.append(a)
    for k in range(1, K):
        H = torch.logcumsumexp(a - C[:, :, k], 1)  # H[e'] = LSE_{s <= e'}
        a = torch.cat([ninf.expand(N, 1), C[:, 1:, k] + H[:, :-1]], 1)
        A.append(a)
    CT = C.gather(1, lengths[:, None, None].expand(N, 1, K))[:, 0]  # (N, K) C[T_n]
    logZ = A[-1].gather(1, lengths[:, None])[:, 0]  # (N,)

    # Backward: Bw[:, s, k] = log sum over segmentations of [s, T_n) into components k..K-1 (k starts at s).
    Bw = [None] * K
    bwd = torch.where(s_idx[None] < lengths[:, None], CT[:, K - 1, None] - C[:, :, K - 1], ninf)
    Bw[K - 1] = bwd
    for k in range(K - 2, -1, -1):
        R = _rev_logcumsumexp(C[:, :, k] + bwd, 1)  # R[s'] = LSE_{e >= s'}
        bwd = torch.cat([-C[:, :-1, k] + R[:, 1:], ninf.expand(N, 1)], 1)
        Bw[k] = bwd

    # Start-time marginals of components 1..K-1: P(start_k = s) = exp(A[s, k-1] + Bw[s, k] - logZ).
    if K > 1:
        logstart = torch.stack([A[k - 1] + Bw[k] for k in range(1, K)], -1) - logZ[:, None, None]  # (N, T+1, K-1)
        cdf = torch.exp(logstart[:, :T]).cumsum(1).clamp(0.0, 1.0)  # P(start_k <= t)
        ones = torch.ones(N, T, 1, dtype=dt, device=dev)
        zeros = torch.zeros(N, T, 1, dtype=dt, device=dev)
        gamma = (torch.cat([ones, cdf], -1) - torch.cat([cdf, zeros], -1)).clamp_min(0.0)
    else:
        gamma = torch.ones(N, T, 1, dtype=dt, device=dev)
    return gamma, logZ


def _segment_posterior_kt(logb: torch.Tensor, lengths: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """:func:`segment_posterior` in the (N, K, T) layout the EM uses: logb (N, K, T) -> gamma (N, K, T), logZ (N,).

    The backward recursion, read in reversed time, has the same form as the forward one
    (``new[e] = G[e] + LSE_{s < e}(old[s] - G[s])`` with ``G = C`` forward and ``G = -C(T - .)`` backward),
    so both run as one stacked (2N, T+1) ``logcumsumexp`` per component: K-1 calls instead of 2(K-1).
    """
    N, K, T = logb.shape
    dev, dt = logb.device, logb.dtype
    t_idx = torch.arange(T + 1, device=dev)
    real = t_idx[None, :T] < lengths[:, None]  # (N, T)
    # Padding steps emit nothing (log 1) so cumulative sums stay finite; boundaries enforce T_n.
    G = torch.zeros(2 * N, K, T + 1, dtype=dt, device=dev)
    C = G[:N]
    torch.cumsum(logb.masked_fill(~real[:, None, :], 0.0), -1, out=C[:, :, 1:])  # C[s] = sum_{t<s} b
    CT = C.gather(2, lengths[:, None, None].expand(N, K, 1))[..., 0]  # (N, K) C[T_n]
    # Backward half in reversed time s' = T - s, component order reversed (step j handles K-1-j).
    torch.neg(C.flip(1, 2), out=G[N:])
    state = torch.full((2 * N, K, T + 1), -math.inf, dtype=dt, device=dev)
    # Forward init: segment 0 covers [0, e), e >= 1.  Backward init: segment K-1 covers [s, T_n), s < T_n.
    state[:N, 0, 1:] = C[:, 0, 1:]
    state[N:, 0] = torch.where((T - t_idx)[None] < lengths[:, None], CT[:, K - 1, None] + G[N:, 0], -math.inf)
    for j in range(1, K):
        H = torch.logcumsumexp(state[:, j - 1, :T] - G[:, j, :T], -1)  # LSE_{s <= e-1}
        torch.add(G[:, j, 1:], H, out=state[:, j, 1:])
    A = state[:N]  # A[:, k, e]: segments 0..k cover [0, e)
    Bw = state[N:].flip(1, 2)  # Bw[:, k, s]: segments k..K-1 cover [s, T_n)
    logZ = A[:, K - 1].gather(1, lengths[:, None])[:, 0]  # (N,)
    if K == 1:
        return torch.ones(N, 1, T, dtype=dt, device=dev), logZ
    # Start-time marginals of components 1..K-1 -> CDFs -> responsibilities as CDF differences.
    cdf = torch.empty(N, K + 1, T, dtype=dt, device=dev)
    cdf[:, 0] = 1.0
    cdf[:, K] = 0.0
    logstart = (A[:, : K - 1, :T] + Bw[:, 1:, :T]).sub_(logZ[:, None, None])
    # exp of very negative arguments takes libm's slow path (~100x slower than the rest of the E-step);
    # below e^-700 (~1e-304) a start probability adds nothing to a CDF in float64 anyway
    torch.cumsum(logstart.clamp_min_(-700.0).exp_(), -1, out=cdf[:, 1:K])
    cdf[:, 1:K].clamp_(0.0, 1.0)
    gamma = (cdf[:, :K] - cdf[:, 1:]).clamp_min_(0.0)
    return gamma, logZ


def _log_n_segmentations(lengths: torch.Tensor, K: int) -> torch.Tensor:
    """log C(T_n - 1, K - 1): the number of ways to cut T_n steps into K non-empty segments."""
    n = (lengths - 1).to(torch.float64)
    k = float(K - 1)
    return torch.lgamma(n + 1) - math.lgamma(k + 1) - torch.lgamma(n - k + 1)


# ---------------------------------------------------------------------------------------------- EM
@dataclasses.dataclass
class EMData:
    """Everything EM needs that does not change between iterations.

    Attributes:
        manifold: observation manifold (tangent dim ``d``); B, K, P: branches, components, frames.
        X: (N, P, T, E) the demos' observations in every frame, padded by repeating the last one.
        lengths: (N,) long real lengths; mask: (N, T) 1 on real steps; br: (N,) long branch per demo;
        onehot: (B, N) branch membership; n_steps: total real steps; log_nseg: sum_n log C(T_n - 1, K - 1).
        reg_m: (P, d, d) diagonal regularisation (``reg`` plus ``frame_reg``), added in every M-step.
        shrinkage: lambda in [0, 1]; lever_p: (P,) lever arms (rad), lever: their max.
        target_iso: list of (tangent slice, isotropic?) deciding each block's shrinkage target.
    """

    manifold: Manifold
    B: int
    K: int
    P: int
    X: torch.Tensor
    lengths: torch.Tensor
    mask: torch.Tensor
    br: torch.Tensor
    onehot: torch.Tensor
    n_steps: float
    log_nseg: torch.Tensor
    reg_m: torch.Tensor
    shrinkage: float
    lever_p: torch.Tensor
    lever: float
    target_iso: list

    @property
    def d(self) -> int:
        return self.manifold.tangent_dim


@dataclasses.dataclass
class EMResult:
    """mu (B, K, P, E), Sigma (B, K, P, d, d), W (N, K, T) final responsibilities, fit_info dict."""

    mu: torch.Tensor
    Sigma: torch.Tensor
    W: torch.Tensor
    fit_info: dict


def _per_frame_values(value, P: int, d: int, name: str, expect: str) -> torch.Tensor:
    try:
        return torch.as_tensor(value, dtype=torch.float64).expand(P, d).clone()
    except (RuntimeError, TypeError, ValueError):
        shape = tuple(torch.as_tensor(value).shape) if not isinstance(value, str) else value
        raise GtnInputError(f"{name}: expected {expect}, got {shape!r}") from None


def prepare(
    demos: Sequence[SkillDemo],
    spec: SkillSpec,
    manifold: Manifold,
    reg=1e-5,
    shrinkage: float = 0.5,
    frame_reg=None,
    lever_arm_rad=0.0,
) -> tuple[EMData, torch.Tensor]:
    """Validate the demos and settings and build :class:`EMData`; returns it and ``reg`` as a (d,) tensor.

    Raises:
        GtnInputError: bad demos (see ``validate_demos``) or a setting out of range (names the argument).
    """
    if not isinstance(spec, SkillSpec):
        raise GtnInputError(f"spec: expected a SkillSpec, got {type(spec).__name__}")
    K, B, P = spec.components_per_branch, len(spec.branches), spec.n_frames
    d = manifold.tangent_dim
    obs, frames = validate_demos(demos, spec, manifold, min_steps=K)
    reg_t = torch.as_tensor(reg, dtype=torch.float64).flatten()
    if reg_t.numel() == 1:
        reg_t = reg_t.expand(d).clone()
    if reg_t.shape != (d,) or not torch.isfinite(reg_t).all() or (reg_t < 0).any():
        raise GtnInputError(f"reg: expected a non-negative float or {d} values (tangent dims), got {reg!r}")
    if frame_reg is None:
        freg = torch.zeros(P, d, dtype=torch.float64)
    else:
        freg = _per_frame_values(frame_reg, P, d, "frame_reg", f"values broadcastable to (P, dt) = ({P}, {d})")
        if not torch.isfinite(freg).all() or (freg < 0).any():
            raise GtnInputError(f"frame_reg: expected finite non-negative variances, got {frame_reg!r}")
    try:
        lever_p = torch.as_tensor(lever_arm_rad, dtype=torch.float64).expand(P).clone()
    except (RuntimeError, TypeError, ValueError):
        raise GtnInputError(
            f"lever_arm_rad: expected a float or {P} values (one per frame), got {lever_arm_rad!r}"
        ) from None
    if not (torch.isfinite(lever_p).all() and (lever_p >= 0).all()):
        raise GtnInputError(f"lever_arm_rad: expected finite values >= 0, got {lever_arm_rad!r}")
    lever = float(lever_p.max())
    if lever > 0 and not (getattr(manifold.blocks[0], "position", False) and manifold.tangent_slices[0] == slice(0, 3)):
        raise GtnInputError(f"lever_arm_rad: needs a manifold whose first block is a 3-d position, got {manifold!r}")
    if not 0.0 <= float(shrinkage) <= 1.0:
        raise GtnInputError(f"shrinkage: expected a value in [0, 1], got {shrinkage}")

    lengths = torch.tensor([o.shape[0] for o in obs], dtype=torch.long)
    T = int(lengths.max())
    # Pad by repeating the last observation (valid points), masked out of every statistic.
    Xw = torch.stack([torch.cat([o, o[-1:].expand(T - o.shape[0], -1)], 0) for o in obs])  # (N, T, E)
    F: Frames = frames  # (N, P)
    br = torch.tensor([spec.branch_index(dm.branch) for dm in demos], dtype=torch.long)
    target_iso = [
        (t, isinstance(blk, Quaternion) or (isinstance(blk, Euclidean) and blk.position) or blk.tangent_dim == 1)
        for blk, t in zip(manifold.blocks, manifold.tangent_slices)
    ]
    data = EMData(
        manifold=manifold,
        B=B,
        K=K,
        P=P,
        X=F.world_to_local(Xw),
        lengths=lengths,
        mask=(torch.arange(T)[None] < lengths[:, None]).to(torch.float64),
        br=br,
        onehot=torch.nn.functional.one_hot(br, B).to(torch.float64).T,
        n_steps=float(lengths.sum()),
        log_nseg=_log_n_segmentations(lengths, K).sum(),
        reg_m=torch.diag(reg_t) + torch.diag_embed(freg),
        shrinkage=float(shrinkage),
        lever_p=lever_p,
        lever=lever,
        target_iso=target_iso,
    )
    return data, reg_t


def initial_responsibilities(data: EMData) -> torch.Tensor:
    """(N, K, T) hard responsibilities of K equal time bins per demo (zero on padding)."""
    T = data.X.shape[2]
    tt = torch.arange(T, dtype=torch.float64)[None]
    bins = torch.floor(tt * data.K / data.lengths[:, None].to(torch.float64)).clamp(max=data.K - 1).long()
    W = torch.nn.functional.one_hot(bins, data.K).to(torch.float64) * data.mask[..., None]  # (N, T, K)
    return W.transpose(1, 2).contiguous()


def log_at(data: EMData, mu: torch.Tensor) -> torch.Tensor:
    """Tangent vectors of every demo step at its branch's means, tangent-major: mu (B, K, P, E) ->
    (N, P, K, d, T), so sums over time are contiguous matmuls."""
    return data.manifold.log_points_t(mu[data.br].transpose(1, 2), data.X)


def _normalised_weights(data: EMData, W: torch.Tensor) -> torch.Tensor:
    """(N, K, T) responsibilities normalised per (branch, component)."""
    wsum = data.onehot @ W.sum(2)  # (B, K)
    return W / wsum[data.br][:, :, None].clamp_min(1e-300)


def initial_means(data: EMData, W: torch.Tensor) -> torch.Tensor:
    """(B, K, P, E) initial means from responsibilities W (N, K, T): weighted means on Euclidean blocks, the
    chordal (Markley) mean on quaternion blocks (refined by Karcher steps in the first M-step)."""
    Wn = _normalised_weights(data, W)
    parts = []
    for blk, sl in zip(data.manifold.blocks, data.manifold.embed_slices):
        xs = data.X[..., sl]  # (N, P, T, e)
        if isinstance(blk, Quaternion):
            xx = (xs[..., :, None] * xs[..., None, :]).flatten(-2)  # (N, P, T, 16)
            M = torch.einsum("bn,npkf->bkpf", data.onehot, Wn[:, None] @ xx).unflatten(-1, (4, 4))
            parts.append(torch.linalg.eigh(M)[1][..., -1])
        else:
            parts.append(torch.einsum("bn,npke->bkpe", data.onehot, Wn[:, None] @ xs))
    return torch.cat(parts, -1)


def _mean_step(data: EMData, mu, Wn, U=None):
    """One Karcher step for all (b, k, p): mu (B, K, P, E); Wn (N, K, T); U the logs at mu or None."""
    if U is None:
        U = log_at(data, mu)
    vn = (U @ Wn[:, None, :, :, None])[..., 0]  # (N, P, K, d)
    v = torch.einsum("bn,npkd->bkpd", data.onehot, vn)
    return data.manifold.exp(mu, v), v


def m_step(data: EMData, mu: torch.Tensor, W: torch.Tensor, U: torch.Tensor | None, n_karcher: int):
    """Means (``n_karcher`` Karcher steps from ``mu``) and covariances for responsibilities W (N, K, T).

    Returns mu (B, K, P, E), Sigma (B, K, P, d, d) (shrunk, lever arm and ``reg`` added) and the logs at
    the new means U (N, P, K, d, T)."""
    m = data.manifold
    Wn = _normalised_weights(data, W)
    for i in range(n_karcher):
        mu, v = _mean_step(data, mu, Wn, U if i == 0 else None)
        if m.is_euclidean or v.abs().max() < 1e-12:
            break
    U = log_at(data, mu)
    Sn = (U * Wn[:, None, :, None, :]) @ U.transpose(-1, -2)  # (N, P, K, d, d)
    S = torch.einsum("bn,npkde->bkpde", data.onehot, Sn)
    S = 0.5 * (S + S.transpose(-1, -2))
    lam = data.shrinkage
    if lam > 0:
        # With a few demos a frame's covariance is nearly rank-deficient across demos and falsely confident.
        diag = S.diagonal(dim1=-2, dim2=-1)  # (B, K, P, d)
        target = torch.cat(
            [
                diag[..., t].mean(-1, keepdim=True).expand_as(diag[..., t]) if iso else diag[..., t]
                for t, iso in data.target_iso
            ],
            -1,
        )
        S = (1.0 - lam) * S + lam * torch.diag_embed(target)
    if data.lever > 0:
        r2 = (mu[..., :3] ** 2).sum(-1)  # (B, K, P) squared distance from the frame origin
        pos = torch.zeros(data.d, dtype=S.dtype)
        pos[:3] = 1.0
        S = S + (data.lever_p**2 * r2)[..., None, None] * torch.diag(pos)
    return mu, S + data.reg_m, U


def e_step(data: EMData, Sigma: torch.Tensor, U: torch.Tensor) -> tuple[torch.Tensor, float]:
    """Responsibilities (N, K, T) (zero on padding) and the objective (float) for covariances Sigma
    (B, K, P, d, d) and the logs U (N, P, K, d, T) at the current means."""
    d, P = data.d, data.P
    L = safe_cholesky(Sigma)  # (B, K, P, d, d)
    eye = torch.eye(d, dtype=L.dtype, device=L.device)
    Linv = torch.linalg.solve_triangular(L, eye.expand(L.shape), upper=False).transpose(1, 2)[data.br]
    half_logdet = torch.log(L.diagonal(dim1=-2, dim2=-1)).sum(-1).transpose(1, 2)[data.br]  # (N, P, K)
    z = Linv @ U  # (N, P, K, d, T)
    quad = (z * z).sum(-2)  # (N, P, K, T)
    logb = (quad.sum(1).mul_(-0.5)).sub_(half_logdet.sum(1)[..., None] + 0.5 * d * P * _LOG2PI)
    gamma, logZ = _segment_posterior_kt(logb, data.lengths)  # (N, K, T)
    return gamma * data.mask[:, None, :], float(logZ.sum() - data.log_nseg)


def run_em(
    data: EMData, max_iter: int = 50, tol: float = 1e-6, karcher_iter: int = 1, init_karcher_iter: int = 3
) -> EMResult:
    """Initialise and iterate EM until the stopping rule of the module docstring holds or ``max_iter`` runs out."""
    if max_iter < 0:
        raise GtnInputError(f"max_iter: expected >= 0, got {max_iter}")
    W = initial_responsibilities(data)
    mu, Sigma, U = m_step(data, initial_means(data, W), W, None, init_karcher_iter)
    history: list[float] = []
    stop = "max_iter"
    n_iter = 0
    for n_iter in range(1, max_iter + 1):  # noqa: B007
        W, ll = e_step(data, Sigma, U)
        history.append(ll)
        if len(history) > 1:
            gain = history[-1] - history[-2]
            if abs(gain) < tol * data.n_steps:
                stop = "converged"
                break
            if gain < 0:
                stop = "objective_decreased"
                break
        mu, Sigma, U = m_step(data, mu, W, U, karcher_iter)
    else:
        W, ll = e_step(data, Sigma, U)
        history.append(ll)
    if stop == "max_iter" and max_iter > 0:
        warnings.warn(
            f"TP-HSMM EM stopped at max_iter={max_iter} before the objective settled (last change "
            f"{history[-1] - history[-2]:.3g} nats, tolerance {tol * data.n_steps:.3g}); raise max_iter or tol",
            RuntimeWarning,
            stacklevel=3,
        )
    info = {"loglik": history, "n_iter": n_iter, "converged": stop == "converged", "stop_reason": stop}
    return EMResult(mu, Sigma, W, info)


def durations(data: EMData, W: torch.Tensor, duration_std_min: float = 1.0, duration_std_rel: float = 0.1):
    """(B, K) duration means and stds in steps from responsibilities W (N, K, T) (see the module docstring)."""
    seg = W.sum(2)  # (N, K)
    cnt = data.onehot.sum(1)[:, None]  # (B, 1)
    # every segment lasts >= 1 step; only degenerate data (e.g. reg = 0 on identical demos) rounds below it
    dmean = ((data.onehot @ seg) / cnt).clamp_min(1.0)
    dvar = (data.onehot @ seg**2) / cnt - dmean**2
    dstd = torch.maximum(dvar.clamp_min(0).sqrt(), torch.clamp(duration_std_rel * dmean, min=duration_std_min))
    return dmean, dstd
