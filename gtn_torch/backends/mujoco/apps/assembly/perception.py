"""What the assembly cell sees: how the cap lies, where it is, how it is held, and the facts it reports.

Poses are numpy (7,) ``[x, y, z, qw, qx, qy, qz]``; functions of a ``State`` convert at the boundary.
The fixtures move between problems: every region is tested in its fixture's frame, with the fixture's
pose passed in (from ``state.objects``, see ``fixture``), never the nominal constants of ``scene``.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from gtn_torch.backends.base import TaskInstance
from gtn_torch.backends.mujoco.apps.assembly.scene import EDGE_LOCAL_Y, PLATFORM_HALF
from gtn_torch.backends.mujoco.apps.fixtures import fixture_yaw, to_local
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


def fixture(state: State, name: str) -> np.ndarray:
    """(7,) world pose of the fixture ``name`` ("platform", "peg", "pallet") as ``state`` reports it."""
    return to_np(state.object_pose(name))


def square_yaw_on(cap_pose: np.ndarray, frame: np.ndarray) -> float:
    """Yaw of a standing cap relative to the fixture ``frame`` (7,), modulo 90 deg, in [-45, 45) deg:
    how far the cap is turned from being square to the fixture's sides."""
    return wrap(yaw_of(rot(cap_pose[3:]), 0) - fixture_yaw(frame), math.pi / 2)


def on_platform(p: np.ndarray, platform: np.ndarray) -> bool:
    """Whether the point ``p`` (3,) is on the platform at ``platform`` (7,): over its top face, above it
    by less than the cap's height (in the platform's frame)."""
    q = to_local(platform, np.asarray(p[:3], dtype=np.float64))
    return bool(np.all(np.abs(q[:2]) < PLATFORM_HALF) and 0.0 < q[2] < 0.045)


def at_boundary(cap_pose: np.ndarray, platform: np.ndarray, yaw_tol: float = math.radians(12)) -> bool:
    """Standing cap close enough to the platform's -y edge (its local -y side) and square to it for
    the side grasp: centre 10-32 mm inside the edge, within 60 mm of the edge's middle, yaw within
    ``yaw_tol`` of the edge (mod 90 deg)."""
    q = to_local(platform, np.asarray(cap_pose[:3], dtype=np.float64))
    return bool(
        cap_orientation(cap_pose) == "standing"
        and on_platform(cap_pose[:3], platform)
        and EDGE_LOCAL_Y + 0.010 <= q[1] <= EDGE_LOCAL_Y + 0.032
        and abs(square_yaw_on(cap_pose, platform)) < yaw_tol
        and -0.06 < q[0] < 0.06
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
    """ "peg" or "pallet": where the goal puts the cap (the nearer of the goal's fixtures)."""
    c = to_np(goal.object_pose("cap"))[:3]
    d_peg = np.linalg.norm(c - fixture(goal, "peg")[:3])
    return "peg" if d_peg < np.linalg.norm(c - fixture(goal, "pallet")[:3]) else "pallet"


def perceive(state: State, memory: dict, instance: TaskInstance | None) -> dict[str, Any]:
    """Facts: ``inspection_ok`` (the verdict, from the instance) and ``cap_orientation``."""
    facts: dict[str, Any] = {}
    if instance is not None and "inspection_ok" in instance.initial.facts:
        facts["inspection_ok"] = bool(instance.initial.facts["inspection_ok"])
    if "cap" in state.objects:
        facts["cap_orientation"] = cap_orientation(to_np(state.objects["cap"]))
    return facts
