"""``Assembly`` (paper Sec. VI): a hollow cap on an inspection platform goes onto a peg or into a pallet.

The class only ties the cell's modules together on ``CellApplication``; see ``docs/assembly.md`` for
the cell and its decision table.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from gtn_torch.backends.base import TaskInstance
from gtn_torch.backends.mujoco.apps.assembly import describe as _describe
from gtn_torch.backends.mujoco.apps.assembly import instances, perception, rules, scene, skills, success
from gtn_torch.backends.mujoco.apps.base import CellApplication
from gtn_torch.backends.mujoco.apps.scripting import Variation, Waypoint
from gtn_torch.skills.spec import SkillSpec
from gtn_torch.state import State


class Assembly(CellApplication):
    """The assembly application; see ``docs/assembly.md``.

    Params (``default_params()``): ``p_standing`` (cap arrives standing, else lying), ``p_boundary``
    (a standing cap arrives at the boundary), ``p_inspection_ok`` (verdict "ok": goal = peg),
    ``p_opening_left`` (a lying cap's opening points to +y), ``lying_cone_deg`` (spread of the lying
    cap's opening heading around +-y), ``xy_jitter`` (half-range of the cap's position inside the
    interior region).
    """

    name = "assembly"
    workpiece = "cap"

    # perception of a state, also used by tests and tools
    held = staticmethod(perception.held)
    grasp_kind = staticmethod(perception.grasp_kind)
    opening_branch = staticmethod(perception.opening_side)
    target_of = staticmethod(perception.target_of)

    @classmethod
    def default_params(cls) -> dict[str, Any]:
        return instances.default_params()

    @staticmethod
    def skill_specs() -> dict[str, SkillSpec]:
        return skills.skill_specs()

    @staticmethod
    def fixture_poses() -> dict[str, np.ndarray]:
        return scene.fixture_poses()

    @staticmethod
    def scene_spec():
        return scene.scene_spec()

    @property
    def fact_schema(self) -> dict[str, Any]:
        return dict(perception.FACT_SCHEMA)

    @property
    def tolerances(self) -> dict[str, float]:
        return success.tolerances()

    def perceive(self, state: State, memory: dict, instance: TaskInstance | None) -> dict[str, Any]:
        return perception.perceive(state, memory, instance)

    def sample_instance(self, seed: int) -> TaskInstance:
        return instances.sample_instance(self.params, seed)

    def is_solved(self, state: State, goal: State) -> bool:
        return success.is_solved(state, goal, self.tolerances)

    def is_failed(self, state: State, goal: State) -> bool:
        return success.is_failed(state, goal, self.tolerances)

    def next_skill(self, state: State, goal: State) -> tuple[str, str]:
        return rules.next_skill(state, goal)

    def effect_reached(self, skill: str, branch: str, before: State, after: State) -> bool:
        return success.effect_reached(skill, branch, before, after, self.tolerances)

    def script(self, skill: str, branch: str, state: State, goal: State, v: Variation) -> list[Waypoint]:
        return skills.script(skill, branch, state, goal, v)

    def describe(self, state: State, goal: State) -> list[str]:
        return _describe.describe(state, goal)

    def describe_skills(self) -> dict[str, tuple[str, dict[str, str]]]:
        return _describe.describe_skills()
