"""What the operator console says about a bin-sorting state and the skills, in words."""

from __future__ import annotations

import numpy as np

from gtn_torch.backends.mujoco.apps.bin_sorting.perception import (
    barcode_face,
    corner_of,
    fixture,
    held,
    in_scan_zone,
    in_source_bin,
    in_target_bin,
    on_sort_table,
    target_of,
    wall_distances,
)
from gtn_torch.backends.mujoco.apps.bin_sorting.scene import CORNERS, SCAN_ZONE_LOCAL, WALL_NEAR
from gtn_torch.backends.mujoco.apps.fixtures import to_world
from gtn_torch.backends.mujoco.apps.poses import to_np
from gtn_torch.state import State


def describe(state: State, goal: State) -> list[str]:
    """Where the box is (named regions of the source bin, distances to its walls in cm), how the
    barcode lies, whether it is scanned and where the goal puts it (walls named in the bin's frame)."""
    box = to_np(state.object_pose("box"))
    src, scanner = fixture(state, "source_bin"), fixture(state, "scanner")
    d = wall_distances(box, src)
    wall_name = {"xp": "+x wall", "xn": "-x wall", "yp": "+y wall", "yn": "-y wall"}
    lines = []
    if held(state):
        lines.append("box: held by the suction cup")
        if in_scan_zone(box[:3], scanner):
            lines.append("box: inside the scanner's read zone")
        else:
            gap = 100 * float(np.linalg.norm(box[:3] - to_world(scanner, SCAN_ZONE_LOCAL)))
            lines.append(f"box: {gap:.1f} cm from the scanner's read zone")
    elif in_source_bin(box[:3], src):
        corner = corner_of(box, src)
        nearest = min(d, key=d.get)
        if corner is not None:
            sx, sy = ("+x" if corner[0] == "p" else "-x"), ("+y" if corner[1] == "p" else "-y")
            where = f"in the ({sx}, {sy}) corner of the source bin"
        elif d[nearest] < WALL_NEAR:
            where = f"in the source bin near the {wall_name[nearest]}"
        else:
            where = "in the centre region of the source bin"
        walls = ", ".join(f"{wall_name[w]} {100 * d[w]:.1f}" for w in sorted(d, key=d.get)[:2])
        lines.append(f"box: {where} (box centre to the nearest walls: {walls} cm)")
    elif in_target_bin(box[:3], fixture(state, "target_bin")):
        lines.append("box: in the target bin")
    elif on_sort_table(box[:3], fixture(state, "sort_area")):
        lines.append("box: on the sorting table")
    else:
        lines.append(f"box: outside every bin and table, at {100 * box[:3].round(3)} cm")
    face = barcode_face(box)
    lines.append({"top": "barcode up (under the suction cup: the scanner cannot read it)",
                  "bottom": "barcode down", "side": "barcode on a side"}[face])
    scanned = bool(state.facts.get("scanned", False))
    product = state.facts.get("product", "unknown")
    lines.append(f"scanned: yes, product {product}" if scanned else "scanned: not yet (product unknown)")
    target = target_of(goal)
    gbox = to_np(goal.object_pose("box"))
    dist = 100 * float(np.linalg.norm(box[:3] - gbox[:3]))
    where = "the target bin (product A)" if target == "target_bin" else "a slot of the sorting table (product B)"
    lines.append(f"goal: the box in {where}, {dist:.1f} cm away")
    return lines


def describe_skills() -> dict[str, tuple[str, dict[str, str]]]:
    """Help text: skill -> (what it does, {branch: when it is the right one})."""
    walls = {"wall_xp": "+x", "wall_xn": "-x", "wall_yp": "+y", "wall_yn": "-y"}
    sign = {"p": "+", "n": "-"}
    corners = {f"corner_{c}": f"({sign[c[0]]}x, {sign[c[1]]}y)" for c in CORNERS}
    return {
        "pick_bin": (
            "pick the box from the source bin with the suction cup",
            {"centre": "the box is away from every wall",
             **{b: f"the box is near the {w} wall: the tool tilts away from it" for b, w in walls.items()}},
        ),
        "scan": ("hold the box in the scanner's read zone (barcode not on top)", {"default": ""}),
        "press_shift": (
            "drag a box out of a corner by pressing the cup on its top (suction off)",
            {b: f"the box is in the {c} corner" for b, c in corners.items()},
        ),
        "flip": ("turn the held box 90 deg on the flip station and re-pick it (barcode up)", {"default": ""}),
        "drop_bin": ("drop the held, scanned box into the target bin (product A)", {"default": ""}),
        "sort": ("place the held, scanned box in its slot on the sorting table (product B)", {"default": ""}),
    }
