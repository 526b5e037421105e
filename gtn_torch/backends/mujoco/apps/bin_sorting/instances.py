"""The bin-sorting problem distribution: its parameters, their validation and the sampler of ``(s_0, s_G)``.

A problem is drawn from one ``numpy`` generator seeded by the problem's seed, in a fixed order of
draws (changing the order changes every problem of every seed). The fixtures' layout comes from their
own stream (``fixtures.sample_fixture_poses`` within ``scene.FIXTURE_RANGES`` times ``fixture_jitter``)
and goes into both states, so everything downstream reads it from the problem. The box is drawn in the
source bin's frame and its goal in the target bin's / sort area's frame: with ``fixture_jitter = 0``
every problem is bit-identical to the fixed-fixture cell's.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from gtn_torch.backends.base import TaskInstance
from gtn_torch.backends.mujoco.apps.bin_sorting.perception import barcode_face
from gtn_torch.backends.mujoco.apps.bin_sorting.scene import (
    BOX_HALF,
    CORNERS,
    FIXTURE_RANGES,
    HOME_EE,
    HOME_QPOS,
    SLOTS_LOCAL,
    SRC_HALF,
    WALL_NEAR,
    WALLS,
    fixture_poses,
    layout_clear,
)
from gtn_torch.backends.mujoco.apps.fixtures import fixture_yaw, sample_fixture_poses, to_world
from gtn_torch.backends.mujoco.apps.poses import pose, rot, state_from
from gtn_torch.errors import GtnInputError

#: the bounds of the non-probability params: (low, high)
_BOUNDS = {"fixture_jitter": (0.0, 3.0), "wall_yaw_deg": (0.0, 45.0)}
#: tries of the fixture layout before a problem is given up (a layout is redrawn while two fixtures'
#: footprints come closer than ``scene.FIXTURE_CLEARANCE``)
_LAYOUT_TRIES = 100


def default_params() -> dict[str, Any]:
    """``p_corner`` / ``p_wall`` (box starts in a corner / next to one wall, else in the centre region),
    ``p_barcode_top`` / ``p_barcode_bottom`` (barcode face up / down, else on a side), ``p_product_a``
    (product "A" goes into the target bin, "B" into a sorting slot), ``fixture_jitter`` (the fixtures'
    ranges ``scene.FIXTURE_RANGES`` are scaled by it; 0: every fixture at its nominal pose),
    ``wall_yaw_deg`` (the box's yaw relative to the bin near a wall or in a corner is within +-it)."""
    return {
        "p_corner": 0.3,
        "p_wall": 0.35,
        "p_barcode_top": 0.4,
        "p_barcode_bottom": 0.2,
        "p_product_a": 0.5,
        "fixture_jitter": 1.0,
        "wall_yaw_deg": 10.0,
    }


def ood_params() -> dict[str, Any]:
    """The overrides of the out-of-distribution test split: fixtures moved up to 1.5 times their
    ranges, and boxes near walls / in corners turned up to 30 deg (demonstrations see 10)."""
    return {"fixture_jitter": 1.5, "wall_yaw_deg": 30.0}


def validate_params(p: Mapping[str, Any]) -> None:
    """Exclusive cases' probabilities must not sum above 1 (each one is checked by ``Application``);
    ``fixture_jitter`` is a finite number in [0, 3], ``wall_yaw_deg`` one in [0, 45]."""
    for a, b in (("p_corner", "p_wall"), ("p_barcode_top", "p_barcode_bottom")):
        if p[a] + p[b] > 1.0 + 1e-12:
            raise GtnInputError(f"BinSorting params: {a} + {b} must be <= 1, got {p[a] + p[b]}")
    for key, (lo, hi) in _BOUNDS.items():
        x = p[key]
        ok = isinstance(x, (int, float, np.integer, np.floating)) and not isinstance(x, bool)
        if not ok or not math.isfinite(float(x)) or not lo <= float(x) <= hi:
            raise GtnInputError(f"BinSorting params: {key} must be a finite number in [{lo:g}, {hi:g}], got {x!r}")


def sample_layout(scale: float, seed: int) -> dict[str, np.ndarray]:
    """The fixture layout of the problem ``seed``: ``sample_fixture_poses`` within ``FIXTURE_RANGES`` times
    ``scale``, redrawn (from the fixture streams of ``seed + k * 2**32``, k = 1, 2, ...) while two
    fixtures' footprints come closer than ``scene.FIXTURE_CLEARANCE``: uniform within the ranges,
    conditioned on a layout the fixtures fit in."""
    for k in range(_LAYOUT_TRIES):
        poses = sample_fixture_poses(fixture_poses(), FIXTURE_RANGES, scale, int(seed) + k * 2**32)
        if layout_clear(poses):
            return poses
    raise GtnInputError(
        f"BinSorting: no fixture layout without overlaps in {_LAYOUT_TRIES} draws at fixture_jitter={scale}"
    )


def sample_instance(p: Mapping[str, Any], seed: int) -> TaskInstance:
    """The problem of ``seed`` under the (validated) params ``p``; ``info`` names the case, barcode face,
    product and slot."""
    rng = np.random.default_rng(seed)
    u = rng.random()
    lim = SRC_HALF - WALL_NEAR - 0.008
    if u < p["p_corner"]:
        corner = CORNERS[int(rng.integers(4))]
        sx, sy = (1 if corner[0] == "p" else -1), (1 if corner[1] == "p" else -1)
        off = np.array(
            [sx * (SRC_HALF - rng.uniform(0.032, 0.05)), sy * (SRC_HALF - rng.uniform(0.032, 0.05))]
        )
        yaw = math.radians(rng.uniform(-p["wall_yaw_deg"], p["wall_yaw_deg"]))
        case = f"corner_{corner}"
    elif u < p["p_corner"] + p["p_wall"]:
        wall = WALLS[int(rng.integers(4))]
        d = SRC_HALF - rng.uniform(0.032, 0.05)
        t = rng.uniform(-lim, lim)
        sign = 1 if wall[1] == "p" else -1
        off = np.array([sign * d, t]) if wall[0] == "x" else np.array([t, sign * d])
        yaw = math.radians(rng.uniform(-p["wall_yaw_deg"], p["wall_yaw_deg"]))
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
    fixtures = sample_layout(float(p["fixture_jitter"]), seed)
    src = fixtures["source_bin"]
    # in the source bin's frame (it only turns about z: the height over its floor is the world's, and the
    # box's yaw adds to the bin's)
    xy = to_world(src, np.array([off[0], off[1], 0.0]))
    box_rot = Rotation.from_euler("z", fixture_yaw(src) + yaw) * face_rot
    box0 = pose([xy[0], xy[1], src[2] + BOX_HALF + 0.0005], box_rot)
    facts0 = {"barcode_face": barcode_face(box0), "scanned": False, "product": "unknown"}
    initial = state_from(HOME_EE, 0.0, {"box": box0, **fixtures}, facts0)
    if product == "A":
        tgt = fixtures["target_bin"]
        goal_box = pose(tgt[:3] + [0, 0, BOX_HALF], rot(tgt[3:]))
        slot = None
    else:
        slot = int(rng.integers(len(SLOTS_LOCAL)))
        sort = fixtures["sort_area"]
        goal_box = pose(to_world(sort, np.array([*SLOTS_LOCAL[slot], BOX_HALF])), rot(sort[3:]))
    goal = state_from(HOME_EE, 0.0, {"box": goal_box, **fixtures}, {"scanned": True, "product": product})
    assert face == facts0["barcode_face"]
    return TaskInstance(
        initial=initial,
        goal=goal,
        seed=int(seed),
        info={"case": case, "barcode": face, "product": product, "slot": slot, "robot_qpos": HOME_QPOS},
    )
