"""The assembly cell's tests of outcomes: the tolerances, task success and failure, each skill's effect.

The fixtures' poses come from the state tested (``state.objects``); the regions are in their frames.
"""

from __future__ import annotations

import math

import numpy as np

from gtn_torch.backends.mujoco.apps.assembly.perception import (
    at_boundary,
    cap_axis,
    cap_orientation,
    fixture,
    grasp_kind,
    held,
    on_platform,
    target_of,
)
from gtn_torch.backends.mujoco.apps.assembly.scene import CAP_HALF, PALLET_INNER, PALLET_WALL_H
from gtn_torch.backends.mujoco.apps.fixtures import to_local
from gtn_torch.backends.mujoco.apps.poses import to_np
from gtn_torch.state import State


def tolerances() -> dict[str, float]:
    """The success tolerances (metres / radians) of ``on_peg`` and ``in_pallet``."""
    return {
        "peg_xy_m": 0.006,
        "peg_z_m": 0.006,
        "peg_tilt_rad": math.radians(10),
        "pallet_margin_m": 0.0,
        "pallet_lying_tilt_rad": math.radians(25),
    }


def on_peg(cap: np.ndarray, peg: np.ndarray, tol: dict[str, float]) -> bool:
    """The cap (7,) sits on the peg at ``peg`` (7,): upright, centred on the post, at the seated height
    (in the peg's frame). The square post only lets a cap down to that height when its yaw matches the
    peg's modulo 90 deg, so the height test covers the yaw."""
    q = to_local(peg, np.asarray(cap[:3], dtype=np.float64))
    return bool(
        cap_axis(cap)[2] > math.cos(tol["peg_tilt_rad"])
        and np.linalg.norm(q[:2]) < tol["peg_xy_m"]
        and abs(q[2] - CAP_HALF) < tol["peg_z_m"]
    )


def in_pallet(cap: np.ndarray, pallet: np.ndarray, tol: dict[str, float]) -> bool:
    """The cap (7,) lies inside the pallet at ``pallet`` (7,), between its floor and rim (in the
    pallet's frame)."""
    q = to_local(pallet, np.asarray(cap[:3], dtype=np.float64))
    return bool(
        np.all(np.abs(q[:2]) < PALLET_INNER - tol["pallet_margin_m"])
        and 0.0 < q[2] < PALLET_WALL_H
        and abs(cap_axis(cap)[2]) < math.sin(tol["pallet_lying_tilt_rad"])
    )


def is_solved(state: State, goal: State, tol: dict[str, float]) -> bool:
    """Released on the peg or in the pallet, whichever the goal names."""
    cap = to_np(state.object_pose("cap"))
    if state.gripper > 0.5:
        return False
    if target_of(goal) == "peg":
        return on_peg(cap, fixture(state, "peg"), tol)
    return in_pallet(cap, fixture(state, "pallet"), tol)


def is_failed(state: State, goal: State, tol: dict[str, float]) -> bool:
    """Not solved, and the cap is neither held in a known grasp nor standing or lying on the platform."""
    if is_solved(state, goal, tol):
        return False
    cap = to_np(state.object_pose("cap"))
    if held(state):
        return grasp_kind(state) == "other"
    return not (on_platform(cap[:3], fixture(state, "platform")) and cap_orientation(cap) in ("standing", "lying"))


def effect_reached(
    skill: str, branch: str, before: State, after: State, tol: dict[str, float], goal: State | None = None
) -> bool:
    """Whether one execution of ``(skill, branch)`` did what the skill is for (the fixtures where
    ``after`` reports them)."""
    cap0 = to_np(before.object_pose("cap"))
    cap = to_np(after.object_pose("cap"))
    plat = fixture(after, "platform")
    if skill == "pick":
        return held(after) and cap[2] > cap0[2] + 0.03
    if skill == "re_orient":
        return not held(after) and cap_orientation(cap) == "standing" and on_platform(cap[:3], plat)
    if skill == "translate":
        return not held(after) and at_boundary(cap, plat)
    if skill == "attach":
        return after.gripper < 0.5 and on_peg(cap, fixture(after, "peg"), tol)
    return after.gripper < 0.5 and in_pallet(cap, fixture(after, "pallet"), tol)  # drop
