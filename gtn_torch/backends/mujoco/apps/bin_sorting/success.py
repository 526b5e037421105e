"""The bin-sorting cell's tests of outcomes: the tolerances, task success and failure, each skill's effect."""

from __future__ import annotations

import math

import numpy as np

from gtn_torch.backends.mujoco.apps.bin_sorting.perception import (
    barcode_face,
    box_flat,
    box_square_yaw,
    corner_of,
    fixture,
    held,
    in_source_bin,
    in_target_bin,
    on_sort_table,
    target_of,
)
from gtn_torch.backends.mujoco.apps.poses import to_np
from gtn_torch.state import State


def tolerances() -> dict[str, float]:
    """The success tolerances (metres / radians) of ``at_slot`` and the flatness test."""
    return {
        "slot_xy_m": 0.02,
        "slot_z_m": 0.01,
        "slot_yaw_rad": math.radians(15),
        "flat_rad": math.radians(10),
        "bin_margin_m": 0.0,
    }


def at_slot(box: np.ndarray, goal_box: np.ndarray, sort: np.ndarray, tol: dict[str, float]) -> bool:
    """The box (7,) rests flat in the goal's slot (``goal_box`` (7,)), square to the rows of the sort
    area ``sort`` (7,)."""
    return bool(
        np.linalg.norm(box[:2] - goal_box[:2]) < tol["slot_xy_m"]
        and abs(box[2] - goal_box[2]) < tol["slot_z_m"]
        and box_flat(box, tol["flat_rad"])
        and abs(box_square_yaw(box, sort)) < tol["slot_yaw_rad"]
    )


def is_solved(state: State, goal: State, tol: dict[str, float]) -> bool:
    """Released and scanned, in the target bin or in the goal's slot, whichever the goal names."""
    if held(state) or not state.facts.get("scanned", False):
        return False
    box = to_np(state.object_pose("box"))
    if target_of(goal) == "target_bin":
        return in_target_bin(box[:3], fixture(state, "target_bin"))
    return at_slot(box, to_np(goal.object_pose("box")), fixture(state, "sort_area"), tol)


def is_failed(state: State, goal: State, tol: dict[str, float]) -> bool:
    """Neither solved nor held, and not lying flat and unscanned in the source bin (where skills start)."""
    if is_solved(state, goal, tol) or held(state):
        return False
    box = to_np(state.object_pose("box"))
    if in_source_bin(box[:3], fixture(state, "source_bin")) and box_flat(box) and not state.facts.get("scanned", False):
        return False
    return True


def effect_reached(
    skill: str, branch: str, before: State, after: State, tol: dict[str, float], goal: State | None = None
) -> bool:
    """Whether one execution of ``(skill, branch)`` did what the skill is for. ``sort`` with the task's
    ``goal`` known is the task's own slot test (``at_slot``: one tolerance for one effect); without it,
    released flat on the sorting table and square to its rows."""
    src = fixture(after, "source_bin")
    box0 = to_np(before.object_pose("box"))
    box = to_np(after.object_pose("box"))
    if skill == "pick_bin":
        return held(after) and box[2] > box0[2] + 0.05
    if skill == "press_shift":
        return (
            not held(after)
            and in_source_bin(box[:3], src)
            and box_flat(box)
            and corner_of(box, src) is None
            and np.linalg.norm(box[:2] - box0[:2]) > 0.02
        )
    if skill == "flip":
        return held(after) and barcode_face(box) != "top"
    if skill == "scan":
        return held(after) and bool(after.facts.get("scanned", False))
    if skill == "drop_bin":
        return not held(after) and in_target_bin(box[:3], fixture(after, "target_bin"))
    # sort
    sort = fixture(after, "sort_area")
    if held(after):
        return False
    if goal is not None:
        return at_slot(box, to_np(goal.object_pose("box")), sort, tol)
    return on_sort_table(box, sort) and box_flat(box) and abs(box_square_yaw(box, sort)) < tol["slot_yaw_rad"]
