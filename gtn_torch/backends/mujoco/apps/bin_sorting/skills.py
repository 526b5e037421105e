"""The bin-sorting cell's skill library and its scripted demonstrator (the expert's waypoints per skill).

``script`` returns the waypoints of one execution from ``state``; ``v`` varies it like a human
demonstrator (identity when nominal). Held-box motions are planned for the box's measured pose on
the cup, so an off-centre grasp is accounted for. Every fixture's pose is read from the state (they
move between problems) and the motions at a fixture are planned in its frame.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial.transform import Rotation

from gtn_torch.backends.mujoco.apps.bin_sorting.perception import box_square_yaw, fixture
from gtn_torch.backends.mujoco.apps.bin_sorting.scene import (
    BOX_HALF,
    CORNERS,
    FLIP_HALF,
    SCAN_ZONE_LOCAL,
    TILT,
    Z_SAFE,
)
from gtn_torch.backends.mujoco.apps.fixtures import fixture_yaw, to_world
from gtn_torch.backends.mujoco.apps.poses import compose, inverse, pose, rot, to_np, tool_down, wrap
from gtn_torch.backends.mujoco.apps.scripting import Variation, Waypoint
from gtn_torch.skills.spec import SkillSpec
from gtn_torch.state import State

#: the suction cup's radius (m; ``assets/tool_suction.xml``)
CUP_RADIUS = 0.018
#: where a pick puts the cup's lowest point over the top face (m): just clear of it, inside the suction's
#: 4 mm reach. Pressed into the face, the cup's contact fights the suction weld and the box creeps on
#: the cup (turned up to 20 deg by the time it is sorted, set down on a corner, 2-3 cm off its slot).
CUP_GAP = 0.0005


def skill_specs() -> dict[str, SkillSpec]:
    """Skill name -> ``SkillSpec``.

    components_per_branch: about one per 0.3 s of the mean demonstration (fewer cut the corners of the
    approach paths near the bin walls); the box is a cube, so its frame is canonicalised.
    """
    box = (("box", "cube"),)
    # the box's frame is the equivalent orientation nearest the fixture's axes (symmetry_reference): its
    # pose relative to the fixture is then continuous whatever the fixture's yaw
    return {
        "pick_bin": SkillSpec(
            "pick_bin", ("box", "source_bin"), ("centre", "wall_xp", "wall_xn", "wall_yp", "wall_yn"), 17, box,
            symmetry_reference="source_bin",
        ),
        "scan": SkillSpec("scan", ("box", "scanner"), ("default",), 14, box, symmetry_reference="scanner"),
        "press_shift": SkillSpec(
            "press_shift", ("box", "source_bin"), tuple(f"corner_{c}" for c in CORNERS), 21, box,
            symmetry_reference="source_bin",
        ),
        "flip": SkillSpec("flip", ("box", "flip_station"), ("default",), 31, box, symmetry_reference="flip_station"),
        "drop_bin": SkillSpec(
            "drop_bin", ("box", "target_bin"), ("default",), 19, box, symmetry_reference="target_bin"
        ),
        # The row slot comes from the task's goal: the box's goal pose is a frame of `sort`.
        "sort": SkillSpec(
            "sort", ("box", "sort_area"), ("default",), 16, box, goal_objects=("box",), symmetry_reference="sort_area"
        ),
    }


def script(skill: str, branch: str, state: State, goal: State, v: Variation) -> list[Waypoint]:
    """The waypoints of the scripted ``(skill, branch)`` from ``state``; ``sort`` aims at the goal's slot."""
    ee = to_np(state.ee_pose)
    box = to_np(state.object_pose("box"))
    if skill == "pick_bin":
        wps = _pick(branch, box, fixture(state, "source_bin"), v)
    elif skill == "press_shift":
        wps = _press_shift(branch, box, fixture(state, "source_bin"), v)
    elif skill == "flip":
        wps = _flip(ee, box, fixture(state, "flip_station"), v)
    else:
        square = None
        if skill == "scan":
            tgt, release = to_world(fixture(state, "scanner"), SCAN_ZONE_LOCAL) + v.contact(), None
        elif skill == "drop_bin":
            tgt_bin = fixture(state, "target_bin")
            tgt = tgt_bin[:3] + [0, 0, BOX_HALF + 0.03] + np.concatenate([v.free(2) * 2, [0.0]])
            release = 0.03
        else:
            square = fixture(state, "sort_area")
            g = to_np(goal.object_pose("box"))
            tgt, release = np.array([g[0], g[1], square[2] + BOX_HALF + 0.003]) + v.contact(), 0.003
        wps = _carry(ee, box, tgt, release, v, square=square)
    return wps


def _in_frame(fix: np.ndarray, r: Rotation) -> Rotation:
    """A rotation ``r`` given about the world's axes, turned with the fixture's yaw (about the fixture's
    own x, y axes instead)."""
    rz = Rotation.from_euler("z", fixture_yaw(fix))
    return rz * r * rz.inv()


def _pick(branch: str, box: np.ndarray, src: np.ndarray, v: Variation) -> list[Waypoint]:
    """Suction on the top face; near a wall of the bin ``src`` the tool tilts with its mount away from it."""
    top = box[2] + BOX_HALF
    tilt_local = {
        "centre": Rotation.identity(),
        "wall_xp": Rotation.from_euler("y", -TILT),
        "wall_xn": Rotation.from_euler("y", TILT),
        "wall_yp": Rotation.from_euler("x", TILT),
        "wall_yn": Rotation.from_euler("x", -TILT),
    }[branch]
    tilt = _in_frame(src, tilt_local)
    r = tilt * tool_down(box_square_yaw(box) + v.yaw())
    # the cup's lowest point (a tilted cup's rim) CUP_GAP over the top face
    touch_z = top + (0.0 if branch == "centre" else CUP_RADIUS * math.sin(TILT)) + CUP_GAP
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


def _press_shift(branch: str, box: np.ndarray, src: np.ndarray, v: Variation) -> list[Waypoint]:
    """Press the cup (suction off) on the top of a cornered box and drag it diagonally out by friction
    (corner, push and tilt in the frame of the bin ``src``)."""
    c = branch.split("_")[1]
    sx, sy = (1 if c[0] == "p" else -1), (1 if c[1] == "p" else -1)
    push_local = (
        -np.array([sx, sy, 0.0])
        / math.sqrt(2)
        * (0.075 + (0.0 if v.rng is None else v.rng.uniform(-0.005, 0.01)))
    )
    push = to_world(src, push_local) - src[:3]
    top = box[2] + BOX_HALF
    # tilt away from both walls (as pick_bin does near one wall): a straight tool's mount hits the walls
    tilt = _in_frame(src, Rotation.from_euler("y", -sx * TILT * 0.8) * Rotation.from_euler("x", sy * TILT * 0.8))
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


def _levelling(r_box: Rotation) -> Rotation:
    """The smallest world rotation that turns the box (orientation ``r_box``) flat: its most vertical
    axis onto the world's z."""
    axes = r_box.as_matrix().T  # rows: the box's axes in the world
    u = max(axes, key=lambda a: abs(a[2]))
    u = u if u[2] > 0 else -u
    w = np.cross(u, [0.0, 0.0, 1.0])
    s = float(np.linalg.norm(w))
    if s < 1e-12:
        return Rotation.identity()
    return Rotation.from_rotvec(w / s * math.atan2(s, float(u[2])))


def _carry(
    ee: np.ndarray,
    box: np.ndarray,
    tgt: np.ndarray,
    release: float | None,
    v: Variation,
    square: np.ndarray | None = None,
) -> list[Waypoint]:
    """Move the held box's centre to ``tgt``; release there (``release`` = drop height) unless None;
    ``square``: a fixture (7,) (the sort area) to square the box to."""
    grasp = compose(inverse(ee), box)
    r0 = rot(ee[3:])
    # a placement levels the held box (if it hangs tilted on the cup, one corner lands first and the box
    # pivots as it settles) and, for sorting, squares it to the rows; the tool keeps its tilt relative to
    # the box (a wall pick's 15 deg)
    r1 = r0
    if release is not None:
        r1 = _levelling(rot(box[3:])) * r0
    if square is not None:
        r1 = Rotation.from_euler("z", -box_square_yaw(box, square)) * r1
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


def _flip_turn(r0: Rotation, grasp_rot: Rotation, heading: float) -> tuple[Rotation, Rotation]:
    """The tool's orientation for the place on the pedestal and the box's there: ``(r_tool, r_box)``.

    The face under the cup turns to face the hand, the tool's axis (its component in the box) points
    horizontally at ``heading``, and the box sits flat: of the four rolls of the box about that face, the
    one that keeps the tool level best (a wall pick holds the box tilted 15 deg on the cup: rolled so
    that the tilt is sideways, the tool stays horizontal), then the one nearest the tool's current
    orientation ``r0`` (the least wrist roll). ``grasp_rot``: the box's rotation in the tool frame."""
    c_b = grasp_rot.inv().apply([0.0, 0.0, 1.0])  # the cup's axis in the box's frame
    i = int(np.argmax(np.abs(c_b)))
    n_b = np.zeros(3)
    n_b[i] = -np.sign(c_b[i])  # outward normal of the face under the cup
    # the box frame's image of (n_b, u_b, n_b x u_b) is (-x, +z, +y) before the heading turn
    world = np.array([[-1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 1.0, 0.0]])
    best = None
    for j in (k for k in range(3) if k != i):
        for sgn in (1.0, -1.0):
            u_b = np.zeros(3)
            u_b[j] = sgn
            r_box0 = Rotation.from_matrix(world.T @ np.stack([n_b, u_b, np.cross(n_b, u_b)]))
            t = r_box0.apply(c_b)
            r_box = Rotation.from_euler("z", heading - math.atan2(t[1], t[0])) * r_box0
            r_tool = r_box * grasp_rot.inv()
            score = 10.0 * abs(t[2]) + (r_tool * r0.inv()).magnitude()
            if best is None or score < best[0]:
                best = (score, r_tool, r_box)
    return best[1], best[2]


def _flip(ee: np.ndarray, box: np.ndarray, station: np.ndarray, v: Variation) -> list[Waypoint]:
    """Turn the held box by 90 deg onto the pedestal (the cup's face turned to a side), release, back the
    cup off along its axis, re-pick the box from its new top face. The place is at the pedestal of
    ``station`` (7,), its edge toward the hand.

    The tool's axis ends horizontal, pointing at the heading of the station's polar angle about the
    robot's base minus 90 deg (tangential, clockwise; -68 deg at the nominal station, hand on the +y side
    of the box): turned so, the arm keeps its elbow bent and its wrist away from its limits for every
    station pose (a fixed world heading of -90 deg stretches the elbow to its limit for stations moved out
    and up to 15 rad/s at the wrist; pointing radially out or in runs the wrist into its limits). The box
    is set down flat (``_flip_turn``) 4 mm above the pedestal and re-picked at the yaw it lands with."""
    grasp = compose(inverse(ee), box)
    r0 = rot(ee[3:])
    heading = math.atan2(station[1], station[0]) - math.pi / 2
    d = np.array([math.cos(heading), math.sin(heading), 0.0])  # the tool's axis at the place
    side = np.array([-d[1], d[0], 0.0])
    r_turn, r_box = _flip_turn(r0, rot(grasp[3:]), heading)
    # the box's centre over the pedestal's centre, shifted toward the hand so the cup ends near its edge
    place_c = station[:3] + np.array([0.0, 0.0, BOX_HALF + 0.004]) - d * (FLIP_HALF - BOX_HALF - 0.004)
    place_c = place_c + side * v.contact(1)[0]
    lift = pose([ee[0], ee[1], max(ee[2], Z_SAFE)], r0)
    above = tcp_for(place_c + [0, 0, 0.08], r_turn, grasp)
    place = tcp_for(place_c, r_turn, grasp)
    axis = r_turn.apply([0.0, 0.0, 1.0])
    back = pose(place[:3] - 0.07 * axis, r_turn)
    up = pose(back[:3] + [0.0, 0.0, 0.12], r_turn)
    # re-pick square to the box as it was set down (its most horizontal axis, modulo 90 deg)
    ax = min((r_box.apply(e) for e in np.eye(3)), key=lambda a: abs(a[2]))
    r_down = tool_down(wrap(math.atan2(ax[1], ax[0]), math.pi / 2) + v.yaw())
    top = station[2] + 2 * BOX_HALF
    over = pose([place_c[0], place_c[1], top + 0.06], r_down)
    touch = pose([place_c[0], place_c[1], top + CUP_GAP] + np.concatenate([v.contact(2), [0.0]]), r_down)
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
