"""The bin-sorting cell's skill library and its scripted demonstrator (the expert's waypoints per skill).

``script`` returns the waypoints of one execution from ``state``; ``v`` varies it like a human
demonstrator (identity when nominal). Held-box motions are planned for the box's measured pose on
the cup, so an off-centre grasp is accounted for.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial.transform import Rotation

from gtn_torch.backends.mujoco.apps.bin_sorting.perception import box_square_yaw
from gtn_torch.backends.mujoco.apps.bin_sorting.scene import (
    BOX_HALF,
    CORNERS,
    FLIP_HALF,
    FLIP_POS,
    SCAN_ZONE,
    SORT_POS,
    TGT_POS,
    TILT,
    Z_SAFE,
)
from gtn_torch.backends.mujoco.apps.poses import compose, inverse, pose, rot, to_np, tool_down, yaw_of
from gtn_torch.backends.mujoco.apps.scripting import Variation, Waypoint
from gtn_torch.skills.spec import SkillSpec
from gtn_torch.state import State


def skill_specs() -> dict[str, SkillSpec]:
    """Skill name -> ``SkillSpec``.

    components_per_branch: about one per 0.3 s of the mean demonstration (fewer cut the corners of the
    approach paths near the bin walls); the box is a cube, so its frame is canonicalised.
    """
    box = (("box", "cube"),)
    return {
        "pick_bin": SkillSpec(
            "pick_bin", ("box", "source_bin"), ("centre", "wall_xp", "wall_xn", "wall_yp", "wall_yn"), 17, box
        ),
        "scan": SkillSpec("scan", ("box", "scanner"), ("default",), 14, box),
        "press_shift": SkillSpec(
            "press_shift", ("box", "source_bin"), tuple(f"corner_{c}" for c in CORNERS), 21, box
        ),
        "flip": SkillSpec("flip", ("box", "flip_station"), ("default",), 31, box),
        "drop_bin": SkillSpec("drop_bin", ("box", "target_bin"), ("default",), 19, box),
        # The row slot comes from the task's goal: the box's goal pose is a frame of `sort`.
        "sort": SkillSpec("sort", ("box", "sort_area"), ("default",), 16, box, goal_objects=("box",)),
    }


def script(skill: str, branch: str, state: State, goal: State, v: Variation) -> list[Waypoint]:
    """The waypoints of the scripted ``(skill, branch)`` from ``state``; ``sort`` aims at the goal's slot."""
    ee = to_np(state.ee_pose)
    box = to_np(state.object_pose("box"))
    if skill == "pick_bin":
        wps = _pick(branch, box, v)
    elif skill == "press_shift":
        wps = _press_shift(branch, box, v)
    elif skill == "flip":
        wps = _flip(ee, box, v)
    else:
        if skill == "scan":
            tgt, release = SCAN_ZONE + v.contact(), None
        elif skill == "drop_bin":
            tgt = TGT_POS + [0, 0, BOX_HALF + 0.03] + np.concatenate([v.free(2) * 2, [0.0]])
            release = 0.03
        else:
            g = to_np(goal.object_pose("box"))
            tgt, release = np.array([g[0], g[1], SORT_POS[2] + BOX_HALF + 0.003]) + v.contact(), 0.003
        wps = _carry(ee, box, tgt, release, v, square=(skill == "sort"))
    return wps


def _pick(branch: str, box: np.ndarray, v: Variation) -> list[Waypoint]:
    """Suction on the top face; near a wall the tool tilts with its mount away from that wall."""
    top = box[2] + BOX_HALF
    tilt = {
        "centre": Rotation.identity(),
        "wall_xp": Rotation.from_euler("y", -TILT),
        "wall_xn": Rotation.from_euler("y", TILT),
        "wall_yp": Rotation.from_euler("x", TILT),
        "wall_yn": Rotation.from_euler("x", -TILT),
    }[branch]
    r = tilt * tool_down(box_square_yaw(box) + v.yaw())
    touch_z = top + (0.0 if branch == "centre" else 0.003) - 0.001
    touch = pose(np.array([box[0], box[1], touch_z]) + np.concatenate([v.contact(2) * 2, [0.0]]), r)
    axis = r.apply([0.0, 0.0, 1.0])
    pre = pose(touch[:3] - 0.07 * axis + v.free() * 0.5, r)
    above = pose([pre[0], pre[1], Z_SAFE] + v.free(), r)
    lift = pose([box[0], box[1], top + 0.18] + v.free(), r)
    return [
        Waypoint(above, v.t(1.6), 0.0, via=v.via()),
        Waypoint(pre, v.t(0.9), 0.0),
        Waypoint(touch, v.t(0.8), 0.0, dwell=0.1),
        Waypoint(touch, v.t(0.3), 1.0, dwell=0.3),
        Waypoint(lift, v.t(1.0), 1.0),
    ]


def _press_shift(branch: str, box: np.ndarray, v: Variation) -> list[Waypoint]:
    """Press the cup (suction off) on the top of a cornered box and drag it diagonally out by friction."""
    c = branch.split("_")[1]
    sx, sy = (1 if c[0] == "p" else -1), (1 if c[1] == "p" else -1)
    push = (
        -np.array([sx, sy])
        / math.sqrt(2)
        * (0.075 + (0.0 if v.rng is None else v.rng.uniform(-0.005, 0.01)))
    )
    top = box[2] + BOX_HALF
    # tilt away from both walls (as pick_bin does near one wall): a straight tool's mount hits the walls
    tilt = Rotation.from_euler("y", -sx * TILT * 0.8) * Rotation.from_euler("x", sy * TILT * 0.8)
    r = tilt * tool_down(box_square_yaw(box) + v.yaw())
    xy = box[:2] + v.contact(2)
    above = pose([xy[0], xy[1], Z_SAFE] + v.free(), r)
    pre = pose([xy[0], xy[1], top + 0.03], r)
    press = pose([xy[0], xy[1], top - 0.010], r)
    shifted = pose([xy[0] + push[0], xy[1] + push[1], top - 0.010], r)
    lift = pose([xy[0] + push[0], xy[1] + push[1], top + 0.12] + v.free(), r)
    return [
        Waypoint(above, v.t(1.6), 0.0, via=v.via()),
        Waypoint(pre, v.t(0.9), 0.0),
        Waypoint(press, v.t(0.6), 0.0, dwell=0.2),
        Waypoint(shifted, v.t(1.6), 0.0, dwell=0.1),
        Waypoint(lift, v.t(0.8), 0.0),
    ]


def tcp_for(box_pos: np.ndarray, r_tcp: Rotation, grasp: np.ndarray) -> np.ndarray:
    """(7,) TCP pose with orientation ``r_tcp`` that puts the held box's centre (grasp (7,) in the TCP frame)
    at ``box_pos``."""
    return pose(box_pos - r_tcp.apply(grasp[:3]), r_tcp)


def _carry(
    ee: np.ndarray,
    box: np.ndarray,
    tgt: np.ndarray,
    release: float | None,
    v: Variation,
    square: bool = False,
) -> list[Waypoint]:
    """Move the held box's centre to ``tgt``; release there (``release`` = drop height) unless None."""
    grasp = compose(inverse(ee), box)
    r0 = rot(ee[3:])
    # level the tool (a tilted wall pick leaves it tilted) and, for sorting, square the box to the rows
    r1 = r0
    if square:
        r1 = Rotation.from_euler("z", -box_square_yaw(box)) * r0
    lift = pose([ee[0], ee[1], max(ee[2], Z_SAFE)], r0)
    above = tcp_for(np.array([tgt[0], tgt[1], max(tgt[2] + 0.10, Z_SAFE - 0.05)]), r1, grasp)
    at = tcp_for(tgt, r1, grasp)
    wps = [
        Waypoint(lift, v.t(0.8), 1.0),
        Waypoint(above, v.t(1.6), 1.0, via=v.via()),
        Waypoint(at, v.t(0.9), 1.0, dwell=0.3 if release is None else 0.1),
    ]
    if release is None:
        wps.append(Waypoint(at, v.t(0.6), 1.0))  # hold in the scanner's read zone
    else:
        # back off along the cup axis first: a tilted cup (wall pick) would drag the box when lifted
        back = pose(at[:3] - 0.02 * r1.apply([0.0, 0.0, 1.0]), r1)
        wps += [
            Waypoint(at, v.t(0.3), 0.0, dwell=0.3),
            Waypoint(back, v.t(0.4), 0.0),
            Waypoint(pose(back[:3] + [0, 0, 0.10] + v.free(), r1), v.t(0.8), 0.0),
        ]
    return wps


def _flip(ee: np.ndarray, box: np.ndarray, v: Variation) -> list[Waypoint]:
    """Turn the held box by 90 deg onto the pedestal (cup on the barcode face, tool pointing -y), release,
    re-pick it from its new top face."""
    grasp = compose(inverse(ee), box)
    r0 = rot(ee[3:])
    # tool z from down to -y; levelled first (a wall pick leaves it tilted 15 deg relative to the box,
    # and a tilted horizontal wrist is where the arm runs into joint-speed trouble). The box is then
    # tilted by at most that much and settles onto its face when released just above the pedestal.
    r_turn = Rotation.from_euler("x", -math.pi / 2) * tool_down(yaw_of(r0, 1))
    place_c = np.array(
        [FLIP_POS[0], FLIP_POS[1] + FLIP_HALF - BOX_HALF - 0.004, FLIP_POS[2] + 0.031 + 0.004]
    )
    place_c = place_c + np.array([v.contact(1)[0], 0.0, 0.0])
    lift = pose([ee[0], ee[1], max(ee[2], Z_SAFE)], r0)
    above = tcp_for(place_c + [0, 0, 0.08], r_turn, grasp)
    place = tcp_for(place_c, r_turn, grasp)
    back = pose(place[:3] + [0.0, 0.07, 0.0], r_turn)
    up = pose(place[:3] + [0.0, 0.07, 0.12], r_turn)
    r_down = tool_down(0.0 + v.yaw())
    top = FLIP_POS[2] + 2 * BOX_HALF
    over = pose([place_c[0], place_c[1], top + 0.06], r_down)
    touch = pose([place_c[0], place_c[1], top - 0.001] + np.concatenate([v.contact(2), [0.0]]), r_down)
    lift2 = pose([place_c[0], place_c[1], Z_SAFE] + v.free(), r_down)
    return [
        Waypoint(lift, v.t(0.8), 1.0),
        Waypoint(above, v.t(1.8), 1.0, via=v.via()),
        Waypoint(place, v.t(0.8), 1.0, dwell=0.1),
        Waypoint(place, v.t(0.3), 0.0, dwell=0.3),
        Waypoint(back, v.t(0.7), 0.0),
        Waypoint(up, v.t(0.7), 0.0),
        Waypoint(over, v.t(1.2), 0.0),
        Waypoint(touch, v.t(0.7), 0.0, dwell=0.1),
        Waypoint(touch, v.t(0.3), 1.0, dwell=0.3),
        Waypoint(lift2, v.t(1.0), 1.0),
    ]
