"""The assembly cell's tests of outcomes: the tolerances, task success and failure, each skill's effect."""

from __future__ import annotations

import math

import numpy as np

from gtn_torch.backends.mujoco.apps.assembly.perception import (
    at_boundary,
    cap_axis,
    cap_orientation,
    grasp_kind,
    held,
    on_platform,
    target_of,
)
from gtn_torch.backends.mujoco.apps.assembly.scene import CAP_HALF, PALLET_INNER, PALLET_POS, PALLET_WALL_H, PEG_POS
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


def on_peg(cap: np.ndarray, tol: dict[str, float]) -> bool:
    """The cap (7,) sits on the peg: upright, centred on the post, at the seated height."""
    return bool(
        cap_axis(cap)[2] > math.cos(tol["peg_tilt_rad"])
        and np.linalg.norm(cap[:2] - PEG_POS[:2]) < tol["peg_xy_m"]
        and abs(cap[2] - (PEG_POS[2] + CAP_HALF)) < tol["peg_z_m"]
    )


def in_pallet(cap: np.ndarray, tol: dict[str, float]) -> bool:
    """The cap (7,) lies inside the pallet, between its floor and rim."""
    d = np.abs(cap[:2] - PALLET_POS[:2])
    return bool(
        np.all(d < PALLET_INNER - tol["pallet_margin_m"])
        and PALLET_POS[2] < cap[2] < PALLET_POS[2] + PALLET_WALL_H
        and abs(cap_axis(cap)[2]) < math.sin(tol["pallet_lying_tilt_rad"])
    )


def is_solved(state: State, goal: State, tol: dict[str, float]) -> bool:
    """Released on the peg or in the pallet, whichever the goal names."""
    cap = to_np(state.object_pose("cap"))
    if state.gripper > 0.5:
        return False
    return on_peg(cap, tol) if target_of(goal) == "peg" else in_pallet(cap, tol)


def is_failed(state: State, goal: State, tol: dict[str, float]) -> bool:
    """Not solved, and the cap is neither held in a known grasp nor standing or lying on the platform."""
    if is_solved(state, goal, tol):
        return False
    cap = to_np(state.object_pose("cap"))
    if held(state):
        return grasp_kind(state) == "other"
    return not (on_platform(cap[:3]) and cap_orientation(cap) in ("standing", "lying"))


def effect_reached(
    skill: str, branch: str, before: State, after: State, tol: dict[str, float], goal: State | None = None
) -> bool:
    """Whether one execution of ``(skill, branch)`` did what the skill is for."""
    cap0 = to_np(before.object_pose("cap"))
    cap = to_np(after.object_pose("cap"))
    if skill == "pick":
        return held(after) and cap[2] > cap0[2] + 0.03
    if skill == "re_orient":
        return not held(after) and cap_orientation(cap) == "standing" and on_platform(cap[:3])
    if skill == "translate":
        return not held(after) and at_boundary(cap)
    if skill == "attach":
        return after.gripper < 0.5 and on_peg(cap, tol)
    return after.gripper < 0.5 and in_pallet(cap, tol)  # drop
