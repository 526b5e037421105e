"""Synthetic two-frame reaching skill: demonstrations with human-like variation and ground truth.

Frame 0 is the initial end-effector pose, frame 1 the object (goal) pose. A reach has three phases,
all defined relative to the frames: (1) min-jerk from the start to a pre-grasp pose given in the
object frame while the orientation turns (geodesically, min-jerk timing) to the grasp orientation,
(2) min-jerk approach to the grasp pose, (3) hold while the gripper closes (0 -> 1). Branches differ in
where the pre-grasp / grasp poses sit in the object frame ("top": from above, "side": along the
object's +x axis with the tool turned 90 degrees).

Human-like variation per demo: length ``T +- 5 %``, phase durations ``+- 15 %``, pre-grasp offset
``~ 1 cm``, grasp offset ``~ 2 mm``, smooth position noise (~2 mm) and orientation noise (~1 deg) that
vanish at the start (the first observation equals frame 0).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import torch

from gtn_torch.errors import GtnInputError
from gtn_torch.geometry.manifold import Manifold, robot_pose_manifold
from gtn_torch.geometry.pose import pose_apply
from gtn_torch.geometry.quaternion import quat_exp, quat_exp_map, quat_log_map, quat_multiply
from gtn_torch.skills.demos import SkillDemo
from gtn_torch.skills.spec import SkillSpec

__all__ = [
    "BRANCH_GEOMETRY",
    "ReachingDataset",
    "reaching_trajectory",
    "random_reaching_frames",
    "make_reaching_dataset",
]

_DOWN = [0.0, 1.0, 0.0, 0.0]  # tool z-axis pointing down (180 deg about x)
_SIDE = [math.cos(math.pi / 4), 0.0, math.sin(math.pi / 4), 0.0]  # tool z-axis along +x (90 deg about y)

# branch -> (pre-grasp position, grasp position, grasp orientation), all in the object frame.
BRANCH_GEOMETRY: dict[str, tuple[list[float], list[float], list[float]]] = {
    "top": ([0.0, 0.0, 0.15], [0.0, 0.0, 0.02], _DOWN),
    "side": ([-0.15, 0.0, 0.04], [-0.03, 0.0, 0.03], _SIDE),
    "front": ([0.0, -0.15, 0.04], [0.0, -0.03, 0.03], [0.5, 0.5, 0.5, -0.5]),
}


def _min_jerk(s: torch.Tensor) -> torch.Tensor:
    return 10 * s**3 - 15 * s**4 + 6 * s**5


def _smooth_noise(rng: np.random.Generator, T: int, dim: int, scale: float) -> torch.Tensor:
    """Gaussian-filtered white noise (T, dim) with std ~scale, zero at t = 0."""
    w = rng.standard_normal((T + 60, dim))
    k = np.exp(-0.5 * (np.arange(-30, 31) / 10.0) ** 2)
    k /= np.sqrt((k**2).sum())
    f = np.stack([np.convolve(w[:, i], k, mode="valid") for i in range(dim)], -1)[:T]
    window = np.sin(0.5 * np.pi * np.clip(np.arange(T) / (0.2 * T), 0, 1))  # 0 at the start
    return torch.as_tensor(scale * f * window[:, None], dtype=torch.float64)


def reaching_trajectory(
    frames: torch.Tensor,
    branch: str,
    T: int = 200,
    phases: tuple[float, float, float] = (0.5, 0.3, 0.2),
    pre_offset: torch.Tensor | None = None,
    grasp_offset: torch.Tensor | None = None,
) -> torch.Tensor:
    """Noise-free reach for frames (2, 7) = [start ee pose, object pose]; returns (T, 8) robot vectors.

    ``phases`` are the fractions of T spent in (reach pre-grasp, approach, close gripper).
    ``pre_offset`` / ``grasp_offset``: (3,) extra displacement of the pre-grasp / grasp point in the
    object frame.
    """
    if branch not in BRANCH_GEOMETRY:
        raise GtnInputError(f"branch: expected one of {sorted(BRANCH_GEOMETRY)}, got {branch!r}")
    frames = torch.as_tensor(frames, dtype=torch.float64)
    if frames.shape != (2, 7):
        raise GtnInputError(f"frames: expected (2, 7) [start pose, object pose], got {tuple(frames.shape)}")
    pre_l, grasp_l, q_l = (torch.tensor(v, dtype=torch.float64) for v in BRANCH_GEOMETRY[branch])
    if pre_offset is not None:
        pre_l = pre_l + pre_offset
    if grasp_offset is not None:
        grasp_l = grasp_l + grasp_offset
    start, obj = frames[0], frames[1]
    p_pre = pose_apply(obj, pre_l)
    p_grasp = pose_apply(obj, grasp_l)
    q_grasp = quat_multiply(obj[3:], q_l)
    q0 = start[3:]
    if (q0 * q_grasp).sum() < 0:  # continuous sign along the path
        q_grasp = -q_grasp
    n1 = max(int(round(phases[0] * T)), 2)
    n2 = max(int(round(phases[1] * T)), 2)
    n3 = T - n1 - n2
    if n3 < 1:
        raise GtnInputError(f"T = {T} too short for phases {phases}")
    s1 = _min_jerk(torch.linspace(0, 1, n1, dtype=torch.float64))[:, None]
    s2 = _min_jerk(torch.linspace(0, 1, n2 + 1, dtype=torch.float64)[1:])[:, None]
    pos = torch.cat(
        [start[:3] + s1 * (p_pre - start[:3]), p_pre + s2 * (p_grasp - p_pre), p_grasp.expand(n3, 3)]
    )
    v = quat_log_map(q0, q_grasp)
    quat = torch.cat([quat_exp_map(q0, s1 * v), q_grasp.expand(n2 + n3, 4)])
    n_close = max(n3 // 2, 1)
    s3 = ((torch.arange(T, dtype=torch.float64) - (n1 + n2 - 1)) / n_close).clamp(0.0, 1.0)
    g = _min_jerk(s3)[:, None]
    return torch.cat([pos, quat, g], -1)


def random_reaching_frames(rng: np.random.Generator) -> torch.Tensor:
    """(2, 7) random [start ee pose, object pose] in a Panda-like workspace."""
    p0 = rng.uniform([0.30, -0.30, 0.35], [0.55, 0.30, 0.55])
    tilt = rng.normal(0.0, 0.15, 2)
    yaw0 = rng.uniform(-0.6, 0.6)
    q0 = quat_multiply(
        quat_exp(torch.tensor([tilt[0], tilt[1], yaw0], dtype=torch.float64)),
        torch.tensor(_DOWN, dtype=torch.float64),
    )
    po = rng.uniform([0.40, -0.30, 0.02], [0.70, 0.30, 0.02])
    qo = quat_exp(torch.tensor([0.0, 0.0, rng.uniform(-1.2, 1.2)], dtype=torch.float64))
    return torch.stack(
        [
            torch.cat([torch.as_tensor(p0, dtype=torch.float64), q0]),
            torch.cat([torch.as_tensor(po, dtype=torch.float64), qo]),
        ]
    )


@dataclasses.dataclass
class ReachingDataset:
    """Demos and held-out ground truth of the synthetic reaching skill.

    Attributes:
        spec: SkillSpec ``reach`` with one object (``"object"``) and the requested branches.
        manifold: ``robot_pose_manifold()``.
        demos: the training SkillDemos (observations (T_n, 8), frames (2, 7)).
        test_frames: held-out (2, 7) frame pairs; test_branches: their branch labels;
        test_trajectories: noise-free (T, 8) reaches for them (nominal timing).
    """

    spec: SkillSpec
    manifold: Manifold
    demos: list[SkillDemo]
    test_frames: list[torch.Tensor]
    test_branches: list[str]
    test_trajectories: list[torch.Tensor]


def make_reaching_dataset(
    n_demos: int = 6,
    n_test: int = 4,
    T: int = 200,
    branches: tuple[str, ...] = ("top", "side"),
    components_per_branch: int = 6,
    seed: int = 0,
    variation: float = 1.0,
    dt: float = 0.01,
) -> ReachingDataset:
    """Seeded synthetic reaching data; demos are assigned to branches round-robin.

    ``variation`` scales every human-like perturbation (0 gives noise-free demos with nominal timing).
    """
    for b in branches:
        if b not in BRANCH_GEOMETRY:
            raise GtnInputError(f"branches: {b!r} is not one of {sorted(BRANCH_GEOMETRY)}")
    if n_demos < len(branches):
        raise GtnInputError(f"n_demos: need at least one demo per branch ({len(branches)}), got {n_demos}")
    rng = np.random.default_rng(seed)
    spec = SkillSpec(
        name="reach",
        objects=("object",),
        branches=tuple(branches),
        components_per_branch=components_per_branch,
    )
    demos = []
    for i in range(n_demos):
        branch = branches[i % len(branches)]
        frames = random_reaching_frames(rng)
        Tn = int(round(T * (1.0 + variation * rng.uniform(-0.05, 0.05))))
        ph = np.array([0.5, 0.3, 0.2]) * (1.0 + variation * rng.uniform(-0.15, 0.15, 3))
        ph = tuple(ph / ph.sum())
        traj = reaching_trajectory(
            frames,
            branch,
            Tn,
            ph,
            pre_offset=torch.as_tensor(variation * rng.normal(0, 0.01, 3), dtype=torch.float64),
            grasp_offset=torch.as_tensor(variation * rng.normal(0, 0.002, 3), dtype=torch.float64),
        )
        traj[:, :3] += _smooth_noise(rng, Tn, 3, 0.002 * variation)
        rot_noise = _smooth_noise(rng, Tn, 3, math.radians(1.0) * variation)
        q = quat_multiply(traj[:, 3:7], quat_exp(rot_noise))
        traj[:, 3:7] = q / q.norm(dim=-1, keepdim=True)
        demos.append(SkillDemo(observations=traj, frames=frames, branch=branch, dt=dt))
    test_frames, test_branches, test_traj = [], [], []
    for i in range(n_test):
        frames = random_reaching_frames(rng)
        branch = branches[i % len(branches)]
        test_frames.append(frames)
        test_branches.append(branch)
        test_traj.append(reaching_trajectory(frames, branch, T))
    return ReachingDataset(spec, robot_pose_manifold(), demos, test_frames, test_branches, test_traj)
