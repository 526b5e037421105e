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
from gtn_torch.geometry.quaternion import quat_angle

Fact = bool | int | float | str


GRIPPER_TOL = 1e-6  # float noise of a clamped actuator reading; anything further out is an error


def _as_pose(value, name: str) -> torch.Tensor:
    try:
        pose = torch.as_tensor(value, dtype=torch.float64).detach().clone()
    except (TypeError, ValueError, RuntimeError) as err:
        raise GtnInputError(
            f"{name}: expected a pose of 7 numbers [x, y, z, qw, qx, qy, qz], got {value!r:.80} ({err})"
        ) from None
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
        gripper: scalar in [0, 1]; 0 open / suction off, 1 closed / suction on (a value further than
            ``GRIPPER_TOL`` outside is refused; float noise within it is clipped).
        objects: object name -> (7,) pose in the world frame.
        facts: discrete facts reported by perception, e.g. ``{"inspection_ok": True}``.
    """

    ee_pose: torch.Tensor
    gripper: float = 0.0
    objects: dict[str, torch.Tensor] = dataclasses.field(default_factory=dict)
    facts: dict[str, Fact] = dataclasses.field(default_factory=dict)

    def __post_init__(self) -> None:
        self.ee_pose = _as_pose(self.ee_pose, "State.ee_pose")
        try:
            if isinstance(self.gripper, str | bytes):
                raise TypeError
            g = float(self.gripper)
        except (TypeError, ValueError, RuntimeError):
            raise GtnInputError(f"State.gripper: expected a number in [0, 1], got {self.gripper!r:.80}") from None
        if not math.isfinite(g):
            raise GtnInputError(f"State.gripper must be finite, got {g}")
        if not -GRIPPER_TOL <= g <= 1.0 + GRIPPER_TOL:
            raise GtnInputError(f"State.gripper: expected a value in [0, 1] (0 open, 1 closed), got {g}")
        self.gripper = min(max(g, 0.0), 1.0)
        if not isinstance(self.objects, Mapping):
            raise GtnInputError(
                f"State.objects: expected a mapping name -> (7,) pose, got {type(self.objects).__name__}"
            )
        self.objects = {str(k): _as_pose(v, f"State.objects[{k!r}]") for k, v in self.objects.items()}
        if not isinstance(self.facts, Mapping):
            raise GtnInputError(f"State.facts: expected a mapping name -> value, got {type(self.facts).__name__}")
        self.facts = dict(self.facts)

    def object_pose(self, name: str) -> torch.Tensor:
        try:
            return self.objects[name]
        except KeyError:
            raise GtnInputError(f"state has no object {name!r}; it has {sorted(self.objects)}") from None

    def same_scene(self, other: State, position_tol: float, rotation_tol: float, gripper: bool = True) -> bool:
        """Whether ``other`` shows the same scene: the same facts, the gripper on the same side of
        half-closed (unless ``gripper=False``), and every object within ``position_tol`` (m) and
        ``rotation_tol`` (rad) of its pose here. The arm's pose is not compared: a skill that failed leaves
        the objects, not the hand, where they were."""
        if self.facts != other.facts or self.objects.keys() != other.objects.keys():
            return False
        if gripper and (self.gripper > 0.5) != (other.gripper > 0.5):
            return False
        if not self.objects:
            return True
        names = sorted(self.objects)
        a = torch.stack([self.objects[n] for n in names])
        b = torch.stack([other.objects[n] for n in names])
        near = (a[:, :3] - b[:, :3]).norm(dim=-1) <= position_tol
        return bool((near & (quat_angle(a[:, 3:], b[:, 3:]) <= rotation_tol)).all())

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
        if not isinstance(data, Mapping):
            raise GtnInputError(f"state dict: expected a mapping with 'ee_pose', got {type(data).__name__}")
        try:
            return cls(
                ee_pose=data["ee_pose"],
                gripper=data.get("gripper", 0.0),
                objects=data.get("objects", {}),
                facts=data.get("facts", {}),
            )
        except KeyError as err:
            raise GtnInputError(f"state dict is missing field {err.args[0]!r}") from None
