"""The assembly cell's layout and world MJCF (world frame = robot base, metres).

    platform  fixed box, top at z = 0.20, x in [0.45, 0.65], y in [-0.12, 0.12]; its edge toward the
              pallet (y = -0.12) is "the boundary" where a side grasp fits (the hand below the top).
    cap       free body, a square hollow cap 44 mm (walls 4 mm, top plate at local +z, opening at -z).
              "standing" = local +z up (opening down); "lying" = local z horizontal.
    peg       fixed stand (top z = 0.15) with a 30 mm square post; the cap is attached over it.
    pallet    fixed open box, floor top at z = 0.08, inside 140 x 140 mm; caps are stored lying.
Tool: the parallel gripper (TCP between the pads).

The constants below give the fixtures' *nominal* poses (``fixture_poses()``, also the MJCF's); a problem
moves each fixture within ``FIXTURE_RANGES`` (scaled by the ``fixture_jitter`` param, see
``instances.py``) and every rule, script and test reads the poses from the ``State`` (``state.objects``).
Regions and targets are expressed in the fixture's frame: the platform's origin is the centre of its
top face (x, y along its sides; the boundary is its local -y edge), the peg's the centre of the stand's
top face, the pallet's the centre of its floor's top face. The sizes and half-extents are constants.
"""

from __future__ import annotations

import numpy as np

from gtn_torch.backends.mujoco.apps.fixtures import FixtureRange
from gtn_torch.backends.mujoco.apps.mjcf import box_geom, open_box_geoms

PLATFORM_CENTER = np.array([0.55, 0.0])
PLATFORM_HALF = np.array([0.10, 0.12])
PLATFORM_TOP = 0.20
EDGE_Y = PLATFORM_CENTER[1] - PLATFORM_HALF[1]  # the boundary of the nominal platform (-y side), world y
EDGE_LOCAL_Y = -PLATFORM_HALF[1]  # the boundary in the platform's frame
CAP_HALF = 0.022
CAP_WALL = 0.004
PEG_POS = np.array([0.42, 0.28, 0.15])  # stand top centre
PEG_HALF = 0.015
PEG_HEIGHT = 0.025
PALLET_POS = np.array([0.42, -0.28, 0.08])  # floor top centre
PALLET_INNER = 0.07
PALLET_WALL_H = 0.05
BOUNDARY_Y = EDGE_Y + 0.021  # cap centre at the boundary: 1 mm of the cap over the edge (nominal, world)
BOUNDARY_LOCAL_Y = EDGE_LOCAL_Y + 0.021  # the same in the platform's frame
PEG_STAND_HALF = 0.05  # half-side of the peg's square stand
PALLET_OUTER = PALLET_INNER + 0.01  # half-side of the pallet's outer walls
Z_SAFE = 0.36
HOME_QPOS = [0.0, 0.0, 0.0, -1.57079, 0.0, 1.57079, -0.7853]
HOME_EE = np.array([0.5545, 0.0, 0.5211, 0.0, 0.70714, 0.70707, 0.0])
HOME_EE[3:] /= np.linalg.norm(HOME_EE[3:])

FIXTURES = ("platform", "peg", "pallet")

#: how far each fixture moves between problems (times the ``fixture_jitter`` param): a square of
#: +-xy_m in world x and y and a yaw of +-yaw_deg about its reference point. The platform moves less
#: (it feeds the inspection; its boundary's side grasp is the pose the Panda reaches least freely).
#: Layouts where footprints would overlap are redrawn (``instances.sample_fixtures``).
FIXTURE_RANGES: dict[str, FixtureRange] = {
    "platform": FixtureRange(xy_m=0.03, yaw_deg=10.0),
    "peg": FixtureRange(xy_m=0.08, yaw_deg=30.0),
    "pallet": FixtureRange(xy_m=0.08, yaw_deg=30.0),
}

#: half-extents (x, y) of each fixture's footprint on the floor, in its frame (for the layout check).
FOOTPRINT_HALF: dict[str, tuple[float, float]] = {
    "platform": (float(PLATFORM_HALF[0]), float(PLATFORM_HALF[1])),
    "peg": (PEG_STAND_HALF, PEG_STAND_HALF),
    "pallet": (PALLET_OUTER, PALLET_OUTER),
}


def fixture_poses() -> dict[str, np.ndarray]:
    """Fixture name -> nominal (7,) world pose (position of the reference point above, identity
    orientation), in the order the fixture sampler draws them."""
    ident = [1.0, 0.0, 0.0, 0.0]
    return {
        "platform": np.array([*PLATFORM_CENTER, PLATFORM_TOP, *ident]),
        "peg": np.array([*PEG_POS, *ident]),
        "pallet": np.array([*PALLET_POS, *ident]),
    }


def world_xml() -> str:
    """The MJCF of the cell's world: floor, fixtures and the free cap."""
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
    stand = box_geom(
        "peg_stand", (0, 0, -PEG_POS[2] / 2), (PEG_STAND_HALF, PEG_STAND_HALF, PEG_POS[2] / 2), "0.4 0.4 0.45 1"
    )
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

    world = world_xml()
    return SceneSpec(
        tool="gripper",
        world_xml=world,
        graspable=("cap",),
        assets_xml=FLOOR_ASSETS_XML,
        options={"timestep": 0.002, "impratio": 5, "cone": "elliptic"},
        name="assembly",
    )
