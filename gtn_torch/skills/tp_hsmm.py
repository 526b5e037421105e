"""Task-parameterised HSMM with branches (the skill model), pure torch, float64.

Model (per skill): every branch ``b`` is its own left-to-right chain of ``K = spec.components_per_branch``
components (no skips). Component ``k`` of branch ``b`` has one Gaussian per frame ``p`` in that frame's
tangent space, ``N(mu[b,k,p], Sigma[b,k,p])`` with ``mu`` on the manifold (embedding ``E``) and ``Sigma``
``(dt, dt)`` (tangent dimension ``dt``), and a Gaussian duration ``(dur_mean[b,k], dur_std[b,k])`` in steps.
The emission of a world observation ``x`` is the TP-GMM product of per-frame likelihoods
``b_k(x) = prod_p N(Log_{mu_kp}(x^(p)) | 0, Sigma_kp)`` with ``x^(p)`` the observation in frame ``p``.

Learning (``TPHSMM.fit``), chosen because a left-to-right chain with no skips visits each component in
exactly one contiguous segment:

* E-step: the exact posterior over all segmentations of a demo into ``K`` non-empty consecutive
  segments (a left-to-right segment model with a uniform prior over segmentations, i.e. an HSMM whose
  duration prior is flat). Forward and backward sums over segment boundaries are ``logcumsumexp``
  over time, so the recursion runs over the K components only and is vectorised over demos and
  time (and is exact, not a Viterbi approximation). The responsibilities ``gamma[n, t, k]`` follow
  from the marginals of the segment start times.
* M-step: weighted tangent-space Gaussians per (branch, component, frame): Karcher mean on the
  manifold (weighted mean on Euclidean blocks), covariance of the log maps at that mean, shrunk
  towards a per-block isotropic target by ``shrinkage`` (few-demo estimator, see ``fit``), plus the
  regularisation variance ``reg`` on the diagonal (the same at initialisation and every M-step).
* Initialisation: each demo split into ``K`` equal time bins (hard responsibilities), then one M-step.
* Durations: after EM, the expected length of segment ``k`` in demo ``n`` is ``sum_t gamma[n,t,k]``
  (exact, since each component is one segment). ``dur_mean`` is its mean over the branch's demos;
  ``dur_std = max(std over demos, duration_std_min, duration_std_rel * dur_mean)`` because two demos
  per branch cannot estimate a spread.

The monitored objective is ``sum_n log p(X_n)`` under the uniform segmentation prior
(``log sum_segmentations prod_t b(x_t) - log C(T_n - 1, K - 1)``); with ``reg = 0``, ``shrinkage = 0``
and Euclidean blocks EM never decreases it. With quaternion blocks the M-step's Karcher mean is the
geodesic mean,
not the exact maximiser of the anisotropic tangent likelihood, so monotonicity is only approximate.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch

from gtn_torch.errors import GtnInputError
from gtn_torch.geometry.frames import Frames
from gtn_torch.geometry.manifold import Manifold, Quaternion, robot_pose_manifold
from gtn_torch.skills.demos import SkillDemo, validate_demos
from gtn_torch.skills.spec import SkillSpec

__all__ = ["TPHSMM", "fit", "safe_cholesky", "segment_posterior", "gaussian_logpdf_chol"]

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
        logstart = (
            torch.stack([A[k - 1] + Bw[k] for k in range(1, K)], -1) - logZ[:, None, None]
        )  # (N, T+1, K-1)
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
    state[N:, 0] = torch.where(
        (T - t_idx)[None] < lengths[:, None], CT[:, K - 1, None] + G[N:, 0], -math.inf
    )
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
    torch.cumsum(logstart.exp_(), -1, out=cdf[:, 1:K])
    cdf[:, 1:K].clamp_(0.0, 1.0)
    gamma = (cdf[:, :K] - cdf[:, 1:]).clamp_min_(0.0)
    return gamma, logZ


def _log_n_segmentations(lengths: torch.Tensor, K: int) -> torch.Tensor:
    """log C(T_n - 1, K - 1): the number of ways to cut T_n steps into K non-empty segments."""
    n = (lengths - 1).to(torch.float64)
    k = float(K - 1)
    return torch.lgamma(n + 1) - math.lgamma(k + 1) - torch.lgamma(n - k + 1)


# ---------------------------------------------------------------------------------------------- model
class TPHSMM:
    """A fitted task-parameterised HSMM with branches.

    Attributes:
        spec: the skill.
        manifold: the observation manifold (embedding E, tangent dt).
        mu: (B, K, P, E) per-frame means on the manifold (quaternion blocks with w >= 0).
        Sigma: (B, K, P, dt, dt) per-frame tangent covariances (regularisation included).
        dur_mean, dur_std: (B, K) Gaussian durations in steps of ``dt_s`` seconds.
        n_demos: (B,) demos per branch used for fitting.
        reg: (dt,) the regularisation variance added to every covariance diagonal.
        dt_s: seconds per step of the demonstrations.
        fit_info: {"loglik": [...], "n_iter": int, "converged": bool} (empty after loading).
    """

    def __init__(
        self,
        spec: SkillSpec,
        manifold: Manifold,
        mu: torch.Tensor,
        Sigma: torch.Tensor,
        dur_mean: torch.Tensor,
        dur_std: torch.Tensor,
        n_demos: torch.Tensor,
        reg: torch.Tensor,
        dt_s: float,
        fit_info: dict | None = None,
    ):
        B, K, P, E = len(spec.branches), spec.components_per_branch, spec.n_frames, manifold.embed_dim
        d = manifold.tangent_dim
        expect = {
            "mu": (mu, (B, K, P, E)),
            "Sigma": (Sigma, (B, K, P, d, d)),
            "dur_mean": (dur_mean, (B, K)),
            "dur_std": (dur_std, (B, K)),
            "n_demos": (n_demos, (B,)),
            "reg": (reg, (d,)),
        }
        for name, (t, shape) in expect.items():
            if not isinstance(t, torch.Tensor) or tuple(t.shape) != shape:
                got = tuple(t.shape) if isinstance(t, torch.Tensor) else type(t).__name__
                raise GtnInputError(f"TPHSMM.{name}: expected shape {shape}, got {got}")
            if t.is_floating_point() and not torch.isfinite(t).all():
                raise GtnInputError(f"TPHSMM.{name}: has non-finite entries")
        self.spec = spec
        self.manifold = manifold
        self.mu = mu
        self.Sigma = Sigma
        self.dur_mean = dur_mean
        self.dur_std = dur_std
        self.n_demos = n_demos
        self.reg = reg
        self.dt_s = float(dt_s)
        self.fit_info = dict(fit_info or {})
        self._chol = safe_cholesky(Sigma)

    # ---------------------------------------------------------------------------------- structure
    @property
    def branches(self) -> tuple[str, ...]:
        return self.spec.branches

    @property
    def n_branches(self) -> int:
        return len(self.spec.branches)

    @property
    def n_components(self) -> int:
        """K, the length of every branch's chain."""
        return self.spec.components_per_branch

    @property
    def n_frames(self) -> int:
        return self.spec.n_frames

    @property
    def dtype(self) -> torch.dtype:
        return self.mu.dtype

    @property
    def device(self) -> torch.device:
        return self.mu.device

    def branch_index(self, branch: str | int) -> int:
        """Index of a branch given by name or index."""
        if isinstance(branch, str):
            return self.spec.branch_index(branch)
        b = int(branch)
        if not 0 <= b < self.n_branches:
            raise GtnInputError(
                f"branch index {b} out of range for {self.n_branches} branches {list(self.branches)}"
            )
        return b

    def to(self, dtype: torch.dtype | None = None, device=None) -> TPHSMM:
        """A copy with float tensors in ``dtype`` on ``device``."""
        conv = {"dtype": dtype, "device": device}
        return TPHSMM(
            self.spec,
            self.manifold,
            self.mu.to(**conv),
            self.Sigma.to(**conv),
            self.dur_mean.to(**conv),
            self.dur_std.to(**conv),
            self.n_demos.to(device=device),
            self.reg.to(**conv),
            self.dt_s,
            self.fit_info,
        )

    def log_init(self, branch: str | int) -> torch.Tensor:
        """(K,) log initial probabilities: 0 for the first component, -inf elsewhere (the chain
        starts at 0).
        """
        self.branch_index(branch)
        out = torch.full((self.n_components,), -math.inf, dtype=self.dtype, device=self.device)
        out[0] = 0.0
        return out

    def log_trans(self, branch: str | int) -> torch.Tensor:
        """(K, K) log transition matrix ``log a[h, k]``: 0 for k = h + 1, -inf elsewhere.

        No self transitions (durations are explicit) and no skips; the last row is all -inf (the chain ends).
        """
        self.branch_index(branch)
        K = self.n_components
        out = torch.full((K, K), -math.inf, dtype=self.dtype, device=self.device)
        idx = torch.arange(K - 1, device=self.device)
        out[idx, idx + 1] = 0.0
        return out

    def duration_mean(self, branch: str | int) -> torch.Tensor:
        """(K,) mean duration of each component in steps (of ``dt_s`` seconds)."""
        return self.dur_mean[self.branch_index(branch)]

    def duration_std(self, branch: str | int) -> torch.Tensor:
        """(K,) standard deviation of each component's duration in steps."""
        return self.dur_std[self.branch_index(branch)]

    def log_duration_pmf(self, branch: str | int, d_max: int) -> torch.Tensor:
        """(K, d_max) ``log p_k(d)`` for d = 1..d_max: the Gaussian duration density at integer d,
        renormalised over 1..d_max (so each row is a proper distribution)."""
        if int(d_max) < 1:
            raise GtnInputError(f"d_max: expected >= 1, got {d_max}")
        b = self.branch_index(branch)
        d = torch.arange(1, int(d_max) + 1, dtype=self.dtype, device=self.device)
        m, s = self.dur_mean[b][:, None], self.dur_std[b][:, None]
        logp = -0.5 * ((d - m) / s) ** 2
        return logp - torch.logsumexp(logp, -1, keepdim=True)

    # ---------------------------------------------------------------------------------- frames
    def _frames(self, frames: Frames | torch.Tensor) -> Frames:
        if isinstance(frames, Frames):
            if frames.manifold != self.manifold:
                raise GtnInputError(
                    f"frames: built for {frames.manifold!r}, the model uses {self.manifold!r}"
                )
            f = frames
        else:
            f = Frames.from_poses(frames, self.manifold)
        if f.n_frames != self.n_frames:
            raise GtnInputError(
                f"frames: skill {self.spec.name!r} has {self.n_frames} frames, got {f.n_frames} "
                f"(shape {tuple(f.b.shape[:-1])})"
            )
        return f

    def _points(self, x, name: str) -> torch.Tensor:
        return self.manifold.validate(x, name=name).to(dtype=self.dtype, device=self.device)

    # ---------------------------------------------------------------------------------- reproduction
    def world_gaussians(
        self, frames: Frames | torch.Tensor, branch: str | int, n_iter: int = 10, tol: float = 1e-9
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """The branch's components as world Gaussians for new frames (product over frames).

        Each frame's Gaussian is mapped to the world (``mu -> F_p(mu)``, ``Sigma -> A Sigma A^T``) and the
        P Gaussians are multiplied on the manifold: at the estimate ``x`` each becomes
        ``N(u_p = Log_x(mu_p), J_p Sigma_p J_p^T)`` (``J_p`` the first-order transport of the body
        convention, identity on Euclidean blocks), they are combined in information form,
        ``x <- Exp_x(Lambda^-1 sum_p Lambda_p u_p)``, and this is repeated until the step is below
        ``tol`` (at most ``n_iter`` times; 1e-9 m / rad is far below any physical effect, and each
        iteration gains a factor of 10-30). On purely Euclidean models this is the closed form
        ``Sigma = (sum_p Sigma_p^-1)^-1, mu = Sigma sum_p Sigma_p^-1 mu_p`` after one step.

        Args:
            frames: ``Frames`` with P frames (optionally batched (..., P)) or poses (..., P, 7).
            branch: branch name or index.

        Returns:
            mu: (..., K, E) means on the manifold (quaternions with w >= 0);
            Sigma: (..., K, dt, dt) covariances in the tangent space at ``mu``.
        """
        f = self._frames(frames)
        b = self.branch_index(branch)
        mu_w, S_w = f.local_to_world(
            self.mu[b].transpose(0, 1), self.Sigma[b].transpose(0, 1)
        )  # (..., P, K, ·)
        return self._product(mu_w, S_w, n_iter, tol)

    def _product(self, mu_w, S_w, n_iter, tol):
        m = self.manifold
        # Start at the most certain frame's mean (smallest log-determinant) for each component.
        logdet = torch.logdet(S_w)  # (..., P, K)
        best = logdet.argmin(-2, keepdim=True)  # (..., 1, K)
        x = mu_w.gather(-3, best[..., None].expand(best.shape + (m.embed_dim,)))[..., 0, :, :]  # (..., K, E)
        for it in range(max(int(n_iter), 1)):
            u, J = m.log_with_jacobian(x[..., None, :, :], mu_w)  # (..., P, K, dt), (..., P, K, dt, dt)
            S = J @ S_w @ J.transpose(-1, -2)
            Lp = torch.cholesky_inverse(safe_cholesky(S))  # (..., P, K, dt, dt)
            Lam = Lp.sum(-4)
            eta = (Lp @ u[..., None]).sum(-4)[..., 0]
            Lc = safe_cholesky(Lam)
            delta = torch.cholesky_solve(eta[..., None], Lc)[..., 0]
            x = m.exp(x, delta)
            if m.is_euclidean and it == 0:
                break
            if delta.abs().max() < tol:
                break
        if not m.is_euclidean:
            # Covariance at the final estimate.
            _, J = m.log_with_jacobian(x[..., None, :, :], mu_w)
            Lam = torch.cholesky_inverse(safe_cholesky(J @ S_w @ J.transpose(-1, -2))).sum(-4)
            Lc = safe_cholesky(Lam)
        Sigma = torch.cholesky_inverse(Lc)
        return m.canonical(x), 0.5 * (Sigma + Sigma.transpose(-1, -2))

    def log_emission(
        self, frames: Frames | torch.Tensor, branch: str | int, x: torch.Tensor, per_frame: bool = False
    ) -> torch.Tensor:
        """Log emission of observations under each component of a branch.

        Args:
            frames: P frames (poses (P, 7) or ``Frames`` without batch dims).
            branch: name or index.
            x: (T, E) world observations.
            per_frame: False (default): ``log N(Log_{mu_hat_k}(x_t) | 0, Sigma_hat_k)`` under the world
                product Gaussians of :meth:`world_gaussians` (the Viterbi's ``b_k``); True: the TP-GMM
                emission used in EM, ``sum_p log N(x_t^(p) | mu_kp, Sigma_kp)``.

        Returns:
            (T, K).
        """
        x = self._points(x, "x")
        if x.ndim != 2:
            raise GtnInputError(f"x: expected shape (T, {self.manifold.embed_dim}), got {tuple(x.shape)}")
        f = self._frames(frames)
        if f.batch_shape != ():
            raise GtnInputError(f"frames: expected P frames without batch dims, got {tuple(f.batch_shape)}")
        b = self.branch_index(branch)
        if per_frame:
            return self._frame_loglik(f.world_to_local(x), self.mu[b], self._chol[b]).transpose(0, 1)
        mu, S = self.world_gaussians(f, b)
        u = self.manifold.log(mu[:, None, :], x[None, :, :])  # (K, T, dt)
        return gaussian_logpdf_chol(u, safe_cholesky(S)).transpose(0, 1)

    def _frame_loglik(self, xl: torch.Tensor, mu: torch.Tensor, L: torch.Tensor) -> torch.Tensor:
        """xl: (P, T, E) local points; mu: (K, P, E); L: (K, P, dt, dt) -> (K, T) summed over frames."""
        u = self.manifold.log(mu[:, :, None, :], xl[None])  # (K, P, T, dt)
        return gaussian_logpdf_chol(u, L).sum(1)

    def branch_start_loglik(self, frames: Frames | torch.Tensor, x: torch.Tensor) -> torch.Tensor:
        """(n_branches,) TP-GMM log-likelihood of the start observation ``x`` (E,) under each branch's FIRST
        component, ``sum_p log N(x^(p) | mu_{b,0,p}, Sigma_{b,0,p})`` (the TPH baseline's precondition).

        The per-frame product (not the world product Gaussian) is used because it keeps the factor that
        measures how well the frames agree with each other, which is what tells branches apart."""
        x = self._points(x, "x")
        if x.shape != (self.manifold.embed_dim,):
            raise GtnInputError(f"x: expected shape ({self.manifold.embed_dim},), got {tuple(x.shape)}")
        f = self._frames(frames)
        if f.batch_shape != ():
            raise GtnInputError(f"frames: expected P frames without batch dims, got {tuple(f.batch_shape)}")
        xl = f.world_to_local(x[None])  # (P, 1, E)
        return self._frame_loglik(xl, self.mu[:, 0], self._chol[:, 0])[:, 0]

    # ---------------------------------------------------------------------------------- learning
    @classmethod
    def fit(
        cls,
        demos: Sequence[SkillDemo],
        spec: SkillSpec,
        manifold: Manifold | None = None,
        reg: float | Sequence[float] | torch.Tensor = 1e-5,
        max_iter: int = 50,
        tol: float = 1e-6,
        karcher_iter: int = 1,
        init_karcher_iter: int = 3,
        duration_std_min: float = 1.0,
        duration_std_rel: float = 0.1,
        shrinkage: float = 0.5,
        frame_reg: float | Sequence[float] | torch.Tensor | None = None,
        lever_arm_rad: float | Sequence[float] = 0.0,
    ) -> TPHSMM:
        """Learn a TP-HSMM with branches from demonstrations (see the module docstring for the method).

        Args:
            demos: SkillDemos; each branch of ``spec`` needs >= 1, each demo >= K steps.
            spec: the skill (branches, objects -> frames, K = components_per_branch).
            manifold: observation manifold (default ``robot_pose_manifold()``).
            reg: variance added to the diagonal of every tangent covariance, at initialisation and in
                every M-step: a float, or one value per tangent dim (units m^2, rad^2, gripper^2, ...).
                0 disables it (degenerate data then relies on Cholesky jitter).
            max_iter: EM iteration cap.
            tol: stop when the objective gains less than ``tol`` nats per observed step.
            karcher_iter: Karcher steps per M-step, warm-started at the previous mean (1 gives a generalised
                EM whose fixed point has the exact weighted Karcher mean; more make each M-step exact).
            init_karcher_iter: Karcher steps in the initial M-step (from the chordal mean).
            duration_std_min / duration_std_rel: floors of the duration std (steps / fraction of the mean).
            shrinkage: lambda in [0, 1]; each M-step covariance becomes ``(1 - lambda) S + lambda
            diag(t)`` with
                ``t`` the mean variance of each manifold block (position, orientation, ...), before ``reg`` is
                added. With ~2 demos per branch a frame's covariance is nearly rank one across demos and
                falsely confident; shrinkage fixes that (synthetic reaching, 2 demos/branch: mean path error
                24 cm without, 2 cm with 0.5-0.6). 0 gives plain maximum-likelihood EM.
            frame_reg: optional extra variance per frame added to the diagonal like ``reg`` (so it is part
                of ``Sigma``; ``reg`` stays the common part): broadcastable to ``(P, dt)``, e.g. ``(P, 1)``
                or ``(P, dt)``. A frame's covariance from two demos that started alike is falsely
                confident about that frame; a floor on the start-pose frame (frame 0) lets it decide the
                motion only where the object frames are vague (see ``SkillLibrary.fit``).
            lever_arm_rad: alpha >= 0; adds ``(alpha * |m_p|)^2`` to the position variances of each
                frame's Gaussian, ``m_p`` its mean position in that frame (needs a first manifold block
                of 3 Euclidean dims, the positions). It is the first-order spread of a point at distance
                ``|m_p|`` from a frame whose orientation is uncertain by alpha radians: a frame is
                trusted near its origin. With two demos that began alike every frame looks equally
                certain everywhere; this lets the object frame decide near the object and the start
                frame near the start. A float (all frames) or P values (one per frame). 0 (default)
                disables it.
        """
        manifold = robot_pose_manifold() if manifold is None else manifold
        if not isinstance(spec, SkillSpec):
            raise GtnInputError(f"spec: expected a SkillSpec, got {type(spec).__name__}")
        K, B = spec.components_per_branch, len(spec.branches)
        d = manifold.tangent_dim
        obs, frames = validate_demos(demos, spec, manifold, min_steps=K)
        reg_t = torch.as_tensor(reg, dtype=torch.float64).flatten()
        if reg_t.numel() == 1:
            reg_t = reg_t.expand(d).clone()
        if reg_t.shape != (d,) or not torch.isfinite(reg_t).all() or (reg_t < 0).any():
            raise GtnInputError(
                f"reg: expected a non-negative float or {d} values (tangent dims), got {reg!r}"
            )
        P = spec.n_frames
        if frame_reg is None:
            freg = torch.zeros(P, d, dtype=torch.float64)
        else:
            try:
                freg = torch.as_tensor(frame_reg, dtype=torch.float64).expand(P, d).clone()
            except (RuntimeError, TypeError, ValueError):
                raise GtnInputError(
                    f"frame_reg: expected values broadcastable to (P, dt) = ({P}, {d}), got "
                    f"{tuple(torch.as_tensor(frame_reg).shape) if not isinstance(frame_reg, str) else frame_reg!r}"
                ) from None
            if not torch.isfinite(freg).all() or (freg < 0).any():
                raise GtnInputError(f"frame_reg: expected finite non-negative variances, got {frame_reg!r}")
        try:
            lever_p = torch.as_tensor(lever_arm_rad, dtype=torch.float64).expand(spec.n_frames).clone()
        except (RuntimeError, TypeError, ValueError):
            raise GtnInputError(
                f"lever_arm_rad: expected a float or {spec.n_frames} values (one per frame), got {lever_arm_rad!r}"
            ) from None
        if not (torch.isfinite(lever_p).all() and (lever_p >= 0).all()):
            raise GtnInputError(f"lever_arm_rad: expected finite values >= 0, got {lever_arm_rad!r}")
        lever = float(lever_p.max())
        if lever > 0 and not (
            getattr(manifold.blocks[0], "position", False) and manifold.tangent_slices[0] == slice(0, 3)
        ):
            raise GtnInputError(
                f"lever_arm_rad: needs a manifold whose first block is a 3-d position, got {manifold!r}"
            )
        if not 0.0 <= float(shrinkage) <= 1.0:
            raise GtnInputError(f"shrinkage: expected a value in [0, 1], got {shrinkage}")
        if max_iter < 0:
            raise GtnInputError(f"max_iter: expected >= 0, got {max_iter}")

        lengths = torch.tensor([o.shape[0] for o in obs], dtype=torch.long)
        T = int(lengths.max())
        # Pad by repeating the last observation (valid points), masked out of every statistic.
        Xw = torch.stack([torch.cat([o, o[-1:].expand(T - o.shape[0], -1)], 0) for o in obs])  # (N, T, E)
        F = frames  # (N, P)
        X = F.world_to_local(Xw)  # (N, P, T, E)
        br = torch.tensor([spec.branch_index(dm.branch) for dm in demos], dtype=torch.long)
        onehot = torch.nn.functional.one_hot(br, B).to(torch.float64).T  # (B, N)
        mask = (torch.arange(T)[None] < lengths[:, None]).to(torch.float64)  # (N, T)
        n_steps = float(lengths.sum())
        log_nseg = _log_n_segmentations(lengths, K).sum()
        reg_m = torch.diag(reg_t) + torch.diag_embed(freg)  # (P, dt, dt), broadcast over (B, K)

        # Initialisation: K equal time bins per demo.
        tt = torch.arange(T, dtype=torch.float64)[None]
        bins = torch.floor(tt * K / lengths[:, None].to(torch.float64)).clamp(max=K - 1).long()  # (N, T)
        W = torch.nn.functional.one_hot(bins, K).to(torch.float64) * mask[..., None]  # (N, T, K)

        # Internally every (demo, frame, component) keeps its tangent vectors tangent-major,
        # U: (N, P, K, dt, T), and responsibilities W: (N, K, T), so the sums over time are contiguous.
        Xt = X  # (N, P, T, E)
        W = W.transpose(1, 2).contiguous()  # (N, K, T)

        def log_at(mu):
            return manifold.log_points_t(mu[br].transpose(1, 2), Xt)  # (N, P, K, dt, T)

        def weights_bk(W):
            # (B, K) total weight and (N, K) per-demo weights, normalised per (branch, component).
            wsum = onehot @ W.sum(2)  # (B, K)
            return W / wsum[br][:, :, None].clamp_min(1e-300)  # (N, K, T)

        def mean_step(mu, Wn, U=None):
            """One Karcher step for all (b, k, p): mu (B,K,P,E); Wn (N,K,T); U logs at mu or None."""
            if U is None:
                U = log_at(mu)
            vn = (U @ Wn[:, None, :, :, None])[..., 0]  # (N, P, K, dt)
            v = torch.einsum("bn,npkd->bkpd", onehot, vn)
            return manifold.exp(mu, v), v

        def m_step(mu, W, U, n_karcher):
            Wn = weights_bk(W)
            for i in range(n_karcher):
                mu, v = mean_step(mu, Wn, U if i == 0 else None)
                if manifold.is_euclidean or v.abs().max() < 1e-12:
                    break
            U = log_at(mu)  # (N, P, K, dt, T)
            Sn = (U * Wn[:, None, :, None, :]) @ U.transpose(-1, -2)  # (N, P, K, dt, dt)
            S = torch.einsum("bn,npkde->bkpde", onehot, Sn)
            S = 0.5 * (S + S.transpose(-1, -2))
            if shrinkage > 0:
                # Shrink each block towards (mean variance of the block) * I: with a few demos a frame's
                # covariance is nearly rank-deficient across demos and would be falsely confident.
                diag = S.diagonal(dim1=-2, dim2=-1)  # (B, K, P, dt)
                target = torch.cat(
                    [
                        diag[..., t].mean(-1, keepdim=True).expand(diag.shape[:-1] + (t.stop - t.start,))
                        for t in manifold.tangent_slices
                    ],
                    -1,
                )
                S = (1.0 - shrinkage) * S + shrinkage * torch.diag_embed(target)
            if lever > 0:
                r2 = (mu[..., :3] ** 2).sum(-1)  # (B, K, P) squared distance from the frame origin
                eye3 = torch.zeros(d, dtype=S.dtype)
                eye3[:3] = 1.0
                S = S + (lever_p**2 * r2)[..., None, None] * torch.diag(eye3)
            return mu, S + reg_m, U

        eye_d = torch.eye(d, dtype=torch.float64)
        mask_kt = mask[:, None, :]

        def e_step(mu, Sigma, U):
            L = safe_cholesky(Sigma)  # (B, K, P, dt, dt)
            Linv = torch.linalg.solve_triangular(L, eye_d.expand(L.shape), upper=False).transpose(1, 2)[br]
            half_logdet = torch.log(L.diagonal(dim1=-2, dim2=-1)).sum(-1).transpose(1, 2)[br]  # (N, P, K)
            z = Linv @ U  # (N, P, K, dt, T)
            quad = (z * z).sum(-2)  # (N, P, K, T)
            logb = (quad.sum(1).mul_(-0.5)).sub_(half_logdet.sum(1)[..., None] + 0.5 * d * P * _LOG2PI)
            gamma, logZ = _segment_posterior_kt(logb, lengths)  # (N, K, T)
            return gamma * mask_kt, float(logZ.sum() - log_nseg)

        # Initial means from the time bins: weighted means on Euclidean blocks, the chordal (Markley)
        # mean on quaternion blocks, refined by Karcher steps inside the first M-step.
        Wn0 = weights_bk(W)
        parts = []
        for blk, sl in zip(manifold.blocks, manifold.embed_slices):
            xs = X[..., sl]  # (N, P, T, e)
            if isinstance(blk, Quaternion):
                xx = (xs[..., :, None] * xs[..., None, :]).flatten(-2)  # (N, P, T, 16)
                Mn = Wn0[:, None] @ xx  # (N, P, K, 16)
                M = torch.einsum("bn,npkf->bkpf", onehot, Mn).unflatten(-1, (4, 4))
                parts.append(torch.linalg.eigh(M)[1][..., -1])
            else:
                mn = Wn0[:, None] @ xs  # (N, P, K, e)
                parts.append(torch.einsum("bn,npke->bkpe", onehot, mn))
        mu, Sigma, U = m_step(torch.cat(parts, -1), W, None, init_karcher_iter)
        history: list[float] = []
        converged = False
        n_iter = 0
        for n_iter in range(1, max_iter + 1):  # noqa: B007
            W, ll = e_step(mu, Sigma, U)
            history.append(ll)
            if len(history) > 1 and history[-1] - history[-2] < tol * n_steps:
                converged = True
                break
            mu, Sigma, U = m_step(mu, W, U, karcher_iter)
        else:
            W, ll = e_step(mu, Sigma, U)
            history.append(ll)

        # Durations: expected segment lengths per demo (each component is one segment).
        seg = W.sum(2)  # (N, K)
        cnt = onehot.sum(1)[:, None]  # (B, 1)
        dmean = (onehot @ seg) / cnt
        dvar = (onehot @ seg**2) / cnt - dmean**2
        dstd = torch.maximum(
            dvar.clamp_min(0).sqrt(), torch.clamp(duration_std_rel * dmean, min=duration_std_min)
        )
        return cls(
            spec,
            manifold,
            manifold.canonical(mu),
            Sigma,
            dmean,
            dstd,
            onehot.sum(1).long(),
            reg_t,
            demos[0].dt,
            {"loglik": history, "n_iter": n_iter, "converged": converged},
        )

    def save(self, path) -> None:
        """Write to a safetensors file (see ``gtn_torch.skills.io``)."""
        from gtn_torch.skills.io import save_model

        save_model(self, path)

    @classmethod
    def load(cls, path) -> TPHSMM:
        from gtn_torch.skills.io import load_model

        return load_model(path)


def fit(demos: Sequence[SkillDemo], spec: SkillSpec, manifold: Manifold | None = None, **kwargs) -> TPHSMM:
    """``TPHSMM.fit``; see there."""
    return TPHSMM.fit(demos, spec, manifold, **kwargs)
