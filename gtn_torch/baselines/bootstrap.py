"""Bootstrap the task network from the search baseline's solutions before anyone answers.

Beyond the paper (its authors' T-RO 2022 GTN learns from an exhaustive planner): on simulated
problems of the task family, the TMP planner (:class:`gtn_torch.baselines.tmp.TmpPlanner`) searches
a (skill, branch) sequence with rollouts from saved simulator states; the plan it finds is executed
for real from the problem's start, and when that execution solves the problem its decisions are
taught to the coordinator (:meth:`Coordinator.learn_from_solution`: journaled as ``human: false``,
``source: planner``). The operator then answers only where the network is still unsure.

Every problem is journaled (kind ``bootstrap_problem``) before its samples, so a resumed run skips
the problems already searched (:func:`problems_done`) and never teaches one twice.

The planner knows only the goal test and the cell's dead-end test; a problem it does not solve within
its budget teaches nothing (in bin sorting its 4- and 5-skill plans, ``docs/results/tmp_scaling.png``),
so what the human still teaches is what the search could not afford.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from gtn_torch.backends.base import TaskInstance
from gtn_torch.baselines.tmp import TmpPlanner, in_phase
from gtn_torch.coordination.coordinator import Coordinator
from gtn_torch.coordination.journal import read_journal
from gtn_torch.state import State

RECORD_KIND = "bootstrap_problem"


@dataclasses.dataclass
class BootstrapProblem:
    """One simulated problem of the bootstrap.

    Attributes:
        seed: the problem's instance seed.
        plan: the (skill, branch) sequence the search found (None: none within the budget).
        solved: the real execution of the plan solved the problem (only then is it taught).
        samples: samples taught (edge, branch and stop).
        search_time_s, rollouts: of the search.
    """

    seed: int
    plan: list[tuple[str, str]] | None
    solved: bool
    samples: int
    search_time_s: float
    rollouts: int

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> BootstrapProblem:
        plan = data["plan"]
        return cls(
            seed=int(data["seed"]), plan=None if plan is None else [(str(s), str(b)) for s, b in plan],
            solved=bool(data["solved"]), samples=int(data["samples"]), search_time_s=float(data["search_time_s"]),
            rollouts=int(data["rollouts"]),
        )


def problems_done(journal_path: str | Path) -> list[BootstrapProblem]:
    """The bootstrap problems a journal already holds (none for a missing file)."""
    lines = read_journal(journal_path)
    return [BootstrapProblem.from_dict(r["problem"]) for r in lines if r.get("kind") == RECORD_KIND]


def execute_plan(
    planner: TmpPlanner, state: State, goal: State, plan: Sequence[tuple[str, str]]
) -> tuple[list[tuple[State, str, str]], State, bool]:
    """Execute ``plan`` on the planner's backend from ``state``: the ``(state before, skill, branch)`` of
    each executed step, the final state, and whether it solves ``goal`` (an aborted step ends it)."""
    steps: list[tuple[State, str, str]] = []
    for skill, branch in plan:
        outcome = planner.execute_skill(skill, branch, state, goal)
        steps.append((state, skill, branch))
        state = outcome.final_state
        if outcome.aborted:
            break
    return steps, state, planner.app.is_solved(state, goal)


def bootstrap_from_planner(
    coordinator: Coordinator,
    planner: TmpPlanner,
    instances: Sequence[TaskInstance],
    on_problem: Callable[[BootstrapProblem], None] | None = None,
) -> list[BootstrapProblem]:
    """Search, execute and teach every problem of ``instances`` in order; see the module docstring.

    The planner's ``execute_skill`` is told the phases (``search`` for the rollouts, ``bootstrap`` for the
    real execution), so these executions do not count in the learning phase's skill success.

    Args:
        coordinator: the learner (its network and branch selectors are taught).
        planner: the search, on the backend the problems are laid out on.
        instances: the simulated problems (a seed stream of their own).
        on_problem: called after each problem (progress, journaling).

    Returns:
        one :class:`BootstrapProblem` per instance.
    """
    out: list[BootstrapProblem] = []
    for instance in instances:
        observed = planner.backend.reset(instance)
        start = planner.backend.save_state()
        found = planner.search_as_rollouts(observed, instance.goal)
        planner.backend.restore_state(start)
        steps, final, solved = [], observed, False
        if found.plan:
            with in_phase(planner.execute_skill, "bootstrap"):
                steps, final, solved = execute_plan(planner, observed, instance.goal, found.plan)
        samples = coordinator.sample_count(steps) if solved else 0
        problem = BootstrapProblem(
            seed=int(instance.seed), plan=found.plan, solved=solved, samples=samples,
            search_time_s=found.search_time_s, rollouts=found.rollouts,
        )
        coordinator.note(kind=RECORD_KIND, problem=problem.to_dict())  # before its samples: never taught twice
        if solved:
            coordinator.learn_from_solution(steps, final, instance.goal, source="planner")
        out.append(problem)
        if on_problem is not None:
            on_problem(problem)
    return out
