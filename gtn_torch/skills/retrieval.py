"""Skill retrieval: skill model + branch + new frames + start state -> reference trajectory.

The path (algorithm.md §6):

1. the branch's components as world Gaussians for the new frames (product over frames, on R^3 x S^3);
2. the branch-restricted explicit-duration Viterbi with only the start (optionally the goal) observed
   gives the component sequence ``k_1..k_T``;
3. the Gaussian sequence ``N(mu_{k_t}, Sigma_{k_t})`` is expressed in one tangent space — at the start
   observation ``x_0`` (positions relative to it, orientation as a rotation vector in the body
   convention, first-order covariance transport ``J Sigma J^T``) — and tracked by finite-horizon LQR
   with a double integrator per tangent coordinate;
4. the LQR states are mapped back with ``Exp_{x_0}`` into poses and a gripper command.

One tangent space is exact for positions and the gripper and first-order for orientations; skills turn
the hand by well under 180 degrees from its start, where ``Log_{x_0}`` is smooth.
"""

from __future__ import annotations

import dataclasses
import math

import torch

from gtn_torch.control.lqr import track_gaussians
from gtn_torch.errors import GtnInputError
from gtn_torch.geometry.frames import Frames
from gtn_torch.geometry.manifold import Quaternion
from gtn_torch.skills.tp_hsmm import TPHSMM, require_float64
from gtn_torch.skills.viterbi import endpoint_log_obs, hsmm_viterbi, left_to_right_chain
from gtn_torch.trajectory import ReferenceTrajectory


@dataclasses.dataclass
class Retrieval:
    """A retrieved skill execution.

    Attributes:
        reference: the low-level controller's reference (times, poses (T, 7), gripper (T,)); None when the
            model's manifold is not the robot layout ``[position(3), quaternion, gripper(1)]``.
        observations: (T, E) the reference on the model's manifold (E = 8 for pose + gripper).
        components: (T,) component index per step (Viterbi).
        mu: (K, E) world means of the branch's components; Sigma: (K, d, d) tangent covariances.
    """

    reference: ReferenceTrajectory | None
    observations: torch.Tensor
    components: torch.Tensor
    mu: torch.Tensor
    Sigma: torch.Tensor


def retrieve(
    model: TPHSMM,
    branch: str | int,
    frames: Frames | torch.Tensor,
    start: torch.Tensor,
    goal: torch.Tensor | None = None,
    n_steps: int | None = None,
    control_cost: float = 1e-5,
    duration_sigmas: float = 4.0,
    crisp_gripper: bool = True,
    vel_weight: float = 0.0,
    rotation_control_cost: float | None = None,
    goal_std: float = 1e-4,
    components: torch.Tensor | None = None,
) -> Retrieval:
    """Retrieve one execution of ``branch`` of ``model`` in the situation given by ``frames``.

    Args:
        model: a learned skill model on a manifold with at most one quaternion block.
        branch: branch name or index.
        frames: the skill's P frames in the new situation (poses (P, 7) or ``Frames``).
        start: (E,) observation at the start (for the robot: ``State.robot_vector()``).
        goal: optional (E,) observation the execution should end at: it weighs in the Viterbi's last step and
            the LQR targets of the last component (where the demos ended) become its product with
            ``N(goal, goal_std^2 I)`` (in the tangent space at the start), so the reference ends at the goal.
        n_steps: length of the reference in model steps (``model.dt_s`` each); default: the sum of the
            branch's mean durations.
        control_cost: LQR weight on squared accelerations (tangent units per s^2); smaller tracks the
            Gaussians more tightly.
        duration_sigmas: the Viterbi's longest duration per component is ``mean + this * std``.
        crisp_gripper: True (default): the gripper command is open/closed by the mean gripper value of
            the component the Viterbi is in (so it switches at the step the chain enters the component
            where the demos switched), instead of the LQR-smoothed value that lags the switch and passes
            slowly through half-open (a suction cup then grips or releases at an arbitrary moment).
            Only for the robot manifold's last (gripper) coordinate.
        vel_weight: LQR weight on squared tangent velocities (per s^2 of tangent units); > 0 damps the
            reference between components (it stops where the demos dwelt instead of rushing between the
            means).
        rotation_control_cost: control cost of the orientation coordinates (rad / s^2); default
            ``control_cost``. The LQR has one scalar control cost, so the orientation coordinates are
            scaled by ``sqrt(rotation_control_cost / control_cost)`` before tracking (which leaves the
            tracking cost unchanged and multiplies their control cost by the ratio) and scaled back after.
        goal_std: standard deviation (tangent units: m, rad, gripper) of the goal constraint; > 0.
        components: optional (T,) long component sequence to use instead of the Viterbi's (e.g. a path held
            fixed while fine-tuning); its length sets ``n_steps``.

    Works on any manifold of the model (differentiable in ``model.mu``, ``model.raw_chol`` and the frame poses;
    the Viterbi path is discrete and carries no gradient). Only the robot layout gets a ``reference``.

    Returns:
        :class:`Retrieval`.
    """
    require_float64(model, "retrieve")
    manifold = model.manifold
    if not (isinstance(goal_std, (int, float)) and goal_std > 0):
        raise GtnInputError(f"goal_std: expected a float > 0, got {goal_std!r}")
    start = manifold.validate(torch.as_tensor(start, dtype=torch.float64), name="start").to(model.device)
    if start.shape != (manifold.embed_dim,):
        raise GtnInputError(f"start: expected shape ({manifold.embed_dim},), got {tuple(start.shape)}")
    b = model.branch_index(branch)
    mu, Sigma = model.world_gaussians(frames, b)  # (K, E), (K, d, d)
    K = mu.shape[0]
    dur_mean, dur_std = model.duration_mean(b), model.duration_std(b)
    if components is not None:
        components = torch.as_tensor(components, device=mu.device)
        if components.ndim != 1 or components.dtype != torch.long or not bool(
            ((components >= 0) & (components < K)).all()
        ):
            raise GtnInputError(f"components: expected a (T,) long tensor of indices in [0, {K}), got {components!r}")
        n_steps = components.shape[0]
    T = int(n_steps) if n_steps is not None else max(K, int(round(float(dur_mean.sum()))))
    d_max = max(int(math.ceil(float((dur_mean + duration_sigmas * dur_std).max()))), math.ceil(T / K))
    if T < K:
        raise GtnInputError(f"n_steps: expected at least {K} steps (one per component), got {T}")

    # Log-likelihood of the observed endpoints under each component (the Viterbi's b~ at t=1 and t=T).
    u_start = manifold.log(mu, start.expand_as(mu))
    chol = torch.linalg.cholesky(Sigma)
    log_start = _gaussian_logpdf(u_start, chol)
    log_goal = None
    if goal is not None:
        goal = manifold.validate(torch.as_tensor(goal, dtype=torch.float64), name="goal").to(model.device)
        if goal.shape != (manifold.embed_dim,):
            raise GtnInputError(f"goal: expected shape ({manifold.embed_dim},), got {tuple(goal.shape)}")
        log_goal = _gaussian_logpdf(manifold.log(mu, goal.expand_as(mu)), chol)
    if components is None:
        log_obs = endpoint_log_obs(T, log_start, log_goal)
        log_init, log_trans, log_final = left_to_right_chain(K)
        log_dur = model.log_duration_pmf(b, d_max)
        components, _ = hsmm_viterbi(log_obs, log_init, log_trans, log_dur, log_final)

    # The Gaussian sequence in the tangent space at the start, then LQR.
    u_k, J = manifold.log_with_jacobian(start.expand_as(mu), mu)  # (K, d), (K, d, d)
    S_k = J @ Sigma @ J.transpose(-1, -2)
    S_k = 0.5 * (S_k + S_k.transpose(-1, -2))
    d = u_k.shape[-1]
    scale = torch.ones(d, dtype=u_k.dtype, device=u_k.device)
    if rotation_control_cost is not None:
        if not (rotation_control_cost > 0 and control_cost > 0):
            raise GtnInputError(
                f"rotation_control_cost: expected > 0 (with control_cost > 0), got {rotation_control_cost!r}"
            )
        for blk, sl in zip(manifold.blocks, manifold.tangent_slices):
            if isinstance(blk, Quaternion):
                scale[sl] = math.sqrt(rotation_control_cost / control_cost)
    u_s = (u_k * scale)[components]  # (T, d)
    S_s = (S_k * scale[:, None] * scale[None, :])[components]  # (T, d, d)
    if goal is not None:
        # the last component (where the demos ended) becomes its product with the goal Gaussian
        u_s, S_s = _condition_on_goal(
            u_s, S_s, components == K - 1, manifold.log(start, goal) * scale, goal_std**2 * scale**2
        )
    solution = track_gaussians(u_s, S_s, torch.zeros_like(u_k[0]), model.dt_s, control_cost, vel_weight=vel_weight)
    tangent = solution.x[:, :d] / scale
    observations = manifold.exp(start.expand(T, -1), tangent)
    robot = _is_robot_layout(manifold)
    if crisp_gripper and robot:
        observations = torch.cat([observations[:, :7], (mu[components, 7:8] > 0.5).to(observations.dtype)], -1)
    reference = _to_reference(observations, model.dt_s) if robot else None
    return Retrieval(reference, observations, components, mu, Sigma)


def _gaussian_logpdf(u: torch.Tensor, chol: torch.Tensor) -> torch.Tensor:
    """log N(u | 0, L L^T); u: (..., d), chol: (..., d, d) -> (...)."""
    z = torch.linalg.solve_triangular(chol, u[..., None], upper=False)[..., 0]
    half_logdet = torch.log(torch.diagonal(chol, dim1=-2, dim2=-1)).sum(-1)
    return -0.5 * (z**2).sum(-1) - half_logdet - 0.5 * u.shape[-1] * math.log(2 * math.pi)


def _condition_on_goal(u, S, where, goal_u, goal_var):
    """The Gaussian sequence u (T, d), S (T, d, d) with the steps ``where`` (T,) multiplied by
    N(goal_u, diag(goal_var)) (information form)."""
    P = torch.cholesky_inverse(torch.linalg.cholesky(S[where]))  # (n, d, d)
    Pg = torch.diag(1.0 / goal_var)
    Sc = torch.cholesky_inverse(torch.linalg.cholesky(P + Pg))
    uc = (Sc @ (P @ u[where][..., None] + (Pg @ goal_u)[:, None]))[..., 0]
    Sc = 0.5 * (Sc + Sc.transpose(-1, -2))
    w = where[:, None]
    return torch.where(w, 0.0, u).index_put((where,), uc), torch.where(w[..., None], 0.0, S).index_put((where,), Sc)


def _is_robot_layout(manifold) -> bool:
    """[position(3), quaternion, gripper(1)]: the layout of ``State.robot_vector()``."""
    b = manifold.blocks
    return (
        len(b) == 3 and getattr(b[0], "position", False) and isinstance(b[1], Quaternion) and b[2].embed_dim == 1
        and not isinstance(b[2], Quaternion)
    )


def _to_reference(observations: torch.Tensor, dt: float) -> ReferenceTrajectory:
    """Robot observations (T, 8) ``[pos, quat, gripper]`` -> a controller reference."""
    T = observations.shape[0]
    times = torch.arange(T, dtype=torch.float64, device=observations.device) * dt
    return ReferenceTrajectory(times, observations[:, :7].clone(), observations[:, 7].clamp(0.0, 1.0))
