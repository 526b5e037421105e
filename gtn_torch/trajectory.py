"""The Cartesian reference a skill retrieval hands to the low-level controller (a core type).

It lives here, below both ``gtn_torch.skills`` (which produces it) and ``gtn_torch.backends`` (which
executes it), so the skill layer does not import the robot layer; ``gtn_torch.backends.base`` re-exports it.
"""

from __future__ import annotations

import dataclasses

import torch

from gtn_torch.errors import GtnInputError

__all__ = ["ReferenceTrajectory"]


@dataclasses.dataclass
class ReferenceTrajectory:
    """A Cartesian reference for the low-level controller.

    Attributes:
        times: (T,) seconds from the start of the execution, increasing.
        poses: (T, 7) end-effector poses ``[x, y, z, qw, qx, qy, qz]`` in the world frame.
        gripper: (T,) gripper command in [0, 1] (0 open / suction off, 1 closed / suction on).
    """

    times: torch.Tensor
    poses: torch.Tensor
    gripper: torch.Tensor

    def __post_init__(self) -> None:
        T = self.times.shape[0]
        if self.times.ndim != 1 or self.poses.shape != (T, 7) or self.gripper.shape != (T,):
            raise GtnInputError(
                "ReferenceTrajectory: expected times (T,), poses (T, 7), gripper (T,); got "
                f"{tuple(self.times.shape)}, {tuple(self.poses.shape)}, {tuple(self.gripper.shape)}"
            )
        for name in ("times", "poses", "gripper"):
            if not torch.isfinite(getattr(self, name)).all():
                raise GtnInputError(f"ReferenceTrajectory.{name} has non-finite values")
