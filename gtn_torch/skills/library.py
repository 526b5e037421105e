"""A library of learned skills: one TP-HSMM per skill, retrieval from a task state, save and load.

Pure torch: the library knows ``State`` and ``SkillSpec``, nothing of simulators or configs. The
coordinator executes a skill as ``backend.execute(library.reference(skill, branch, state))``.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from gtn_torch.errors import GtnInputError, ModelFormatError
from gtn_torch.geometry.quaternion import (
    quat_angle,
    quat_apply,
    quat_canonical,
    quat_inverse,
    quat_multiply,
)
from gtn_torch.geometry.symmetry import canonical_symmetric_pose
from gtn_torch.skills.demos import SkillDemo, frames_from_state
from gtn_torch.skills.retrieval import Retrieval, retrieve
from gtn_torch.skills.spec import SkillSpec
from gtn_torch.skills.tp_hsmm import TPHSMM
from gtn_torch.state import State
from gtn_torch.trajectory import ReferenceTrajectory

LIBRARY_FORMAT_VERSION = 1

# Defaults for learning from a few demonstrations (docs/results/tuning.md: chosen on which seeds).
# The start-pose frame (frame 0) is trusted near its origin only (a lever arm): far from the start the
# object frames should decide where the hand goes; the same holds for the frame of an object held at the
# start (the start pose again, offset by the grasp); other object frames get none (on the bin frame it
# broke the tilted wall picks).
START_FRAME_LEVER_ARM_RAD = 0.3
# ... and vague in orientation too (a variance on frame 0's rotation dimensions, ~13 deg): demos from one
# start orientation would otherwise make it as sure of the grasp orientation as the object frame.
START_FRAME_ORIENTATION_VAR = 0.05
HELD_OBJECT_DISTANCE_M = 0.06
# skills that start holding an object are modelled as the motion of that object (carried_point_demo)
MODEL_HELD_OBJECT = True
# ... with its orientation where the demos release it in one orientation in one of the skill's other frames
# (within this angle, and closer than the turn from the start explains it: carry_rotation_of), e.g. a box
# squared to the sort rows; else the carried point keeps the hand's orientation (a box dropped into a bin
# at any yaw: its yaw would otherwise correlate spuriously with the place in two demos)
CARRY_ROTATION_MAX_SPREAD_RAD = 0.2
# Which rule decides that (read by SkillLibrary.fit): "frames" (carry_rotation_of: the release orientation
# in a fixture's frame vs the turn from the start) or "spread" (the former rule: world-frame release spread
# below the limit and below half the start spread, release_orientation_spread; it turns itself off where
# two demos happen to start alike).
CARRY_ROTATION_RULE = "frames"
# In a skill whose demos regrasp after the release (regrasps_after_release: a flip), the carried point
# turns back into the hand over this many steps after the release (release_ramp), so the regrasp grasps
# the object where it lies, centred as in the demos, not at the first grasp's offset. Only there: in a
# skill that just lets go (sort, drop) the ramp is pure risk, the model's ramp (an average of the demos'
# grasp offsets, e.g. box yaws of +-90 deg in the hand) not the present one's, so the recovered hand spun
# by up to 85 deg with the open fingers still round the box (sort). 0: no ramp anywhere. Read by
# SkillLibrary.fit and kept with the library per skill (release_ramp_steps), so retrieval undoes what
# fitting did.
RELEASE_RAMP_STEPS = 10
# ... starting this many steps after the release (the release itself stays the object's pose, precise)
RELEASE_RAMP_DELAY_STEPS = 5
# A retrieved hand reference is never faster than the skill's demonstrations went, by this margin: where it
# would be (a quick jump where two HSMM components' frames disagree) it is retimed (limit_speed), so the
# arm follows the same path slower instead of tripping the joint-speed guard. None: no limit.
SPEED_LIMIT_MARGIN: float | None = 1.25
# Retrieval: a damped LQR (references at the demos' speeds, not faster ones that trip the joint-speed
# guard) with orientation moves dearer than positions.
DEFAULT_RETRIEVAL: dict[str, Any] = {"vel_weight": 3.0, "rotation_control_cost": 1e-4}


def skill_frames(state: State, spec: SkillSpec, goal: State | None = None) -> torch.Tensor:
    """(P, 7) the frames of ``spec`` in ``state`` and ``goal`` (:func:`frames_from_state`), symmetric
    objects' orientations canonicalised (:func:`canonical_symmetric_pose`; ``spec.frame_symmetry_of``), nearest
    the axes of ``spec.symmetry_reference``'s frame where the skill names one, else the world's."""
    frames = frames_from_state(state, spec, goal)
    symmetries = spec.frame_symmetry_of
    if symmetries:
        frames = frames.clone()
        ref = None if spec.symmetry_reference is None else frames[1 + spec.objects.index(spec.symmetry_reference), 3:]
        for obj, group in symmetries.items():
            i = 1 + spec.objects.index(obj)
            frames[i] = canonical_symmetric_pose(frames[i], group, ref)
            if obj in spec.goal_objects:
                j = 1 + len(spec.objects) + spec.goal_objects.index(obj)
                frames[j] = canonical_symmetric_pose(frames[j], group, ref)
    return frames


def skill_demos_from_recordings(recordings: Sequence[Any], spec: SkillSpec) -> list[SkillDemo]:
    """SkillDemos of ``spec`` from recorded demonstrations (objects with ``skill``, ``branch``,
    ``times`` (T,) and ``states() -> list[State]``, e.g. :class:`gtn_torch.data.Demonstration`).

    Frames come from each recording's first state (:func:`skill_frames`); the time step is the
    recording's median step.
    """
    out = []
    for rec in recordings:
        if rec.skill != spec.name:
            continue
        times = np.asarray(rec.times, dtype=np.float64)
        dt = float(np.median(np.diff(times))) if len(times) > 1 else 0.02
        states = rec.states()
        obs = torch.stack([st.robot_vector() for st in states])
        out.append(
            SkillDemo(
                observations=obs,
                frames=skill_frames(states[0], spec, getattr(rec, "goal", None)),
                branch=rec.branch,
                dt=dt,
            )
        )
    return out


def frame_lever_arms(demos: Sequence[SkillDemo], lever_arm_rad: float = START_FRAME_LEVER_ARM_RAD) -> list[float]:
    """(P,) lever arms for :meth:`TPHSMM.fit`: ``lever_arm_rad`` on the start-pose frame (frame 0) and on
    every object frame that starts within HELD_OBJECT_DISTANCE_M of the hand in all ``demos`` (a held
    object: its frame is the start pose again, offset by the grasp, and as uncertain far from it), 0 on
    the others."""
    F = torch.stack([dm.frames for dm in demos])  # (N, P, 7)
    dist = (F[:, 1:, :3] - F[:, :1, :3]).norm(dim=-1).amax(0)  # (P - 1,)
    return [lever_arm_rad] + [lever_arm_rad if float(r) < HELD_OBJECT_DISTANCE_M else 0.0 for r in dist]


def compose_poses(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """(..., 7) the pose ``a * b`` (``b`` expressed in ``a``); quaternions with ``w >= 0``."""
    p = a[..., :3] + quat_apply(a[..., 3:], b[..., :3])
    return torch.cat([p, quat_canonical(quat_multiply(a[..., 3:], b[..., 3:]))], -1)


def inverse_pose(a: torch.Tensor) -> torch.Tensor:
    """(..., 7) the inverse of the poses ``a``."""
    qi = quat_inverse(a[..., 3:])
    return torch.cat([-quat_apply(qi, a[..., :3]), qi], -1)


def held_object_of(demos: Sequence[SkillDemo], spec: SkillSpec) -> str | None:
    """The object of ``spec`` that every demo starts holding (gripper closed, the object's frame within
    HELD_OBJECT_DISTANCE_M of the hand), or None."""
    for i, obj in enumerate(spec.objects):
        if all(
            float(dm.observations[0, 7]) > 0.5
            and float((dm.frames[1 + i, :3] - dm.frames[0, :3]).norm()) < HELD_OBJECT_DISTANCE_M
            for dm in demos
        ):
            return obj
    return None


def grasp_offset(frames: torch.Tensor, spec: SkillSpec, obj: str, rotation: bool = True) -> torch.Tensor:
    """(7,) the held ``obj``'s pose in the hand's frame, from a skill's (P, 7) ``frames``; with
    ``rotation`` False only its position (identity rotation)."""
    g = compose_poses(inverse_pose(frames[0]), frames[1 + spec.objects.index(obj)])
    if not rotation:
        g = torch.cat([g[:3], torch.tensor([1.0, 0.0, 0.0, 0.0], dtype=g.dtype)])
    return g


def release_orientation_spread(
    demos: Sequence[SkillDemo], spec: SkillSpec, obj: str, at_start: bool = False
) -> float:
    """Largest angle (rad) between the held ``obj``'s orientations at the release (first step with the
    gripper open, else the end; with ``at_start`` at the first step) over ``demos``."""
    qs = []
    for dm in demos:
        open_ = torch.nonzero(dm.observations[:, 7] < 0.5)
        t = int(open_[0]) if len(open_) else dm.observations.shape[0] - 1
        t = 0 if at_start else t
        v = compose_poses(dm.observations[t, :7], grasp_offset(dm.frames, spec, obj))
        qs.append(v[3:])
    q = torch.stack(qs)
    dots = (q @ q.T).abs().clamp(max=1.0)
    return float(2 * torch.acos(dots).max())


def _release_index(gripper: torch.Tensor) -> int:
    """First step with the gripper open (< 0.5), else the last step."""
    open_ = torch.nonzero(gripper < 0.5)
    return int(open_[0]) if len(open_) else gripper.shape[0] - 1


def _spread(q: torch.Tensor) -> float:
    """Largest angle (rad) between the (N, 4) quaternions ``q``."""
    return float(2 * torch.acos((q @ q.T).abs().clamp(max=1.0)).max())


def carry_rotation_of(demos: Sequence[SkillDemo], spec: SkillSpec, obj: str) -> bool:
    """Whether the carried point of the held ``obj`` should have the object's orientation: the demos release
    it in one orientation (spread below CARRY_ROTATION_MAX_SPREAD_RAD) in one of the skill's other frames (a
    fixture, a goal pose), and that frame explains the release orientation better than the start pose does
    (the object's turn from the start to the release, whose spread is ~0 where the hand just keeps its
    orientation, e.g. a drop into a bin at any yaw). Both spreads are taken in frames, so it holds wherever
    the fixtures stand and however they are turned."""
    i_obj = 1 + spec.objects.index(obj)
    if not [p for p in range(1, spec.n_frames) if p != i_obj]:
        return False  # no other frame to be turned into
    in_frame, turn = [], []
    for dm in demos:
        g = grasp_offset(dm.frames, spec, obj)
        v0 = compose_poses(dm.observations[0, :7], g)
        v = compose_poses(dm.observations[_release_index(dm.observations[:, 7]), :7], g)
        turn.append(compose_poses(inverse_pose(v0), v)[3:])
        in_frame.append(torch.stack([compose_poses(inverse_pose(dm.frames[p]), v)[3:]
                                     for p in range(1, dm.frames.shape[0]) if p != i_obj]))
    Q = torch.stack(in_frame)  # (N, P', 4)
    best = min(_spread(Q[:, p]) for p in range(Q.shape[1]))
    return best < CARRY_ROTATION_MAX_SPREAD_RAD and best < _spread(torch.stack(turn))


def regrasps_after_release(demos: Sequence[SkillDemo]) -> bool:
    """Whether every demo closes the gripper (> 0.5) again after its first release (gripper < 0.5)."""
    for dm in demos:
        g = dm.observations[:, 7]
        r = _release_index(g)
        if not bool((g[r:] > 0.5).any()):
            return False
    return True


def release_ramp(
    gripper: torch.Tensor, ramp_steps: int = RELEASE_RAMP_STEPS, delay: int = RELEASE_RAMP_DELAY_STEPS
) -> torch.Tensor:
    """(T,) weight of the grasp offset per step: 1 until ``delay`` steps after the first release (gripper
    < 0.5), then falling linearly to 0 over ``ramp_steps`` steps and 0 after (all ones if it never opens, or
    with ``ramp_steps`` 0: no ramp)."""
    T = gripper.shape[0]
    open_ = torch.nonzero(gripper < 0.5)
    w = torch.ones(T, dtype=torch.float64)
    if len(open_) and ramp_steps > 0:
        k = torch.arange(T, dtype=torch.float64) - float(open_[0]) - float(delay)
        w = (1.0 - k / max(int(ramp_steps), 1)).clamp(0.0, 1.0)
    return w


def ramped_offsets(g: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    """(T, 7) the grasp offset ``g`` (7,) scaled towards the identity by ``weights`` (T,): positions
    ``w * p``, rotations slerped from the identity by ``w``."""
    q = quat_canonical(g[3:])
    ang = 2 * torch.acos(q[0].clamp(-1.0, 1.0))
    axis = q[1:] / q[1:].norm().clamp_min(1e-12)
    a = weights[:, None] * ang
    qs = torch.cat([torch.cos(a / 2), torch.sin(a / 2) * axis], -1)
    return torch.cat([weights[:, None] * g[:3], qs], -1)


def carried_point_demo(
    demo: SkillDemo, spec: SkillSpec, obj: str, rotation: bool = True, ramp_steps: int = RELEASE_RAMP_STEPS
) -> SkillDemo:
    """``demo`` with the hand pose replaced by the pose of the point rigidly attached to the hand where
    the held ``obj`` is at the start: ``v_t = ee_t * g``, ``g = ee_0^-1 * obj_0`` (the grasp).

    A skill that carries an object to a fixture puts the *object* at the same place in the fixture's
    frame in every demo, the hand there only up to the grasp, which differs by millimetres to
    centimetres between picks; no frame of a TP-HSMM moves with the grasp, so a model of the hand pose
    reproduces the demos' grasps, not the present one. ``v`` is exactly the held object until the
    release; after it (``ramp_steps`` > 0) ``g`` shrinks to the identity over ``ramp_steps``
    (:func:`release_ramp`), so the point is the hand again when it comes back to the object where it lies
    (a regrasp: only in skills that do one, :func:`regrasps_after_release`). ``v`` is a known rigid
    transform ``g_t`` of the hand always, so ``ee_t = v_t * g_t^-1`` is recovered exactly at retrieval
    (:meth:`SkillLibrary.retrieve`, the ramp at the reference's release).
    """
    g = grasp_offset(demo.frames, spec, obj, rotation)
    obs = demo.observations.clone()
    obs[:, :7] = compose_poses(obs[:, :7], ramped_offsets(g, release_ramp(obs[:, 7], ramp_steps)))
    return dataclasses.replace(demo, observations=obs)


def segment_motion(poses: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(T - 1,) distances (m) and rotation angles (rad) between consecutive ``(T, 7)`` hand poses."""
    return (poses[1:, :3] - poses[:-1, :3]).norm(dim=-1), quat_angle(poses[:-1, 3:], poses[1:, 3:])


def demo_peak_speeds(demos: Sequence[SkillDemo]) -> tuple[float, float]:
    """The largest linear (m/s) and angular (rad/s) hand speed between samples over ``demos``."""
    v_max = w_max = 0.0
    for dm in demos:
        p = dm.observations[:, :7]
        if p.shape[0] < 2:
            continue
        dist, angle = segment_motion(p)
        v_max, w_max = max(v_max, float(dist.max()) / dm.dt), max(w_max, float(angle.max()) / dm.dt)
    return v_max, w_max


def limit_speed(ref: ReferenceTrajectory, v_max: float, w_max: float) -> ReferenceTrajectory:
    """``ref`` retimed so that no segment is faster than ``v_max`` (m/s) or ``w_max`` (rad/s): each
    segment's duration becomes the largest of its own and those the limits need; poses and gripper stay.
    A reference within the limits is returned unchanged."""
    p = ref.poses
    if p.shape[0] < 2:
        return ref
    dt = ref.times[1:] - ref.times[:-1]
    dist, angle = segment_motion(p)
    need = torch.maximum(dist / v_max, angle / w_max)
    if bool((need <= dt).all()):
        return ref
    times = torch.cat([ref.times[:1], ref.times[0] + torch.cumsum(torch.maximum(dt, need), 0)])
    return ReferenceTrajectory(times, p, ref.gripper)


class SkillLibrary:
    """Learned skill models by name.

    Args:
        specs: skill name -> SkillSpec.
        models: skill name -> learned TPHSMM (same keys as ``specs``).
        retrieval: keyword arguments for :func:`gtn_torch.skills.retrieval.retrieve` (e.g. control_cost).
        held_objects: skill name -> the object whose carried point the model describes
            (:func:`carried_point_demo`), None or missing: the hand pose.
        carry_rotation: skill name -> whether that carried point has the object's orientation (else the
            hand's); default False.
        release_ramp_steps: skill name -> the carried point's release ramp its model was fitted with
            (:func:`release_ramp`); 0 or missing: none (also for libraries saved before it existed).
        speed_limits: skill name -> ``(m/s, rad/s)`` its hand references are retimed to stay within
            (:func:`limit_speed`); missing: no limit.
    """

    def __init__(
        self,
        specs: Mapping[str, SkillSpec],
        models: Mapping[str, TPHSMM],
        retrieval: Mapping[str, Any] | None = None,
        held_objects: Mapping[str, str | None] | None = None,
        carry_rotation: Mapping[str, bool] | None = None,
        release_ramp_steps: Mapping[str, int] | None = None,
        speed_limits: Mapping[str, Sequence[float]] | None = None,
    ) -> None:
        missing = sorted(set(specs) - set(models))
        if missing:
            raise GtnInputError(f"SkillLibrary: no model for skills {missing}")
        self.specs = dict(specs)
        self.models = {k: models[k] for k in specs}
        self.retrieval = {**DEFAULT_RETRIEVAL, **(retrieval or {})}
        self.held_objects = {k: (held_objects or {}).get(k) for k in specs}
        self.carry_rotation = {k: bool((carry_rotation or {}).get(k, False)) for k in specs}
        self.release_ramp_steps = {k: int((release_ramp_steps or {}).get(k, 0)) for k in specs}
        self.speed_limits: dict[str, tuple[float, float]] = {}
        for k, lim in (speed_limits or {}).items():
            if k in specs:
                v, w = (float(x) for x in lim)
                if not (v > 0 and w > 0 and math.isfinite(v) and math.isfinite(w)):
                    raise GtnInputError(f"speed_limits[{k!r}]: expected two finite speeds > 0, got {lim!r}")
                self.speed_limits[k] = (v, w)
        for k, obj in self.held_objects.items():
            if obj is not None and obj not in self.specs[k].objects:
                raise GtnInputError(f"held_objects: {obj!r} is not an object of skill {k!r} {self.specs[k].objects}")
        self.fit_times_s: dict[str, float] = {}

    @classmethod
    def fit(
        cls,
        specs: Mapping[str, SkillSpec],
        recordings: Sequence[Any],
        retrieval: Mapping[str, Any] | None = None,
        fitter: Callable[..., TPHSMM] | None = None,
        **fit_kwargs: Any,
    ) -> SkillLibrary:
        """Learn every skill of ``specs`` from ``recordings`` (see :func:`skill_demos_from_recordings`).

        ``fitter(demos, spec, **kwargs)`` learns one skill (default :meth:`TPHSMM.fit`; a config's
        ``skill_model`` instantiated as a partial). ``fit_kwargs`` go to it (defaults: ``lever_arm_rad``
        from :func:`frame_lever_arms`, ``frame_reg`` START_FRAME_ORIENTATION_VAR on the start-pose frame's
        orientation); ``retrieval`` on
        top of :data:`DEFAULT_RETRIEVAL`. A skill whose demos all start holding one of its objects
        (:func:`held_object_of`) is learned as that object's carried point (:func:`carried_point_demo`).

        Raises:
            GtnInputError: a skill without demonstrations, or a branch with too few (names both).
        """
        models, times, held, carry_rot, ramp, limits = {}, {}, {}, {}, {}, {}
        for name, spec in specs.items():
            demos = skill_demos_from_recordings(recordings, spec)
            if not demos:
                raise GtnInputError(f"SkillLibrary.fit: skill {name!r} has no demonstrations")
            if SPEED_LIMIT_MARGIN is not None:
                v, w = demo_peak_speeds(demos)
                if v > 0 and w > 0:
                    limits[name] = (SPEED_LIMIT_MARGIN * v, SPEED_LIMIT_MARGIN * w)
            held[name] = held_object_of(demos, spec) if MODEL_HELD_OBJECT else None
            carry_rot[name], ramp[name] = False, 0
            if held[name] is not None:
                # the skill turns the object into one orientation (CARRY_ROTATION_RULE)
                if CARRY_ROTATION_RULE == "frames":
                    carry_rot[name] = carry_rotation_of(demos, spec, held[name])
                elif CARRY_ROTATION_RULE == "spread":
                    spread = release_orientation_spread(demos, spec, held[name])
                    spread0 = release_orientation_spread(demos, spec, held[name], at_start=True)
                    carry_rot[name] = spread < CARRY_ROTATION_MAX_SPREAD_RAD and spread < 0.5 * spread0
                else:
                    raise GtnInputError(f"CARRY_ROTATION_RULE {CARRY_ROTATION_RULE!r}: 'frames' or 'spread'")
                # the carried point turns back into the hand after the release only for a regrasp
                ramp[name] = RELEASE_RAMP_STEPS if regrasps_after_release(demos) else 0
                demos = [carried_point_demo(dm, spec, held[name], carry_rot[name], ramp[name]) for dm in demos]
            t0 = time.perf_counter()
            lever = frame_lever_arms(demos)
            # frame 0: lever arm on positions, a variance floor on orientations (see the constants)
            extra: dict[str, Any] = {"lever_arm_rad": lever}
            if START_FRAME_ORIENTATION_VAR > 0:
                freg = torch.zeros(spec.n_frames, 7, dtype=torch.float64)
                freg[0, 3:6] = START_FRAME_ORIENTATION_VAR
                extra["frame_reg"] = freg
            models[name] = (fitter or TPHSMM.fit)(demos, spec, **{**extra, **fit_kwargs})
            times[name] = time.perf_counter() - t0
        library = cls(specs, models, retrieval, held, carry_rot, ramp, limits)
        library.fit_times_s = times
        return library

    def _model(self, skill: str) -> tuple[SkillSpec, TPHSMM]:
        try:
            return self.specs[skill], self.models[skill]
        except KeyError:
            raise GtnInputError(f"SkillLibrary: unknown skill {skill!r}; skills are {sorted(self.specs)}") from None

    def retrieve(self, skill: str, branch: str, state: State, goal: State | None = None) -> Retrieval:
        """Retrieve ``(skill, branch)`` from ``state`` (frames: ee pose, the skill's objects, and the goal
        poses of its ``goal_objects``, which need the task's ``goal``). For a skill with a held object
        (``held_objects``) ``reference`` is the hand's, ``observations`` / ``mu`` the carried point's."""
        spec, model = self._model(skill)
        spec.branch_index(branch)
        frames = skill_frames(state, spec, goal)
        start = state.robot_vector()
        obj = self.held_objects.get(skill)
        if obj is None:
            return self._within_speed_limits(skill, retrieve(model, branch, frames, start, **self.retrieval))
        # the model describes the carried point v = ee * g (see carried_point_demo); g from this state
        g = grasp_offset(frames, spec, obj, self.carry_rotation[skill])
        start[:7] = compose_poses(frames[0], g)
        r = retrieve(model, branch, frames, start, **self.retrieval)
        ref = r.reference
        gt = ramped_offsets(g, release_ramp(ref.gripper.to(torch.float64), self.release_ramp_steps[skill]))
        poses = compose_poses(ref.poses, inverse_pose(gt))
        return self._within_speed_limits(
            skill, dataclasses.replace(r, reference=ReferenceTrajectory(ref.times, poses, ref.gripper))
        )

    def _within_speed_limits(self, skill: str, r: Retrieval) -> Retrieval:
        """``r`` with its hand reference retimed to the skill's speed limits (if it has any)."""
        if skill not in self.speed_limits or r.reference is None:
            return r
        return dataclasses.replace(r, reference=limit_speed(r.reference, *self.speed_limits[skill]))

    def reference(self, skill: str, branch: str, state: State, goal: State | None = None) -> ReferenceTrajectory:
        return self.retrieve(skill, branch, state, goal).reference

    def branch_start_loglik(self, skill: str, state: State, goal: State | None = None) -> dict[str, float]:
        """Log-likelihood of ``state`` under each branch's first component (the TPH baseline)."""
        spec, model = self._model(skill)
        frames, start = skill_frames(state, spec, goal), state.robot_vector()
        obj = self.held_objects.get(skill)
        if obj is not None:
            start[:7] = compose_poses(frames[0], grasp_offset(frames, spec, obj, self.carry_rotation[skill]))
        ll = model.branch_start_loglik(frames, start)
        return {b: float(v) for b, v in zip(model.branches, ll)}

    # ---------------------------------------------------------------------------------- persistence
    def save(self, directory: str | os.PathLike) -> None:
        """One ``<skill>.safetensors`` per model plus ``library.json`` (specs, retrieval settings)."""
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        for name, model in self.models.items():
            model.save(directory / f"{name}.safetensors")
        meta = {
            "format_version": LIBRARY_FORMAT_VERSION,
            "skills": {n: s.to_json() for n, s in self.specs.items()},
            "retrieval": self.retrieval,
            "held_objects": self.held_objects,
            "carry_rotation": self.carry_rotation,
            "release_ramp_steps": self.release_ramp_steps,
            "speed_limits": {k: list(v) for k, v in self.speed_limits.items()},
        }
        tmp = directory / "library.json.tmp"
        tmp.write_text(json.dumps(meta, indent=2))
        os.replace(tmp, directory / "library.json")

    @classmethod
    def load(cls, directory: str | os.PathLike) -> SkillLibrary:
        directory = Path(directory)
        path = directory / "library.json"
        try:
            meta = json.loads(path.read_text())
        except FileNotFoundError:
            raise ModelFormatError(f"{path}: no skill library here (library.json missing)") from None
        except json.JSONDecodeError as err:
            raise ModelFormatError(f"{path}: not valid JSON ({err})") from None
        if meta.get("format_version") != LIBRARY_FORMAT_VERSION:
            raise ModelFormatError(
                f"{path}: format_version {meta.get('format_version')!r}, expected {LIBRARY_FORMAT_VERSION}"
            )
        try:
            specs = {n: SkillSpec.from_json(s) for n, s in meta["skills"].items()}
        except (KeyError, TypeError, GtnInputError) as err:
            raise ModelFormatError(f"{path}: field 'skills' is malformed ({err!r})") from None
        # each model file must carry the very spec library.json names (same branches, frames, order)
        models = {n: TPHSMM.load(directory / f"{n}.safetensors", expect_spec=specs[n]) for n in specs}
        return cls(
            specs, models, meta.get("retrieval", {}), meta.get("held_objects", {}), meta.get("carry_rotation", {}),
            meta.get("release_ramp_steps", {}), meta.get("speed_limits", {}),
        )
