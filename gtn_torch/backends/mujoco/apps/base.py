"""The shared base of the MuJoCo cells: ``CellApplication`` (the skeleton every cell fills in) and
``CellBackend`` (the generic MuJoCo backend plus the cell's perception).

A cell is a package ``apps/<cell>/`` whose modules each hold one concern (see ``docs/applications.md``):

    scene.py       the layout (fixture poses, sizes, the robot's home) and the MJCF of the world
    perception.py  what the cell sees: classifications of object poses and the facts it reports
    instances.py   the problem distribution: default params, their validation, the sampler
    success.py     the tolerances, the success test, the failure test, the effect test of each skill
    rules.py       the ground-truth operator: the decision table (next skill and branch)
    skills.py      the skill library (``SkillSpec``s) and the scripted demonstrator's waypoints
    describe.py    the operator console's words about a state and the skills
    app.py         the ``Application`` subclass that ties them together on ``CellApplication``
"""

from __future__ import annotations

import abc
import dataclasses
from collections.abc import Callable, Mapping, Sequence
from types import ModuleType
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np
import torch

from gtn_torch.backends.application import Application, TaskFailedError
from gtn_torch.backends.base import Backend, ExecutionOutcome, ReferenceTrajectory, TaskInstance
from gtn_torch.backends.mujoco.apps.poses import to_np
from gtn_torch.backends.mujoco.apps.scripting import Variation, Waypoint, waypoints_to_reference
from gtn_torch.errors import GtnInputError
from gtn_torch.skills.spec import SkillSpec
from gtn_torch.state import State

if TYPE_CHECKING:
    from gtn_torch.backends.mujoco.scene import SceneSpec


class CellApplication(Application):
    """An ``Application`` on a MuJoCo cell with one free workpiece, built from the cell's modules.

    What the two cells share lives here: the skill library built once per instance, the guard of the
    operator (solved -> None, failed -> ``TaskFailedError``), the skill check before an effect test or a
    scripted execution, the demonstrator's variation and waypoint sampling, and the backend (the scene
    plus ``CellBackend`` reporting the fixtures and the cell's facts). A cell supplies:

    * ``workpiece``: the free object's name (``"cap"``, ``"box"``), named in errors;
    * ``skill_specs()``, ``fixture_poses()``, ``scene_spec()``, ``perceive(...)``;
    * ``next_skill(state, goal)``: the decision table, for a state that is neither solved nor failed;
    * ``effect_reached(skill, branch, before, after, goal)``: the effect test of a checked ``(skill, branch)``
      (``goal`` the task's goal, or None where it is not known);
    * ``script(skill, branch, state, goal, variation)``: the demonstrator's waypoints;
    * and the ``Application`` members ``default_params``, ``tolerances``, ``sample_instance``,
      ``is_solved``, ``is_failed``, ``describe``, ``describe_skills``.
    """

    #: the free object the skills act on.
    workpiece: str = ""

    def __init__(self, params: Mapping[str, Any] | None = None) -> None:
        super().__init__(params)
        self._skills = self.skill_specs()

    # -- what a cell supplies ---------------------------------------------------------------------------
    @staticmethod
    @abc.abstractmethod
    def skill_specs() -> dict[str, SkillSpec]:
        """Skill name -> ``SkillSpec``, in the order skills are listed and demonstrated."""

    @staticmethod
    @abc.abstractmethod
    def fixture_poses() -> dict[str, np.ndarray]:
        """Fixture name -> (7,) world pose: the fixed bodies reported in ``State.objects`` (skill frames)."""

    @staticmethod
    @abc.abstractmethod
    def scene_spec() -> SceneSpec:
        """The cell's ``SceneSpec`` (tool, world MJCF, physics options)."""

    @abc.abstractmethod
    def perceive(self, state: State, memory: dict, instance: TaskInstance | None) -> dict[str, Any]:
        """The facts the cell reports for ``state``; ``memory`` latches facts until the next reset."""

    @abc.abstractmethod
    def next_skill(self, state: State, goal: State) -> tuple[str, str]:
        """The decision table: the correct ``(skill, branch)`` for a state neither solved nor failed."""

    @abc.abstractmethod
    def effect_reached(self, skill: str, branch: str, before: State, after: State, goal: State | None) -> bool:
        """The effect test of ``(skill, branch)`` (already checked to exist)."""

    @abc.abstractmethod
    def script(self, skill: str, branch: str, state: State, goal: State, v: Variation) -> list[Waypoint]:
        """The scripted demonstrator's waypoints for ``(skill, branch)`` from ``state``, varied by ``v``."""

    # -- the Application interface, shared --------------------------------------------------------------
    @property
    def skills(self) -> dict[str, SkillSpec]:
        return dict(self._skills)

    def expert_decision(self, state: State, goal: State) -> tuple[str, str] | None:
        if self.is_solved(state, goal):
            return None
        if self.is_failed(state, goal):
            where = to_np(state.object_pose(self.workpiece)).round(3)
            raise TaskFailedError(f"{self.name}: no skill recovers the {self.workpiece} at {where}")
        return self.next_skill(state, goal)

    def skill_effect_reached(
        self, skill: str, branch: str, before: State, after: State, goal: State | None = None
    ) -> bool:
        self.check_skill(skill, branch)
        return self.effect_reached(skill, branch, before, after, goal)

    def expert_reference(
        self, skill: str, branch: str, state: State, goal: State, rng: np.random.Generator | None = None
    ) -> ReferenceTrajectory:
        self.check_skill(skill, branch)
        v = Variation(rng)
        wps = self.script(skill, branch, state, goal, v)
        return waypoints_to_reference(to_np(state.ee_pose), state.gripper, wps)

    def make_backend(self) -> Backend:
        from gtn_torch.backends.mujoco.backend import MujocoBackend

        inner = MujocoBackend(self.scene_spec())
        return CellBackend(inner, fixtures=tuple(self.fixture_poses()), perceive=self.perceive)


@dataclasses.dataclass(frozen=True)
class CellModules:
    """The modules of one cell package, one concern each (see the module docstring)."""

    instances: ModuleType
    perception: ModuleType
    rules: ModuleType
    scene: ModuleType
    skills: ModuleType
    success: ModuleType
    describe: ModuleType


class ModularCell(CellApplication):
    """A cell whose concerns live in the modules of :class:`CellModules` (``modules``, a class
    attribute): every hook of :class:`CellApplication` delegates to the module that owns it."""

    modules: ClassVar[CellModules]

    @classmethod
    def default_params(cls) -> dict[str, Any]:
        return cls.modules.instances.default_params()

    @classmethod
    def ood_params(cls) -> dict[str, Any]:
        ood = getattr(cls.modules.instances, "ood_params", None)
        return dict(ood()) if ood is not None else {}

    @classmethod
    def skill_specs(cls) -> dict[str, SkillSpec]:
        return cls.modules.skills.skill_specs()

    @classmethod
    def fixture_poses(cls) -> dict[str, np.ndarray]:
        return cls.modules.scene.fixture_poses()

    @classmethod
    def scene_spec(cls) -> SceneSpec:
        return cls.modules.scene.scene_spec()

    @property
    def fact_schema(self) -> dict[str, Any]:
        return dict(self.modules.perception.FACT_SCHEMA)

    @property
    def tolerances(self) -> dict[str, float]:
        return self.modules.success.tolerances()

    def perceive(self, state: State, memory: dict, instance: TaskInstance | None) -> dict[str, Any]:
        return self.modules.perception.perceive(state, memory, instance)

    def sample_instance(self, seed: int) -> TaskInstance:
        return self.modules.instances.sample_instance(self.params, seed)

    def is_solved(self, state: State, goal: State) -> bool:
        return self.modules.success.is_solved(state, goal, self.tolerances)

    def is_failed(self, state: State, goal: State) -> bool:
        return self.modules.success.is_failed(state, goal, self.tolerances)

    def next_skill(self, state: State, goal: State) -> tuple[str, str]:
        return self.modules.rules.next_skill(state, goal)

    def effect_reached(self, skill: str, branch: str, before: State, after: State, goal: State | None) -> bool:
        return self.modules.success.effect_reached(skill, branch, before, after, self.tolerances, goal)

    def script(self, skill: str, branch: str, state: State, goal: State, v: Variation) -> list[Waypoint]:
        return self.modules.skills.script(skill, branch, state, goal, v)

    def describe(self, state: State, goal: State) -> list[str]:
        return self.modules.describe.describe(state, goal)

    def describe_skills(self) -> dict[str, tuple[str, dict[str, str]]]:
        return self.modules.describe.describe_skills()


class CellBackend(Backend):
    """The generic MuJoCo backend plus the application's perception.

    Adds to every observed state (a) the poses of named fixed bodies (``fixtures``: the peg, the
    pallet, ... appear in ``State.objects`` so skills can use them as frames) and (b) the facts of
    ``perceive(state, memory, instance)``. ``memory`` is a dict the perception may latch facts in
    (e.g. "scanned"); it is cleared by ``reset`` and part of ``save_state``.

    A problem places the fixtures: ``reset`` moves every fixture body named in ``instance.initial.objects``
    to that pose (the model's ``body_pos`` / ``body_quat``; a fixture it does not name keeps its MJCF
    pose), and ``restore_state`` puts them back where the snapshot had them.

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
        d = self.inner.data
        out = {}
        for name in self.fixtures:
            bid = self._fixture_body(name)
            out[name] = torch.tensor(np.concatenate([d.xpos[bid], d.xquat[bid]]), dtype=torch.float64)
        return out

    def _fixture_body(self, name: str) -> int:
        import mujoco

        bid = mujoco.mj_name2id(self.inner.model, mujoco.mjtObj.mjOBJ_BODY, name)
        if bid < 0:
            raise GtnInputError(f"CellBackend: the model has no fixture body {name!r}")
        return bid

    def _place_fixtures(self, objects: Mapping[str, Any]) -> None:
        """Move the fixture bodies named in ``objects`` to their (7,) world poses (fixtures hang off
        the world body, so a body pose is a world pose)."""
        m = self.inner.model
        for name in self.fixtures:
            if name not in objects:
                continue
            p = np.asarray(to_np(objects[name]) if torch.is_tensor(objects[name]) else objects[name], dtype=np.float64)
            if p.shape != (7,) or not np.all(np.isfinite(p)) or abs(np.linalg.norm(p[3:]) - 1.0) > 1e-6:
                raise GtnInputError(
                    f"CellBackend.reset: fixture {name!r} needs a finite (7,) pose with a unit quaternion, "
                    f"got {np.round(p, 4).tolist()}"
                )
            bid = self._fixture_body(name)
            m.body_pos[bid] = p[:3]
            m.body_quat[bid] = p[3:]

    def _fixture_snapshot(self) -> dict[str, np.ndarray]:
        m = self.inner.model
        bodies = {n: self._fixture_body(n) for n in self.fixtures}
        return {n: np.concatenate([m.body_pos[b], m.body_quat[b]]) for n, b in bodies.items()}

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
        self._place_fixtures(instance.initial.objects)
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
        return (self.inner.save_state(), dict(self.memory), self.instance, self._fixture_snapshot())

    def restore_state(self, snapshot: Any) -> None:
        inner, memory, instance, fixtures = snapshot
        self._place_fixtures(fixtures)
        self.inner.restore_state(inner)
        self.memory = dict(memory)
        self.instance = instance


