"""The assembly problem distribution: its parameters and the sampler of ``(s_0, s_G)``.

A problem is drawn from one ``numpy`` generator seeded by the problem's seed, in a fixed order of
draws (changing the order changes every problem of every seed). The fixtures' layout comes from its
own stream (``fixtures.sample_fixture_poses``: the nominal ``scene.fixture_poses()`` moved within
``scene.FIXTURE_RANGES`` times ``fixture_jitter``) and goes into both states, so everything downstream
reads it from the problem. The cap's start pose is drawn in the platform's frame, the goal's cap pose
in the peg's / pallet's frame; with ``fixture_jitter = 0`` every problem is the one of the fixed cell.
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
    FIXTURE_RANGES,
    FOOTPRINT_HALF,
    HOME_EE,
    HOME_QPOS,
    PLATFORM_CENTER,
    PLATFORM_TOP,
    fixture_poses,
)
from gtn_torch.backends.mujoco.apps.fixtures import fixture_yaw, sample_fixture_poses, to_world
from gtn_torch.backends.mujoco.apps.poses import pose, rot, state_from
from gtn_torch.errors import GtnInputError

#: the largest ``fixture_jitter`` accepted (3x the declared ranges).
MAX_FIXTURE_JITTER = 3.0
#: the least gap (m) between two fixtures' footprints; closer layouts are redrawn.
LAYOUT_CLEARANCE_M = 0.01
#: how many layouts are drawn at most before giving up (a layout is redrawn from the fixture stream of
#: ``seed + k * LAYOUT_RETRY_STRIDE``, k = 1, 2, ...; never the stream of another problem's seed).
LAYOUT_TRIES = 200
LAYOUT_RETRY_STRIDE = 2**40


def default_params() -> dict[str, Any]:
    """``p_standing`` (cap arrives standing, else lying), ``p_boundary`` (a standing cap arrives at the
    boundary), ``p_inspection_ok`` (verdict "ok": goal = peg), ``p_opening_left`` (a lying cap's opening
    points to +y), ``lying_cone_deg`` (spread of the lying cap's opening heading around +-y),
    ``xy_jitter`` (scale of the cap's position ranges), ``fixture_jitter`` (scale of the fixtures'
    ranges ``scene.FIXTURE_RANGES``; 0 = every fixture at its nominal pose)."""
    return {
        "p_standing": 0.5,
        "p_boundary": 0.3,
        "p_inspection_ok": 0.5,
        "p_opening_left": 0.5,
        "lying_cone_deg": 40.0,
        "xy_jitter": 1.0,
        "fixture_jitter": 1.0,
    }


def ood_params() -> dict[str, Any]:
    """The out-of-distribution test split's overrides: the fixtures move 1.5x as far as in training,
    a lying cap's opening spreads 60 deg (not 40) around +-y, and the cap's position ranges are 1.25x
    wider (standing caps reach 9 mm further toward the edges)."""
    return {"fixture_jitter": 1.5, "lying_cone_deg": 60.0, "xy_jitter": 1.25}


def validate_params(p: Mapping[str, Any]) -> None:
    """``fixture_jitter`` must be a finite number in [0, ``MAX_FIXTURE_JITTER``] (the probabilities are
    checked by ``Application``)."""
    j = p["fixture_jitter"]
    if isinstance(j, bool) or not isinstance(j, int | float) or not math.isfinite(float(j)):
        raise GtnInputError(f"Assembly params['fixture_jitter']: expected a finite number, got {j!r}")
    if not 0.0 <= float(j) <= MAX_FIXTURE_JITTER:
        raise GtnInputError(
            f"Assembly params['fixture_jitter']: expected a number in [0, {MAX_FIXTURE_JITTER}], got {j!r}"
        )


def _footprint(f: np.ndarray, half: tuple[float, float]) -> np.ndarray:
    """(4, 2) floor corners of a fixture's footprint."""
    c, s = math.cos(fixture_yaw(f)), math.sin(fixture_yaw(f))
    local = np.array([[sx * half[0], sy * half[1]] for sx, sy in ((-1, -1), (1, -1), (1, 1), (-1, 1))])
    return f[:2] + local @ np.array([[c, s], [-s, c]])


def footprint_gap(a: np.ndarray, b: np.ndarray) -> float:
    """The separation (m) of two convex floor polygons (4, 2) along their sides' normals (> 0: apart)."""
    best = -math.inf
    for poly in (a, b):
        for i in range(len(poly)):
            e = poly[(i + 1) % len(poly)] - poly[i]
            n = np.array([-e[1], e[0]]) / np.linalg.norm(e)
            pa, pb = a @ n, b @ n
            best = max(best, float(pb.min() - pa.max()), float(pa.min() - pb.max()))
    return best


def layout_clear(fixtures: Mapping[str, np.ndarray], clearance: float = LAYOUT_CLEARANCE_M) -> bool:
    """Whether the fixtures' footprints are at least ``clearance`` apart (no fixture inside another)."""
    names = [n for n in FOOTPRINT_HALF if n in fixtures]
    polys = {n: _footprint(np.asarray(fixtures[n], dtype=np.float64), FOOTPRINT_HALF[n]) for n in names}
    return all(
        footprint_gap(polys[a], polys[b]) >= clearance for i, a in enumerate(names) for b in names[i + 1 :]
    )


def sample_fixtures(p: Mapping[str, Any], seed: int) -> dict[str, np.ndarray]:
    """The fixture layout of problem ``seed``: ``sample_fixture_poses`` within ``FIXTURE_RANGES`` times
    ``fixture_jitter``, redrawn (from streams no other seed uses) while two footprints come closer than
    ``LAYOUT_CLEARANCE_M``: a pallet under the platform's edge is no cell a person would build."""
    for k in range(LAYOUT_TRIES):
        f = sample_fixture_poses(fixture_poses(), FIXTURE_RANGES, float(p["fixture_jitter"]),
                                 int(seed) + k * LAYOUT_RETRY_STRIDE)
        if layout_clear(f):
            return f
    raise GtnInputError(
        f"Assembly: no fixture layout with {LAYOUT_CLEARANCE_M} m between footprints in {LAYOUT_TRIES} draws "
        f"at fixture_jitter={p['fixture_jitter']!r}; lower it"
    )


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
    # the draws above are in the nominal platform's coordinates; the same offsets in the sampled
    # platform's frame (exact differences: the nominal layout gives back the fixed cell's poses bit for bit)
    fixtures = sample_fixtures(p, seed)
    local = np.array([xy[0] - PLATFORM_CENTER[0], xy[1] - PLATFORM_CENTER[1], z - PLATFORM_TOP])
    cap0 = _in_frame(fixtures["platform"], local, r)
    facts = {"inspection_ok": ok, "cap_orientation": cap_orientation(cap0)}
    initial = state_from(HOME_EE, 0.0, {"cap": cap0, **fixtures}, facts)
    if ok:
        goal_cap = _in_frame(fixtures["peg"], np.array([0.0, 0.0, CAP_HALF]), Rotation.identity())
    else:
        goal_cap = _in_frame(fixtures["pallet"], np.array([0.0, 0.0, CAP_HALF]), Rotation.from_euler("y", -math.pi / 2))
    goal_facts = {"inspection_ok": ok, "cap_orientation": "standing" if ok else "lying"}
    goal = state_from(HOME_EE, 0.0, {"cap": goal_cap, **fixtures}, goal_facts)
    return TaskInstance(
        initial=initial,
        goal=goal,
        seed=int(seed),
        info={"case": case, "target": "peg" if ok else "pallet", "robot_qpos": HOME_QPOS},
    )


def _in_frame(frame: np.ndarray, local_pos: np.ndarray, local_rot: Rotation) -> np.ndarray:
    """(7,) world pose of the pose (``local_pos``, ``local_rot``) given in the fixture ``frame`` (7,).
    An unturned frame leaves the rotation as drawn (scipy's product with the identity can move the
    quaternion by an ulp, and the nominal layout must give back the fixed cell's problems bit for bit)."""
    unturned = np.array_equal(frame[3:], [1.0, 0.0, 0.0, 0.0])
    return pose(to_world(frame, local_pos), local_rot if unturned else rot(frame[3:]) * local_rot)
