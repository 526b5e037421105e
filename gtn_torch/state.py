"""The task state shared by backends, features, operators and the coordinator.

A state ``s = (r, {p_o}, facts)``: end-effector pose ``r`` with gripper value, one pose per object
and the discrete facts that perception reports (an inspection verdict, which face a barcode is on).
Poses are ``[x, y, z, qw, qx, qy, qz]`` (metres, unit wxyz quaternion), float64.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping

import torch

from gtn_torch.errors import GtnInputError

Fact = bool | int | float | str


def _as_pose(value, name: str) -> torch.Tensor:
    pose = torch.as_tensor(value, dtype=torch.float64).detach().clone()
    if pose.shape != (7,):
        raise GtnInputError(f"{name}: expected a pose of shape (7,) [x, y, z, qw, qx, qy, qz], got {tuple(pose.shape)}")
    if not torch.isfinite(pose).all():
        raise GtnInputError(f"{name}: pose has non-finite values: {pose.tolist()}")
    norm = pose[3:].norm().item()
    if abs(norm - 1.0) > 1e-3:
        raise GtnInputError(f"{name}: quaternion must be unit norm (wxyz), got norm {norm:.6f}")
    pose[3:] = pose[3:] / norm
    return pose


@dataclasses.dataclass
class State:
    """One observed state of the cell.

    Attributes:
        ee_pose: (7,) end-effector pose in the world frame.
        gripper: scalar in [0, 1]; 0 open / suction off, 1 closed / suction on.
        objects: object name -> (7,) pose in the world frame.
        facts: discrete facts reported by perception, e.g. ``{"inspection_ok": True}``.
    """

    ee_pose: torch.Tensor
    gripper: float = 0.0
    objects: dict[str, torch.Tensor] = dataclasses.field(default_factory=dict)
    facts: dict[str, Fact] = dataclasses.field(default_factory=dict)

    def __post_init__(self) -> None:
        self.ee_pose = _as_pose(self.ee_pose, "State.ee_pose")
        self.gripper = float(self.gripper)
        if not math.isfinite(self.gripper):
            raise GtnInputError(f"State.gripper must be finite, got {self.gripper}")
        self.objects = {str(k): _as_pose(v, f"State.objects[{k!r}]") for k, v in self.objects.items()}
        self.facts = dict(self.facts)

    def object_pose(self, name: str) -> torch.Tensor:
        try:
            return self.objects[name]
        except KeyError:
            raise GtnInputError(f"state has no object {name!r}; it has {sorted(self.objects)}") from None

    def robot_vector(self) -> torch.Tensor:
        """(8,) ``[x, y, z, qw, qx, qy, qz, gripper]``: the skill models' observation of the robot."""
        return torch.cat([self.ee_pose, torch.tensor([self.gripper], dtype=torch.float64)])

    def to_dict(self) -> dict:
        """JSON-serialisable form (lists of floats)."""
        return {
            "ee_pose": self.ee_pose.tolist(),
            "gripper": self.gripper,
            "objects": {k: v.tolist() for k, v in self.objects.items()},
            "facts": dict(self.facts),
        }

    @classmethod
    def from_dict(cls, data: Mapping) -> State:
        try:
            return cls(
                ee_pose=data["ee_pose"],
                gripper=data.get("gripper", 0.0),
                objects=dict(data.get("objects", {})),
                facts=dict(data.get("facts", {})),
            )
        except KeyError as err:
            raise GtnInputError(f"state dict is missing field {err.args[0]!r}") from None
