"""The assembly cell's skill library and its scripted demonstrator (the expert's waypoints per skill).

Each ``_<skill>(branch, ee, cap, fx, v)`` returns the waypoints of one execution from the hand pose
``ee`` (7,) with the cap at ``cap`` (7,) and the fixtures at ``fx`` (name -> (7,), as the state reports
them: they move between problems); ``v`` varies it like a human demonstrator (identity when nominal).
Targets are planned in the fixture's frame (``to_world``), held-object motions for the cap's measured
pose in the hand, so slip is accounted for.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial.transform import Rotation

from gtn_torch.backends.mujoco.apps.assembly.perception import cap_axis, fixture, square_yaw, square_yaw_on
from gtn_torch.backends.mujoco.apps.assembly.scene import (
    BOUNDARY_LOCAL_Y,
    CAP_HALF,
    EDGE_LOCAL_Y,
    FIXTURES,
    Z_SAFE,
)
from gtn_torch.backends.mujoco.apps.fixtures import fixture_yaw, to_local, to_world
from gtn_torch.backends.mujoco.apps.poses import axis_world, compose, inverse, pose, rot, to_np, tool_down, wrap, yaw_of
from gtn_torch.backends.mujoco.apps.scripting import Variation, Waypoint
from gtn_torch.skills.spec import SkillSpec
from gtn_torch.state import State

# the side grasp at the nominal platform: tool pointing +y (horizontal, from beyond the -y edge), finger
# axis along world x, tool x up (the Panda reaches this with a comfortable configuration; pointing +x near
# the base it cannot). At a turned platform the grasp turns with it: Rz(platform yaw) * R_SIDE.
R_SIDE = Rotation.from_matrix(np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]]))


def skill_specs() -> dict[str, SkillSpec]:
    """Skill name -> ``SkillSpec``.

    components_per_branch: about one per 0.3 s of the mean demonstration; the square cap is symmetric
    under quarter turns about its axis, so its frame is canonicalised.
    """
    cap = (("cap", "square_z"),)
    # a grasp across the cap's sides is the same whichever end its opening is: two demos of a lying pick
    # with the opening either way would otherwise be frames turned by 180 deg
    prism = (("cap", "square_prism"),)
    return {
        # which grasp a standing cap needs depends on where it stands on the platform (its -y edge), which
        # the pick's motion does not: the platform is a frame of the branch feature only
        "pick": SkillSpec(
            "pick", ("cap",), ("lying", "standing", "boundary"), 18, cap, frame_symmetries=prism,
            context_objects=("platform",),
        ),
        "re_orient": SkillSpec("re_orient", ("cap",), ("opening_left", "opening_right"), 21, cap),
        # the cap's quarter turn is taken nearest the fixture it goes to: its turn there is the short one
        "translate": SkillSpec("translate", ("cap", "platform"), ("default",), 16, cap, symmetry_reference="platform"),
        "attach": SkillSpec("attach", ("cap", "peg"), ("default",), 18, cap, symmetry_reference="peg"),
        # the pallet takes a lying cap either end first: two demos with the opening the same way would
        # otherwise make the hand's turn relative to the cap the rule, and a cap lying the other way round
        # would be carried with the hand upside down
        "drop": SkillSpec(
            "drop", ("cap", "pallet"), ("from_top", "from_side"), 17, cap, frame_symmetries=prism,
            symmetry_reference="pallet",
        ),
    }


def script(skill: str, branch: str, state: State, goal: State, v: Variation) -> list[Waypoint]:
    """The waypoints of the scripted ``(skill, branch)`` from ``state`` (the goal does not shape them here;
    the fixtures are where ``state`` reports them)."""
    ee = to_np(state.ee_pose)
    cap = to_np(state.object_pose("cap"))
    fx = {name: fixture(state, name) for name in FIXTURES}
    build = {
        "pick": _pick,
        "re_orient": _re_orient,
        "translate": _translate,
        "attach": _attach,
        "drop": _drop,
    }[skill]
    return build(branch, ee, cap, fx, v)


def grasp_transform(ee: np.ndarray, cap: np.ndarray) -> np.ndarray:
    """(7,) cap pose in the TCP frame (measured from the state: slip in the hand is accounted for)."""
    return compose(inverse(ee), cap)


def _pick(branch: str, ee: np.ndarray, cap: np.ndarray, fx: dict[str, np.ndarray], v: Variation) -> list[Waypoint]:
    """Grasp the cap on the platform: from above (lying, standing) or from the side at the -y edge."""
    g_open, g_close = 0.0, 1.0
    plat = fx["platform"]
    if branch == "boundary":
        # in the platform's frame: approach from beyond its -y edge, square to the cap's sides
        r = Rotation.from_euler("z", fixture_yaw(plat) + square_yaw_on(cap, plat) + v.yaw()) * R_SIDE
        c = to_local(plat, cap[:3])
        z = c[2] + 0.003 + v.contact(1)[0]
        v.contact(1)  # an unused draw, kept: it is part of the random stream of every recorded demo
        x = c[0] + v.contact(1)[0]
        y = c[1] + 0.002 + v.contact(1)[0]
        pre = pose(to_world(plat, np.array([x, EDGE_LOCAL_Y - 0.09, z + 0.07])) + v.free(), r)
        front = pose(to_world(plat, np.array([x, EDGE_LOCAL_Y - 0.07, z])), r)
        grasp = pose(to_world(plat, np.array([x, y, z])), r)
        lift = pose(to_world(plat, np.array([x, y - 0.01, z + 0.10])) + v.free(), r)
        return [
            Waypoint(pre, v.t(2.2), g_open, via=v.via()),
            Waypoint(front, v.t(0.8), g_open),
            Waypoint(grasp, v.t(0.9), g_open, dwell=0.1),
            Waypoint(grasp, v.t(0.5), g_close, dwell=0.3),
            Waypoint(lift, v.t(0.9), g_close),
        ]
    if branch == "lying":
        # finger axis perpendicular to the cap's (horizontal) axis, folded into [-90, 90] deg
        phi = math.atan2(cap_axis(cap)[1], cap_axis(cap)[0])
        yaw = wrap(phi + math.pi / 2, math.pi)
    else:
        yaw = square_yaw(cap)
    r = tool_down(yaw + v.yaw())
    z = plat[2] + CAP_HALF + 0.004 + v.contact(1)[0]
    xy = cap[:2] + v.contact(2)
    above = pose([xy[0], xy[1], Z_SAFE] + v.free(), r)
    pre = pose([xy[0], xy[1], z + 0.07], r)
    grasp = pose([xy[0], xy[1], z], r)
    lift = pose([xy[0], xy[1], z + 0.12] + v.free(), r)
    return [
        Waypoint(above, v.t(1.8), g_open, via=v.via()),
        Waypoint(pre, v.t(0.8), g_open),
        Waypoint(grasp, v.t(0.8), g_open, dwell=0.1),
        Waypoint(grasp, v.t(0.5), g_close, dwell=0.3),
        Waypoint(lift, v.t(0.9), g_close),
    ]


def tcp_for(cap_target_pos: np.ndarray, r_tcp: Rotation, grasp: np.ndarray) -> np.ndarray:
    """(7,) TCP pose with orientation ``r_tcp`` that puts the held cap's centre at ``cap_target_pos``."""
    return pose(cap_target_pos - r_tcp.apply(grasp[:3]), r_tcp)


def _re_orient(branch: str, ee: np.ndarray, cap: np.ndarray, fx: dict[str, np.ndarray], v: Variation) -> list[Waypoint]:
    """Turn a cap held lying about the finger axis so its opening faces down; set it down standing."""
    grasp = grasp_transform(ee, cap)
    r0 = rot(ee[3:])
    plat = fx["platform"]
    top = plat[2]
    # rotate about the finger axis (tool y) so that the opening turns down
    theta = -math.pi / 2 if branch == "opening_left" else math.pi / 2
    r1 = r0 * Rotation.from_euler("y", theta)
    # set it down in the middle of the platform (its frame: x in [-0.03, 0.04], y in [-0.05, 0.05])
    c = to_local(plat, cap[:3])
    mid = to_world(plat, np.array([np.clip(c[0], -0.03, 0.04), np.clip(c[1], -0.05, 0.05), 0.0]))
    xy = mid[:2] + v.contact(2)
    place_c = np.array([xy[0], xy[1], top + CAP_HALF + 0.028])
    up = tcp_for(np.array([cap[0], cap[1], top + 0.15]), r0, grasp)
    turn = tcp_for(np.array([xy[0], xy[1], top + 0.13]), r1, grasp)
    place = tcp_for(place_c, r1, grasp)
    back_dir = -r1.apply([0.0, 0.0, 1.0])
    retreat = pose(place[:3] + 0.06 * back_dir + [0, 0, 0.03], r1)
    home = pose([xy[0], xy[1], Z_SAFE] + v.free(), tool_down(0.0))
    return [
        Waypoint(up, v.t(0.9), 1.0),
        Waypoint(turn, v.t(1.6), 1.0, via=v.via()),
        Waypoint(place, v.t(0.9), 1.0, dwell=0.2),
        Waypoint(place, v.t(0.4), 0.0, dwell=0.3),
        Waypoint(retreat, v.t(0.8), 0.0),
        Waypoint(home, v.t(1.4), 0.0),
    ]


def _translate(branch: str, ee: np.ndarray, cap: np.ndarray, fx: dict[str, np.ndarray], v: Variation) -> list[Waypoint]:
    """Set a standing cap held from above down at the boundary, squared to the edge."""
    grasp = grasp_transform(ee, cap)
    r0 = rot(ee[3:])
    plat = fx["platform"]
    # square the cap to the edge: turn the hand by the cap's yaw residual to the platform's sides
    r1 = Rotation.from_euler("z", -square_yaw_on(cap, plat) + v.yaw() * 0.3) * r0
    # the boundary in the platform's frame (x within 40 mm of the edge's middle)
    x = float(np.clip(to_local(plat, cap[:3])[0], -0.04, 0.04))
    tgt = to_world(plat, np.array([x + v.contact(1)[0], BOUNDARY_LOCAL_Y + v.contact(1)[0], CAP_HALF + 0.003]))
    lift = tcp_for(np.array([cap[0], cap[1], plat[2] + 0.10]), r0, grasp)
    above = tcp_for(tgt + [0, 0, 0.07], r1, grasp)
    place = tcp_for(tgt, r1, grasp)
    retreat = pose(place[:3] + [0.0, 0.0, 0.10] + v.free(), r1)
    return [
        Waypoint(lift, v.t(0.6), 1.0),
        Waypoint(above, v.t(1.3), 1.0, via=v.via() * 0.5 if v.rng else None),
        Waypoint(place, v.t(0.8), 1.0, dwell=0.1),
        Waypoint(place, v.t(0.4), 0.0, dwell=0.3),
        Waypoint(retreat, v.t(0.8), 0.0),
    ]


def _attach(branch: str, ee: np.ndarray, cap: np.ndarray, fx: dict[str, np.ndarray], v: Variation) -> list[Waypoint]:
    """Lower the held standing cap over the peg's (square) post and release it."""
    grasp = grasp_transform(ee, cap)
    peg = fx["peg"]
    r_cap_now = rot(cap[3:])
    # target cap orientation: upright, square to the post: the peg's yaw plus the multiple of 90 deg
    # nearest to the cap's current yaw
    yaw = yaw_of(r_cap_now, 0)
    yaw_p = fixture_yaw(peg)
    yaw_t = yaw_p + round((yaw - yaw_p) / (math.pi / 2)) * (math.pi / 2)
    r_cap_t = Rotation.from_euler("z", yaw_t)
    r_tcp = r_cap_t * rot(grasp[3:]).inv()
    seat = to_world(peg, np.array([0.0, 0.0, CAP_HALF + 0.002]))
    lift = pose(ee[:3] + [0, 0, 0.05], rot(ee[3:]))
    above = tcp_for(seat + [0, 0, 0.08] + v.free() * 0.5, r_tcp, grasp)
    near = tcp_for(seat + [0, 0, 0.035], r_tcp, grasp)
    down = tcp_for(seat, r_tcp, grasp)
    retreat = pose(down[:3] + [0, 0, 0.12] + v.free(), r_tcp)
    return [
        Waypoint(lift, v.t(0.5), 1.0),
        Waypoint(above, v.t(1.6), 1.0, via=v.via()),
        Waypoint(near, v.t(0.8), 1.0, dwell=0.2),
        Waypoint(down, v.t(1.0), 1.0, dwell=0.2),
        Waypoint(down, v.t(0.4), 0.0, dwell=0.3),
        Waypoint(retreat, v.t(0.8), 0.0),
    ]


def _drop(branch: str, ee: np.ndarray, cap: np.ndarray, fx: dict[str, np.ndarray], v: Variation) -> list[Waypoint]:
    """Lay the held cap into the pallet (a side-grasped cap is turned to lying on the way)."""
    grasp = grasp_transform(ee, cap)
    r0 = rot(ee[3:])
    if branch == "from_side":
        # turn about the finger axis so the tool points down: the standing cap turns to lying
        theta = math.pi / 2 if axis_world(ee[3:], 0)[2] < 0 else -math.pi / 2
        r1 = r0 * Rotation.from_euler("y", theta)
    else:
        r1 = r0
    tgt = to_world(fx["pallet"], np.array([0.0, 0.0, CAP_HALF + 0.015])) + np.concatenate([v.free(2), [0.0]])
    # a side-grasped cap first backs out beyond the platform's -y edge (its frame), then rises
    back = rot(fx["platform"][3:]).apply([0.0, -0.03 if branch == "from_side" else 0.0, 0.0])
    lift = pose(ee[:3] + back + [0.0, 0.0, 0.06], r0)
    above = tcp_for(tgt + [0, 0, 0.12], r1, grasp)
    low = tcp_for(tgt, r1, grasp)
    retreat = pose(low[:3] + [0, 0, 0.15] + v.free(), r1)
    return [
        Waypoint(lift, v.t(0.6), 1.0),
        Waypoint(above, v.t(2.0), 1.0, via=v.via()),
        Waypoint(low, v.t(0.9), 1.0, dwell=0.1),
        Waypoint(low, v.t(0.3), 0.0, dwell=0.3),
        Waypoint(retreat, v.t(0.8), 0.0),
    ]
