"""The bin-sorting cell's layout and world MJCF (world frame = robot base, metres).

    source_bin    fixed open bin, floor top z = 0.02 at (0.56, 0), inside 260 x 260 mm, walls 160 mm
                  high (a straight suction approach next to a wall would hit it with the tool mount).
    box           free body, a 50 mm cube, 0.2 kg, friction 0.3; the barcode is on its local +z face.
    scanner       fixed post; its read zone is the 80 mm cube centred 0.10 m above its window; it reads
                  every face except the one under the suction cup (the top).
    flip_station  fixed pedestal (top z = 0.10); the box is set down on it turned by 90 deg and re-picked.
    target_bin    fixed open bin for product "A".
    sort_area     fixed table (top z = 0.05) with 2 x 3 slots for product "B".
Tool: the suction cup (friction 2, so it can press-and-shift a box by friction).

The constants below are the fixtures' *nominal* poses (``fixture_poses()``, the MJCF). A problem moves
each fixture within ``FIXTURE_RANGES`` (``instances.sample_instance``, scaled by ``fixture_jitter``), so
every rule, script and test reads a fixture's pose from the ``State`` and works in the fixture's frame;
the ``*_LOCAL`` constants are the places inside a fixture in its own frame (the world constants
``SLOTS`` / ``SCAN_ZONE`` are the nominal layout's, for the MJCF and the docs only).
"""

from __future__ import annotations

import math

import numpy as np

from gtn_torch.backends.mujoco.apps.fixtures import FixtureRange, fixture_yaw
from gtn_torch.backends.mujoco.apps.mjcf import box_geom, open_box_geoms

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

FIXTURES = ("source_bin", "target_bin", "sort_area", "scanner", "flip_station")

# places inside a fixture, in the fixture's frame (the nominal world constants minus the fixture's
# nominal position: exact in floating point, so nominal problems are bit-identical to fixed fixtures)
SLOTS_LOCAL = [s - SORT_POS[:2] for s in SLOTS]
SCAN_ZONE_LOCAL = np.array([0.0, 0.0, 0.10])

#: how far each fixture moves between problems (times the ``fixture_jitter`` param); see docs/bin_sorting.md
FIXTURE_RANGES: dict[str, FixtureRange] = {
    "source_bin": FixtureRange(xy_m=0.04, yaw_deg=10.0),
    "target_bin": FixtureRange(xy_m=0.08, yaw_deg=30.0),
    "sort_area": FixtureRange(xy_m=0.05, yaw_deg=15.0),
    "scanner": FixtureRange(xy_m=0.08, yaw_deg=30.0),
    "flip_station": FixtureRange(xy_m=0.06, yaw_deg=20.0),
}

#: half sizes (x, y) of each fixture's footprint in its frame, with what the expert puts there: the
#: scanner's 60 mm post grown to its 80 mm read zone (the held box is carried to its middle)
FOOTPRINTS: dict[str, tuple[float, float]] = {
    "source_bin": (SRC_HALF + 0.01, SRC_HALF + 0.01),
    "target_bin": (TGT_HALF + 0.01, TGT_HALF + 0.01),
    "sort_area": (float(SORT_HALF[0]), float(SORT_HALF[1])),
    "scanner": (SCAN_ZONE_HALF, SCAN_ZONE_HALF),
    "flip_station": (FLIP_HALF, FLIP_HALF),
}
#: the smallest gap (m) between two fixtures' footprints a layout may have
FIXTURE_CLEARANCE = 0.02


def footprint_gap(a: np.ndarray, ha: tuple[float, float], b: np.ndarray, hb: tuple[float, float]) -> float:
    """The gap (m) between two rectangles on the floor (poses (7,), half sizes in their frames) along the
    best separating axis; negative where they overlap."""

    def corners(p, h):
        c, s = math.cos(fixture_yaw(p)), math.sin(fixture_yaw(p))
        axes = np.array([[c, s], [-s, c]])
        pts = np.array([p[:2] + sx * h[0] * axes[0] + sy * h[1] * axes[1] for sx in (-1, 1) for sy in (-1, 1)])
        return pts, axes

    (pa, axa), (pb, axb) = corners(a, ha), corners(b, hb)
    best = -math.inf
    for ax in (*axa, *axb):
        da, db = pa @ ax, pb @ ax
        best = max(best, db.min() - da.max(), da.min() - db.max())
    return float(best)


def layout_clear(poses: dict[str, np.ndarray], clearance: float = FIXTURE_CLEARANCE) -> bool:
    """Whether every two fixtures' footprints are at least ``clearance`` apart."""
    names = [n for n in FIXTURES if n in poses]
    return all(
        footprint_gap(poses[a], FOOTPRINTS[a], poses[b], FOOTPRINTS[b]) >= clearance
        for i, a in enumerate(names)
        for b in names[i + 1 :]
    )


def fixture_poses() -> dict[str, np.ndarray]:
    """Fixture name -> (7,) world pose (position of the reference point above, identity orientation)."""
    ident = [1.0, 0.0, 0.0, 0.0]
    return {
        "source_bin": np.array([*SRC_POS, *ident]),
        "target_bin": np.array([*TGT_POS, *ident]),
        "sort_area": np.array([*SORT_POS, *ident]),
        "scanner": np.array([*SCANNER_POS, *ident]),
        "flip_station": np.array([*FLIP_POS, *ident]),
    }


def world_xml() -> str:
    """The MJCF of the cell's world: floor, fixtures and the free box."""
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
        world_xml=world_xml(),
        graspable=("box",),
        assets_xml=FLOOR_ASSETS_XML,
        options={"timestep": 0.002, "impratio": 10, "noslip_iterations": 5, "cone": "elliptic"},
        name="bin_sorting",
    )
