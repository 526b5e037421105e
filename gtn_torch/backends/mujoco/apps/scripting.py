"""Scripted references: waypoints, min-jerk interpolation, and the human-like variation of a demonstrator.

A cell's scripted expert (``<cell>/skills.py``) builds a list of ``Waypoint`` per skill execution;
``waypoints_to_reference`` samples it into the ``ReferenceTrajectory`` the backend executes. Poses are
numpy ``(7,)`` ``[x, y, z, qw, qx, qy, qz]``.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import numpy as np
import torch
from scipy.spatial.transform import Rotation, Slerp

from gtn_torch.backends.base import ReferenceTrajectory
from gtn_torch.backends.mujoco.apps.poses import rot
from gtn_torch.errors import GtnInputError


@dataclasses.dataclass
class Waypoint:
    """One knot of a scripted motion.

    Attributes:
        pose: (7,) target tool pose in the world.
        duration: seconds to move there from the previous waypoint (min-jerk).
        gripper: command held during the move and at the waypoint (0 open / off, 1 closed / on).
        dwell: seconds to stay at the waypoint afterwards (e.g. let the fingers close).
        via: optional (3,) position offset added at mid-segment, with a sin bump (path-shape variation).
    """

    pose: np.ndarray
    duration: float
    gripper: float
    dwell: float = 0.0
    via: np.ndarray | None = None


def min_jerk(s: np.ndarray) -> np.ndarray:
    """Min-jerk time scaling ``10 s^3 - 15 s^4 + 6 s^5`` of ``s`` in [0, 1]."""
    return s**3 * (10.0 - 15.0 * s + 6.0 * s * s)


def waypoints_to_reference(
    start: np.ndarray, start_gripper: float, waypoints: Sequence[Waypoint], rate_hz: float = 50.0
) -> ReferenceTrajectory:
    """Sample the min-jerk path through ``waypoints`` from ``start`` at ``rate_hz``.

    Positions follow min-jerk profiles, orientations slerp with the same time scaling; a waypoint's
    ``via`` offset adds ``via * sin(pi s)`` along the segment. The gripper command switches at the
    start of the segment whose waypoint carries the new value.

    Returns:
        ReferenceTrajectory with times (T,), poses (T, 7), gripper (T,); ``times[0] = 0`` is ``start``.
    """
    start = np.asarray(start, dtype=np.float64)
    if start.shape != (7,):
        raise GtnInputError(f"waypoints_to_reference: start must be a pose (7,), got {start.shape}")
    dt = 1.0 / rate_hz
    times, poses, grips = [0.0], [start.copy()], [float(start_gripper)]
    t0, prev = 0.0, start
    for i, wp in enumerate(waypoints):
        target = np.asarray(wp.pose, dtype=np.float64)
        if target.shape != (7,) or not np.all(np.isfinite(target)):
            raise GtnInputError(
                f"waypoints_to_reference: waypoint {i} pose must be finite (7,), got {target}"
            )
        if wp.duration <= 0:
            raise GtnInputError(
                f"waypoints_to_reference: waypoint {i} duration must be > 0, got {wp.duration}"
            )
        n = max(2, int(math.ceil(wp.duration / dt)))
        s = np.arange(1, n + 1) / n
        sm = min_jerk(s)
        r0, r1 = rot(prev[3:]), rot(target[3:])
        slerp = Slerp([0.0, 1.0], Rotation.concatenate([r0, r1]))
        q = slerp(sm).as_quat(scalar_first=True)
        p = prev[:3] + sm[:, None] * (target[:3] - prev[:3])
        if wp.via is not None:
            p = p + np.sin(math.pi * s)[:, None] * np.asarray(wp.via, dtype=np.float64)[None, :]
        for k in range(n):
            times.append(t0 + s[k] * wp.duration)
            poses.append(np.concatenate([p[k], q[k]]))
            grips.append(float(wp.gripper))
        t0 += wp.duration
        if wp.dwell > 0:
            m = max(1, int(math.ceil(wp.dwell / dt)))
            for k in range(1, m + 1):
                times.append(t0 + k * wp.dwell / m)
                poses.append(target.copy())
                grips.append(float(wp.gripper))
            t0 += wp.dwell
        prev = target
    P = np.stack(poses)
    # keep consecutive quaternions on one hemisphere (the controller slerps between knots)
    for k in range(1, P.shape[0]):
        if np.dot(P[k, 3:], P[k - 1, 3:]) < 0:
            P[k, 3:] = -P[k, 3:]
    return ReferenceTrajectory(
        times=torch.tensor(times, dtype=torch.float64),
        poses=torch.tensor(P, dtype=torch.float64),
        gripper=torch.tensor(grips, dtype=torch.float64),
    )


class Variation:
    """Human-like variation of a scripted demonstration, drawn from ``rng`` (identity without one).

    Args:
        rng: numpy Generator, or None for the nominal execution.
        speed: range of the overall speed factor (durations are divided by it).
        offset_m: standard deviation of small position offsets at contact waypoints.
        approach_m: standard deviation of offsets at free-space waypoints.
        yaw_rad: standard deviation of small yaw offsets.
        via_m: maximum size of the mid-segment path bump of transfer motions.
    """

    def __init__(
        self,
        rng: np.random.Generator | None,
        speed: tuple[float, float] = (0.8, 1.25),
        offset_m: float = 0.0015,
        approach_m: float = 0.006,
        yaw_rad: float = 0.03,
        via_m: float = 0.04,
    ) -> None:
        self.rng = rng
        self.speed = 1.0 if rng is None else float(rng.uniform(*speed))
        self._offset, self._approach, self._yaw, self._via = offset_m, approach_m, yaw_rad, via_m

    def t(self, seconds: float) -> float:
        """A nominal duration scaled by this demo's speed and a small per-segment jitter."""
        if self.rng is None:
            return seconds
        return seconds / self.speed * float(self.rng.uniform(0.9, 1.1))

    def contact(self, n: int = 3) -> np.ndarray:
        """(n,) small offset for waypoints in contact (grasp, place), clipped at 2 sigma."""
        if self.rng is None:
            return np.zeros(n)
        return np.clip(self.rng.normal(0.0, self._offset, n), -2 * self._offset, 2 * self._offset)

    def free(self, n: int = 3) -> np.ndarray:
        """(n,) offset for free-space waypoints (approach, retreat)."""
        if self.rng is None:
            return np.zeros(n)
        return np.clip(self.rng.normal(0.0, self._approach, n), -2 * self._approach, 2 * self._approach)

    def yaw(self) -> float:
        if self.rng is None:
            return 0.0
        return float(np.clip(self.rng.normal(0.0, self._yaw), -2 * self._yaw, 2 * self._yaw))

    def via(self) -> np.ndarray | None:
        """A mid-segment bump (3,) for transfer motions (mostly up and sideways), or None."""
        if self.rng is None:
            return None
        v = self.rng.uniform(-1.0, 1.0, 3) * self._via
        v[2] = abs(v[2]) * 0.5
        return v
