"""Fixtures that move between problems: declared ranges, the per-problem sampler, and frame maths.

A cell declares, per fixture, how far it may move from its nominal pose (``FixtureRange``: a square of
translations in the world's xy plane and a yaw about the world's z). ``sample_fixture_poses`` draws one
layout per problem, scaled by the cell's ``fixture_jitter`` parameter (0: every fixture at its nominal
pose; the out-of-distribution split scales the ranges up). The layout is part of the problem: the
sampler puts it into ``initial.objects`` and ``goal.objects``, ``CellBackend.reset`` moves the bodies
there, and every rule, script and test of the cell reads fixture poses from the ``State``.

The fixtures' draws come from their own generator (``np.random.default_rng([seed, FIXTURE_STREAM])``),
so the objects' draws of a seed are the same with and without moving fixtures.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping

import numpy as np
from scipy.spatial.transform import Rotation

from gtn_torch.backends.mujoco.apps.poses import compose, inverse, pose, rot

FIXTURE_STREAM = 7919


@dataclasses.dataclass(frozen=True)
class FixtureRange:
    """How far a fixture moves from its nominal pose: ``xy_m`` (translation within +-xy_m along world x
    and y) and ``yaw_deg`` (turn within +-yaw_deg about world z, about the fixture's reference point)."""

    xy_m: float = 0.0
    yaw_deg: float = 0.0


def sample_fixture_poses(
    nominal: Mapping[str, np.ndarray], ranges: Mapping[str, FixtureRange], scale: float, seed: int
) -> dict[str, np.ndarray]:
    """Fixture name -> (7,) world pose for the problem ``seed``: each nominal pose moved by a uniform draw
    within ``ranges[name]`` times ``scale`` (fixtures without a range stay put); draws in ``nominal``'s
    order, from the fixture stream of ``seed``."""
    rng = np.random.default_rng([int(seed), FIXTURE_STREAM])
    out = {}
    for name, p0 in nominal.items():
        r = ranges.get(name, FixtureRange())
        dxy = rng.uniform(-1.0, 1.0, 2) * r.xy_m * scale
        dyaw = math.radians(rng.uniform(-1.0, 1.0) * r.yaw_deg * scale)
        p0 = np.asarray(p0, dtype=np.float64)
        out[name] = pose(p0[:3] + [dxy[0], dxy[1], 0.0], Rotation.from_euler("z", dyaw) * rot(p0[3:]))
    return out


def to_world(fixture: np.ndarray, local: np.ndarray) -> np.ndarray:
    """A point (3,) or pose (7,) given in the frame of ``fixture`` (7,), in world coordinates."""
    local = np.asarray(local, dtype=np.float64)
    if local.shape == (3,):
        return fixture[:3] + rot(fixture[3:]).apply(local)
    return compose(fixture, local)


def to_local(fixture: np.ndarray, world: np.ndarray) -> np.ndarray:
    """A world point (3,) or pose (7,) in the frame of ``fixture`` (7,)."""
    world = np.asarray(world, dtype=np.float64)
    if world.shape == (3,):
        return rot(fixture[3:]).inv().apply(world - fixture[:3])
    return compose(inverse(fixture), world)


def fixture_yaw(fixture: np.ndarray) -> float:
    """The heading (rad) of the fixture's local x axis in the world's xy plane."""
    v = rot(fixture[3:]).apply([1.0, 0.0, 0.0])
    return math.atan2(v[1], v[0])


__all__ = ["FIXTURE_STREAM", "FixtureRange", "fixture_yaw", "sample_fixture_poses", "to_local", "to_world"]
