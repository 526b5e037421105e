"""What the operator console says about an assembly state and the skills, in words."""

from __future__ import annotations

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
from gtn_torch.backends.mujoco.apps.assembly.scene import EDGE_LOCAL_Y
from gtn_torch.backends.mujoco.apps.fixtures import to_local
from gtn_torch.backends.mujoco.apps.poses import rot, to_np
from gtn_torch.state import State


def describe(state: State, goal: State) -> list[str]:
    """How the cap lies (standing, lying with its opening toward +-y, upside down), where it is
    (on the platform, its distance to the boundary edge in cm, in the hand), the inspection verdict
    and the distance to the goal fixture. Directions and the edge are the platform's (its frame: the
    fixtures move between problems), distances to fixtures where ``state`` reports them."""
    cap = to_np(state.object_pose("cap"))
    plat = fixture(state, "platform")
    kind = cap_orientation(cap)
    if kind == "lying":
        opening = rot(plat[3:]).inv().apply(-cap_axis(cap))  # the opening's direction, in the platform's frame
        side = "+y" if opening[1] > 0 else "-y"
        orient = f"cap lying, opening toward {side}"
    else:
        orient = {"standing": "cap standing (opening down)", "upside_down": "cap upside down",
                  "tilted": "cap tilted"}[kind]
    lines = [orient]
    if held(state):
        grasp = {"lying_top": "from above, lying", "standing_top": "from above, standing",
                 "standing_side": "from the side, standing", "other": "in an unusual grasp"}
        lines.append(f"cap: held by the gripper {grasp[grasp_kind(state)]}")
    elif on_platform(cap[:3], plat):
        edge = 100 * float(to_local(plat, cap[:3])[1] - EDGE_LOCAL_Y)
        where = "at the boundary (side grasp fits)" if at_boundary(cap, plat) else "on the platform"
        lines.append(f"cap: {where}, centre {edge:.1f} cm from the boundary edge (-y side)")
    else:
        lines.append(f"cap: off the platform, at {100 * cap[:3].round(3)} cm")
    ok = state.facts.get("inspection_ok")
    target = target_of(goal)
    verdict = "inspection ok" if ok else ("inspection failed" if ok is not None else "inspection unknown")
    dist = 100 * float(np.linalg.norm(cap[:3] - fixture(state, target)[:3]))
    lines.append(f"{verdict}: the goal is the {target} ({dist:.1f} cm away)")
    return lines


def describe_skills() -> dict[str, tuple[str, dict[str, str]]]:
    """Help text: skill -> (what it does, {branch: when it is the right one})."""
    return {
        "pick": (
            "grasp the cap on the platform",
            {"lying": "the cap lies on a side: grasp it from above",
             "standing": "the cap stands: grasp it from above",
             "boundary": "the cap stands at the -y edge: grasp it from the side"},
        ),
        "re_orient": (
            "turn a cap held lying into a standing cap",
            {"opening_left": "its opening faces the hand's +x side", "opening_right": "it faces the -x side"},
        ),
        "translate": (
            "set a standing cap down at the boundary edge (to re-grasp it from the side)", {"default": ""}
        ),
        "attach": ("put the held standing cap over the peg (inspection ok)", {"default": ""}),
        "drop": (
            "lay the held cap into the pallet (inspection failed)",
            {"from_top": "the cap is held from above", "from_side": "the cap is held from the side"},
        ),
    }
