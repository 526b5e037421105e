"""The assembly problem distribution: its parameters and the sampler of ``(s_0, s_G)``.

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
from gtn_torch.backends.mujoco.apps.assembly.perception import cap_orientation
from gtn_torch.backends.mujoco.apps.assembly.scene import (
    CAP_HALF,
    EDGE_Y,
    HOME_EE,
    HOME_QPOS,
    PALLET_POS,
    PEG_POS,
    PLATFORM_TOP,
    fixture_poses,
)
from gtn_torch.backends.mujoco.apps.poses import pose, state_from


def default_params() -> dict[str, Any]:
    """``p_standing`` (cap arrives standing, else lying), ``p_boundary`` (a standing cap arrives at the
    boundary), ``p_inspection_ok`` (verdict "ok": goal = peg), ``p_opening_left`` (a lying cap's opening
    points to +y), ``lying_cone_deg`` (spread of the lying cap's opening heading around +-y),
    ``xy_jitter`` (scale of the cap's position ranges)."""
    return {
        "p_standing": 0.5,
        "p_boundary": 0.3,
        "p_inspection_ok": 0.5,
        "p_opening_left": 0.5,
        "lying_cone_deg": 40.0,
        "xy_jitter": 1.0,
    }


def sample_instance(p: Mapping[str, Any], seed: int) -> TaskInstance:
    """The problem of ``seed`` under the (validated) params ``p``; ``info["case"]`` names its case."""
    rng = np.random.default_rng(seed)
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
        phi = (math.pi / 2 if left else -math.pi / 2) + math.radians(rng.uniform(-1, 1) * p["lying_cone_deg"])
        # local -z (the opening) to heading phi, lying on a side wall
        r = Rotation.from_euler("z", phi) * Rotation.from_euler("y", -math.pi / 2)
        case = "lying_left" if left else "lying_right"
    cap0 = pose([xy[0], xy[1], z], r)
    fixtures = fixture_poses()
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
