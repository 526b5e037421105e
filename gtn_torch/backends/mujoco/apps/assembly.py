"""Assembly (paper Sec. VI): a hollow cap on an inspection platform goes onto a peg or into a pallet.

Cell (world frame = robot base, metres), see ``docs/assembly.md`` for the decision table:
    platform  fixed box, top at z = 0.20, x in [0.45, 0.65], y in [-0.12, 0.12]; its edge toward the
              pallet (y = -0.12) is "the boundary" where a side grasp fits (the hand below the top).
    cap       free body, a square hollow cap 44 mm (walls 4 mm, top plate at local +z, opening at -z).
              "standing" = local +z up (opening down); "lying" = local z horizontal.
    peg       fixed stand (top z = 0.15) with a 30 mm square post; the cap is attached over it.
    pallet    fixed open box, floor top at z = 0.08, inside 140 x 140 mm; caps are stored lying.
Tool: the parallel gripper (TCP between the pads).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from gtn_torch.backends.application import Application, TaskFailedError
from gtn_torch.backends.base import Backend, ReferenceTrajectory, TaskInstance
from gtn_torch.backends.mujoco.apps.common import (
    CellBackend,
    Variation,
    Waypoint,
    axis_world,
    box_geom,
    compose,
    inverse,
    open_box_geoms,
    pose,
    rot,
    state_from,
    to_np,
    tool_down,
    waypoints_to_reference,
    wrap,
    yaw_of,
)
from gtn_torch.skills.spec import SkillSpec
from gtn_torch.state import State

# --- geometry --------------------------------------------------------------------------------------
PLATFORM_CENTER = np.array([0.55, 0.0])
PLATFORM_HALF = np.array([0.10, 0.12])
PLATFORM_TOP = 0.20
EDGE_Y = PLATFORM_CENTER[1] - PLATFORM_HALF[1]  # the boundary: the edge toward the pallet (-y side)
CAP_HALF = 0.022
CAP_WALL = 0.004
PEG_POS = np.array([0.42, 0.28, 0.15])  # stand top centre
PEG_HALF = 0.015
PEG_HEIGHT = 0.025
PALLET_POS = np.array([0.42, -0.28, 0.08])  # floor top centre
PALLET_INNER = 0.07
PALLET_WALL_H = 0.05
BOUNDARY_Y = EDGE_Y + 0.021  # cap centre at the boundary: 1 mm of the cap over the edge
Z_SAFE = 0.36
HOME_QPOS = [0.0, 0.0, 0.0, -1.57079, 0.0, 1.57079, -0.7853]
HOME_EE = np.array([0.5545, 0.0, 0.5211, 0.0, 0.70714, 0.70707, 0.0])
HOME_EE[3:] /= np.linalg.norm(HOME_EE[3:])

# the side grasp: tool pointing +y (horizontal, from beyond the -y edge), finger axis along world x,
# tool x up (the Panda reaches this with a comfortable configuration; pointing +x near the base it cannot)
R_SIDE = Rotation.from_matrix(np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]]))


def _world_xml() -> str:
    from gtn_torch.backends.mujoco.scene import FLOOR_XML

    plat = box_geom(
        "platform_geom",
        (0, 0, -PLATFORM_TOP / 2),
        (PLATFORM_HALF[0], PLATFORM_HALF[1], PLATFORM_TOP / 2),
        "0.55 0.6 0.68 1",
        'friction="1 0.01 0.001"',
    )
    h, w = CAP_HALF, CAP_WALL
    cap = "\n".join(
        [
            box_geom(
                "cap_top",
                (0, 0, h - w / 2),
                (h, h, w / 2),
                "0.8 0.65 0.2 1",
                'friction="1 0.01 0.001" condim="4" mass="0.014"',
            ),
            box_geom(
                "cap_wxp",
                (h - w / 2, 0, -w / 2),
                (w / 2, h, h - w / 2),
                "0.8 0.65 0.2 1",
                'friction="1 0.01 0.001" condim="4" mass="0.01"',
            ),
            box_geom(
                "cap_wxn",
                (-h + w / 2, 0, -w / 2),
                (w / 2, h, h - w / 2),
                "0.8 0.65 0.2 1",
                'friction="1 0.01 0.001" condim="4" mass="0.01"',
            ),
            box_geom(
                "cap_wyp",
                (0, h - w / 2, -w / 2),
                (h - w, w / 2, h - w / 2),
                "0.75 0.6 0.2 1",
                'friction="1 0.01 0.001" condim="4" mass="0.008"',
            ),
            box_geom(
                "cap_wyn",
                (0, -h + w / 2, -w / 2),
                (h - w, w / 2, h - w / 2),
                "0.75 0.6 0.2 1",
                'friction="1 0.01 0.001" condim="4" mass="0.008"',
            ),
        ]
    )
    stand = box_geom("peg_stand", (0, 0, -PEG_POS[2] / 2), (0.05, 0.05, PEG_POS[2] / 2), "0.4 0.4 0.45 1")
    post = box_geom("peg_post", (0, 0, PEG_HEIGHT / 2), (PEG_HALF, PEG_HALF, PEG_HEIGHT / 2), "0.7 0.2 0.2 1")
    pallet = open_box_geoms(
        "pallet", (PALLET_INNER, PALLET_INNER), 0.01, PALLET_WALL_H, PALLET_POS[2], "0.3 0.45 0.3 1"
    )
    c = PLATFORM_CENTER
    return f"""
{FLOOR_XML}
<body name="platform" pos="{c[0]} {c[1]} {PLATFORM_TOP}">{plat}</body>
<body name="peg" pos="{PEG_POS[0]} {PEG_POS[1]} {PEG_POS[2]}">{stand}{post}</body>
<body name="pallet" pos="{PALLET_POS[0]} {PALLET_POS[1]} {PALLET_POS[2]}">{pallet}</body>
<body name="cap" pos="{c[0]} {c[1]} {PLATFORM_TOP + CAP_HALF}">
  <freejoint/>
  {cap}
</body>
"""


def scene_spec():
    """The assembly cell's ``SceneSpec`` (parallel gripper)."""
    from gtn_torch.backends.mujoco.scene import FLOOR_ASSETS_XML, SceneSpec

    world = _world_xml()
    return SceneSpec(
        tool="gripper",
        world_xml=world,
        graspable=("cap",),
        assets_xml=FLOOR_ASSETS_XML,
        options={"timestep": 0.002, "impratio": 5, "cone": "elliptic"},
        name="assembly",
    )


# --- perception of the cap ---------------------------------------------------------------------------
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


def _square_yaw(cap_pose: np.ndarray) -> float:
    """Yaw of a standing cap modulo 90 deg, in [-45, 45) deg."""
    return wrap(yaw_of(rot(cap_pose[3:]), 0), math.pi / 2)


def on_platform(p: np.ndarray) -> bool:
    d = np.abs(p[:2] - PLATFORM_CENTER)
    return bool(np.all(d < PLATFORM_HALF) and PLATFORM_TOP < p[2] < PLATFORM_TOP + 0.045)


def at_boundary(cap_pose: np.ndarray, yaw_tol: float = math.radians(12)) -> bool:
    """Standing cap close enough to the -y edge (and square to it) for the side grasp."""
    y = cap_pose[1]
    return bool(
        cap_orientation(cap_pose) == "standing"
        and on_platform(cap_pose[:3])
        and EDGE_Y + 0.010 <= y <= EDGE_Y + 0.032
        and abs(_square_yaw(cap_pose)) < yaw_tol
        and 0.49 < cap_pose[0] < 0.61
    )


class Assembly(Application):
    """The assembly application; see ``docs/assembly.md``.

    Params (``default_params()``): ``p_standing`` (cap arrives standing, else lying), ``p_boundary``
    (a standing cap arrives at the boundary), ``p_inspection_ok`` (verdict "ok": goal = peg),
    ``p_opening_left`` (a lying cap's opening points to +y), ``lying_cone_deg`` (spread of the lying
    cap's opening heading around +-y), ``xy_jitter`` (half-range of the cap's position inside the
    interior region).
    """

    name = "assembly"

    @classmethod
    def default_params(cls) -> dict[str, Any]:
        return {
            "p_standing": 0.5,
            "p_boundary": 0.3,
            "p_inspection_ok": 0.5,
            "p_opening_left": 0.5,
            "lying_cone_deg": 40.0,
            "xy_jitter": 1.0,
        }

    def __init__(self, params=None) -> None:
        super().__init__(params)
        cap = (("cap", "square_z"),)
        self._skills = {
            # components_per_branch: about one per 0.3 s of the mean demonstration; the square cap is
            # symmetric under quarter turns about its axis, so its frame is canonicalised.
            "pick": SkillSpec("pick", ("cap",), ("lying", "standing", "boundary"), 18, cap),
            "re_orient": SkillSpec("re_orient", ("cap",), ("opening_left", "opening_right"), 21, cap),
            "translate": SkillSpec("translate", ("cap", "platform"), ("default",), 16, cap),
            "attach": SkillSpec("attach", ("cap", "peg"), ("default",), 18, cap),
            "drop": SkillSpec("drop", ("cap", "pallet"), ("from_top", "from_side"), 17, cap),
        }

    @property
    def skills(self) -> dict[str, SkillSpec]:
        return dict(self._skills)

    @property
    def fact_schema(self) -> dict[str, Any]:
        return {"inspection_ok": "bool", "cap_orientation": ["standing", "lying", "upside_down", "tilted"]}

    @property
    def tolerances(self) -> dict[str, float]:
        return {
            "peg_xy_m": 0.006,
            "peg_z_m": 0.006,
            "peg_tilt_rad": math.radians(10),
            "pallet_margin_m": 0.0,
            "pallet_lying_tilt_rad": math.radians(25),
        }

    # -- fixtures -------------------------------------------------------------------------------------
    @staticmethod
    def fixture_poses() -> dict[str, np.ndarray]:
        ident = [1.0, 0.0, 0.0, 0.0]
        return {
            "platform": np.array([*PLATFORM_CENTER, PLATFORM_TOP, *ident]),
            "peg": np.array([*PEG_POS, *ident]),
            "pallet": np.array([*PALLET_POS, *ident]),
        }

    def perceive(self, state: State, memory: dict, instance: TaskInstance | None) -> dict[str, Any]:
        """Facts: ``inspection_ok`` (the verdict, from the instance) and ``cap_orientation``."""
        facts: dict[str, Any] = {}
        if instance is not None and "inspection_ok" in instance.initial.facts:
            facts["inspection_ok"] = bool(instance.initial.facts["inspection_ok"])
        if "cap" in state.objects:
            facts["cap_orientation"] = cap_orientation(to_np(state.objects["cap"]))
        return facts

    # -- instances ------------------------------------------------------------------------------------
    def sample_instance(self, seed: int) -> TaskInstance:
        rng = np.random.default_rng(seed)
        p = self.params
        standing = bool(rng.random() < p["p_standing"])
        boundary = standing and bool(rng.random() < p["p_boundary"])
        ok = bool(rng.random() < p["p_inspection_ok"])
        j = float(p["xy_jitter"])
        z = PLATFORM_TOP + CAP_HALF + 0.0005
        if boundary:
            xy = np.array([0.555 + rng.uniform(-0.04, 0.04) * j, EDGE_Y + rng.uniform(0.016, 0.026)])
            r = Rotation.from_euler("z", math.radians(rng.uniform(-8, 8)))
            case = "standing_boundary"
        elif standing:
            xy = np.array([0.555 + rng.uniform(-0.045, 0.045) * j, rng.uniform(-0.07, 0.07) * j])
            r = Rotation.from_euler("z", rng.uniform(-math.pi / 4, math.pi / 4))
            case = "standing"
        else:
            xy = np.array([0.555 + rng.uniform(-0.045, 0.045) * j, rng.uniform(-0.06, 0.06) * j])
            left = bool(rng.random() < p["p_opening_left"])
            phi = (math.pi / 2 if left else -math.pi / 2) + math.radians(
                rng.uniform(-1, 1) * p["lying_cone_deg"]
            )
            # local -z (the opening) to heading phi, lying on a side wall
            r = Rotation.from_euler("z", phi) * Rotation.from_euler("y", -math.pi / 2)
            case = "lying_left" if left else "lying_right"
        cap0 = pose([xy[0], xy[1], z], r)
        fixtures = self.fixture_poses()
        facts = {"inspection_ok": ok, "cap_orientation": cap_orientation(cap0)}
        initial = state_from(HOME_EE, 0.0, {"cap": cap0, **fixtures}, facts)
        if ok:
            goal_cap = pose(PEG_POS + [0, 0, CAP_HALF], Rotation.identity())
        else:
            goal_cap = pose(PALLET_POS + [0, 0, CAP_HALF], Rotation.from_euler("y", -math.pi / 2))
        goal_facts = {"inspection_ok": ok, "cap_orientation": "standing" if ok else "lying"}
        goal = state_from(HOME_EE, 0.0, {"cap": goal_cap, **fixtures}, goal_facts)
        return TaskInstance(
            initial=initial,
            goal=goal,
            seed=int(seed),
            info={"case": case, "target": "peg" if ok else "pallet", "robot_qpos": HOME_QPOS},
        )

    @staticmethod
    def target_of(goal: State) -> str:
        """ "peg" or "pallet": where the goal puts the cap (the nearer fixture)."""
        c = to_np(goal.object_pose("cap"))[:3]
        return "peg" if np.linalg.norm(c - PEG_POS) < np.linalg.norm(c - PALLET_POS) else "pallet"

    # -- success ----------------------------------------------------------------------------------------
    def _on_peg(self, cap: np.ndarray) -> bool:
        tol = self.tolerances
        return bool(
            cap_axis(cap)[2] > math.cos(tol["peg_tilt_rad"])
            and np.linalg.norm(cap[:2] - PEG_POS[:2]) < tol["peg_xy_m"]
            and abs(cap[2] - (PEG_POS[2] + CAP_HALF)) < tol["peg_z_m"]
        )

    def _in_pallet(self, cap: np.ndarray) -> bool:
        tol = self.tolerances
        d = np.abs(cap[:2] - PALLET_POS[:2])
        return bool(
            np.all(d < PALLET_INNER - tol["pallet_margin_m"])
            and PALLET_POS[2] < cap[2] < PALLET_POS[2] + PALLET_WALL_H
            and abs(cap_axis(cap)[2]) < math.sin(tol["pallet_lying_tilt_rad"])
        )

    def is_solved(self, state: State, goal: State) -> bool:
        cap = to_np(state.object_pose("cap"))
        if state.gripper > 0.5:
            return False
        return self._on_peg(cap) if self.target_of(goal) == "peg" else self._in_pallet(cap)

    @staticmethod
    def held(state: State) -> bool:
        """Gripper closed on the cap (the cap within 35 mm of the TCP)."""
        cap = to_np(state.object_pose("cap"))
        return bool(state.gripper > 0.5 and np.linalg.norm(cap[:3] - to_np(state.ee_pose)[:3]) < 0.035)

    @staticmethod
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

    def is_failed(self, state: State, goal: State) -> bool:
        if self.is_solved(state, goal):
            return False
        cap = to_np(state.object_pose("cap"))
        if self.held(state):
            return self.grasp_kind(state) == "other"
        return not (on_platform(cap[:3]) and cap_orientation(cap) in ("standing", "lying"))

    # -- the operator -----------------------------------------------------------------------------------
    @staticmethod
    def opening_branch(state: State) -> str:
        """re_orient branch of a held lying cap: which side of the hand (tool +x) its opening faces."""
        cap = to_np(state.object_pose("cap"))
        tool_x = axis_world(to_np(state.ee_pose)[3:], 0)
        return "opening_left" if float(np.dot(-cap_axis(cap), tool_x)) > 0 else "opening_right"

    def expert_decision(self, state: State, goal: State) -> tuple[str, str] | None:
        if self.is_solved(state, goal):
            return None
        if self.is_failed(state, goal):
            raise TaskFailedError(
                f"assembly: no skill recovers the cap at {to_np(state.object_pose('cap')).round(3)}"
            )
        target = self.target_of(goal)
        cap = to_np(state.object_pose("cap"))
        if self.held(state):
            kind = self.grasp_kind(state)
            if kind == "lying_top":
                return (
                    ("drop", "from_top") if target == "pallet" else ("re_orient", self.opening_branch(state))
                )
            if kind == "standing_top":
                return ("attach", "default") if target == "peg" else ("translate", "default")
            return ("drop", "from_side") if target == "pallet" else ("attach", "default")
        if cap_orientation(cap) == "lying":
            return ("pick", "lying")
        if target == "pallet" and at_boundary(cap):
            return ("pick", "boundary")
        return ("pick", "standing")

    def skill_effect_reached(self, skill: str, branch: str, before: State, after: State) -> bool:
        self.check_skill(skill, branch)
        cap0 = to_np(before.object_pose("cap"))
        cap = to_np(after.object_pose("cap"))
        if skill == "pick":
            return self.held(after) and cap[2] > cap0[2] + 0.03
        if skill == "re_orient":
            return not self.held(after) and cap_orientation(cap) == "standing" and on_platform(cap[:3])
        if skill == "translate":
            return not self.held(after) and at_boundary(cap)
        if skill == "attach":
            return after.gripper < 0.5 and self._on_peg(cap)
        return after.gripper < 0.5 and self._in_pallet(cap)  # drop

    # -- the demonstrator ---------------------------------------------------------------------------------
    def expert_reference(
        self, skill: str, branch: str, state: State, goal: State, rng: np.random.Generator | None = None
    ) -> ReferenceTrajectory:
        self.check_skill(skill, branch)
        v = Variation(rng)
        ee = to_np(state.ee_pose)
        cap = to_np(state.object_pose("cap"))
        build = {
            "pick": self._pick,
            "re_orient": self._re_orient,
            "translate": self._translate,
            "attach": self._attach,
            "drop": self._drop,
        }[skill]
        wps = build(branch, ee, cap, v)
        return waypoints_to_reference(ee, state.gripper, wps)

    @staticmethod
    def _grasp_transform(ee: np.ndarray, cap: np.ndarray) -> np.ndarray:
        """(7,) cap pose in the TCP frame (measured from the state: slip in the hand is accounted for)."""
        return compose(inverse(ee), cap)

    def _pick(self, branch: str, ee: np.ndarray, cap: np.ndarray, v: Variation) -> list[Waypoint]:
        g_open, g_close = 0.0, 1.0
        if branch == "boundary":
            r = Rotation.from_euler("z", _square_yaw(cap) + v.yaw()) * R_SIDE
            z = cap[2] + 0.003 + v.contact(1)[0]
            y = cap[1] + v.contact(1)[0]
            x = cap[0] + v.contact(1)[0]
            y = cap[1] + 0.002 + v.contact(1)[0]
            pre = pose([x, EDGE_Y - 0.09, z + 0.07] + v.free(), r)
            front = pose([x, EDGE_Y - 0.07, z], r)
            grasp = pose([x, y, z], r)
            lift = pose([x, y - 0.01, z + 0.10] + v.free(), r)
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
            yaw = _square_yaw(cap)
        r = tool_down(yaw + v.yaw())
        z = PLATFORM_TOP + CAP_HALF + 0.004 + v.contact(1)[0]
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

    @staticmethod
    def _tcp_for(cap_target_pos: np.ndarray, r_tcp: Rotation, grasp: np.ndarray) -> np.ndarray:
        """(7,) TCP pose with orientation ``r_tcp`` that puts the held cap's centre at ``cap_target_pos``."""
        return pose(cap_target_pos - r_tcp.apply(grasp[:3]), r_tcp)

    def _re_orient(self, branch: str, ee: np.ndarray, cap: np.ndarray, v: Variation) -> list[Waypoint]:
        grasp = self._grasp_transform(ee, cap)
        r0 = rot(ee[3:])
        # rotate about the finger axis (tool y) so that the opening turns down
        theta = -math.pi / 2 if branch == "opening_left" else math.pi / 2
        r1 = r0 * Rotation.from_euler("y", theta)
        xy = np.array([np.clip(cap[0], 0.52, 0.59), np.clip(cap[1], -0.05, 0.05)]) + v.contact(2)
        place_c = np.array([xy[0], xy[1], PLATFORM_TOP + CAP_HALF + 0.028])
        up = self._tcp_for(np.array([cap[0], cap[1], PLATFORM_TOP + 0.15]), r0, grasp)
        turn = self._tcp_for(np.array([xy[0], xy[1], PLATFORM_TOP + 0.13]), r1, grasp)
        place = self._tcp_for(place_c, r1, grasp)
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

    def _translate(self, branch: str, ee: np.ndarray, cap: np.ndarray, v: Variation) -> list[Waypoint]:
        grasp = self._grasp_transform(ee, cap)
        r0 = rot(ee[3:])
        # square the cap to the edge: turn the hand by the cap's yaw residual
        r1 = Rotation.from_euler("z", -_square_yaw(cap) + v.yaw() * 0.3) * r0
        x = float(np.clip(cap[0], 0.51, 0.59))
        tgt = np.array([x + v.contact(1)[0], BOUNDARY_Y + v.contact(1)[0], PLATFORM_TOP + CAP_HALF + 0.003])
        lift = self._tcp_for(np.array([cap[0], cap[1], PLATFORM_TOP + 0.10]), r0, grasp)
        above = self._tcp_for(tgt + [0, 0, 0.07], r1, grasp)
        place = self._tcp_for(tgt, r1, grasp)
        retreat = pose(place[:3] + [0.0, 0.0, 0.10] + v.free(), r1)
        return [
            Waypoint(lift, v.t(0.6), 1.0),
            Waypoint(above, v.t(1.3), 1.0, via=v.via() * 0.5 if v.rng else None),
            Waypoint(place, v.t(0.8), 1.0, dwell=0.1),
            Waypoint(place, v.t(0.4), 0.0, dwell=0.3),
            Waypoint(retreat, v.t(0.8), 0.0),
        ]

    def _attach(self, branch: str, ee: np.ndarray, cap: np.ndarray, v: Variation) -> list[Waypoint]:
        grasp = self._grasp_transform(ee, cap)
        r_cap_now = rot(cap[3:])
        # target cap orientation: upright, yaw the nearest multiple of 90 deg to its current yaw
        yaw = yaw_of(r_cap_now, 0)
        yaw_t = round(yaw / (math.pi / 2)) * (math.pi / 2)
        r_cap_t = Rotation.from_euler("z", yaw_t)
        r_tcp = r_cap_t * rot(grasp[3:]).inv()
        seat = PEG_POS + [0.0, 0.0, CAP_HALF + 0.002]
        lift = pose(ee[:3] + [0, 0, 0.05], rot(ee[3:]))
        above = self._tcp_for(seat + [0, 0, 0.08] + v.free() * 0.5, r_tcp, grasp)
        near = self._tcp_for(seat + [0, 0, 0.035], r_tcp, grasp)
        down = self._tcp_for(seat, r_tcp, grasp)
        retreat = pose(down[:3] + [0, 0, 0.12] + v.free(), r_tcp)
        return [
            Waypoint(lift, v.t(0.5), 1.0),
            Waypoint(above, v.t(1.6), 1.0, via=v.via()),
            Waypoint(near, v.t(0.8), 1.0, dwell=0.2),
            Waypoint(down, v.t(1.0), 1.0, dwell=0.2),
            Waypoint(down, v.t(0.4), 0.0, dwell=0.3),
            Waypoint(retreat, v.t(0.8), 0.0),
        ]

    def _drop(self, branch: str, ee: np.ndarray, cap: np.ndarray, v: Variation) -> list[Waypoint]:
        grasp = self._grasp_transform(ee, cap)
        r0 = rot(ee[3:])
        if branch == "from_side":
            # turn about the finger axis so the tool points down: the standing cap turns to lying
            theta = math.pi / 2 if axis_world(ee[3:], 0)[2] < 0 else -math.pi / 2
            r1 = r0 * Rotation.from_euler("y", theta)
        else:
            r1 = r0
        tgt = PALLET_POS + [0.0, 0.0, CAP_HALF + 0.015] + np.concatenate([v.free(2), [0.0]])
        lift = pose(ee[:3] + [0.0, -0.03 if branch == "from_side" else 0.0, 0.06], r0)
        above = self._tcp_for(tgt + [0, 0, 0.12], r1, grasp)
        low = self._tcp_for(tgt, r1, grasp)
        retreat = pose(low[:3] + [0, 0, 0.15] + v.free(), r1)
        return [
            Waypoint(lift, v.t(0.6), 1.0),
            Waypoint(above, v.t(2.0), 1.0, via=v.via()),
            Waypoint(low, v.t(0.9), 1.0, dwell=0.1),
            Waypoint(low, v.t(0.3), 0.0, dwell=0.3),
            Waypoint(retreat, v.t(0.8), 0.0),
        ]

    # -- the cell ------------------------------------------------------------------------------------
    # -- the operator console ---------------------------------------------------------------------------
    def describe(self, state: State, goal: State) -> list[str]:
        """How the cap lies (standing, lying with its opening toward +-y, upside down), where it is
        (on the platform, its distance to the boundary edge in cm, in the hand), the inspection verdict
        and the distance to the goal fixture."""
        cap = to_np(state.object_pose("cap"))
        kind = cap_orientation(cap)
        if kind == "lying":
            opening = -cap_axis(cap)
            side = "+y" if opening[1] > 0 else "-y"
            orient = f"cap lying, opening toward {side}"
        else:
            orient = {"standing": "cap standing (opening down)", "upside_down": "cap upside down",
                      "tilted": "cap tilted"}[kind]
        lines = [orient]
        if self.held(state):
            grasp = {"lying_top": "from above, lying", "standing_top": "from above, standing",
                     "standing_side": "from the side, standing", "other": "in an unusual grasp"}
            lines.append(f"cap: held by the gripper {grasp[self.grasp_kind(state)]}")
        elif on_platform(cap[:3]):
            edge = 100 * float(cap[1] - EDGE_Y)
            where = "at the boundary (side grasp fits)" if at_boundary(cap) else "on the platform"
            lines.append(f"cap: {where}, centre {edge:.1f} cm from the boundary edge (-y side)")
        else:
            lines.append(f"cap: off the platform, at {100 * cap[:3].round(3)} cm")
        ok = state.facts.get("inspection_ok")
        target = self.target_of(goal)
        verdict = "inspection ok" if ok else ("inspection failed" if ok is not None else "inspection unknown")
        fixture = PEG_POS if target == "peg" else PALLET_POS
        dist = 100 * float(np.linalg.norm(cap[:3] - fixture))
        lines.append(f"{verdict}: the goal is the {target} ({dist:.1f} cm away)")
        return lines

    def describe_skills(self) -> dict[str, tuple[str, dict[str, str]]]:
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

    def make_backend(self) -> Backend:
        from gtn_torch.backends.mujoco.backend import MujocoBackend

        inner = MujocoBackend(scene_spec())
        return CellBackend(inner, fixtures=("platform", "peg", "pallet"), perceive=self.perceive)
