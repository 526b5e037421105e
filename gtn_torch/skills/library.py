"""A library of learned skills: one TP-HSMM per skill, retrieval from a task state, save and load.

Pure torch: the library knows ``State`` and ``SkillSpec``, nothing of simulators or configs. The
coordinator executes a skill as ``backend.execute(library.reference(skill, branch, state))``.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from gtn_torch.backends.base import ReferenceTrajectory
from gtn_torch.errors import GtnInputError, ModelFormatError
from gtn_torch.geometry.quaternion import matrix_to_quat, quat_canonical, quat_multiply, quat_to_matrix
from gtn_torch.skills.demos import SkillDemo, frames_from_state
from gtn_torch.skills.io import load_model, save_model
from gtn_torch.skills.retrieval import Retrieval, retrieve
from gtn_torch.skills.spec import SkillSpec
from gtn_torch.skills.tp_hsmm import TPHSMM
from gtn_torch.state import State

LIBRARY_FORMAT_VERSION = 1

# Defaults for learning from the few scripted demos of an application (measured on both MuJoCo apps):
# the start-pose frame (frame 0) is trusted near its origin only (lever arm 0.3 rad: it no longer pulls
# the grasp 1-2 cm off the object; assembly grasps land within 1 mm; object frames get none, a lever arm
# on the bin frame broke the tilted wall picks). A damped LQR reference (retrieval vel_weight=10) gives
# the demos' peak speeds instead of 4-5x faster ones and helped assembly, but broke the wall picks
# together with the lever arm, so it is not a default yet.
START_FRAME_LEVER_ARM_RAD = 0.3
DEFAULT_RETRIEVAL: dict[str, Any] = {}


def _symmetry_rotations(group: str) -> torch.Tensor:
    """(G, 3, 3) the proper rotations of a symmetry group of ``SkillSpec.object_symmetries``."""
    if group == "square_z":
        c = [(1, 0), (0, 1), (-1, 0), (0, -1)]
        return torch.tensor([[[a, -b, 0], [b, a, 0], [0, 0, 1]] for a, b in c], dtype=torch.float64)
    # cube: every signed permutation matrix with determinant +1 (24)
    import itertools

    mats = []
    for perm in itertools.permutations(range(3)):
        for signs in itertools.product((1.0, -1.0), repeat=3):
            M = torch.zeros(3, 3, dtype=torch.float64)
            for i, j in enumerate(perm):
                M[i, j] = signs[i]
            if torch.linalg.det(M) > 0:
                mats.append(M)
    return torch.stack(mats)


def canonical_symmetric_pose(pose: torch.Tensor, group: str) -> torch.Tensor:
    """The pose of a symmetric object with the equivalent orientation closest to the world axes.

    An object invariant under the rotations ``G`` of ``group`` (in its own frame) has the orientations
    ``R G_i``, all physically the same; the one maximising ``trace(R G_i)`` (smallest angle to the
    identity) is chosen, so e.g. a cube's frame always has its z axis nearest to world up and its yaw in
    about [-45, 45) deg. Without this a learned object frame mixes demos whose recorded orientations
    differ by a symmetry, and its Gaussians point beside the object.

    Args:
        pose: (..., 7) poses; group: ``"cube"`` or ``"square_z"``.

    Returns:
        (..., 7) the same positions with canonical orientations (``w >= 0``).
    """
    G = _symmetry_rotations(group)  # (G, 3, 3)
    R = quat_to_matrix(pose[..., 3:])  # (..., 3, 3)
    RG = R[..., None, :, :] @ G  # (..., G, 3, 3)
    best = RG.diagonal(dim1=-2, dim2=-1).sum(-1).argmax(-1)  # (...)
    qg = matrix_to_quat(G)[best]  # (..., 4)
    return torch.cat([pose[..., :3], quat_canonical(quat_multiply(pose[..., 3:], qg))], -1)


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


class SkillLibrary:
    """Learned skill models by name.

    Args:
        specs: skill name -> SkillSpec.
        models: skill name -> learned TPHSMM (same keys as ``specs``).
        retrieval: keyword arguments for :func:`gtn_torch.skills.retrieval.retrieve` (e.g. control_cost).
    """

    def __init__(
        self,
        specs: Mapping[str, SkillSpec],
        models: Mapping[str, TPHSMM],
        retrieval: Mapping[str, Any] | None = None,
    ) -> None:
        missing = sorted(set(specs) - set(models))
        if missing:
            raise GtnInputError(f"SkillLibrary: no model for skills {missing}")
        self.specs = dict(specs)
        self.models = {k: models[k] for k in specs}
        self.retrieval = {**DEFAULT_RETRIEVAL, **(retrieval or {})}
        self.fit_times_s: dict[str, float] = {}

    @classmethod
    def fit(
        cls,
        specs: Mapping[str, SkillSpec],
        recordings: Sequence[Any],
        retrieval: Mapping[str, Any] | None = None,
        **fit_kwargs: Any,
    ) -> SkillLibrary:
        """Learn every skill of ``specs`` from ``recordings`` (see :func:`skill_demos_from_recordings`).

        ``fit_kwargs`` go to :meth:`TPHSMM.fit` (default ``lever_arm_rad``: START_FRAME_LEVER_ARM_RAD on
        the start-pose frame, 0 on the others); ``retrieval`` on top of :data:`DEFAULT_RETRIEVAL`.

        Raises:
            GtnInputError: a skill without demonstrations, or a branch with too few (names both).
        """
        models, times = {}, {}
        for name, spec in specs.items():
            demos = skill_demos_from_recordings(recordings, spec)
            if not demos:
                raise GtnInputError(f"SkillLibrary.fit: skill {name!r} has no demonstrations")
            t0 = time.perf_counter()
            lever = [START_FRAME_LEVER_ARM_RAD] + [0.0] * (spec.n_frames - 1)
            models[name] = TPHSMM.fit(demos, spec, **{"lever_arm_rad": lever, **fit_kwargs})
            times[name] = time.perf_counter() - t0
        library = cls(specs, models, retrieval)
        library.fit_times_s = times
        return library

    def _model(self, skill: str) -> tuple[SkillSpec, TPHSMM]:
        try:
            return self.specs[skill], self.models[skill]
        except KeyError:
            raise GtnInputError(f"SkillLibrary: unknown skill {skill!r}; skills are {sorted(self.specs)}") from None

    def retrieve(self, skill: str, branch: str, state: State, goal: State | None = None) -> Retrieval:
        """Retrieve ``(skill, branch)`` from ``state`` (frames: ee pose, the skill's objects, and the goal
        poses of its ``goal_objects``, which need the task's ``goal``)."""
        spec, model = self._model(skill)
        spec.branch_index(branch)
        return retrieve(model, branch, skill_frames(state, spec, goal), state.robot_vector(), **self.retrieval)

    def reference(self, skill: str, branch: str, state: State, goal: State | None = None) -> ReferenceTrajectory:
        return self.retrieve(skill, branch, state, goal).reference

    def branch_start_loglik(self, skill: str, state: State, goal: State | None = None) -> dict[str, float]:
        """Log-likelihood of ``state`` under each branch's first component (the TPH baseline)."""
        spec, model = self._model(skill)
        ll = model.branch_start_loglik(skill_frames(state, spec, goal), state.robot_vector())
        return {b: float(v) for b, v in zip(model.branches, ll)}

    # ---------------------------------------------------------------------------------- persistence
    def save(self, directory: str | os.PathLike) -> None:
        """One ``<skill>.safetensors`` per model plus ``library.json`` (specs, retrieval settings)."""
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        for name, model in self.models.items():
            save_model(model, directory / f"{name}.safetensors")
        meta = {
            "format_version": LIBRARY_FORMAT_VERSION,
            "skills": {n: s.to_json() for n, s in self.specs.items()},
            "retrieval": self.retrieval,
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
        models = {n: load_model(directory / f"{n}.safetensors") for n in specs}
        return cls(specs, models, meta.get("retrieval", {}))
