"""Demonstrations of a skill for the TP-HSMM: observations in the world frame plus the task frames."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import torch

from gtn_torch.errors import GtnInputError
from gtn_torch.geometry.frames import Frames
from gtn_torch.geometry.manifold import Manifold
from gtn_torch.geometry.pose import validate_pose
from gtn_torch.skills.spec import SkillSpec
from gtn_torch.state import State

__all__ = ["SkillDemo", "validate_demos", "demo_from_states", "frames_from_state", "MIN_DEMOS_PER_BRANCH"]

# A branch's chain can be learned from a single demonstration (covariances then come from the
# within-segment spread plus the regularisation); fewer than this is an error.
MIN_DEMOS_PER_BRANCH = 1


@dataclasses.dataclass
class SkillDemo:
    """One demonstration (or execution) of a skill.

    Attributes:
        observations: (T, E) states in the world frame, E = manifold.embed_dim (for the robot-pose
            manifold: ``[x, y, z, qw, qx, qy, qz, gripper]`` per step, i.e. ``State.robot_vector()``).
        frames: the P task frames taken from the initial state, either poses (P, 7) or a ``Frames``.
        branch: the branch label (one of the skill's branches).
        dt: seconds per step (> 0); durations of the model are counted in steps of this length.
    """

    observations: torch.Tensor
    frames: torch.Tensor | Frames
    branch: str
    dt: float = 0.01

    def __post_init__(self) -> None:
        obs = torch.as_tensor(self.observations, dtype=torch.float64)
        if obs.ndim != 2 or obs.shape[0] < 1:
            raise GtnInputError(
                f"SkillDemo.observations: expected shape (T, E) with T >= 1, got {tuple(obs.shape)}"
            )
        if not torch.isfinite(obs).all():
            bad = (~torch.isfinite(obs)).any(-1).nonzero().flatten()
            raise GtnInputError(
                f"SkillDemo.observations: non-finite values (NaN/inf) at steps {bad[:5].tolist()}"
            )
        self.observations = obs
        if isinstance(self.frames, Frames):
            if self.frames.batch_shape != ():
                raise GtnInputError(
                    f"SkillDemo.frames: expected P frames without batch dims, got batch shape "
                    f"{tuple(self.frames.batch_shape)}"
                )
        else:
            f = torch.as_tensor(self.frames, dtype=torch.float64)
            if f.ndim != 2 or f.shape[-1] != 7:
                raise GtnInputError(
                    f"SkillDemo.frames: expected poses of shape (P, 7) or a Frames object, got "
                    f"{tuple(f.shape)}"
                )
            self.frames = validate_pose(f, "SkillDemo.frames")
        if not isinstance(self.branch, str) or not self.branch:
            raise GtnInputError(f"SkillDemo.branch: expected a non-empty branch name, got {self.branch!r}")
        self.dt = float(self.dt)
        if not (math.isfinite(self.dt) and self.dt > 0):
            raise GtnInputError(f"SkillDemo.dt: expected a positive number of seconds, got {self.dt}")

    @property
    def n_steps(self) -> int:
        return self.observations.shape[0]

    @property
    def n_frames(self) -> int:
        return self.frames.n_frames if isinstance(self.frames, Frames) else self.frames.shape[0]

    def frames_for(self, manifold: Manifold) -> Frames:
        """The frames as a ``Frames`` object for ``manifold`` (built from the poses if given as poses)."""
        if isinstance(self.frames, Frames):
            if self.frames.manifold != manifold:
                raise GtnInputError(
                    f"SkillDemo.frames: built for manifold {self.frames.manifold!r}, the model uses "
                    f"{manifold!r}"
                )
            return self.frames
        return Frames.from_poses(self.frames, manifold)


def validate_demos(
    demos: Sequence[SkillDemo], spec: SkillSpec, manifold: Manifold, min_steps: int = 1
) -> tuple[list[torch.Tensor], Frames]:
    """Check a set of demonstrations against a skill and a manifold.

    Checks: every item is a SkillDemo; E = manifold.embed_dim; unit quaternions (renormalised within
    1e-3); P = spec.n_frames; the branch is one of spec.branches; at least ``MIN_DEMOS_PER_BRANCH``
    demos per branch; at least ``min_steps`` steps per demo; one common dt.

    Returns:
        observations (list of (T_n, E), quaternions renormalised) and frames (one ``Frames`` of batch
        shape (N,) holding every demo's P frames).
    """
    if isinstance(demos, SkillDemo) or not isinstance(demos, Sequence) or not demos:
        raise GtnInputError(f"demos: expected a non-empty sequence of SkillDemo, got {type(demos).__name__}")
    counts = dict.fromkeys(spec.branches, 0)
    for i, d in enumerate(demos):
        if not isinstance(d, SkillDemo):
            raise GtnInputError(f"demos[{i}]: expected a SkillDemo, got {type(d).__name__}")
        if d.branch not in counts:
            raise GtnInputError(
                f"demos[{i}]: unknown branch {d.branch!r} for skill {spec.name!r}; its branches are "
                f"{list(spec.branches)}"
            )
        counts[d.branch] += 1
        if d.observations.shape[1] != manifold.embed_dim:
            raise GtnInputError(
                f"demos[{i}].observations: expected shape (T, {manifold.embed_dim}) for manifold "
                f"{manifold.describe()}, got {tuple(d.observations.shape)}"
            )
        if d.n_steps < min_steps:
            raise GtnInputError(
                f"demos[{i}].observations: needs at least {min_steps} steps (one per component of "
                f"the branch chain), "
                f"got {d.n_steps}"
            )
        if d.n_frames != spec.n_frames:
            raise GtnInputError(
                f"demos[{i}].frames: skill {spec.name!r} has {spec.n_frames} frames (start pose + "
                f"{list(spec.objects)}), "
                f"got {d.n_frames}"
            )
        if abs(d.dt - demos[0].dt) > 1e-9 * demos[0].dt:
            raise GtnInputError(
                f"demos[{i}].dt: all demos of a skill need one dt; got {d.dt} and {demos[0].dt}"
            )
    short = {b: c for b, c in counts.items() if c < MIN_DEMOS_PER_BRANCH}
    if short:
        raise GtnInputError(
            f"skill {spec.name!r}: every branch needs at least {MIN_DEMOS_PER_BRANCH} demonstration(s); "
            f"branches {sorted(short)} have {[short[b] for b in sorted(short)]}"
        )
    # Numeric checks on all demos at once (one pass instead of one per demo); on failure, find the demo.
    try:
        allobs = manifold.validate(torch.cat([d.observations for d in demos]), name="demos observations")
    except GtnInputError:
        for i, d in enumerate(demos):
            manifold.validate(d.observations, name=f"demos[{i}].observations")
        raise
    obs = list(allobs.split([d.n_steps for d in demos]))
    if all(isinstance(d.frames, torch.Tensor) for d in demos):
        frames = Frames.from_poses(torch.stack([d.frames for d in demos]), manifold)
    else:
        frames = Frames.stack([d.frames_for(manifold) for d in demos])
    return obs, frames


def frames_from_state(state: State, spec: SkillSpec, goal: State | None = None) -> torch.Tensor:
    """(P, 7) frame poses of a skill in a state: the end-effector pose, the poses of ``spec.objects``,
    then the goal poses of ``spec.goal_objects`` (which need ``goal``)."""
    poses = [state.ee_pose] + [state.object_pose(o) for o in spec.objects]
    if spec.goal_objects:
        if goal is None:
            raise GtnInputError(f"skill {spec.name!r} has goal frames {list(spec.goal_objects)}: it needs the goal")
        poses += [goal.object_pose(o) for o in spec.goal_objects]
    return torch.stack(poses)


def demo_from_states(
    states: Sequence[State], spec: SkillSpec, branch: str, dt: float, goal: State | None = None
) -> SkillDemo:
    """A SkillDemo from a recorded state sequence: frames from ``states[0]``, observations
    ``robot_vector()``.
    """
    if not states:
        raise GtnInputError("states: expected a non-empty sequence of State")
    spec.branch_index(branch)
    obs = torch.stack([s.robot_vector() for s in states])
    return SkillDemo(observations=obs, frames=frames_from_state(states[0], spec, goal), branch=branch, dt=dt)
