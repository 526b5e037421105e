"""Demonstrations: timed state sequences of one skill execution each, stored in HDF5.

Layout (``docs/demonstrations.md``), in the spirit of robomimic::

    /                       attrs: format_version (int), application (str), created_by (str)
    /demos/demo_00000       attrs: skill, branch (str), seed (int), success (bool),
                                   facts (JSON: list of T dicts, the facts at every step),
                                   goal (JSON: State.to_dict() of the task's goal, optional)
        times     (T,)      float64 seconds from the start, strictly increasing
        ee_pose   (T, 7)    float64 [x, y, z, qw, qx, qy, qz], unit quaternions
        gripper   (T,)      float64 in [0, 1]
        objects/<name> (T, 7) float64 object poses

Every load is validated; an error names the file, the group and the field. ``success`` must be a
boolean (a string ``'False'`` is refused, not read as true). :func:`check_demonstrations` matches
demonstrations to an application's skills and branches (a demonstration of a skill the application
does not have is refused, naming the file, group and skill, never dropped silently);
``load_demonstrations(path, skills=app.skills)`` does both.
"""

from __future__ import annotations

import dataclasses
import json
import os
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np
import torch

from gtn_torch.errors import GtnInputError, ModelFormatError
from gtn_torch.state import State

FORMAT_VERSION = 1
QUAT_TOL = 1e-3


@dataclasses.dataclass
class Demonstration:
    """One demonstration of ``skill`` with branch label ``branch``.

    Attributes:
        skill, branch: what was demonstrated.
        times: (T,) seconds, strictly increasing.
        ee_pose: (T, 7) end-effector poses.
        gripper: (T,) gripper values in [0, 1].
        objects: name -> (T, 7) object poses.
        facts: T dicts of facts (one per step).
        seed: the seed that reproduces it (instance and variation).
        success: whether the skill's effect was reached.
        goal: the task's goal state, if known.
        source: where it was read from (``"<file>: group /demos/<key>"``; empty for in-memory ones),
            for error messages.
    """

    skill: str
    branch: str
    times: np.ndarray
    ee_pose: np.ndarray
    gripper: np.ndarray
    objects: dict[str, np.ndarray]
    facts: list[dict[str, Any]]
    seed: int = 0
    success: bool = True
    goal: State | None = None
    source: str = dataclasses.field(default="", compare=False, repr=False)

    def __post_init__(self) -> None:
        where = f"Demonstration({self.skill!r}, {self.branch!r})"
        self.times = _float_array(self.times, where, "times", False)
        self.ee_pose = _float_array(self.ee_pose, where, "ee_pose", False)
        self.gripper = _float_array(self.gripper, where, "gripper", False)
        if not isinstance(self.objects, Mapping):
            _fail(where, "objects", f"expected a mapping name -> (T, 7) poses, got {type(self.objects).__name__}",
                  False)
        self.objects = {str(k): _float_array(v, where, f"objects/{k}", False) for k, v in self.objects.items()}
        if not isinstance(self.facts, Sequence) or not all(isinstance(f, Mapping) for f in self.facts):
            _fail(where, "facts", "expected a list of T fact dicts", False)
        self.facts = [dict(f) for f in self.facts]
        _validate(self, where=where)

    def __len__(self) -> int:
        return int(self.times.shape[0])

    def states(self) -> list[State]:
        """The T timed states as ``State`` objects (times in ``self.times``)."""
        return [
            State(
                ee_pose=torch.from_numpy(self.ee_pose[t].copy()),
                gripper=float(self.gripper[t]),
                objects={k: torch.from_numpy(v[t].copy()) for k, v in self.objects.items()},
                facts=self.facts[t],
            )
            for t in range(len(self))
        ]

    def robot(self) -> torch.Tensor:
        """(T, 8) ``[x, y, z, qw, qx, qy, qz, gripper]`` float64."""
        return torch.from_numpy(np.concatenate([self.ee_pose, self.gripper[:, None]], axis=1))

    @classmethod
    def from_states(
        cls,
        skill: str,
        branch: str,
        times: Sequence[float],
        states: Sequence[State],
        seed: int = 0,
        success: bool = True,
        goal: State | None = None,
    ) -> Demonstration:
        """Build from timed ``State`` objects (all with the same object names)."""
        if len(states) == 0:
            raise GtnInputError("Demonstration.from_states: states is empty")
        names = list(states[0].objects)
        return cls(
            skill=skill,
            branch=branch,
            times=np.asarray(times, dtype=np.float64),
            ee_pose=np.stack([s.ee_pose.numpy() for s in states]),
            gripper=np.array([s.gripper for s in states]),
            objects={n: np.stack([s.object_pose(n).numpy() for s in states]) for n in names},
            facts=[dict(s.facts) for s in states],
            seed=seed,
            success=success,
            goal=goal,
        )


def _fail(where: str, field: str, msg: str, file_error: bool) -> None:
    cls = ModelFormatError if file_error else GtnInputError
    raise cls(f"{where}: field {field!r}: {msg}")


def _float_array(value: Any, where: str, field: str, file_error: bool) -> np.ndarray:
    try:
        return np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as err:
        _fail(where, field, f"expected numbers ({err})", file_error)


def _check_poses(arr: np.ndarray, T: int, where: str, field: str, file_error: bool) -> None:
    if arr.shape != (T, 7):
        _fail(where, field, f"expected shape ({T}, 7), got {arr.shape}", file_error)
    if not np.all(np.isfinite(arr)):
        _fail(where, field, "has NaN or infinite values", file_error)
    norm = np.linalg.norm(arr[:, 3:], axis=1)
    bad = np.flatnonzero(np.abs(norm - 1.0) > QUAT_TOL)
    if bad.size:
        _fail(
            where,
            field,
            f"quaternion not unit norm at step {int(bad[0])} (norm {norm[bad[0]]:.6f})",
            file_error,
        )


def _validate(d: Demonstration, where: str, file_error: bool = False) -> None:
    if d.times.ndim != 1 or d.times.shape[0] < 2:
        _fail(where, "times", f"expected shape (T,) with T >= 2, got {d.times.shape}", file_error)
    T = d.times.shape[0]
    if not np.all(np.isfinite(d.times)):
        _fail(where, "times", "has NaN or infinite values", file_error)
    if np.any(np.diff(d.times) <= 0):
        _fail(where, "times", "must be strictly increasing", file_error)
    _check_poses(d.ee_pose, T, where, "ee_pose", file_error)
    if d.gripper.shape != (T,):
        _fail(where, "gripper", f"expected shape ({T},), got {d.gripper.shape}", file_error)
    if not np.all(np.isfinite(d.gripper)):
        _fail(where, "gripper", "has NaN or infinite values", file_error)
    if np.any(d.gripper < -1e-9) or np.any(d.gripper > 1 + 1e-9):
        _fail(where, "gripper", "values must lie in [0, 1]", file_error)
    for name, arr in d.objects.items():
        _check_poses(arr, T, where, f"objects/{name}", file_error)
    if len(d.facts) != T:
        _fail(where, "facts", f"expected {T} fact dicts (one per step), got {len(d.facts)}", file_error)
    for field in ("skill", "branch"):
        if not isinstance(getattr(d, field), str) or not getattr(d, field):
            _fail(where, field, f"must be a non-empty string, got {getattr(d, field)!r}", file_error)
    if not isinstance(d.success, bool | np.bool_):
        _fail(where, "success", f"must be a boolean, got {d.success!r} ({type(d.success).__name__})", file_error)
    if isinstance(d.seed, bool) or not isinstance(d.seed, int | np.integer):
        _fail(where, "seed", f"must be an integer, got {d.seed!r} ({type(d.seed).__name__})", file_error)
    if d.goal is not None and not isinstance(d.goal, State):
        _fail(where, "goal", f"must be a State or None, got {type(d.goal).__name__}", file_error)


def save_demonstrations(
    path: str | os.PathLike,
    demos: Sequence[Demonstration],
    application: str = "",
    created_by: str = "gtn_torch",
) -> None:
    """Write ``demos`` to the HDF5 file ``path`` (overwritten) in the layout of this module's docstring."""
    import h5py

    demos = list(demos)
    for i, d in enumerate(demos):
        if not isinstance(d, Demonstration):
            raise GtnInputError(
                f"save_demonstrations: demos[{i}] is a {type(d).__name__}, not a Demonstration"
            )
        _validate(d, where=f"save_demonstrations: demos[{i}]")
    with h5py.File(path, "w") as f:
        f.attrs["format_version"] = FORMAT_VERSION
        f.attrs["application"] = str(application)
        f.attrs["created_by"] = str(created_by)
        root = f.create_group("demos")
        for i, d in enumerate(demos):
            g = root.create_group(f"demo_{i:05d}")
            g.attrs["skill"] = d.skill
            g.attrs["branch"] = d.branch
            g.attrs["seed"] = int(d.seed)
            g.attrs["success"] = bool(d.success)
            g.attrs["facts"] = json.dumps(d.facts)
            if d.goal is not None:
                g.attrs["goal"] = json.dumps(d.goal.to_dict())
            g.create_dataset("times", data=d.times)
            g.create_dataset("ee_pose", data=d.ee_pose)
            g.create_dataset("gripper", data=d.gripper)
            og = g.create_group("objects")
            for name, arr in d.objects.items():
                og.create_dataset(name, data=arr)


def read_file_attrs(path: str | os.PathLike) -> dict[str, Any]:
    """The file attributes (format_version, application, created_by)."""
    import h5py

    with h5py.File(path, "r") as f:
        return {k: (v.decode() if isinstance(v, bytes) else v) for k, v in f.attrs.items()}


def load_demonstrations(
    path: str | os.PathLike, skills: Mapping[str, Any] | Iterable[str] | None = None
) -> list[Demonstration]:
    """Read and validate every demonstration of ``path``, in group-name order.

    Args:
        skills: the application's skills (name -> ``SkillSpec``, or names): if given, every
            demonstration is checked against them with :func:`check_demonstrations`.

    Raises:
        ModelFormatError: wrong or missing format_version, a missing group/dataset/attribute, a wrong
            shape or type (``success`` not a boolean), NaN, an unnormalised quaternion, a skill or
            branch the application does not have; the message names the file, the group and the field.
    """
    import h5py

    path = os.fspath(path)
    try:
        f = h5py.File(path, "r")
    except OSError as err:
        raise ModelFormatError(f"{path}: not a readable HDF5 file ({err})") from None
    with f:
        version = f.attrs.get("format_version")
        if version is None:
            raise ModelFormatError(f"{path}: file attribute 'format_version' is missing")
        if int(version) != FORMAT_VERSION:
            raise ModelFormatError(
                f"{path}: format_version {int(version)} is not supported (expected {FORMAT_VERSION})"
            )
        if "demos" not in f:
            raise ModelFormatError(f"{path}: group '/demos' is missing")
        out = []
        for key in sorted(f["demos"]):
            g = f["demos"][key]
            where = f"{path}: group /demos/{key}"
            for name in ("times", "ee_pose", "gripper"):
                if name not in g or not isinstance(g[name], h5py.Dataset):
                    raise ModelFormatError(f"{where}: field {name!r}: dataset is missing")
            for attr in ("skill", "branch", "seed", "success", "facts"):
                if attr not in g.attrs:
                    raise ModelFormatError(f"{where}: field {attr!r}: attribute is missing")
            try:
                facts = json.loads(g.attrs["facts"])
                goal = State.from_dict(json.loads(g.attrs["goal"])) if "goal" in g.attrs else None
            except (json.JSONDecodeError, GtnInputError, TypeError) as err:
                raise ModelFormatError(
                    f"{where}: field 'facts'/'goal': not valid JSON of the schema ({err})"
                ) from None
            if not isinstance(facts, list) or not all(isinstance(x, dict) for x in facts):
                raise ModelFormatError(f"{where}: field 'facts': expected a JSON list of dicts")
            objects = {}
            if "objects" in g:
                if not isinstance(g["objects"], h5py.Group):
                    raise ModelFormatError(f"{where}: field 'objects': expected a group of (T, 7) datasets")
                for name in g["objects"]:
                    if not isinstance(g["objects"][name], h5py.Dataset):
                        raise ModelFormatError(f"{where}: field 'objects/{name}': expected a dataset")
                    objects[name] = _float_array(g["objects"][name][()], where, f"objects/{name}", True)
            d = Demonstration.__new__(Demonstration)
            d.skill, d.branch = _attr_str(g.attrs["skill"]), _attr_str(g.attrs["branch"])
            d.times = _float_array(g["times"][()], where, "times", True)
            d.ee_pose = _float_array(g["ee_pose"][()], where, "ee_pose", True)
            d.gripper = _float_array(g["gripper"][()], where, "gripper", True)
            d.objects, d.facts = objects, facts
            d.seed, d.success, d.goal = g.attrs["seed"], g.attrs["success"], goal
            d.source = where
            _validate(d, where, file_error=True)
            d.seed, d.success = int(d.seed), bool(d.success)
            out.append(d)
    if skills is not None:
        check_demonstrations(out, skills, source=path)
    return out


def _attr_str(value: Any) -> Any:
    """h5py gives str attributes as ``str`` (bytes for fixed-length ones); others stay as they are."""
    return value.decode(errors="replace") if isinstance(value, bytes) else value


def check_demonstrations(
    demos: Sequence[Demonstration],
    skills: Mapping[str, Any] | Iterable[str],
    source: str | os.PathLike | None = None,
) -> None:
    """Refuse demonstrations that do not belong to the application.

    Args:
        demos: demonstrations (e.g. from :func:`load_demonstrations`).
        skills: the application's skills: name -> ``SkillSpec`` (branches and objects are checked
            too) or just the names.
        source: the file they came from (named in the message when a demo has no ``source``).

    Raises:
        ModelFormatError: a demonstration of a skill the application does not have, of a branch its
            skill does not have, or lacking one of the skill's objects; the message names the file,
            the group, the skill (and branch / object).
    """
    specs = dict(skills) if isinstance(skills, Mapping) else {str(n): None for n in skills}
    for i, d in enumerate(demos):
        where = d.source or (f"{source}: demos[{i}]" if source is not None else f"demos[{i}]")
        if d.skill not in specs:
            raise ModelFormatError(
                f"{where}: a demonstration of skill {d.skill!r}, which the application does not have "
                f"(its skills: {sorted(specs)})"
            )
        spec = specs[d.skill]
        if spec is None:
            continue
        branches = list(getattr(spec, "branches", ()))
        if branches and d.branch not in branches:
            raise ModelFormatError(
                f"{where}: skill {d.skill!r} has no branch {d.branch!r} (its branches: {branches})"
            )
        missing = [o for o in getattr(spec, "objects", ()) if o not in d.objects]
        if missing:
            raise ModelFormatError(
                f"{where}: a demonstration of skill {d.skill!r} lacks the poses of its objects {missing}"
            )


def group_by_skill(demos: Sequence[Demonstration]) -> dict[str, list[Demonstration]]:
    """Skill name -> its demonstrations (input order kept)."""
    out: dict[str, list[Demonstration]] = {}
    for d in demos:
        out.setdefault(d.skill, []).append(d)
    return out
