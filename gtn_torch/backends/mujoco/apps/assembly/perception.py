"""What the assembly cell sees: how the cap lies, where it is, how it is held, and the facts it reports.

Poses are numpy (7,) ``[x, y, z, qw, qx, qy, qz]``; functions of a ``State`` convert at the boundary.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from gtn_torch.backends.base import TaskInstance
from gtn_torch.backends.mujoco.apps.assembly.scene import (
    EDGE_Y,
    PALLET_POS,
    PEG_POS,
    PLATFORM_CENTER,
    PLATFORM_HALF,
    PLATFORM_TOP,
)
from gtn_torch.backends.mujoco.apps.poses import axis_world, rot, to_np, wrap, yaw_of
from gtn_torch.state import State

#: the facts ``perceive`` reports, for feature encoders.
FACT_SCHEMA: dict[str, Any] = {
    "inspection_ok": "bool",
    "cap_orientation": ["standing", "lying", "upside_down", "tilted"],
}


def cap_axis(cap_pose: np.ndarray) -> np.ndarray:
    """(3,) world direction of the cap's axis (from the opening to the top plate)."""
    return axis_world(cap_pose[3:], 2)


def cap_orientation(cap_pose: np.ndarray) -> str:
    """Classify the cap: "standing" (axis within 15 deg of up), "lying" (within 20 deg of horizontal),
    "upside_down" or "tilted"."""
    az = cap_axis(cap_pose)[2]
    if az > math.cos(math.radians(15)):
        return "standing"
    if az < -math.cos(math.radians(15)):
        return "upside_down"
    if abs(az) < math.sin(math.radians(20)):
        return "lying"
    return "tilted"


def square_yaw(cap_pose: np.ndarray) -> float:
    """Yaw of a standing cap modulo 90 deg, in [-45, 45) deg."""
    return wrap(yaw_of(rot(cap_pose[3:]), 0), math.pi / 2)


def on_platform(p: np.ndarray) -> bool:
    """Whether the point ``p`` (3,) is on the platform (above its top, within the cap's height)."""
    d = np.abs(p[:2] - PLATFORM_CENTER)
    return bool(np.all(d < PLATFORM_HALF) and PLATFORM_TOP < p[2] < PLATFORM_TOP + 0.045)


def at_boundary(cap_pose: np.ndarray, yaw_tol: float = math.radians(12)) -> bool:
    """Standing cap close enough to the -y edge (and square to it) for the side grasp."""
    y = cap_pose[1]
    return bool(
        cap_orientation(cap_pose) == "standing"
        and on_platform(cap_pose[:3])
        and EDGE_Y + 0.010 <= y <= EDGE_Y + 0.032
        and abs(square_yaw(cap_pose)) < yaw_tol
        and 0.49 < cap_pose[0] < 0.61
    )


def held(state: State) -> bool:
    """Gripper closed on the cap (the cap within 35 mm of the TCP)."""
    cap = to_np(state.object_pose("cap"))
    return bool(state.gripper > 0.5 and np.linalg.norm(cap[:3] - to_np(state.ee_pose)[:3]) < 0.035)


def grasp_kind(state: State) -> str:
    """How the held cap sits in the hand: "lying_top", "standing_top", "standing_side" or "other"."""
    cap = to_np(state.object_pose("cap"))
    tool_z = axis_world(to_np(state.ee_pose)[3:], 2)
    kind = cap_orientation(cap)
    if tool_z[2] < -0.9 and kind == "lying":
        return "lying_top"
    if tool_z[2] < -0.9 and kind == "standing":
        return "standing_top"
    if abs(tool_z[2]) < 0.3 and kind == "standing":
        return "standing_side"
    return "other"


def opening_side(state: State) -> str:
    """Which side of the hand (tool +x) a held lying cap's opening faces: "opening_left" or "opening_right"."""
    cap = to_np(state.object_pose("cap"))
    tool_x = axis_world(to_np(state.ee_pose)[3:], 0)
    return "opening_left" if float(np.dot(-cap_axis(cap), tool_x)) > 0 else "opening_right"


def target_of(goal: State) -> str:
    """ "peg" or "pallet": where the goal puts the cap (the nearer fixture)."""
    c = to_np(goal.object_pose("cap"))[:3]
    return "peg" if np.linalg.norm(c - PEG_POS) < np.linalg.norm(c - PALLET_POS) else "pallet"


def perceive(state: State, memory: dict, instance: TaskInstance | None) -> dict[str, Any]:
    """Facts: ``inspection_ok`` (the verdict, from the instance) and ``cap_orientation``."""
    facts: dict[str, Any] = {}
    if instance is not None and "inspection_ok" in instance.initial.facts:
        facts["inspection_ok"] = bool(instance.initial.facts["inspection_ok"])
    if "cap" in state.objects:
        facts["cap_orientation"] = cap_orientation(to_np(state.objects["cap"]))
    return facts
