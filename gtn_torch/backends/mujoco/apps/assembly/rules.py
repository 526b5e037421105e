"""The assembly cell's ground-truth operator: the decision table of ``docs/assembly.md``.

``next_skill`` is asked only about states that are neither solved nor failed (``CellApplication``
answers those first).
"""

from __future__ import annotations

from gtn_torch.backends.mujoco.apps.assembly.perception import (
    at_boundary,
    cap_orientation,
    fixture,
    grasp_kind,
    held,
    opening_side,
    target_of,
)
from gtn_torch.backends.mujoco.apps.poses import to_np
from gtn_torch.state import State


def next_skill(state: State, goal: State) -> tuple[str, str]:
    """The correct next ``(skill, branch)``."""
    target = target_of(goal)
    cap = to_np(state.object_pose("cap"))
    if held(state):
        kind = grasp_kind(state)
        if kind == "lying_top":
            return ("drop", "from_top") if target == "pallet" else ("re_orient", opening_side(state))
        if kind == "standing_top":
            return ("attach", "default") if target == "peg" else ("translate", "default")
        return ("drop", "from_side") if target == "pallet" else ("attach", "default")
    if cap_orientation(cap) == "lying":
        return ("pick", "lying")
    if target == "pallet" and at_boundary(cap, fixture(state, "platform")):
        return ("pick", "boundary")
    return ("pick", "standing")
