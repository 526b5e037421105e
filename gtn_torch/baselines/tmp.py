"""TMP baseline of the paper's Table I: search over (skill, branch) sequences in simulation, per task.

Nothing about the coordination is learned. For every new task the planner searches breadth-first
(the same order as iterative deepening, without re-running shallow prefixes) over sequences of
``(skill, branch)`` pairs up to ``max_depth``, executing each candidate from a saved simulator state
(``backend.save_state`` / ``restore_state``) with the given ``execute_skill``. A rollout is pruned when

* it aborts (or ``execute_skill`` raises),
* it leaves the state unchanged: every object moved < ``unchanged_pos_m`` (1 mm) and turned
  < ``unchanged_rot_deg``, and the facts are equal (the robot's own pose does not count),
* it reaches a state already visited (positions rounded to ``memo_pos_m``, orientations to
  ``memo_rot_deg``, gripper open/closed and the facts form the key),
* optionally (``prune_failed``, default on) the application declares the state a dead end
  (``app.is_failed``; the one piece of task knowledge the planner uses besides the goal test).

The first rollout that solves the goal ends the search: the plan is the shortest found (fewest skills).
It is then executed "for real" from the restored initial state on the same backend, and that execution
is what the returned :class:`EpisodeResult` reports. Search statistics go into ``EpisodeResult.info``.

Also here, shared with :mod:`gtn_torch.baselines.manual`: the helpers that turn a baseline's decisions
into ``StepRecord`` s.
"""

from __future__ import annotations

import collections
import contextlib
import dataclasses
import math
import time
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from gtn_torch.backends.application import Application, TaskFailedError
from gtn_torch.backends.base import Backend, ExecutionOutcome, TaskInstance
from gtn_torch.coordination.coordinator import EpisodeResult, StepRecord
from gtn_torch.coordination.gtn import START
from gtn_torch.errors import GtnInputError
from gtn_torch.state import State

ExecuteSkill = Callable[[str, str, State, State], ExecutionOutcome]  # (skill, branch, state, goal)

# What a failing skill execution may raise (an unreachable reference, a degenerate state) without
# stopping the search: ValueError covers GtnInputError.
_EXECUTION_ERRORS = (ValueError, RuntimeError, ArithmeticError, np.linalg.LinAlgError)


# ---------------------------------------------------------------------------------------------------
# Shared helpers
# ---------------------------------------------------------------------------------------------------


@contextlib.contextmanager
def in_phase(execute_skill: ExecuteSkill, phase: str) -> Iterator[None]:
    """Tell an executor that records phases (``SkillExecutor.begin_phase``) that what follows is ``phase``;
    its previous phase is restored after. Executors without phases are left alone."""
    begin = getattr(execute_skill, "begin_phase", None)
    if begin is None:
        yield
        return
    previous = getattr(execute_skill, "phase", None)
    begin(phase)
    try:
        yield
    finally:
        begin(previous)


def safe_truth(app: Application, state: State, goal: State) -> tuple[str, str] | None | str:
    """The expert's decision; ``"failed"`` where the expert declares the state unrecoverable."""
    try:
        return app.expert_decision(state, goal)
    except TaskFailedError:
        return "failed"


def baseline_step(
    step: int,
    node: str,
    skill: str,
    branch: str,
    truth: tuple[str, str] | None | str,
    decision_time_s: float,
    aborted: bool,
    reason: str,
) -> StepRecord:
    """A ``StepRecord`` of a non-learning method: decided without the operator, confidence 1."""
    known = isinstance(truth, tuple)
    skill_ok = (skill == truth[0]) if known else None
    branch_ok = (branch == truth[1]) if known and truth[0] == skill else None
    return StepRecord(
        step=step,
        node=node,
        skill=skill,
        branch=branch,
        edge_confidence=1.0,
        branch_confidence=1.0,
        edge_reason=reason,
        branch_reason=reason,
        edge_novelty=math.nan,
        branch_novelty=math.nan,
        edge_queried=False,
        branch_queried=False,
        skill_correct=skill_ok,
        branch_correct=branch_ok,
        decision_time_s=float(decision_time_s),
        refit_time_s=0.0,
        execution_aborted=bool(aborted),
    )


def count_wrong(res: EpisodeResult) -> None:
    """Fill the confident-but-wrong counters of ``res`` from its steps (every decision is confident)."""
    res.confident_wrong_skills = sum(1 for s in res.steps if s.skill_correct is False)
    res.confident_wrong_branches = sum(1 for s in res.steps if s.branch_correct is False)


def state_changed(before: State, after: State, pos_m: float = 1e-3, rot_deg: float = 1.0) -> bool:
    """Whether any object moved more than ``pos_m`` or turned more than ``rot_deg``, or a fact changed
    (:meth:`State.same_scene`). The robot's pose and the gripper command do not count: a skill that only
    moves the arm is no step."""
    return not before.same_scene(after, pos_m, math.radians(rot_deg), gripper=False)


def state_key(state: State, pos_m: float, rot_deg: float) -> tuple:
    """Hashable key of a state for memoising: rounded object poses, gripper open/closed, facts."""
    objs = []
    for name in sorted(state.objects):
        p = state.objects[name].numpy()
        rv = Rotation.from_quat(p[3:], scalar_first=True).as_rotvec(degrees=True)
        objs.append((name, *np.round(p[:3] / pos_m).astype(int).tolist(), *np.round(rv / rot_deg).astype(int).tolist()))
    facts = tuple(sorted((k, repr(v)) for k, v in state.facts.items()))
    return (tuple(objs), state.gripper > 0.5, facts)


# ---------------------------------------------------------------------------------------------------
# The planner
# ---------------------------------------------------------------------------------------------------


@dataclasses.dataclass
class SearchResult:
    """Outcome of one search.

    Attributes:
        plan: the (skill, branch) sequence that solved the goal in simulation, or None.
        search_time_s: wall time of the search.
        rollouts: skill executions in simulation (pruned ones included).
        depth_reached: the deepest level whose nodes were generated.
        budget_exhausted: the time budget (or ``max_rollouts``) ended the search.
        pruned: counts by reason: ``aborted``, ``error``, ``unchanged``, ``visited``, ``failed``.
        expanded: nodes whose successors were generated.
    """

    plan: list[tuple[str, str]] | None
    search_time_s: float
    rollouts: int
    depth_reached: int
    budget_exhausted: bool
    pruned: dict[str, int]
    expanded: int

    def to_info(self) -> dict[str, Any]:
        return {
            "search_time_s": self.search_time_s,
            "rollouts": self.rollouts,
            "solved_in_simulation": self.plan is not None,
            "plan_length": None if self.plan is None else len(self.plan),
            "depth_reached": self.depth_reached,
            "budget_exhausted": self.budget_exhausted,
            "pruned": dict(self.pruned),
            "expanded": self.expanded,
        }


@dataclasses.dataclass
class _Node:
    snapshot: Any
    state: State
    plan: tuple[tuple[str, str], ...]


class TmpPlanner:
    """Per-task search over (skill, branch) sequences with simulated rollouts; see the module docstring.

    Args:
        app: the application (skills, ``is_solved``, ``is_failed``, ``expert_decision`` for counting
            wrong decisions only).
        backend: a simulator backend with ``save_state`` / ``restore_state``; rollouts and the final
            execution both run on it.
        execute_skill: ``(skill, branch, state, goal) -> ExecutionOutcome`` on ``backend``
            (:class:`gtn_torch.pipeline.SkillExecutor`: learned skills, or the scripted ones in tests).
        max_depth: longest sequence searched.
        time_budget_s: wall-time budget of one search (the paper: 10 min).
        max_rollouts: optional cap on rollouts per search (None: only the time budget).
        candidates: the (skill, branch) pairs tried at every node (default: all, in skill order).
        prune_failed: prune states for which ``app.is_failed`` holds.
        max_replans: when the real execution of a plan does not solve the task, search again from the
            state reached, this many times (0: report the failure).
        unchanged_pos_m, unchanged_rot_deg: below these an object "did not move".
        memo_pos_m, memo_rot_deg: rounding of the visited-state key.
    """

    def __init__(
        self,
        app: Application,
        backend: Backend,
        execute_skill: ExecuteSkill,
        max_depth: int = 6,
        time_budget_s: float = 600.0,
        max_rollouts: int | None = None,
        candidates: list[tuple[str, str]] | None = None,
        prune_failed: bool = True,
        max_replans: int = 0,
        unchanged_pos_m: float = 1e-3,
        unchanged_rot_deg: float = 1.0,
        memo_pos_m: float = 0.005,
        memo_rot_deg: float = 5.0,
    ) -> None:
        if not isinstance(max_depth, int) or max_depth < 1:
            raise GtnInputError(f"TmpPlanner: max_depth must be an int >= 1, got {max_depth!r}")
        if not (isinstance(time_budget_s, int | float) and time_budget_s > 0 and math.isfinite(time_budget_s)):
            raise GtnInputError(f"TmpPlanner: time_budget_s must be a finite number > 0, got {time_budget_s!r}")
        if max_rollouts is not None and max_rollouts < 1:
            raise GtnInputError(f"TmpPlanner: max_rollouts must be >= 1 or None, got {max_rollouts!r}")
        if max_replans < 0:
            raise GtnInputError(f"TmpPlanner: max_replans must be >= 0, got {max_replans!r}")
        for name, v in (("unchanged_pos_m", unchanged_pos_m), ("unchanged_rot_deg", unchanged_rot_deg),
                        ("memo_pos_m", memo_pos_m), ("memo_rot_deg", memo_rot_deg)):
            if not v > 0:
                raise GtnInputError(f"TmpPlanner: {name} must be > 0, got {v!r}")
        self.app = app
        self.backend = backend
        self.execute_skill = execute_skill
        self.max_depth = max_depth
        self.time_budget_s = float(time_budget_s)
        self.max_rollouts = max_rollouts
        pairs = app.skill_branches()
        if candidates is None:
            candidates = pairs
        else:
            candidates = [tuple(c) for c in candidates]
            for i, c in enumerate(candidates):
                if len(c) != 2 or c not in pairs:
                    raise GtnInputError(f"TmpPlanner: candidates[{i}] = {c!r} is not a (skill, branch) of {pairs}")
        self.candidates: list[tuple[str, str]] = list(candidates)
        self.prune_failed = prune_failed
        self.max_replans = max_replans
        self.unchanged_pos_m, self.unchanged_rot_deg = unchanged_pos_m, unchanged_rot_deg
        self.memo_pos_m, self.memo_rot_deg = memo_pos_m, memo_rot_deg

    # -------------------------------------------------------------------------------------- search
    def search_as_rollouts(self, state: State, goal: State) -> SearchResult:
        """:meth:`search` with an executor that records phases (``SkillExecutor``) told that these
        executions are rollouts, so the skill-success metric counts only the real execution."""
        with in_phase(self.execute_skill, "search"):
            return self.search(state, goal)

    def search(self, state: State, goal: State, time_budget_s: float | None = None) -> SearchResult:
        """Breadth-first search from the backend's current physical state (observed as ``state``).

        The backend is left in an arbitrary rollout state; callers restore what they need.

        Args:
            state: the observed state the backend is in now.
            goal: the task's goal.
            time_budget_s: overrides the planner's budget for this search.
        """
        budget = self.time_budget_s if time_budget_s is None else float(time_budget_s)
        t0 = time.perf_counter()
        pruned = {"aborted": 0, "error": 0, "unchanged": 0, "visited": 0, "failed": 0}
        rollouts, expanded, depth_reached = 0, 0, 0
        if self.app.is_solved(state, goal):
            return SearchResult([], time.perf_counter() - t0, 0, 0, False, pruned, 0)
        root = _Node(self.backend.save_state(), state, ())
        visited = {state_key(state, self.memo_pos_m, self.memo_rot_deg)}
        frontier: collections.deque[_Node] = collections.deque([root])

        def out_of_budget() -> bool:
            if time.perf_counter() - t0 >= budget:
                return True
            return self.max_rollouts is not None and rollouts >= self.max_rollouts

        while frontier:
            node = frontier.popleft()
            if len(node.plan) >= self.max_depth:
                continue
            expanded += 1
            depth_reached = max(depth_reached, len(node.plan) + 1)
            for skill, branch in self.candidates:
                if out_of_budget():
                    return SearchResult(None, time.perf_counter() - t0, rollouts, depth_reached, True, pruned,
                                        expanded)
                self.backend.restore_state(node.snapshot)
                rollouts += 1
                try:
                    outcome = self.execute_skill(skill, branch, node.state, goal)
                except _EXECUTION_ERRORS:
                    pruned["error"] += 1
                    continue
                if outcome.aborted:
                    pruned["aborted"] += 1
                    continue
                after = outcome.final_state
                plan = (*node.plan, (skill, branch))
                if self.app.is_solved(after, goal):
                    return SearchResult(list(plan), time.perf_counter() - t0, rollouts, depth_reached, False,
                                        pruned, expanded)
                if not state_changed(node.state, after, self.unchanged_pos_m, self.unchanged_rot_deg):
                    pruned["unchanged"] += 1
                    continue
                key = state_key(after, self.memo_pos_m, self.memo_rot_deg)
                if key in visited:
                    pruned["visited"] += 1
                    continue
                visited.add(key)
                if self.prune_failed and self.app.is_failed(after, goal):
                    pruned["failed"] += 1
                    continue
                if len(plan) < self.max_depth:  # leaves at max depth need no snapshot
                    frontier.append(_Node(self.backend.save_state(), after, plan))
        return SearchResult(None, time.perf_counter() - t0, rollouts, depth_reached, False, pruned, expanded)

    # ------------------------------------------------------------------------------------- episode
    def run_instance(self, instance: TaskInstance, episode: int = 0) -> EpisodeResult:
        """Lay out ``instance`` on the backend, then :meth:`run_episode`."""
        return self.run_episode(self.backend.reset(instance), instance.goal, episode)

    def run_episode(self, initial: State, goal: State, episode: int = 0) -> EpisodeResult:
        """Search a plan from the laid-out ``initial`` state, execute it from the restored start, report
        (the same interface as the coordinator's).

        ``EpisodeResult.reason``: ``solved``; ``no_plan`` (search exhausted or out of budget);
        ``plan_failed`` (the real execution of the plan did not solve the task). The first step's
        ``decision_time_s`` is the search time (the time from the observed state to the first
        decision); a replan's search time is charged to the step that follows it. ``info`` holds
        ``search_time_s`` (all searches), ``rollouts``, ``solved_in_simulation``, ``plan_length``,
        ``searches`` (one ``SearchResult.to_info()`` per search), ``time_budget_s`` and ``max_depth``.
        """
        state = initial
        res = EpisodeResult(episode=int(episode), success=False, reason="no_plan", frozen=True, steps=[])
        searches: list[SearchResult] = []
        node, step = START, 0
        for _attempt in range(self.max_replans + 1):
            if self.app.is_solved(state, goal):
                break
            start_snapshot = self.backend.save_state()
            found = self.search_as_rollouts(state, goal)
            searches.append(found)
            self.backend.restore_state(start_snapshot)
            if found.plan is None:
                res.reason = "no_plan"
                break
            pending_time = found.search_time_s
            for skill, branch in found.plan:
                truth = safe_truth(self.app, state, goal)
                outcome = self.execute_skill(skill, branch, state, goal)
                res.plan.append((skill, branch))
                # later steps of a plan are a look-up: their decision time is 0
                res.steps.append(
                    baseline_step(step, node, skill, branch, truth, pending_time, outcome.aborted, "planned")
                )
                pending_time = 0.0
                state, node, step = outcome.final_state, skill, step + 1
                if outcome.aborted:
                    break
            res.reason = "plan_failed"
        if self.app.is_solved(state, goal):
            res.success, res.reason = True, "solved"
        count_wrong(res)
        res.info = {
            "method": "tmp",
            "search_time_s": sum(s.search_time_s for s in searches),
            "rollouts": sum(s.rollouts for s in searches),
            "solved_in_simulation": bool(searches) and searches[-1].plan is not None,
            "plan_length": None if not searches or searches[-1].plan is None else len(searches[-1].plan),
            "searches": [s.to_info() for s in searches],
            "time_budget_s": self.time_budget_s,
            "max_depth": self.max_depth,
            # the time from the observed state to a plan; a search that found none counts at its budget
            "solution_time_s": sum(
                s.search_time_s if s.plan is not None else max(s.search_time_s, self.time_budget_s) for s in searches
            ),
        }
        return res
