"""An application: a task family on a robot cell, with the operator's knowledge and a scripted demonstrator.

Nothing here imports MuJoCo; a concrete application (``gtn_torch.backends.mujoco.apps``) supplies the
scene. The coordination layer codes against this interface only:

* ``skills``: the skill library (``SkillSpec`` per name) the GTN coordinates;
* ``sample_instance(seed)``: a problem ``(s_0, s_G)`` drawn from a distribution over the task's corner
  cases, its probabilities set by the plain ``params`` dict given to the constructor (Hydra-friendly);
* ``is_solved(state, goal)``: the success test with the tolerances in ``tolerances``;
* ``is_failed(state, goal)``: the object left every place a skill can act from (no recovery);
* ``expert_decision(state, goal)``: the ground-truth operator, the correct next ``(skill, branch)``;
* ``skill_effect_reached(skill, branch, before, after, goal=None)``: did one execution do what the skill is for;
* ``expert_reference(skill, branch, state, goal, rng)``: the scripted demonstrator's execution;
* ``make_backend()``: a fresh backend for this cell;
* ``describe(state, goal)`` / ``describe_skills()``: what the operator console says about a state and
  the skills, in words.

:func:`expert_rollout` follows the ground-truth operator through one problem, with the scripted skills or
any other executor (learned skills): the tests and benchmarks that measure the cells run through it.
"""

from __future__ import annotations

import abc
import copy
import dataclasses
import time
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from gtn_torch.backends.base import Backend, ExecutionOutcome, ReferenceTrajectory, TaskInstance
from gtn_torch.errors import GtnInputError
from gtn_torch.skills.spec import SkillSpec
from gtn_torch.state import State


class TaskFailedError(RuntimeError):
    """Raised by ``expert_decision`` when no skill can recover the state (the object fell off, ...)."""


class Application(abc.ABC):
    """A task family with its skills, instance distribution, success test and ground-truth operator.

    Args:
        params: overrides of ``default_params()`` (probabilities of the corner cases, ranges); unknown
            keys raise ``GtnInputError`` so a typo in a config cannot pass silently.
    """

    #: unique application name, e.g. ``"assembly"``.
    name: str = ""

    def __init__(self, params: Mapping[str, Any] | None = None) -> None:
        defaults = self.default_params()
        params = dict(params or {})
        unknown = sorted(set(params) - set(defaults))
        if unknown:
            raise GtnInputError(
                f"{type(self).__name__} params: unknown keys {unknown}; known keys are {sorted(defaults)}"
            )
        merged = copy.deepcopy(defaults)
        merged.update(params)
        self.params: dict[str, Any] = merged
        self._validate_params()

    # -- configuration ------------------------------------------------------------------------------
    @classmethod
    @abc.abstractmethod
    def default_params(cls) -> dict[str, Any]:
        """Default instance-distribution parameters (plain numbers/strings only)."""

    @classmethod
    def ood_params(cls) -> dict[str, Any]:
        """Parameter overrides of the out-of-distribution test split (``loop.test_split=ood``): wider
        ranges and cases the demonstrations never showed; none by default."""
        return {}

    def _validate_params(self) -> None:
        """Check ``self.params``; probabilities must lie in [0, 1]."""
        for key, value in self.params.items():
            if key.startswith("p_") and not (isinstance(value, int | float) and 0.0 <= value <= 1.0):
                raise GtnInputError(
                    f"{type(self).__name__} params[{key!r}]: expected a probability in [0, 1], got {value!r}"
                )

    @property
    @abc.abstractmethod
    def skills(self) -> dict[str, SkillSpec]:
        """Skill name -> ``SkillSpec`` (objects = the frames after the robot's, branches)."""

    @property
    def fact_schema(self) -> dict[str, Any]:
        """The discrete facts perception reports, for feature encoders: name -> ``"bool"``,
        ``"number"`` or the list of categories (see ``gtn_torch.features.extractors.FactEncoder``)."""
        return {}

    @property
    @abc.abstractmethod
    def tolerances(self) -> dict[str, float]:
        """The success tolerances used by ``is_solved`` (metres / radians), for reports and docs."""

    # -- task instances -----------------------------------------------------------------------------
    @abc.abstractmethod
    def sample_instance(self, seed: int) -> TaskInstance:
        """A problem ``(s_0, s_G)``; the same seed gives the same instance. ``info`` names the case."""

    @abc.abstractmethod
    def is_solved(self, state: State, goal: State) -> bool:
        """True when ``state`` reaches ``goal`` within ``tolerances`` (the robot's pose is ignored)."""

    def is_failed(self, state: State, goal: State) -> bool:
        """True when no skill can bring ``state`` to ``goal`` any more."""
        return False

    # -- the operator's knowledge -------------------------------------------------------------------
    @abc.abstractmethod
    def expert_decision(self, state: State, goal: State) -> tuple[str, str] | None:
        """The correct next ``(skill, branch)``, or None when ``state`` solves ``goal``.

        Raises:
            TaskFailedError: when ``is_failed(state, goal)``.
        """

    @abc.abstractmethod
    def skill_effect_reached(
        self, skill: str, branch: str, before: State, after: State, goal: State | None = None
    ) -> bool:
        """Whether executing ``(skill, branch)`` from ``before`` produced the skill's effect in ``after``
        (for the task ``goal``, which a skill aimed at the goal, such as a placement, is tested against)."""

    @abc.abstractmethod
    def expert_reference(
        self, skill: str, branch: str, state: State, goal: State, rng: np.random.Generator | None = None
    ) -> ReferenceTrajectory:
        """The scripted expert execution of ``(skill, branch)`` from ``state``.

        With ``rng`` the demonstrator varies like a human (speed, path shape, small offsets); without
        it the nominal execution. The reference starts at ``state.ee_pose``.
        """

    # -- the cell -----------------------------------------------------------------------------------
    @abc.abstractmethod
    def make_backend(self) -> Backend:
        """A fresh backend of this cell (``reset(instance)`` lays out an instance)."""

    # -- the operator console ------------------------------------------------------------------------
    def fixtures(self) -> dict[str, Any]:
        """Fixed objects name -> (7,) pose (``fixture_poses()`` of a subclass; none by default)."""
        poses = getattr(self, "fixture_poses", None)
        return dict(poses()) if callable(poses) else {}

    def describe(self, state: State, goal: State) -> list[str]:
        """What drives the next decision, in words, one line each: the facts and each movable
        object's position relative to its nearest fixture (cm, world axes) and to its goal.
        Subclasses say more (named regions, orientations). Fixtures are where ``state`` has them (they
        may move between problems), else at their nominal poses."""
        fixtures = {n: state.objects.get(n, p) for n, p in self.fixtures().items()}
        lines = []
        if state.facts:
            lines.append("facts: " + ", ".join(f"{k} = {v}" for k, v in state.facts.items()))
        if goal.facts:
            lines.append("goal facts: " + ", ".join(f"{k} = {v}" for k, v in goal.facts.items()))
        for name, pose in state.objects.items():
            if name in fixtures:
                continue
            p = np.asarray(pose[:3].tolist())
            near = [(float(np.linalg.norm(p - np.asarray(f[:3], dtype=float))), n) for n, f in fixtures.items()]
            text = f"{name}:"
            if near:
                d, f_name = min(near)
                off = 100 * (p - np.asarray(fixtures[f_name][:3], dtype=float))
                text += f" {100 * d:.1f} cm from {f_name} (dx {off[0]:+.1f}, dy {off[1]:+.1f}, dz {off[2]:+.1f} cm)"
            if name in goal.objects:
                g = np.asarray(goal.objects[name][:3].tolist())
                text += f", {100 * float(np.linalg.norm(p - g)):.1f} cm from its goal"
            lines.append(text)
        return lines

    def describe_skills(self) -> dict[str, tuple[str, dict[str, str]]]:
        """Help text: skill -> (what it does, {branch: when it is the right one})."""
        return {
            name: (f"acts on {', '.join(spec.objects) or 'the robot'}", {b: "" for b in spec.branches})
            for name, spec in self.skills.items()
        }

    # -- helpers shared by subclasses -----------------------------------------------------------------
    def check_skill(self, skill: str, branch: str) -> SkillSpec:
        """The ``SkillSpec`` of ``skill`` after checking that ``branch`` is one of its branches."""
        try:
            spec = self.skills[skill]
        except KeyError:
            raise GtnInputError(
                f"{self.name}: unknown skill {skill!r}; skills are {sorted(self.skills)}"
            ) from None
        spec.branch_index(branch)
        return spec

    def skill_branches(self) -> list[tuple[str, str]]:
        """Every ``(skill, branch)`` pair, in skill order."""
        return [(name, b) for name, spec in self.skills.items() for b in spec.branches]


@dataclasses.dataclass
class RolloutStep:
    """One executed decision of :func:`expert_rollout`: ``effect_reached`` is False for an aborted execution;
    ``seconds`` is the wall time of the execution alone."""

    decision: tuple[str, str]
    effect_reached: bool
    outcome: ExecutionOutcome
    seconds: float


@dataclasses.dataclass
class Rollout:
    """One problem under the ground truth's decisions. ``stop``: ``"solved"`` (the operator has nothing left
    to do; ``solved`` says whether the goal test agrees), ``"task_failed"`` (no recovery),
    ``"effect_missed"`` (with ``stop_at_missed_effect``) or ``"max_steps"``."""

    solved: bool
    steps: list[RolloutStep]
    final_state: State
    stop: str

    @property
    def plan(self) -> list[tuple[str, str]]:
        return [step.decision for step in self.steps]


def expert_rollout(
    app: Application,
    backend: Backend,
    instance: TaskInstance,
    reference: Callable[[str, str, State, State], ReferenceTrajectory] | None = None,
    rng: np.random.Generator | None = None,
    max_steps: int = 12,
    stop_at_missed_effect: bool = False,
) -> Rollout:
    """Lay out ``instance`` on ``backend`` and execute the ground-truth operator's decisions until it has
    none left, at most ``max_steps`` of them.

    Args:
        reference: ``(skill, branch, state, goal) -> ReferenceTrajectory``, the executor (for example a
            :class:`~gtn_torch.skills.library.SkillLibrary`'s ``reference``); default the scripted expert,
            ``app.expert_reference`` with ``rng`` (None: its nominal execution).
        stop_at_missed_effect: stop at the first execution whose effect is not reached (to count a
            learned skill's failures without the states it leaves behind).
    """
    if reference is None:
        def reference(skill: str, branch: str, state: State, goal: State) -> ReferenceTrajectory:
            return app.expert_reference(skill, branch, state, goal, rng)

    goal = instance.goal
    state = backend.reset(instance)
    steps: list[RolloutStep] = []
    stop = "max_steps"
    for _ in range(max_steps):
        try:
            decision = app.expert_decision(state, goal)
        except TaskFailedError:
            stop = "task_failed"
            break
        if decision is None:
            stop = "solved"
            break
        t0 = time.perf_counter()
        outcome = backend.execute(reference(*decision, state, goal))
        seconds = time.perf_counter() - t0
        reached = (not outcome.aborted) and bool(app.skill_effect_reached(*decision, state, outcome.final_state, goal))
        steps.append(RolloutStep(tuple(decision), reached, outcome, seconds))
        state = outcome.final_state
        if stop_at_missed_effect and not reached:
            stop = "effect_missed"
            break
    return Rollout(bool(app.is_solved(state, goal)), steps, state, stop)
