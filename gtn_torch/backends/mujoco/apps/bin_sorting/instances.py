"""The bin-sorting problem distribution: its parameters, their validation and the sampler of ``(s_0, s_G)``.

A problem is drawn from one ``numpy`` generator seeded by the problem's seed, in a fixed order of
draws (changing the order changes every problem of every seed). The fixtures are placed from
``scene.fixture_poses()`` into both states, so everything downstream reads them from the problem.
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
    HOME_EE,
    HOME_QPOS,
    SLOTS,
    SORT_POS,
    SRC_HALF,
    SRC_POS,
    TGT_POS,
    WALL_NEAR,
    WALLS,
    fixture_poses,
)
from gtn_torch.backends.mujoco.apps.poses import pose, state_from
from gtn_torch.errors import GtnInputError


def default_params() -> dict[str, Any]:
    """``p_corner`` / ``p_wall`` (box starts in a corner / next to one wall, else in the centre region),
    ``p_barcode_top`` / ``p_barcode_bottom`` (barcode face up / down, else on a side), ``p_product_a``
    (product "A" goes into the target bin, "B" into a sorting slot)."""
    return {
        "p_corner": 0.3,
        "p_wall": 0.35,
        "p_barcode_top": 0.4,
        "p_barcode_bottom": 0.2,
        "p_product_a": 0.5,
    }


def validate_params(p: Mapping[str, Any]) -> None:
    """Exclusive cases' probabilities must not sum above 1 (each one is checked by ``Application``)."""
    for a, b in (("p_corner", "p_wall"), ("p_barcode_top", "p_barcode_bottom")):
        if p[a] + p[b] > 1.0 + 1e-12:
            raise GtnInputError(f"BinSorting params: {a} + {b} must be <= 1, got {p[a] + p[b]}")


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
    fixtures = fixture_poses()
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
