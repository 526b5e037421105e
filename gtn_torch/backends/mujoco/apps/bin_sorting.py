"""Bin sorting (paper Sec. VI): a box with a barcode is picked from a bin, scanned and sorted.

Cell (world frame = robot base, metres), see ``docs/bin_sorting.md`` for the decision table:
    source_bin    fixed open bin, floor top z = 0.02 at (0.50, 0), inside 260 x 260 mm, walls 160 mm
                  high (a straight suction approach next to a wall would hit it with the tool mount).
    box           free body, a 50 mm cube, 0.2 kg, friction 0.5; the barcode is on its local +z face.
    scanner       fixed post; its read zone is the 80 mm cube centred 0.10 m above its window; it reads
                  every face except the one under the suction cup (the top).
    flip_station  fixed pedestal (top z = 0.10); the box is set down on it turned by 90 deg and re-picked.
    target_bin    fixed open bin for product "A".
    sort_area     fixed table (top z = 0.05) with 2 x 3 slots for product "B".
Tool: the suction cup (friction 2, so it can press-and-shift a box by friction).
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

SRC_POS = np.array([0.56, 0.0, 0.02])
SRC_HALF = 0.13
SRC_WALL_H = 0.16
BOX_HALF = 0.025
TGT_POS = np.array([0.40, -0.42, 0.02])
TGT_HALF = 0.10
TGT_WALL_H = 0.10
SORT_POS = np.array([0.40, 0.42, 0.05])  # table top centre
SORT_HALF = np.array([0.10, 0.14])
SLOTS = [np.array([x, y]) for x in (0.35, 0.45) for y in (0.33, 0.42, 0.51)]
SCANNER_POS = np.array([0.30, -0.20, 0.10])  # window centre
SCAN_ZONE = SCANNER_POS + np.array([0.0, 0.0, 0.10])
SCAN_ZONE_HALF = 0.04
FLIP_POS = np.array([0.60, 0.24, 0.10])  # pedestal top centre
FLIP_HALF = 0.04
WALL_NEAR = 0.06  # box centre closer than this to a wall's inner face: "near the wall"
TILT = math.radians(15)
Z_SAFE = 0.34
HOME_QPOS = [0.0, 0.0, 0.0, -1.57079, 0.0, 1.57079, -0.7853]
HOME_EE = np.array([0.5545, 0.0, 0.5245, 0.0, 0.70714, 0.70707, 0.0])
HOME_EE[3:] /= np.linalg.norm(HOME_EE[3:])
WALLS = ("xp", "xn", "yp", "yn")
CORNERS = ("pp", "pn", "np", "nn")  # signs of (x, y) of the corner in the bin frame


def _world_xml() -> str:
    from gtn_torch.backends.mujoco.scene import FLOOR_XML

    # box/bin friction 0.3: a 50 mm cube pushed at its top face tips over once mu >= half-width / height
    f = 'friction="0.3 0.01 0.001"'
    src = open_box_geoms("src", (SRC_HALF, SRC_HALF), 0.01, SRC_WALL_H, SRC_POS[2], "0.35 0.45 0.6 1", f)
    tgt = open_box_geoms("tgt", (TGT_HALF, TGT_HALF), 0.01, TGT_WALL_H, TGT_POS[2], "0.3 0.55 0.3 1", f)
    sort = box_geom(
        "sort_table",
        (0, 0, -SORT_POS[2] / 2),
        (SORT_HALF[0], SORT_HALF[1], SORT_POS[2] / 2),
        "0.6 0.55 0.45 1",
        f,
    )
    slots = "".join(
        f'<site name="slot_{i}" pos="{s[0] - SORT_POS[0]:.3f} {s[1] - SORT_POS[1]:.3f} 0.0005" type="box" '
        f'size="0.03 0.03 0.0005" rgba="1 1 1 0.5"/>'
        for i, s in enumerate(SLOTS)
    )
    scanner = (
        box_geom(
            "scanner_post", (0, 0, -SCANNER_POS[2] / 2), (0.03, 0.03, SCANNER_POS[2] / 2), "0.2 0.2 0.2 1"
        )
        + box_geom("scanner_window", (0, 0, 0.001), (0.025, 0.025, 0.001), "0.8 0.1 0.1 1")
        + f'<site name="scan_zone" pos="0 0 0.10" type="box" size="{SCAN_ZONE_HALF} {SCAN_ZONE_HALF} '
        f'{SCAN_ZONE_HALF}" rgba="1 0 0 0.08"/>'
    )
    flip = box_geom(
        "flip_pedestal",
        (0, 0, -FLIP_POS[2] / 2),
        (FLIP_HALF, FLIP_HALF, FLIP_POS[2] / 2),
        "0.5 0.5 0.55 1",
        f,
    )
    h = BOX_HALF
    box = box_geom(
        "box_geom", (0, 0, 0), (h, h, h), "0.85 0.6 0.3 1", f'{f} mass="0.2" condim="4"'
    ) + box_geom(
        "barcode",
        (0, 0, h - 0.0005),
        (0.018, 0.012, 0.0006),
        "0.05 0.05 0.05 1",
        'contype="0" conaffinity="0" mass="0.0001"',
    )
    return f"""
{FLOOR_XML}
<body name="source_bin" pos="{SRC_POS[0]} {SRC_POS[1]} {SRC_POS[2]}">{src}</body>
<body name="target_bin" pos="{TGT_POS[0]} {TGT_POS[1]} {TGT_POS[2]}">{tgt}</body>
<body name="sort_area" pos="{SORT_POS[0]} {SORT_POS[1]} {SORT_POS[2]}">{sort}{slots}</body>
<body name="scanner" pos="{SCANNER_POS[0]} {SCANNER_POS[1]} {SCANNER_POS[2]}">{scanner}</body>
<body name="flip_station" pos="{FLIP_POS[0]} {FLIP_POS[1]} {FLIP_POS[2]}">{flip}</body>
<body name="box" pos="{SRC_POS[0]} {SRC_POS[1]} {SRC_POS[2] + h}">
  <freejoint/>
  {box}
</body>
"""


def scene_spec():
    """The bin-sorting cell's ``SceneSpec`` (suction cup); press-and-shift needs the friction options."""
    from gtn_torch.backends.mujoco.scene import FLOOR_ASSETS_XML, SceneSpec

    return SceneSpec(
        tool="suction",
        world_xml=_world_xml(),
        graspable=("box",),
        assets_xml=FLOOR_ASSETS_XML,
        options={"timestep": 0.002, "impratio": 10, "noslip_iterations": 5, "cone": "elliptic"},
        name="bin_sorting",
    )


# --- perception ----------------------------------------------------------------------------------------
def barcode_face(box_pose: np.ndarray) -> str:
    """ "top", "bottom" or "side": where the barcode (local +z face) points in the world."""
    nz = axis_world(box_pose[3:], 2)[2]
    return "top" if nz > 0.7 else ("bottom" if nz < -0.7 else "side")


def wall_distances(box_pose: np.ndarray) -> dict[str, float]:
    """Distance (m) of the box centre to each inner wall face of the source bin."""
    u, w = box_pose[0] - SRC_POS[0], box_pose[1] - SRC_POS[1]
    return {"xp": SRC_HALF - u, "xn": SRC_HALF + u, "yp": SRC_HALF - w, "yn": SRC_HALF + w}


def in_source_bin(p: np.ndarray) -> bool:
    return bool(
        abs(p[0] - SRC_POS[0]) < SRC_HALF
        and abs(p[1] - SRC_POS[1]) < SRC_HALF
        and SRC_POS[2] < p[2] < SRC_POS[2] + 0.08
    )


def corner_of(box_pose: np.ndarray) -> str | None:
    """The corner ("pp", "pn", "np", "nn") the box sits in, or None."""
    d = wall_distances(box_pose)
    sx = "p" if d["xp"] < WALL_NEAR else ("n" if d["xn"] < WALL_NEAR else None)
    sy = "p" if d["yp"] < WALL_NEAR else ("n" if d["yn"] < WALL_NEAR else None)
    return sx + sy if sx and sy else None


def pick_branch(box_pose: np.ndarray) -> str:
    """ "centre" or "wall_<xp|xn|yp|yn>" (the nearest wall closer than WALL_NEAR)."""
    d = wall_distances(box_pose)
    wall = min(d, key=d.get)
    return f"wall_{wall}" if d[wall] < WALL_NEAR else "centre"


def box_flat(box_pose: np.ndarray, tol: float = math.radians(10)) -> bool:
    r = rot(box_pose[3:])
    return bool(max(abs(r.apply(np.eye(3)[i])[2]) for i in range(3)) > math.cos(tol))


def box_square_yaw(box_pose: np.ndarray) -> float:
    """Yaw (rad) of a flat box modulo 90 deg in [-45, 45): heading of its most horizontal local axis."""
    r = rot(box_pose[3:])
    axes = [r.apply(np.eye(3)[i]) for i in range(3)]
    a = min(axes, key=lambda v: abs(v[2]))
    return wrap(math.atan2(a[1], a[0]), math.pi / 2)


def in_target_bin(p: np.ndarray) -> bool:
    return bool(
        abs(p[0] - TGT_POS[0]) < TGT_HALF
        and abs(p[1] - TGT_POS[1]) < TGT_HALF
        and TGT_POS[2] < p[2] < TGT_POS[2] + TGT_WALL_H
    )


def on_sort_table(p: np.ndarray) -> bool:
    return bool(
        np.all(np.abs(p[:2] - SORT_POS[:2]) < SORT_HALF) and abs(p[2] - (SORT_POS[2] + BOX_HALF)) < 0.01
    )


def in_scan_zone(p: np.ndarray) -> bool:
    return bool(np.all(np.abs(p - SCAN_ZONE) < SCAN_ZONE_HALF))


class BinSorting(Application):
    """The bin-sorting application; see ``docs/bin_sorting.md``.

    Params: ``p_corner`` / ``p_wall`` (box starts in a corner / next to one wall, else in the centre
    region), ``p_barcode_top`` / ``p_barcode_bottom`` (barcode face up / down, else on a side),
    ``p_product_a`` (product "A" goes into the target bin, "B" into a sorting slot).
    """

    name = "bin_sorting"

    @classmethod
    def default_params(cls) -> dict[str, Any]:
        return {
            "p_corner": 0.3,
            "p_wall": 0.35,
            "p_barcode_top": 0.4,
            "p_barcode_bottom": 0.2,
            "p_product_a": 0.5,
        }

    def _validate_params(self) -> None:
        super()._validate_params()
        from gtn_torch.errors import GtnInputError

        p = self.params
        for a, b in (("p_corner", "p_wall"), ("p_barcode_top", "p_barcode_bottom")):
            if p[a] + p[b] > 1.0 + 1e-12:
                raise GtnInputError(f"BinSorting params: {a} + {b} must be <= 1, got {p[a] + p[b]}")

    def __init__(self, params=None) -> None:
        super().__init__(params)
        # components_per_branch: about one per 0.3 s of the mean demonstration (fewer cut the corners of
        # the approach paths near the bin walls); the box is a cube, so its frame is canonicalised.
        box = (("box", "cube"),)
        self._skills = {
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

    @property
    def skills(self) -> dict[str, SkillSpec]:
        return dict(self._skills)

    @property
    def fact_schema(self) -> dict[str, Any]:
        return {"barcode_face": ["top", "bottom", "side"], "scanned": "bool", "product": ["A", "B", "unknown"]}

    @property
    def tolerances(self) -> dict[str, float]:
        return {
            "slot_xy_m": 0.02,
            "slot_z_m": 0.01,
            "slot_yaw_rad": math.radians(15),
            "flat_rad": math.radians(10),
            "bin_margin_m": 0.0,
        }

    @staticmethod
    def fixture_poses() -> dict[str, np.ndarray]:
        ident = [1.0, 0.0, 0.0, 0.0]
        return {
            "source_bin": np.array([*SRC_POS, *ident]),
            "target_bin": np.array([*TGT_POS, *ident]),
            "sort_area": np.array([*SORT_POS, *ident]),
            "scanner": np.array([*SCANNER_POS, *ident]),
            "flip_station": np.array([*FLIP_POS, *ident]),
        }

    @staticmethod
    def held(state: State) -> bool:
        box = to_np(state.object_pose("box"))
        return bool(state.gripper > 0.5 and np.linalg.norm(box[:3] - to_np(state.ee_pose)[:3]) < 0.05)

    def perceive(self, state: State, memory: dict, instance: TaskInstance | None) -> dict[str, Any]:
        """Facts ``barcode_face``, ``scanned`` (latched once the scanner read the barcode) and ``product``."""
        box = to_np(state.object_pose("box"))
        face = barcode_face(box)
        if self.held(state) and in_scan_zone(box[:3]) and face != "top":
            memory["scanned"] = True
        scanned = bool(memory.get("scanned", False))
        product = "unknown"
        if scanned and instance is not None:
            product = str(instance.info.get("product", "unknown"))
        return {"barcode_face": face, "scanned": scanned, "product": product}

    # -- instances -------------------------------------------------------------------------------------
    def sample_instance(self, seed: int) -> TaskInstance:
        rng = np.random.default_rng(seed)
        p = self.params
        u = rng.random()
        lim = SRC_HALF - WALL_NEAR - 0.008
        if u < p["p_corner"]:
            corner = CORNERS[int(rng.integers(4))]
            sx, sy = (1 if corner[0] == "p" else -1), (1 if corner[1] == "p" else -1)
            off = np.array(
                [sx * (SRC_HALF - rng.uniform(0.032, 0.05)), sy * (SRC_HALF - rng.uniform(0.032, 0.05))]
            )
            yaw = math.radians(rng.uniform(-10, 10))
            case = f"corner_{corner}"
        elif u < p["p_corner"] + p["p_wall"]:
            wall = WALLS[int(rng.integers(4))]
            d = SRC_HALF - rng.uniform(0.032, 0.05)
            t = rng.uniform(-lim, lim)
            sign = 1 if wall[1] == "p" else -1
            off = np.array([sign * d, t]) if wall[0] == "x" else np.array([t, sign * d])
            yaw = math.radians(rng.uniform(-10, 10))
            case = f"wall_{wall}"
        else:
            off = rng.uniform(-lim, lim, 2)
            yaw = rng.uniform(-math.pi / 4, math.pi / 4)
            case = "centre"
        v = rng.random()
        if v < p["p_barcode_top"]:
            face_rot, face = Rotation.identity(), "top"
        elif v < p["p_barcode_top"] + p["p_barcode_bottom"]:
            face_rot, face = Rotation.from_euler("x", math.pi), "bottom"
        else:
            k = int(rng.integers(4))
            face_rot, face = (
                Rotation.from_euler("z", k * math.pi / 2) * Rotation.from_euler("x", math.pi / 2),
                "side",
            )
        product = "A" if rng.random() < p["p_product_a"] else "B"
        box0 = pose(
            [SRC_POS[0] + off[0], SRC_POS[1] + off[1], SRC_POS[2] + BOX_HALF + 0.0005],
            Rotation.from_euler("z", yaw) * face_rot,
        )
        fixtures = self.fixture_poses()
        facts0 = {"barcode_face": barcode_face(box0), "scanned": False, "product": "unknown"}
        initial = state_from(HOME_EE, 0.0, {"box": box0, **fixtures}, facts0)
        if product == "A":
            goal_box = pose(TGT_POS + [0, 0, BOX_HALF], Rotation.identity())
            slot = None
        else:
            slot = int(rng.integers(len(SLOTS)))
            goal_box = pose([*SLOTS[slot], SORT_POS[2] + BOX_HALF], Rotation.identity())
        goal = state_from(HOME_EE, 0.0, {"box": goal_box, **fixtures}, {"scanned": True, "product": product})
        assert face == facts0["barcode_face"]
        return TaskInstance(
            initial=initial,
            goal=goal,
            seed=int(seed),
            info={"case": case, "barcode": face, "product": product, "slot": slot, "robot_qpos": HOME_QPOS},
        )

    @staticmethod
    def target_of(goal: State) -> str:
        """ "target_bin" or "sort_area": where the goal puts the box."""
        return (
            "target_bin" if in_target_bin(to_np(goal.object_pose("box"))[:3] + [0, 0, 0.001]) else "sort_area"
        )

    # -- success -----------------------------------------------------------------------------------------
    def _at_slot(self, box: np.ndarray, goal_box: np.ndarray) -> bool:
        tol = self.tolerances
        return bool(
            np.linalg.norm(box[:2] - goal_box[:2]) < tol["slot_xy_m"]
            and abs(box[2] - goal_box[2]) < tol["slot_z_m"]
            and box_flat(box, tol["flat_rad"])
            and abs(box_square_yaw(box)) < tol["slot_yaw_rad"]
        )

    def is_solved(self, state: State, goal: State) -> bool:
        if self.held(state) or not state.facts.get("scanned", False):
            return False
        box = to_np(state.object_pose("box"))
        if self.target_of(goal) == "target_bin":
            return in_target_bin(box[:3])
        return self._at_slot(box, to_np(goal.object_pose("box")))

    def is_failed(self, state: State, goal: State) -> bool:
        if self.is_solved(state, goal) or self.held(state):
            return False
        box = to_np(state.object_pose("box"))
        if in_source_bin(box[:3]) and box_flat(box) and not state.facts.get("scanned", False):
            return False
        return True

    # -- the operator ----------------------------------------------------------------------------------
    def expert_decision(self, state: State, goal: State) -> tuple[str, str] | None:
        if self.is_solved(state, goal):
            return None
        if self.is_failed(state, goal):
            raise TaskFailedError(
                f"bin_sorting: no skill recovers the box at {to_np(state.object_pose('box')).round(3)}"
            )
        box = to_np(state.object_pose("box"))
        if self.held(state):
            if not state.facts.get("scanned", False):
                return ("flip", "default") if barcode_face(box) == "top" else ("scan", "default")
            return ("drop_bin", "default") if self.target_of(goal) == "target_bin" else ("sort", "default")
        corner = corner_of(box)
        if corner is not None:
            return ("press_shift", f"corner_{corner}")
        return ("pick_bin", pick_branch(box))

    def skill_effect_reached(self, skill: str, branch: str, before: State, after: State) -> bool:
        self.check_skill(skill, branch)
        box0 = to_np(before.object_pose("box"))
        box = to_np(after.object_pose("box"))
        if skill == "pick_bin":
            return self.held(after) and box[2] > box0[2] + 0.05
        if skill == "press_shift":
            return (
                not self.held(after)
                and in_source_bin(box[:3])
                and box_flat(box)
                and corner_of(box) is None
                and np.linalg.norm(box[:2] - box0[:2]) > 0.02
            )
        if skill == "flip":
            return self.held(after) and barcode_face(box) != "top"
        if skill == "scan":
            return self.held(after) and bool(after.facts.get("scanned", False))
        if skill == "drop_bin":
            return not self.held(after) and in_target_bin(box[:3])
        return (
            not self.held(after)
            and on_sort_table(box)
            and box_flat(box)
            and abs(box_square_yaw(box)) < self.tolerances["slot_yaw_rad"]
        )  # sort

    # -- the demonstrator --------------------------------------------------------------------------------
    def expert_reference(
        self, skill: str, branch: str, state: State, goal: State, rng: np.random.Generator | None = None
    ) -> ReferenceTrajectory:
        self.check_skill(skill, branch)
        v = Variation(rng)
        ee = to_np(state.ee_pose)
        box = to_np(state.object_pose("box"))
        if skill == "pick_bin":
            wps = self._pick(branch, box, v)
        elif skill == "press_shift":
            wps = self._press_shift(branch, box, v)
        elif skill == "flip":
            wps = self._flip(ee, box, v)
        else:
            if skill == "scan":
                tgt, release = SCAN_ZONE + v.contact(), None
            elif skill == "drop_bin":
                tgt = TGT_POS + [0, 0, BOX_HALF + 0.03] + np.concatenate([v.free(2) * 2, [0.0]])
                release = 0.03
            else:
                g = to_np(goal.object_pose("box"))
                tgt, release = np.array([g[0], g[1], SORT_POS[2] + BOX_HALF + 0.003]) + v.contact(), 0.003
            wps = self._carry(ee, box, tgt, release, v, square=(skill == "sort"))
        return waypoints_to_reference(ee, state.gripper, wps)

    def _pick(self, branch: str, box: np.ndarray, v: Variation) -> list[Waypoint]:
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

    def _press_shift(self, branch: str, box: np.ndarray, v: Variation) -> list[Waypoint]:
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

    @staticmethod
    def _tcp_for(box_pos: np.ndarray, r_tcp: Rotation, grasp: np.ndarray) -> np.ndarray:
        return pose(box_pos - r_tcp.apply(grasp[:3]), r_tcp)

    def _carry(
        self,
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
        above = self._tcp_for(np.array([tgt[0], tgt[1], max(tgt[2] + 0.10, Z_SAFE - 0.05)]), r1, grasp)
        at = self._tcp_for(tgt, r1, grasp)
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

    def _flip(self, ee: np.ndarray, box: np.ndarray, v: Variation) -> list[Waypoint]:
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
        above = self._tcp_for(place_c + [0, 0, 0.08], r_turn, grasp)
        place = self._tcp_for(place_c, r_turn, grasp)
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

    # -- the cell ----------------------------------------------------------------------------------------
    # -- the operator console ---------------------------------------------------------------------------
    def describe(self, state: State, goal: State) -> list[str]:
        """Where the box is (named regions of the source bin, distances to its walls in cm), how the
        barcode lies, whether it is scanned and where the goal puts it."""
        box = to_np(state.object_pose("box"))
        d = wall_distances(box)
        wall_name = {"xp": "+x wall", "xn": "-x wall", "yp": "+y wall", "yn": "-y wall"}
        lines = []
        if self.held(state):
            lines.append("box: held by the suction cup")
            if in_scan_zone(box[:3]):
                lines.append("box: inside the scanner's read zone")
            else:
                gap = 100 * float(np.linalg.norm(box[:3] - SCAN_ZONE))
                lines.append(f"box: {gap:.1f} cm from the scanner's read zone")
        elif in_source_bin(box[:3]):
            corner = corner_of(box)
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
        elif in_target_bin(box[:3]):
            lines.append("box: in the target bin")
        elif on_sort_table(box[:3]):
            lines.append("box: on the sorting table")
        else:
            lines.append(f"box: outside every bin and table, at {100 * box[:3].round(3)} cm")
        face = barcode_face(box)
        lines.append({"top": "barcode up (under the suction cup: the scanner cannot read it)",
                      "bottom": "barcode down", "side": "barcode on a side"}[face])
        scanned = bool(state.facts.get("scanned", False))
        product = state.facts.get("product", "unknown")
        lines.append(f"scanned: yes, product {product}" if scanned else "scanned: not yet (product unknown)")
        target = self.target_of(goal)
        gbox = to_np(goal.object_pose("box"))
        dist = 100 * float(np.linalg.norm(box[:3] - gbox[:3]))
        where = "the target bin (product A)" if target == "target_bin" else "a slot of the sorting table (product B)"
        lines.append(f"goal: the box in {where}, {dist:.1f} cm away")
        return lines

    def describe_skills(self) -> dict[str, tuple[str, dict[str, str]]]:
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

    def make_backend(self) -> Backend:
        from gtn_torch.backends.mujoco.backend import MujocoBackend

        inner = MujocoBackend(scene_spec())
        return CellBackend(inner, fixtures=tuple(self.fixture_poses()), perceive=self.perceive)
