"""A library of learned skills: one TP-HSMM per skill, retrieval from a task state, save and load.

Pure torch: the library knows ``State`` and ``SkillSpec``, nothing of simulators or configs. The
coordinator executes a skill as ``backend.execute(library.reference(skill, branch, state))``.
"""

from __future__ import annotations

import dataclasses
import json
import os
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from gtn_torch.errors import GtnInputError, ModelFormatError
from gtn_torch.geometry.quaternion import (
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
# ... with its orientation where the demos release it in one orientation (within this angle, and within
# half the spread at the start), e.g. a box squared to the sort rows; else the carried point keeps the
# hand's orientation (a box dropped into a bin at any yaw: its yaw would otherwise correlate spuriously
# with the place in two demos)
CARRY_ROTATION_MAX_SPREAD_RAD = 0.2
# Retrieval: a damped LQR (references at the demos' speeds, not faster ones that trip the joint-speed
# guard) with orientation moves dearer than positions.
DEFAULT_RETRIEVAL: dict[str, Any] = {"vel_weight": 3.0, "rotation_control_cost": 1e-4}


def skill_frames(state: State, spec: SkillSpec, goal: State | None = None) -> torch.Tensor:
    """(P, 7) the frames of ``spec`` in ``state`` and ``goal`` (:func:`frames_from_state`), symmetric
    objects' orientations canonicalised (:func:`canonical_symmetric_pose`)."""
    frames = frames_from_state(state, spec, goal)
    if spec.object_symmetries:
        frames = frames.clone()
        for obj, group in spec.object_symmetries:
            i = 1 + spec.objects.index(obj)
            frames[i] = canonical_symmetric_pose(frames[i], group)
            if obj in spec.goal_objects:
                j = 1 + len(spec.objects) + spec.goal_objects.index(obj)
                frames[j] = canonical_symmetric_pose(frames[j], group)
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


def carried_point_demo(demo: SkillDemo, spec: SkillSpec, obj: str, rotation: bool = True) -> SkillDemo:
    """``demo`` with the hand pose replaced by the pose of the point rigidly attached to the hand where
    the held ``obj`` is at the start: ``v_t = ee_t * g``, ``g = ee_0^-1 * obj_0`` (the grasp).

    A skill that carries an object to a fixture puts the *object* at the same place in the fixture's
    frame in every demo, the hand there only up to the grasp, which differs by millimetres to
    centimetres between picks; no frame of a TP-HSMM moves with the grasp, so a model of the hand pose
    reproduces the demos' grasps, not the present one. ``v`` is exactly the held object until the
    release and a fixed rigid transform of the hand always, so ``ee_t = v_t * g^-1`` is recovered
    exactly at retrieval (:meth:`SkillLibrary.retrieve`).
    """
    g = grasp_offset(demo.frames, spec, obj, rotation)
    obs = demo.observations.clone()
    obs[:, :7] = compose_poses(obs[:, :7], g.expand(obs.shape[0], 7))
    return dataclasses.replace(demo, observations=obs)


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
    """

    def __init__(
        self,
        specs: Mapping[str, SkillSpec],
        models: Mapping[str, TPHSMM],
        retrieval: Mapping[str, Any] | None = None,
        held_objects: Mapping[str, str | None] | None = None,
        carry_rotation: Mapping[str, bool] | None = None,
    ) -> None:
        missing = sorted(set(specs) - set(models))
        if missing:
            raise GtnInputError(f"SkillLibrary: no model for skills {missing}")
        self.specs = dict(specs)
        self.models = {k: models[k] for k in specs}
        self.retrieval = {**DEFAULT_RETRIEVAL, **(retrieval or {})}
        self.held_objects = {k: (held_objects or {}).get(k) for k in specs}
        self.carry_rotation = {k: bool((carry_rotation or {}).get(k, False)) for k in specs}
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
        models, times, held, carry_rot = {}, {}, {}, {}
        for name, spec in specs.items():
            demos = skill_demos_from_recordings(recordings, spec)
            if not demos:
                raise GtnInputError(f"SkillLibrary.fit: skill {name!r} has no demonstrations")
            held[name] = held_object_of(demos, spec) if MODEL_HELD_OBJECT else None
            carry_rot[name] = False
            if held[name] is not None:
                # the skill turns the object into one orientation: it is released alike, and more alike
                # than it was held at the start (two demos may start alike by chance: a drop at any yaw)
                spread = release_orientation_spread(demos, spec, held[name])
                spread0 = release_orientation_spread(demos, spec, held[name], at_start=True)
                carry_rot[name] = spread < CARRY_ROTATION_MAX_SPREAD_RAD and spread < 0.5 * spread0
                demos = [carried_point_demo(dm, spec, held[name], carry_rot[name]) for dm in demos]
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
        library = cls(specs, models, retrieval, held, carry_rot)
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
            return retrieve(model, branch, frames, start, **self.retrieval)
        # the model describes the carried point v = ee * g (see carried_point_demo); g from this state
        g = grasp_offset(frames, spec, obj, self.carry_rotation[skill])
        start[:7] = compose_poses(frames[0], g)
        r = retrieve(model, branch, frames, start, **self.retrieval)
        ref = r.reference
        poses = compose_poses(ref.poses, inverse_pose(g).expand_as(ref.poses))
        return dataclasses.replace(r, reference=ReferenceTrajectory(ref.times, poses, ref.gripper))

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
            specs, models, meta.get("retrieval", {}), meta.get("held_objects", {}), meta.get("carry_rotation", {})
        )
