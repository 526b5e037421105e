"""Pose maths shared by the cells (numpy), and ``State`` construction from numpy poses.

Poses are numpy ``(7,)`` arrays ``[x, y, z, qw, qx, qy, qz]`` here (the scripted expert is numpy);
``State`` tensors are converted at the boundary. Quaternion maths uses ``scipy.spatial.transform``
with ``scalar_first=True`` (wxyz, the project's convention).

The tool frame (``ee_site``) of both tools points its z axis out of the tool; at the robot's home the
tool points down with its x axis along world +y and its y axis (the finger axis) along world +x, i.e.
quaternion ``(0, 1, 1, 0)/sqrt(2)``. ``tool_down(yaw)`` is that orientation turned by ``yaw`` about the
world z axis (the finger axis then has heading ``yaw``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import torch
from scipy.spatial.transform import Rotation

from gtn_torch.state import State


def rot(q: np.ndarray) -> Rotation:
    """scipy Rotation of a wxyz quaternion (4,)."""
    return Rotation.from_quat(np.asarray(q, dtype=np.float64), scalar_first=True)


def quat(r: Rotation) -> np.ndarray:
    """(4,) wxyz quaternion of a scipy Rotation, sign canonical (w >= 0)."""
    q = r.as_quat(scalar_first=True)
    return q if q[0] >= 0 else -q


def pose(p: Sequence[float], r: Rotation) -> np.ndarray:
    """(7,) pose from a position (3,) and a Rotation."""
    return np.concatenate([np.asarray(p, dtype=np.float64), quat(r)])


def compose(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a ∘ b`` for poses (7,): the pose ``b`` expressed in ``a``'s frame, mapped to ``a``'s parent."""
    ra = rot(a[3:])
    return pose(a[:3] + ra.apply(b[:3]), ra * rot(b[3:]))


def inverse(a: np.ndarray) -> np.ndarray:
    """Inverse of a pose (7,)."""
    ri = rot(a[3:]).inv()
    return pose(-ri.apply(a[:3]), ri)


def relative(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a^-1 ∘ b``: pose ``b`` in the frame of ``a``."""
    return compose(inverse(a), b)


HOME_TOOL = Rotation.from_matrix(np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]]))


def tool_down(yaw: float = 0.0) -> Rotation:
    """Tool pointing down (-z world), finger axis (tool y) at heading ``yaw`` (rad) from world x."""
    return Rotation.from_euler("z", yaw) * HOME_TOOL


def axis_world(q: np.ndarray, axis: int) -> np.ndarray:
    """(3,) world direction of the body's local ``axis`` (0, 1, 2 = x, y, z)."""
    e = np.zeros(3)
    e[axis] = 1.0
    return rot(q).apply(e)


def yaw_of(r: Rotation, axis: int = 0) -> float:
    """Heading (rad) of the local ``axis`` projected on the world xy plane."""
    v = r.apply(np.eye(3)[axis])
    return math.atan2(v[1], v[0])


def wrap(angle: float, period: float = 2 * math.pi) -> float:
    """``angle`` wrapped into ``[-period/2, period/2)``."""
    return (angle + period / 2) % period - period / 2


def to_np(t: torch.Tensor) -> np.ndarray:
    """A float64 numpy copy of a tensor (any shape)."""
    return t.detach().cpu().numpy().astype(np.float64)


def state_from(
    ee_pose: np.ndarray,
    gripper: float,
    objects: Mapping[str, np.ndarray],
    facts: Mapping[str, Any] | None = None,
) -> State:
    """A ``State`` from numpy poses."""
    return State(
        ee_pose=torch.tensor(ee_pose, dtype=torch.float64),
        gripper=gripper,
        objects={k: torch.tensor(v, dtype=torch.float64) for k, v in objects.items()},
        facts=dict(facts or {}),
    )
