"""``BinSorting`` (paper Sec. VI): a box with a barcode is picked from a bin, scanned and sorted.

The class only ties the cell's modules together on ``CellApplication``; see ``docs/bin_sorting.md``
for the cell and its decision table.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from gtn_torch.backends.base import TaskInstance
from gtn_torch.backends.mujoco.apps.base import CellApplication
from gtn_torch.backends.mujoco.apps.bin_sorting import describe as _describe
from gtn_torch.backends.mujoco.apps.bin_sorting import instances, perception, rules, scene, skills, success
from gtn_torch.backends.mujoco.apps.scripting import Variation, Waypoint
from gtn_torch.skills.spec import SkillSpec
from gtn_torch.state import State


class BinSorting(CellApplication):
    """The bin-sorting application; see ``docs/bin_sorting.md``.

    Params: ``p_corner`` / ``p_wall`` (box starts in a corner / next to one wall, else in the centre
    region), ``p_barcode_top`` / ``p_barcode_bottom`` (barcode face up / down, else on a side),
    ``p_product_a`` (product "A" goes into the target bin, "B" into a sorting slot).
    """

    name = "bin_sorting"
    workpiece = "box"

    # perception of a state, also used by tests and tools
    held = staticmethod(perception.held)
    target_of = staticmethod(perception.target_of)

    @classmethod
    def default_params(cls) -> dict[str, Any]:
        return instances.default_params()

    def _validate_params(self) -> None:
        super()._validate_params()
        instances.validate_params(self.params)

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
