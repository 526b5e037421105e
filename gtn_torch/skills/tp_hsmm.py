"""Task-parameterised HSMM with branches (the skill model) as a ``torch.nn.Module``, pure torch.

Model (per skill): every branch ``b`` is its own left-to-right chain of ``K = spec.components_per_branch``
components (no skips). Component ``k`` of branch ``b`` has one Gaussian per frame ``p`` in that frame's
tangent space, ``N(mu[b,k,p], Sigma[b,k,p])`` with ``mu`` on the manifold (embedding ``E``) and ``Sigma``
``(dt, dt)`` (tangent dimension ``dt``), and a Gaussian duration ``(dur_mean[b,k], dur_std[b,k])`` in steps.
The emission of a world observation ``x`` is the TP-GMM product of per-frame likelihoods
``b_k(x) = prod_p N(Log_{mu_kp}(x^(p)) | 0, Sigma_kp)`` with ``x^(p)`` the observation in frame ``p``.

Parameters (as gpytorch stores constrained quantities: an unconstrained raw tensor behind a property):

* ``mu`` (B, K, P, E): the means themselves (quaternion blocks unit; :meth:`TPHSMM.project_` puts them back
  on the manifold after a gradient step);
* ``raw_chol`` (B, K, P, dt, dt): ``chol = tril(raw, -1) + diag(exp(diag(raw)))``, ``Sigma = chol chol^T``
  (positive definite by construction);
* ``raw_dur_mean``, ``raw_dur_std`` (B, K): logs of the duration mean and std (positive by construction).

Buffers: ``n_demos`` (B,) and ``reg`` (dt,); the chain's fixed structure (start in component 0, no skips,
durations explicit) is the non-persistent buffers behind :meth:`TPHSMM.log_init` / :meth:`TPHSMM.log_trans`.
Learning is in :mod:`gtn_torch.skills.em` (free functions); :meth:`TPHSMM.fit` is the entry point.
Retrieval (``gtn_torch.skills.retrieval``) is differentiable in ``mu``, ``raw_chol`` and the frame poses.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence

import torch

from gtn_torch.errors import GtnInputError
from gtn_torch.geometry.frames import Frames
from gtn_torch.geometry.manifold import Manifold, Quaternion, robot_pose_manifold
from gtn_torch.skills import em, model_file
from gtn_torch.skills.demos import SkillDemo
from gtn_torch.skills.em import gaussian_logpdf_chol, safe_cholesky, segment_posterior
from gtn_torch.skills.spec import SkillSpec

__all__ = ["TPHSMM", "fit", "safe_cholesky", "segment_posterior", "gaussian_logpdf_chol", "require_float64"]


def require_float64(model: TPHSMM, where: str) -> None:
    """Refuse a model converted to another dtype: the geometry, Viterbi and LQR run in float64."""
    if model.dtype != torch.float64:
        raise GtnInputError(
            f"{where}: the skill model is {model.dtype}; retrieval runs in float64 only "
            "(convert it back with model.double())"
        )


# ---------------------------------------------------------------------------------------------- model
class TPHSMM(torch.nn.Module):
    """A task-parameterised HSMM with branches.

    ``TPHSMM(spec, manifold, mu, Sigma, dur_mean, dur_std, n_demos, reg, dt_s)`` builds it from physical
    values; :meth:`fit` learns it; :meth:`load` reads a file. ``state_dict()`` holds ``mu``, ``raw_chol``,
    ``raw_dur_mean``, ``raw_dur_std``, ``n_demos`` and ``reg`` (see the module docstring). The parameters start
    frozen (``requires_grad=False``); to fine-tune, e.g. ``model.mu.requires_grad_(True)`` and
    ``model.raw_chol.requires_grad_(True)``, step an optimiser on them and call :meth:`project_` after each step.

    Attributes:
        spec: the skill.
        manifold: the observation manifold (embedding E, tangent dt).
        mu: (B, K, P, E) per-frame means on the manifold (quaternion blocks with w >= 0 after fitting).
        chol, Sigma: (B, K, P, dt, dt) lower Cholesky factors / tangent covariances (regularisation included).
        dur_mean, dur_std: (B, K) Gaussian durations in steps of ``dt_s`` seconds.
        n_demos: (B,) demos per branch used for fitting.
        reg: (dt,) the regularisation variance added to every covariance diagonal.
        dt_s: seconds per step of the demonstrations.
        fit_info: {"loglik": [...], "n_iter": int, "converged": bool, "stop_reason": str} (see
            :mod:`gtn_torch.skills.em`; empty after loading).
    """

    def __init__(
        self,
        spec: SkillSpec,
        manifold: Manifold,
        mu: torch.Tensor,
        Sigma: torch.Tensor | None,
        dur_mean: torch.Tensor,
        dur_std: torch.Tensor,
        n_demos: torch.Tensor,
        reg: torch.Tensor,
        dt_s: float,
        fit_info: dict | None = None,
        chol: torch.Tensor | None = None,
    ):
        """``Sigma`` (covariances) or ``chol`` (their lower Cholesky factors, positive diagonal) must be given."""
        super().__init__()
        if not isinstance(spec, SkillSpec):
            raise GtnInputError(f"TPHSMM.spec: expected a SkillSpec, got {type(spec).__name__}")
        B, K, P, E = len(spec.branches), spec.components_per_branch, spec.n_frames, manifold.embed_dim
        d = manifold.tangent_dim
        if (Sigma is None) == (chol is None):
            raise GtnInputError("TPHSMM: give exactly one of Sigma (covariances) and chol (their Cholesky factors)")
        cov_name, cov = ("Sigma", Sigma) if chol is None else ("chol", chol)
        expect = {
            "mu": (mu, (B, K, P, E)),
            cov_name: (cov, (B, K, P, d, d)),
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
        for name in ("dur_mean", "dur_std"):
            if not bool((expect[name][0] > 0).all()):
                raise GtnInputError(f"TPHSMM.{name}: durations must be > 0 steps")
        if not (math.isfinite(float(dt_s)) and float(dt_s) > 0):
            raise GtnInputError(f"TPHSMM.dt_s: expected seconds per step > 0, got {dt_s!r}")
        self.spec = spec
        self.manifold = manifold
        self.dt_s = float(dt_s)
        self.fit_info = dict(fit_info or {})
        if chol is None:
            chol = safe_cholesky(Sigma)
        elif not bool((chol.diagonal(dim1=-2, dim2=-1) > 0).all()):
            raise GtnInputError("TPHSMM.chol: Cholesky factors need a positive diagonal")
        # Frozen by default (EM learns them, not gradients): retrieval then builds no autograd graph and the
        # LQR takes its fast no-grad path; fine-tuning enables the ones it trains (``requires_grad_``).
        self.mu = torch.nn.Parameter(mu.detach().clone(), requires_grad=False)
        self.raw_chol = torch.nn.Parameter(_chol_to_raw(chol.detach()), requires_grad=False)
        self.raw_dur_mean = torch.nn.Parameter(dur_mean.detach().log(), requires_grad=False)
        self.raw_dur_std = torch.nn.Parameter(dur_std.detach().log(), requires_grad=False)
        self.register_buffer("n_demos", n_demos.detach().clone())
        self.register_buffer("reg", reg.detach().clone())
        lt = torch.full((K, K), -math.inf, dtype=mu.dtype)
        lt[torch.arange(K - 1), torch.arange(1, K)] = 0.0
        li = torch.full((K,), -math.inf, dtype=mu.dtype)
        li[0] = 0.0
        self.register_buffer("_log_trans", lt, persistent=False)
        self.register_buffer("_log_init", li, persistent=False)

    @classmethod
    def empty(cls, spec: SkillSpec, manifold: Manifold, dt_s: float) -> TPHSMM:
        """A model of the right shapes (unit covariances, means at the identity) for ``load_state_dict``."""
        B, K, P = len(spec.branches), spec.components_per_branch, spec.n_frames
        d = manifold.tangent_dim
        ident = torch.cat(
            [
                torch.tensor([1.0, 0.0, 0.0, 0.0]) if isinstance(b, Quaternion) else torch.zeros(b.embed_dim)
                for b in manifold.blocks
            ]
        ).to(torch.float64)
        ones = torch.ones(B, K, dtype=torch.float64)
        return cls(
            spec,
            manifold,
            ident.expand(B, K, P, -1).clone(),
            None,
            ones,
            ones,
            torch.ones(B, dtype=torch.long),
            torch.zeros(d, dtype=torch.float64),
            dt_s,
            chol=torch.eye(d, dtype=torch.float64).expand(B, K, P, d, d),
        )

    # ---------------------------------------------------------------------------------- constrained values
    @property
    def chol(self) -> torch.Tensor:
        """(B, K, P, dt, dt) lower Cholesky factors of ``Sigma`` (positive diagonal)."""
        return _raw_to_chol(self.raw_chol)

    @property
    def Sigma(self) -> torch.Tensor:
        """(B, K, P, dt, dt) tangent covariances ``chol chol^T``."""
        L = self.chol
        return L @ L.transpose(-1, -2)

    @property
    def dur_mean(self) -> torch.Tensor:
        """(B, K) mean duration of each component in steps."""
        return self.raw_dur_mean.exp()

    @property
    def dur_std(self) -> torch.Tensor:
        """(B, K) duration standard deviation of each component in steps."""
        return self.raw_dur_std.exp()

    def branch_chol(self, b: int) -> torch.Tensor:
        """(K, P, dt, dt) Cholesky factors of one branch (cheaper than ``chol[b]``)."""
        return _raw_to_chol(self.raw_chol[b])

    def branch_sigma(self, b: int) -> torch.Tensor:
        """(K, P, dt, dt) covariances of one branch."""
        L = self.branch_chol(b)
        return L @ L.transpose(-1, -2)

    @torch.no_grad()
    def project_(self) -> TPHSMM:
        """Put the means back on the manifold (unit quaternions, ``w >= 0``) after a gradient step; in place."""
        self.mu.copy_(self.manifold.canonical(_normalise_quaternions(self.mu, self.manifold)))
        return self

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

    def extra_repr(self) -> str:
        return (
            f"skill={self.spec.name!r}, branches={list(self.branches)}, K={self.n_components}, "
            f"frames={self.n_frames}, manifold={self.manifold!r}, dt_s={self.dt_s}"
        )

    def branch_index(self, branch: str | int) -> int:
        """Index of a branch given by name or index."""
        if isinstance(branch, str):
            return self.spec.branch_index(branch)
        b = int(branch)
        if not 0 <= b < self.n_branches:
            raise GtnInputError(f"branch index {b} out of range for {self.n_branches} branches {list(self.branches)}")
        return b

    def log_init(self, branch: str | int) -> torch.Tensor:
        """(K,) log initial probabilities: 0 for the first component, -inf elsewhere (the chain starts at 0)."""
        self.branch_index(branch)
        return self._log_init.clone()

    def log_trans(self, branch: str | int) -> torch.Tensor:
        """(K, K) log transition matrix ``log a[h, k]``: 0 for k = h + 1, -inf elsewhere.

        No self transitions (durations are explicit) and no skips; the last row is all -inf (the chain ends).
        """
        self.branch_index(branch)
        return self._log_trans.clone()

    def duration_mean(self, branch: str | int) -> torch.Tensor:
        """(K,) mean duration of each component in steps (of ``dt_s`` seconds)."""
        return self.raw_dur_mean[self.branch_index(branch)].exp()

    def duration_std(self, branch: str | int) -> torch.Tensor:
        """(K,) standard deviation of each component's duration in steps."""
        return self.raw_dur_std[self.branch_index(branch)].exp()

    def log_duration_pmf(self, branch: str | int, d_max: int) -> torch.Tensor:
        """(K, d_max) ``log p_k(d)`` for d = 1..d_max: the Gaussian duration density at integer d,
        renormalised over 1..d_max (so each row is a proper distribution)."""
        if int(d_max) < 1:
            raise GtnInputError(f"d_max: expected >= 1, got {d_max}")
        b = self.branch_index(branch)
        d = torch.arange(1, int(d_max) + 1, dtype=self.dtype, device=self.device)
        m, s = self.duration_mean(b)[:, None], self.duration_std(b)[:, None]
        logp = -0.5 * ((d - m) / s) ** 2
        return logp - torch.logsumexp(logp, -1, keepdim=True)

    # ---------------------------------------------------------------------------------- frames
    def _frames(self, frames: Frames | torch.Tensor) -> Frames:
        if isinstance(frames, Frames):
            if frames.manifold != self.manifold:
                raise GtnInputError(f"frames: built for {frames.manifold!r}, the model uses {self.manifold!r}")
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
        require_float64(self, "world_gaussians")
        f = self._frames(frames)
        b = self.branch_index(branch)
        mu_w, S_w = f.local_to_world(self.mu[b].transpose(0, 1), self.branch_sigma(b).transpose(0, 1))  # (..., P, K, ·)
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
            return self._frame_loglik(f.world_to_local(x), self.mu[b], self.branch_chol(b)).transpose(0, 1)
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
        return self._frame_loglik(xl, self.mu[:, 0], self.chol[:, 0])[:, 0]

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
            max_iter: EM iteration cap (a RuntimeWarning and ``fit_info["converged"] = False`` when reached).
            tol: stop when the objective changes by less than ``tol`` nats per observed step, or falls
                (the stopping rule of :mod:`gtn_torch.skills.em`).
            karcher_iter: Karcher steps per M-step, warm-started at the previous mean (1 gives a generalised
                EM whose fixed point has the exact weighted Karcher mean; more make each M-step exact).
            init_karcher_iter: Karcher steps in the initial M-step (from the chordal mean).
            duration_std_min / duration_std_rel: floors of the duration std (steps / fraction of the mean).
            shrinkage: lambda in [0, 1]; each M-step covariance becomes ``(1 - lambda) S + lambda diag(t)``
                before ``reg`` is added, with ``t`` the mean variance of each quaternion or position block and
                each coordinate's own variance on other Euclidean blocks (which may mix units). With ~2 demos
                per branch a frame's covariance is nearly rank one across demos and falsely confident; shrinkage
                fixes that (synthetic reaching, 2 demos/branch: mean path error 24 cm without, 2 cm with
                0.5-0.6). 0 gives plain maximum-likelihood EM.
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
        data, reg_t = em.prepare(demos, spec, manifold, reg, shrinkage, frame_reg, lever_arm_rad)
        res = em.run_em(data, max_iter, tol, karcher_iter, init_karcher_iter)
        dmean, dstd = em.durations(data, res.W, duration_std_min, duration_std_rel)
        return cls(
            spec,
            manifold,
            manifold.canonical(res.mu),
            res.Sigma,
            dmean,
            dstd,
            data.onehot.sum(1).long(),
            reg_t,
            demos[0].dt,
            res.fit_info,
        )

    # ---------------------------------------------------------------------------------- files
    def save(self, path: str | os.PathLike) -> None:
        """Write to a safetensors file: the state_dict plus JSON metadata (see ``gtn_torch.skills.model_file``)."""
        model_file.write_model_file(path, self.state_dict(), self.spec, self.manifold, self.dt_s, kind="tp_hsmm")

    @classmethod
    def load(cls, path: str | os.PathLike, expect_spec: SkillSpec | None = None) -> TPHSMM:
        """Read a file written by :meth:`save`; ``expect_spec``: refuse a file whose spec differs.

        Raises:
            ModelFormatError: see :func:`gtn_torch.skills.model_file.read_model_file` (names file and field).
        """
        content = model_file.read_model_file(path, expect_spec=expect_spec, kind="tp_hsmm")
        model = cls.empty(content.spec, content.manifold, content.dt_s)
        model_file.load_checked_state(model, content)
        return model


def fit(demos: Sequence[SkillDemo], spec: SkillSpec, manifold: Manifold | None = None, **kwargs) -> TPHSMM:
    """``TPHSMM.fit``; see there."""
    return TPHSMM.fit(demos, spec, manifold, **kwargs)


def _chol_to_raw(L: torch.Tensor) -> torch.Tensor:
    """Lower factors with a positive diagonal -> the unconstrained raw tensor (log of the diagonal)."""
    return torch.tril(L, -1) + torch.diag_embed(L.diagonal(dim1=-2, dim2=-1).log())


def _raw_to_chol(raw: torch.Tensor) -> torch.Tensor:
    """Inverse of :func:`_chol_to_raw`; any raw tensor gives a valid factor."""
    return torch.tril(raw, -1) + torch.diag_embed(raw.diagonal(dim1=-2, dim2=-1).exp())


def _normalise_quaternions(x: torch.Tensor, manifold: Manifold) -> torch.Tensor:
    parts = []
    for blk, s in zip(manifold.blocks, manifold.embed_slices):
        q = x[..., s]
        parts.append(q / q.norm(dim=-1, keepdim=True) if isinstance(blk, Quaternion) else q)
    return torch.cat(parts, -1)
