"""Shared pieces of the MuJoCo applications: pose maths, scripted references, the cell wrapper.

Poses are numpy ``(7,)`` arrays ``[x, y, z, qw, qx, qy, qz]`` here (the scripted expert is numpy);
``State`` tensors are converted at the boundary. Quaternion maths uses ``scipy.spatial.transform``
with ``scalar_first=True`` (wxyz, the project's convention).

The tool frame (``ee_site``) of both tools points its z axis out of the tool; at the robot's home the
tool points down with its x axis along world +y and its y axis (the finger axis) along world +x, i.e.
quaternion ``(0, 1, 1, 0)/sqrt(2)``. ``tool_down(yaw)`` is that orientation turned by ``yaw`` about the
world z axis (the finger axis then has heading ``yaw``).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np
import torch
from scipy.spatial.transform import Rotation, Slerp

from gtn_torch.backends.base import Backend, ExecutionOutcome, ReferenceTrajectory, TaskInstance
from gtn_torch.errors import GtnInputError
from gtn_torch.state import State

# ---------------------------------------------------------------------------------------------------
# Pose maths (numpy)
# ---------------------------------------------------------------------------------------------------


def rot(q: np.ndarray) -> Rotation:
    """scipy Rotation of a wxyz quaternion (4,)."""
    return Rotation.from_quat(np.asarray(q, dtype=np.float64), scalar_first=True)


def quat(r: Rotation) -> np.ndarray:
    """(4,) wxyz quaternion of a scipy Rotation, sign canonical (w >= 0)."""
    q = r.as_quat(scalar_first=True)
    return q if q[0] >= 0 else -q


def pose(p: Sequence[float], r: Rotation) -> np.ndarray:
    """(7,) pose from a position (3,) and a Rotation."""
    return np.concatenate([np.asarray(p, dtype=np.float64), quat(r)])


def compose(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a ∘ b`` for poses (7,): the pose ``b`` expressed in ``a``'s frame, mapped to ``a``'s parent."""
    ra = rot(a[3:])
    return pose(a[:3] + ra.apply(b[:3]), ra * rot(b[3:]))


def inverse(a: np.ndarray) -> np.ndarray:
    """Inverse of a pose (7,)."""
    ri = rot(a[3:]).inv()
    return pose(-ri.apply(a[:3]), ri)


def relative(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a^-1 ∘ b``: pose ``b`` in the frame of ``a``."""
    return compose(inverse(a), b)


HOME_TOOL = Rotation.from_matrix(np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]]))


def tool_down(yaw: float = 0.0) -> Rotation:
    """Tool pointing down (-z world), finger axis (tool y) at heading ``yaw`` (rad) from world x."""
    return Rotation.from_euler("z", yaw) * HOME_TOOL


def axis_world(q: np.ndarray, axis: int) -> np.ndarray:
    """(3,) world direction of the body's local ``axis`` (0, 1, 2 = x, y, z)."""
    e = np.zeros(3)
    e[axis] = 1.0
    return rot(q).apply(e)


def yaw_of(r: Rotation, axis: int = 0) -> float:
    """Heading (rad) of the local ``axis`` projected on the world xy plane."""
    v = r.apply(np.eye(3)[axis])
    return math.atan2(v[1], v[0])


def wrap(angle: float, period: float = 2 * math.pi) -> float:
    """``angle`` wrapped into ``[-period/2, period/2)``."""
    return (angle + period / 2) % period - period / 2


def to_np(t: torch.Tensor) -> np.ndarray:
    return t.detach().cpu().numpy().astype(np.float64)


# ---------------------------------------------------------------------------------------------------
# Scripted references: waypoints, min-jerk interpolation
# ---------------------------------------------------------------------------------------------------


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


# ---------------------------------------------------------------------------------------------------
# The cell wrapper: perception on top of the generic MuJoCo backend
# ---------------------------------------------------------------------------------------------------


class CellBackend(Backend):
    """The generic MuJoCo backend plus the application's perception.

    Adds to every observed state (a) the poses of named fixed bodies (``fixtures``: the peg, the
    pallet, ... appear in ``State.objects`` so skills can use them as frames) and (b) the facts of
    ``perceive(state, memory, instance)``. ``memory`` is a dict the perception may latch facts in
    (e.g. "scanned"); it is cleared by ``reset`` and part of ``save_state``.

    Args:
        inner: a ``MujocoBackend``.
        fixtures: names of bodies (any, also fixed) whose world poses are reported.
        perceive: ``(state, memory, instance) -> facts``; it may update ``memory``.
    """

    def __init__(
        self,
        inner: Backend,
        fixtures: Sequence[str],
        perceive: Callable[[State, dict, TaskInstance | None], Mapping[str, Any]],
    ) -> None:
        self.inner = inner
        self.fixtures = tuple(fixtures)
        self.perceive = perceive
        self.memory: dict[str, Any] = {}
        self.instance: TaskInstance | None = None

    # the generic backend's model/data, for tests and renders
    @property
    def model(self):
        return self.inner.model

    @property
    def data(self):
        return self.inner.data

    def _fixture_poses(self) -> dict[str, torch.Tensor]:
        import mujoco

        out = {}
        m, d = self.inner.model, self.inner.data
        for name in self.fixtures:
            bid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, name)
            if bid < 0:
                raise GtnInputError(f"CellBackend: the model has no fixture body {name!r}")
            out[name] = torch.tensor(np.concatenate([d.xpos[bid], d.xquat[bid]]), dtype=torch.float64)
        return out

    def _augment(self, state: State) -> State:
        objects = dict(state.objects)
        objects.update(self._fixture_poses())
        raw = State(ee_pose=state.ee_pose, gripper=state.gripper, objects=objects, facts=dict(state.facts))
        facts = dict(state.facts)
        facts.update(self.perceive(raw, self.memory, self.instance))
        return State(ee_pose=state.ee_pose, gripper=state.gripper, objects=objects, facts=facts)

    def observe(self) -> State:
        return self._augment(self.inner.observe())

    def execute(self, reference: ReferenceTrajectory) -> ExecutionOutcome:
        outcome = self.inner.execute(reference)
        outcome.final_state = self._augment(outcome.final_state)
        return outcome

    def reset(self, instance: TaskInstance) -> State:
        self.memory = {}
        self.instance = instance
        # the generic backend lays out free bodies only; fixtures are part of the model
        free = {k: v for k, v in instance.initial.objects.items() if k not in self.fixtures}
        inner_instance = TaskInstance(
            initial=State(
                ee_pose=instance.initial.ee_pose,
                gripper=instance.initial.gripper,
                objects=free,
                facts=instance.initial.facts,
            ),
            goal=instance.goal,
            seed=instance.seed,
            info=instance.info,
        )
        return self._augment(self.inner.reset(inner_instance))

    def save_state(self) -> Any:
        return (self.inner.save_state(), dict(self.memory), self.instance)

    def restore_state(self, snapshot: Any) -> None:
        inner, memory, instance = snapshot
        self.inner.restore_state(inner)
        self.memory = dict(memory)
        self.instance = instance


def state_from(
    ee_pose: np.ndarray,
    gripper: float,
    objects: Mapping[str, np.ndarray],
    facts: Mapping[str, Any] | None = None,
) -> State:
    """A ``State`` from numpy poses."""
    return State(
        ee_pose=torch.tensor(ee_pose, dtype=torch.float64),
        gripper=gripper,
        objects={k: torch.tensor(v, dtype=torch.float64) for k, v in objects.items()},
        facts=dict(facts or {}),
    )


def box_geom(name: str, pos: Sequence[float], size: Sequence[float], rgba: str, extra: str = "") -> str:
    """One MJCF box geom."""
    p = " ".join(f"{v:.5g}" for v in pos)
    s = " ".join(f"{v:.5g}" for v in size)
    return f'<geom name="{name}" type="box" pos="{p}" size="{s}" rgba="{rgba}" {extra}/>'


def open_box_geoms(
    prefix: str,
    inner_half: tuple[float, float],
    wall: float,
    height: float,
    floor: float,
    rgba: str,
    extra: str = "",
) -> str:
    """Geoms of an open box (bin, pallet) in its body frame: a floor plate whose top is at z = 0 and four
    walls of ``height`` above it; ``inner_half`` = (hx, hy) of the inside."""
    hx, hy = inner_half
    parts = [box_geom(f"{prefix}_floor", (0, 0, -floor / 2), (hx + wall, hy + wall, floor / 2), rgba, extra)]
    zc = height / 2
    parts.append(
        box_geom(f"{prefix}_wall_xp", (hx + wall / 2, 0, zc), (wall / 2, hy + wall, height / 2), rgba, extra)
    )
    parts.append(
        box_geom(f"{prefix}_wall_xn", (-hx - wall / 2, 0, zc), (wall / 2, hy + wall, height / 2), rgba, extra)
    )
    parts.append(
        box_geom(f"{prefix}_wall_yp", (0, hy + wall / 2, zc), (hx, wall / 2, height / 2), rgba, extra)
    )
    parts.append(
        box_geom(f"{prefix}_wall_yn", (0, -hy - wall / 2, zc), (hx, wall / 2, height / 2), rgba, extra)
    )
    return "\n".join(parts)
