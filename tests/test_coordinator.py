"""Coordinator (Alg. 1) on a toy rule-based world (a test double for the coordination logic).

The toy world has a cap, a peg and a pallet. Skills: ``pick`` (branch ``left``/``right`` by the
side of the cap relative to the gripper; the wrong branch misses), ``re_orient`` (a lying cap
stands up), ``attach`` (a standing held cap onto the peg) and ``drop`` (a held cap into the pallet).
The goal puts the cap on the peg (standing) or into the pallet (as it lies). Executing a skill
changes the state by rule; the expert decision is the ground-truth next (skill, branch).
"""

from __future__ import annotations

import math
import random

import pytest
import torch

from gtn_torch.backends.base import ExecutionOutcome, TaskInstance
from gtn_torch.coordination import (
    STOP,
    Coordinator,
    CoordinatorConfig,
    CorrectiveOperator,
    GeometricTaskNetwork,
    NoisyOperator,
    Operator,
    SimulatedOperator,
    build_branch_selectors,
)
from gtn_torch.errors import GtnInputError
from gtn_torch.features import EdgeFeature, RelativeFrameChain
from gtn_torch.skills.spec import SkillSpec
from gtn_torch.state import State

UP = [1.0, 0.0, 0.0, 0.0]
LYING = [math.cos(math.pi / 4), math.sin(math.pi / 4), 0.0, 0.0]
PEG = (0.55, 0.40, 0.02)
PALLET = (0.55, -0.40, 0.02)


def _pose(pos, quat) -> list[float]:
    return [float(v) for v in pos] + [float(v) for v in quat]


class ToyApp:
    """Implements the Application methods the coordination layer uses, by rules (no physics)."""

    name = "toy"
    skills = {
        "pick": SkillSpec("pick", ("cap",), ("left", "right")),
        "re_orient": SkillSpec("re_orient", ("cap",)),
        "attach": SkillSpec("attach", ("cap", "peg")),
        "drop": SkillSpec("drop", ("cap", "pallet")),
    }
    fact_schema = {"standing": "bool"}
    objects = ("cap", "peg", "pallet")

    def sample_instance(
        self, seed: int, to_peg: bool | None = None, standing: bool | None = None
    ) -> TaskInstance:
        rng = random.Random(seed)
        ee_y = rng.uniform(-0.1, 0.1)
        side = 1 if rng.random() < 0.5 else -1
        cap_y = ee_y + side * rng.uniform(0.1, 0.3)  # margin: the branch boundary is clear
        standing = rng.random() < 0.5 if standing is None else standing
        to_peg = rng.random() < 0.5 if to_peg is None else to_peg
        q_cap = UP if standing else LYING
        peg = (PEG[0] + rng.uniform(-0.02, 0.02), PEG[1] + rng.uniform(-0.02, 0.02), PEG[2])
        pallet = (PALLET[0] + rng.uniform(-0.02, 0.02), PALLET[1] + rng.uniform(-0.02, 0.02), PALLET[2])
        ee = _pose((0.4, ee_y, 0.5), UP)
        initial = State(
            ee_pose=ee,
            gripper=0.0,
            objects={
                "cap": _pose((rng.uniform(0.3, 0.6), cap_y, 0.02), q_cap),
                "peg": _pose(peg, UP),
                "pallet": _pose(pallet, UP),
            },
            facts={"standing": standing},
        )
        target = (peg[0], peg[1], 0.07) if to_peg else (pallet[0], pallet[1], 0.07)
        goal = State(
            ee_pose=ee,
            objects={
                "cap": _pose(target, UP if to_peg else q_cap),
                "peg": _pose(peg, UP),
                "pallet": _pose(pallet, UP),
            },
            facts={"standing": True if to_peg else standing},
        )
        return TaskInstance(initial, goal, seed, {"to_peg": to_peg, "standing": standing})

    @staticmethod
    def _goal_is_peg(state: State, goal: State) -> bool:
        return float((goal.objects["cap"][:2] - state.objects["peg"][:2]).norm()) < 0.05

    def is_solved(self, state: State, goal: State) -> bool:
        cap, g = state.objects["cap"], goal.objects["cap"]
        angle = 2 * math.acos(min(1.0, abs(float(cap[3:] @ g[3:]))))
        return float((cap[:3] - g[:3]).norm()) < 0.01 and angle < 0.1 and state.gripper == 0.0

    def expert_decision(self, state: State, goal: State) -> tuple[str, str] | None:
        if self.is_solved(state, goal):
            return None
        if state.gripper == 0.0:
            side = "left" if float(state.objects["cap"][1]) > float(state.ee_pose[1]) else "right"
            return "pick", side
        if self._goal_is_peg(state, goal):
            return ("attach", "default") if state.facts["standing"] else ("re_orient", "default")
        return "drop", "default"

    def execute(self, skill: str, branch: str, state: State, goal: State | None = None) -> ExecutionOutcome:
        d = state.to_dict()
        cap = d["objects"]["cap"]
        holding = state.gripper == 1.0
        if skill == "pick" and not holding:
            right = "left" if cap[1] > d["ee_pose"][1] else "right"
            d["ee_pose"] = [cap[0], cap[1], cap[2] + 0.1] + UP
            if branch == right:
                d["gripper"] = 1.0
                cap[2] += 0.1
        elif skill == "re_orient" and holding:
            cap[3:] = UP
            d["facts"]["standing"] = True
        elif skill in ("attach", "drop") and holding and (skill == "drop" or d["facts"]["standing"]):
            target = d["objects"]["peg" if skill == "attach" else "pallet"]
            cap[:3] = [target[0], target[1], 0.07]
            d["ee_pose"] = [target[0], target[1], 0.2] + UP
            d["gripper"] = 0.0
        return ExecutionOutcome(State.from_dict(d), tracking_rmse_m=0.0, duration_s=1.0)


def toy_demos(app: ToyApp, n: int = 4) -> dict[str, list[tuple[State, str]]]:
    """Two demos per branch of pick, one for the others (start state, branch)."""
    demos: dict[str, list[tuple[State, str]]] = {k: [] for k in app.skills}
    seed = 10_000
    while min(sum(b == br for _, b in demos["pick"]) for br in ("left", "right")) < n // 2:
        inst = app.sample_instance(seed)
        seed += 1
        skill, branch = app.expert_decision(inst.initial, inst.goal)
        if sum(b == branch for _, b in demos["pick"]) < n // 2:
            demos["pick"].append((inst.initial, branch))
    return demos


def make_coordinator(
    app: ToyApp, operator: Operator, config: CoordinatorConfig | None = None, journal=None, node_branches=None
):
    edge = EdgeFeature.for_skills(app.skills, start_objects=app.objects, facts=app.fact_schema)
    chain = RelativeFrameChain(app.skills, facts=app.fact_schema)
    gtn = GeometricTaskNetwork(edge, node_branches=node_branches)
    branch = build_branch_selectors(app.skills, toy_demos(app), chain)
    return Coordinator.for_application(
        app, gtn, branch, chain, operator, app.execute, config=config, journal=journal
    )


# ------------------------------------------------------------------------ tests
def test_toy_app_expert_solves_every_instance():
    app = ToyApp()
    for seed in range(40):
        inst = app.sample_instance(seed)
        s = inst.initial
        for _ in range(6):
            d = app.expert_decision(s, inst.goal)
            if d is None:
                break
            s = app.execute(*d, s).final_state
        assert app.is_solved(s, inst.goal), seed


def _expert_plan(app: ToyApp, seed: int) -> list[str]:
    inst = app.sample_instance(seed)
    middle = ["re_orient"] if inst.info["to_peg"] and not inst.info["standing"] else []
    return ["pick", *middle, "attach" if inst.info["to_peg"] else "drop"]


def test_queries_fall_to_zero_and_decisions_become_correct():
    app = ToyApp()
    coord = make_coordinator(app, SimulatedOperator(app), CoordinatorConfig(novelty_threshold=3.0))
    results = [coord.run_instance(app.sample_instance(seed)) for seed in range(40)]
    assert all(r.success for r in results)
    per_block = [
        sum(r.network_queries + r.branch_queries for r in results[i : i + 10]) for i in range(0, 40, 10)
    ]
    assert per_block[0] >= 10 and per_block == sorted(per_block, reverse=True)
    assert sum(r.network_queries + r.branch_queries for r in results[-5:]) == 0
    assert sum(r.confident_wrong_skills + r.confident_wrong_branches for r in results[-20:]) == 0
    # the later plans are the expert's plans
    for seed in range(20, 40):
        assert [s for s, _ in results[seed].plan] == _expert_plan(app, seed)
    # the network has exactly the transitions of the executed plans (stop learned on success)
    executed = set()
    for r in results:
        nodes = ["start", *(s for s, _ in r.plan), STOP]
        executed |= set(zip(nodes[:-1], nodes[1:]))
    assert set(coord.gtn.edge_list()) == executed
    assert {("pick", "re_orient"), ("pick", "attach"), ("pick", "drop"), ("re_orient", "attach")} <= executed
    # bookkeeping: per-step records are consistent with the counters
    for r in results:
        assert r.network_queries == sum(s.edge_queried for s in r.steps)
        assert r.branch_queries == sum(s.branch_queried for s in r.steps)
        assert all(s.decision_time_s > 0 for s in r.steps)
    assert (
        min(r.lowest_confidence for r in results[-5:]) > 0.8 > min(r.lowest_confidence for r in results[:5])
    )


def test_paper_defaults_show_the_known_gap():
    """Plain Alg. 1: a node with one known edge is always confident, so a goal it has not seen is
    handled confidently and wrongly; the counters show it (algorithm.md §5)."""
    app = ToyApp()
    coord = make_coordinator(app, SimulatedOperator(app))
    results = [coord.run_instance(app.sample_instance(seed)) for seed in range(10)]
    wrong = sum(r.confident_wrong_skills for r in results)
    assert wrong > 0
    assert any(r.reason == "stop" and not r.success for r in results)
    for r in results:
        assert r.confident_wrong_skills == sum(
            (not s.edge_queried) and (s.skill_correct is False) and not s.skill_corrected for s in r.steps
        )


def test_frozen_mode_counts_needs_human_and_learns_nothing():
    app = ToyApp()
    coord = make_coordinator(app, SimulatedOperator(app), CoordinatorConfig(novelty_threshold=3.0))
    # learn only from lying-cap-to-peg tasks: pick -> drop is unknown
    for seed in range(4):
        coord.run_instance(app.sample_instance(seed, to_peg=True, standing=False))
    before = {k: s.to_json_dict() for k, s in coord.gtn.selectors.items()}
    branch_before = {k: s.to_json_dict() for k, s in coord.branch_selectors.items()}
    edges_before = coord.gtn.edge_list()
    coord.config = CoordinatorConfig(frozen=True, novelty_threshold=3.0)
    r = coord.run_instance(app.sample_instance(99, to_peg=False, standing=False))
    assert r.frozen and r.success  # the operator answered, so the run went on
    assert [s for s, _ in r.plan] == ["pick", "drop"]
    pick_step = r.steps[1]
    assert pick_step.node == "pick" and pick_step.edge_queried and pick_step.edge_reason == "novel"
    assert r.network_queries == sum(s.edge_reason != "confident" for s in r.steps) >= 1
    # nothing learned: same data, same edges
    assert {k: s.to_json_dict() for k, s in coord.gtn.selectors.items()} == before
    assert {k: s.to_json_dict() for k, s in coord.branch_selectors.items()} == branch_before
    assert coord.gtn.edge_list() == edges_before and ("pick", "drop") not in edges_before


def test_frozen_mode_asks_below_bound_without_refitting():
    app = ToyApp()
    coord = make_coordinator(app, SimulatedOperator(app), CoordinatorConfig(frozen=True))
    r = coord.run_instance(app.sample_instance(3))
    # an empty network asks at every step; nothing is added
    assert r.success
    assert r.network_queries == r.n_steps
    assert all(s.n_samples == 0 for s in coord.gtn.selectors.values())
    assert coord.gtn.edge_list() == []


def test_novelty_check_forces_a_query_on_a_far_state():
    app = ToyApp()
    cfg = CoordinatorConfig(novelty_threshold=3.0)
    coord = make_coordinator(app, SimulatedOperator(app), cfg)
    for seed in range(20):
        coord.run_instance(app.sample_instance(seed))
    quiet = coord.run_instance(app.sample_instance(123))
    assert quiet.steps[0].edge_reason == "confident"
    inst = app.sample_instance(123)

    def shift(s: State, names) -> State:
        d = s.to_dict()
        for name in names:
            pose = d["ee_pose"] if name == "ee" else d["objects"][name]
            pose[0] += 1.0
        return State.from_dict(d)

    # the whole cell 1 m away: the relative features are invariant, nothing is novel
    everything = ["ee", "cap", "peg", "pallet"]
    moved = coord.run_episode(shift(inst.initial, everything), shift(inst.goal, everything))
    assert moved.success and moved.network_queries == 0
    assert moved.steps[0].edge_novelty == pytest.approx(quiet.steps[0].edge_novelty, abs=1e-9)
    # only the cap 1 m farther: confident, but far from all training data -> asks
    far = coord.run_episode(shift(inst.initial, ["cap"]), inst.goal)
    start_step = far.steps[0]
    assert start_step.edge_reason == "novel" and start_step.edge_queried
    assert start_step.edge_confidence > 0.8  # it would have been confident
    assert start_step.edge_novelty > 3.0
    assert far.success and far.network_queries >= 1


def test_min_samples_forces_queries_on_single_edge_nodes():
    app = ToyApp()
    coord = make_coordinator(app, SimulatedOperator(app), CoordinatorConfig(min_samples=3))
    results = [coord.run_instance(app.sample_instance(seed)) for seed in range(12)]
    # start has a single edge: without min_samples it asks once; with 3 it asks 3 times
    start_queries = sum(s.edge_queried for r in results for s in r.steps if s.node == "start")
    assert start_queries == 3


def test_corrective_operator_fixes_confident_wrong_decisions():
    app = ToyApp()

    class WrongOnce(SimulatedOperator):
        """Teaches pick -> drop for a peg goal once (a wrong answer), then answers correctly."""

        done = False

        def choose_skill(self, state, goal, candidates):
            truth = super().choose_skill(state, goal, candidates)
            if truth == "attach" and not self.done:
                self.done = True
                return "drop"
            return truth

    coord = make_coordinator(app, WrongOnce(app))
    r0 = coord.run_instance(app.sample_instance(0, to_peg=True, standing=True))
    assert r0.wrong_skill_answers == 1 and not r0.success  # the cap went to the pallet, then ...
    # now pick has a single learned successor (drop): confidently wrong for peg goals
    plain = make_coordinator(app, SimulatedOperator(app))
    plain.gtn = coord.gtn
    plain.branch_selectors = coord.branch_selectors
    state_dicts = {k: s.to_json_dict() for k, s in coord.gtn.selectors.items()}
    r1 = plain.run_instance(app.sample_instance(1, to_peg=True, standing=True))
    assert r1.confident_wrong_skills >= 1 and r1.skill_corrections == 0
    # a corrective operator overrides it and the override is learned
    for k, s in coord.gtn.selectors.items():
        s.load_json_dict(state_dicts[k])
    fix = make_coordinator(app, CorrectiveOperator(app))
    fix.gtn, fix.branch_selectors = coord.gtn, coord.branch_selectors
    r2 = fix.run_instance(app.sample_instance(1, to_peg=True, standing=True))
    assert r2.success and r2.skill_corrections >= 1 and r2.confident_wrong_skills == r2.skill_corrections
    assert "attach" in coord.gtn.selector("pick").y


class TwoWayDrop(ToyApp):
    """The toy world with a ``drop`` of two branches (the expert always drops ``near``)."""

    skills = {**ToyApp.skills, "drop": SkillSpec("drop", ("cap", "pallet"), ("near", "far"))}

    def expert_decision(self, state, goal):
        d = super().expert_decision(state, goal)
        return ("drop", "near") if d is not None and d[0] == "drop" else d


def test_a_branch_question_corrects_the_skill_it_is_asked_for(tmp_path):
    """Asked for the branch of a confidently chosen but wrong skill, the operator names the right skill:
    it is learned at the node (journaled as a correction), its branch is decided instead, and the wrong
    skill's branch is not taught. An operator who only answers the question teaches the wrong branch."""
    from gtn_torch.coordination import Journal
    from gtn_torch.coordination.journal import read_journal

    def taught(operator, journal=None):
        app = TwoWayDrop()
        coord = make_coordinator(app, operator(app), journal=journal)
        for seed in range(3):  # pallet goals only: drop is the pick node's one successor
            assert coord.run_instance(app.sample_instance(seed, to_peg=False)).success
        chain = RelativeFrameChain(app.skills, facts=app.fact_schema)
        coord.branch_selectors["drop"] = build_branch_selectors(app.skills, {}, chain)["drop"]  # untaught
        return app, coord

    app, coord = taught(SimulatedOperator, Journal(tmp_path))
    r = coord.run_instance(app.sample_instance(7, to_peg=True, standing=True))
    assert r.success and [s for s, _ in r.plan] == ["pick", "attach"]
    at_pick = r.steps[1]
    assert at_pick.node == "pick" and not at_pick.edge_queried and at_pick.skill_corrected and at_pick.skill_correct
    assert r.confident_wrong_skills == 1 and r.skill_corrections == 1
    assert r.human_inputs == r.network_queries + r.branch_queries + 1
    assert coord.gtn.selector("pick").y[-1] == "attach" and ("pick", "attach") in coord.gtn.edge_list()
    assert coord.branch_selectors["drop"].n_samples == 0
    last = [rec for rec in read_journal(tmp_path / "journal.jsonl") if rec.get("human")][-1]
    assert (last["kind"], last["node"], last["answer"]) == ("correct_skill", "pick", "attach")

    class Literal(SimulatedOperator):
        def reject_skill(self, skill, state, goal, candidates):
            return None

    app, coord = taught(Literal)
    r = coord.run_instance(app.sample_instance(7, to_peg=True, standing=True))
    assert not r.success and r.plan[1][0] == "drop" and r.skill_corrections == 0
    assert coord.branch_selectors["drop"].n_samples == 1


def test_noisy_operator_answers_are_counted():
    app = ToyApp()
    op = NoisyOperator(app, epsilon=0.5, rng=3)
    coord = make_coordinator(app, op, CoordinatorConfig(max_steps=8))
    results = [coord.run_instance(app.sample_instance(seed)) for seed in range(6)]
    assert sum(r.wrong_skill_answers + r.wrong_branch_answers for r in results) == op.wrong_answers > 0


def test_max_steps_guard():
    app = ToyApp()

    class AlwaysRight(Operator):
        def choose_skill(self, state, goal, candidates):
            return "re_orient"  # never solves

        def choose_branch(self, skill, state, goal, candidates):
            return "left" if skill == "pick" else "default"

    coord = make_coordinator(app, AlwaysRight(), CoordinatorConfig(max_steps=5))
    r = coord.run_instance(app.sample_instance(0))
    assert not r.success and r.reason == "max_steps" and r.n_steps == 5


def test_operator_stop_ends_episode():
    app = ToyApp()

    class Stopper(SimulatedOperator):
        def choose_skill(self, state, goal, candidates):
            return STOP

    r = make_coordinator(app, Stopper(app)).run_instance(app.sample_instance(0))
    assert r.reason == "stop" and not r.success and r.n_steps == 1 and r.plan == []


def test_bad_operator_answer_raises():
    app = ToyApp()

    class Typo(SimulatedOperator):
        def choose_skill(self, state, goal, candidates):
            return "pik"

    from gtn_torch.errors import GtnInputError

    with pytest.raises(GtnInputError, match="unknown skill 'pik'"):
        make_coordinator(app, Typo(app)).run_instance(app.sample_instance(0))


def test_branch_selectors_from_demos_predict_demo_branches():
    app = ToyApp()
    chain = RelativeFrameChain(app.skills, facts=app.fact_schema)
    demos = toy_demos(app)
    sel = build_branch_selectors(app.skills, demos, chain)
    assert sel["pick"].n_samples == 4 and sel["attach"].n_samples == 0
    for state, branch in demos["pick"]:
        assert sel["pick"].predict(chain(state, app.skills["pick"]))[0] == branch
    assert torch.isclose(
        sel["pick"].predict_proba(chain(demos["pick"][0][0], "pick")).sum(), torch.tensor(1.0).double()
    )


def test_autonomous_mode_asks_nobody_and_counts_what_it_would_have_asked():
    """The test phase's default: every decision acts on the argmax; would-ask and wrong ones are counted
    against the ground truth (here, an untrained network: every edge decision would ask)."""
    app = ToyApp()

    class Refuses(SimulatedOperator):
        def choose_skill(self, *args, **kwargs):
            raise AssertionError("the autonomous test phase consulted the operator")

        choose_branch = choose_skill

    coord = make_coordinator(app, Refuses(app), CoordinatorConfig(frozen=True, autonomous=True))
    empty = coord.run_instance(app.sample_instance(3))
    assert not empty.success and empty.reason == "no_edges" and empty.would_ask_network == 1
    # teach it, then test autonomously: with enough answers nothing would ask and it solves the task
    teacher = make_coordinator(app, SimulatedOperator(app), CoordinatorConfig(novelty_threshold=3.0))
    for seed in range(40):
        teacher.run_instance(app.sample_instance(seed))
    coord.gtn, coord.branch_selectors = teacher.gtn, teacher.branch_selectors
    results = [coord.run_instance(app.sample_instance(1000 + s)) for s in range(10)]
    assert all(r.success for r in results)
    for r in results:
        assert r.network_queries == r.branch_queries == 0
        assert r.would_ask_network == sum(s.edge_would_ask for s in r.steps)
        assert r.would_ask_branch == sum(s.branch_would_ask for s in r.steps)
        assert all(s.skill_correct for s in r.steps)  # checked against the expert at every step


def test_a_contradicting_answer_is_asked_again_and_the_majority_learned():
    """With ``confirm_below``, an answer the data give little probability is confirmed before it is learned:
    a slip (wrong first answer, right ones after) is not taught; each repeat counts as a human input."""
    app = ToyApp()

    class SlipsOnce(SimulatedOperator):
        slipped = False

        def choose_branch(self, skill, state, goal, candidates):
            right = super().choose_branch(skill, state, goal, candidates)
            if not self.slipped and skill == "pick":
                self.slipped = True
                return "left" if right == "right" else "right"
            return right

    coord = make_coordinator(app, SimulatedOperator(app), CoordinatorConfig(novelty_threshold=3.0))
    for seed in range(20):  # consistent data first
        coord.run_instance(app.sample_instance(seed))
    coord.operator = SlipsOnce(app)
    coord.config = CoordinatorConfig(rho_branch=0.999999, confirm_below=0.15)  # pick always asks; p(slip) 0.08
    before = coord.branch_selectors["pick"].n_samples
    result = coord.run_instance(app.sample_instance(5))
    assert coord.operator.slipped and result.success
    assert result.confirmations == 2  # the repeat disagreed with the slip, so a third answer decided
    sel = coord.branch_selectors["pick"]
    assert sel.n_samples == before + 1 and sel.y[-1] == app.expert_decision(*_start(app, 5))[1]
    assert result.human_inputs == result.network_queries + result.branch_queries + 2


def _start(app: ToyApp, seed: int):
    inst = app.sample_instance(seed)
    return inst.initial, inst.goal


class StillMiss(ToyApp):
    """The toy world where a pick on the wrong side leaves everything, the hand too, as it was."""

    def execute(self, skill, branch, state, goal=None):
        if skill == "pick" and state.gripper == 0.0 and (skill, branch) != self.expert_decision(state, goal):
            return ExecutionOutcome(state, tracking_rmse_m=0.0, duration_s=1.0)
        return super().execute(skill, branch, state, goal)


def test_a_confident_choice_that_made_no_progress_asks():
    """A pick selector taught the wrong side (swapped demos) is confidently wrong: the miss leaves the scene
    as it was and, without the rule, the robot picks the same way to the step limit with no branch question.
    With ``ask_when_no_progress`` the repeat from the same node and scene asks for the branch (reason
    ``no_progress``), the operator's answer is learned and the task solved; a frozen autonomous run only
    counts it as a would-ask."""
    app = StillMiss()
    inst = app.sample_instance(0, to_peg=False, standing=False)
    swapped = {"left": "right", "right": "left"}

    def confused(config):
        coord = make_coordinator(app, SimulatedOperator(app), config)
        chain = RelativeFrameChain(app.skills, facts=app.fact_schema)
        demos = {"pick": [(s, swapped[b]) for s, b in toy_demos(app)["pick"]]}
        coord.branch_selectors = build_branch_selectors(app.skills, demos, chain)
        return coord

    plain = confused(CoordinatorConfig(max_steps=6)).run_instance(inst)
    assert not plain.success and plain.reason == "max_steps" and plain.branch_queries == 0
    assert plain.confident_wrong_branches == 6 and len(set(plain.plan)) == 1

    coord = confused(CoordinatorConfig(max_steps=6, ask_when_no_progress=True))
    r = coord.run_instance(inst)
    right = app.expert_decision(inst.initial, inst.goal)
    assert r.success and r.plan == [plain.plan[0]] * 2 + [right, ("drop", "default")]
    # asked at the first repeat: the second pick from node pick (the first from node pick followed the
    # one from the start node, the same scene but another node)
    (asked,) = [s for s in r.steps if s.branch_reason == "no_progress"]
    assert asked.step == 2 and asked.node == "pick" and asked.branch_queried and r.branch_queries == 1
    assert r.confident_wrong_branches == 2
    assert coord.branch_selectors["pick"].y[-1] == right[1]

    frozen = confused(CoordinatorConfig(max_steps=6, ask_when_no_progress=True, frozen=True, autonomous=True))
    frozen.gtn = coord.gtn
    f = frozen.run_instance(inst)
    assert not f.success and f.branch_queries == 0 and f.confident_wrong_branches == 2
    assert f.would_ask_branch == 4 and all(s.branch_reason == "no_progress" for s in f.steps[2:])


class Butterfingers(ToyApp):
    """The toy world where the first ``misses`` picks miss whatever the branch, leaving the scene as it was."""

    def __init__(self, misses: int) -> None:
        self.misses_left = misses

    def execute(self, skill, branch, state, goal=None):
        if skill == "pick" and state.gripper == 0.0 and self.misses_left > 0:
            self.misses_left -= 1
            return ExecutionOutcome(state, tracking_rmse_m=0.0, duration_s=1.0)
        return super().execute(skill, branch, state, goal)


def test_a_choice_the_operator_gave_is_retried_without_asking_again():
    """When the right pick misses by bad luck, the first confident repeat asks; the operator gives the same
    branch, and the retries after it do not ask again (the skill failed, not the choice)."""
    app = Butterfingers(misses=4)
    inst = app.sample_instance(0, to_peg=False, standing=False)
    coord = make_coordinator(app, SimulatedOperator(app), CoordinatorConfig(max_steps=8, ask_when_no_progress=True))
    chain = RelativeFrameChain(app.skills, facts=app.fact_schema)
    coord.branch_selectors = build_branch_selectors(app.skills, toy_demos(app, 16), chain)
    r = coord.run_instance(inst)
    assert r.success and [s for s, _ in r.plan] == ["pick"] * 5 + ["drop"]
    assert [s.branch_reason for s in r.steps[:5]] == ["confident", "confident", "no_progress", "confident", "confident"]
    assert r.branch_queries == 1 and r.confident_wrong_branches == 0


def test_coordinator_config_refuses_bad_scene_tolerances():
    with pytest.raises(GtnInputError, match="same_scene_m"):
        CoordinatorConfig(same_scene_m=-0.1)
    with pytest.raises(GtnInputError, match="same_scene_rad"):
        CoordinatorConfig(same_scene_rad=float("nan"))


def test_same_scene_against_scipy_angles():
    """``State.same_scene``: each object within the distance and scipy's rotation angle of its pose, the
    facts equal, the gripper on the same side; the hand's pose does not count."""
    from scipy.spatial.transform import Rotation

    rng = torch.Generator().manual_seed(0)
    base_rot = Rotation.random(3, random_state=1)
    pos = torch.rand(3, 3, generator=rng, dtype=torch.float64)
    names = ("cap", "peg", "pallet")

    def scene(p, rots, gripper=0.0, facts=None, ee=(0.4, 0.0, 0.5)):
        q = rots.as_quat(scalar_first=True)
        objs = {n: [*p[i].tolist(), *q[i].tolist()] for i, n in enumerate(names)}
        return State(ee_pose=[*ee, *UP], gripper=gripper, objects=objs, facts=facts or {"standing": True})

    a = scene(pos, base_rot)
    outcomes = []
    for trial in range(40):
        shift = torch.randn(3, 3, generator=rng, dtype=torch.float64) * 0.008
        turn = Rotation.random(3, random_state=100 + trial)
        turn = Rotation.from_rotvec(turn.as_rotvec() / turn.magnitude()[:, None] * (0.4 * trial / 40))
        b = scene(pos + shift, turn * base_rot, ee=(0.1, 0.3, 0.2))
        angles = (base_rot.inv() * (turn * base_rot)).magnitude()
        expect = bool((shift.norm(dim=-1) <= 0.02).all()) and bool((angles <= 0.25).all())
        assert a.same_scene(b, 0.02, 0.25) == expect
        outcomes.append(expect)
    assert 5 < sum(outcomes) < 35  # both answers are exercised
    assert a.same_scene(a, 1e-12, 1e-12)
    assert not a.same_scene(scene(pos, base_rot, gripper=1.0), 0.02, 0.25)
    assert a.same_scene(scene(pos, base_rot, gripper=1.0), 0.02, 0.25, gripper=False)
    assert not a.same_scene(scene(pos, base_rot, facts={"standing": False}), 0.02, 0.25)


@pytest.mark.parametrize("node_branches", [None, {"pick": ("left", "right")}])
def test_a_planner_solution_teaches_what_an_operator_asked_every_decision_would(tmp_path, node_branches):
    """``learn_from_solution`` on the expert's executed steps leaves every selector with the samples an
    operator asked at every decision (``min_samples`` forces each question) teaches online; its lines are
    journaled as not human, replayed on resume, and the note line beside them teaches nothing. With
    ``node_branches`` the pick node's samples end with the branch the pick ran, on both paths."""
    from gtn_torch.coordination import Journal
    from gtn_torch.coordination.journal import read_journal, resume

    app = ToyApp()
    asked = make_coordinator(
        app, SimulatedOperator(app), CoordinatorConfig(min_samples=10**6), node_branches=node_branches
    )
    journal = Journal(tmp_path)
    taught = make_coordinator(app, SimulatedOperator(app), journal=journal, node_branches=node_branches)
    picked = []  # the branch each execution's pick ran
    for seed in range(6):
        inst = app.sample_instance(seed)
        r = asked.run_instance(inst)
        assert r.success and r.human_inputs == r.network_queries + r.branch_queries > 0
        picked.append(r.plan[0][1])
        steps, state = [], inst.initial
        while (d := app.expert_decision(state, inst.goal)) is not None:
            steps.append((state, *d))
            state = app.execute(*d, state).final_state
        taught.note(kind="bootstrap_problem", problem={"seed": seed})
        n = taught.learn_from_solution(steps, state, inst.goal)
        assert n == taught.sample_count(steps) == len(steps) + sum(s == "pick" for _, s, _ in steps) + 1
    assert taught.gtn.edge_list() == asked.gtn.edge_list()
    if node_branches:
        one_hots = [[float(b == "left"), float(b == "right")] for b in picked]
        assert set(picked) == {"left", "right"} and asked.gtn.selectors["pick"].X[:, -2:].tolist() == one_hots
    for node, sel in asked.gtn.selectors.items():
        assert sel.y == taught.gtn.selectors[node].y and torch.equal(sel.X, taught.gtn.selectors[node].X), node
    for skill, sel in asked.branch_selectors.items():
        assert sel.y == taught.branch_selectors[skill].y and torch.equal(sel.X, taught.branch_selectors[skill].X)
    lines = read_journal(journal.directory / "journal.jsonl")
    assert {r["human"] for r in lines} == {False} and {r.get("source") for r in lines if r["learn"]} == {"planner"}
    journal.close()
    back = resume(tmp_path, skills=app.skills)
    h = taught.gtn.edge_feature("pick", inst.initial, inst.goal)
    for node, sel in taught.gtn.selectors.items():
        assert back.gtn.selectors[node].y == sel.y and torch.equal(back.gtn.selectors[node].X, sel.X), node
    assert torch.allclose(back.gtn.selectors["pick"].predict_proba(h), taught.gtn.selectors["pick"].predict_proba(h),
                          atol=1e-6)
    assert back.branch_selectors["pick"].y == taught.branch_selectors["pick"].y
    with pytest.raises(GtnInputError, match="steps is empty"):
        taught.learn_from_solution([], state, inst.goal)
    with pytest.raises(GtnInputError, match="fly"):
        taught.learn_from_solution([(state, "fly", "default")], state, inst.goal)
    taught.config = CoordinatorConfig(frozen=True)
    with pytest.raises(GtnInputError, match="frozen"):
        taught.learn_from_solution(steps, state, inst.goal)


def _rows(sel) -> list:
    """A selector's samples as a sorted list of (feature, label): the same data in any order."""
    return sorted(zip(map(tuple, sel.X.tolist()), sel.y))


def test_a_solved_execution_teaches_the_choices_the_robot_made_itself(tmp_path):
    """With ``learn_from_success`` every decision of a solved learning execution ends up taught, asked or
    not: after the same executions the selectors hold the samples of a robot asked at every decision
    (``min_samples`` forces each question), in another order. The unasked ones are journaled as not
    human (``source: success``), replayed on resume, and never counted as inputs; a failed execution
    teaches none of its own choices."""
    from gtn_torch.coordination import Journal
    from gtn_torch.coordination.journal import read_journal, resume

    app = ToyApp()
    asked = make_coordinator(app, SimulatedOperator(app), CoordinatorConfig(min_samples=10**6))
    journal = Journal(tmp_path)
    config = CoordinatorConfig(novelty_threshold=3.0, learn_from_success=True)
    coord = make_coordinator(app, SimulatedOperator(app), config, journal=journal)
    own = 0
    for seed in range(12):
        inst = app.sample_instance(seed)
        a, r = asked.run_instance(inst), coord.run_instance(inst)
        assert a.success and r.success and r.plan == a.plan == [app.expert_decision(*_start(app, seed))] + r.plan[1:]
        assert r.confident_wrong_skills == r.confident_wrong_branches == 0
        own += sum(s.edge_reason == "confident" for s in r.steps) + sum(s.branch_reason == "confident" for s in r.steps)
    assert own > 10  # the robot decided much of it itself
    for node, sel in asked.gtn.selectors.items():
        assert _rows(sel) == _rows(coord.gtn.selectors[node]), node
    for skill, sel in asked.branch_selectors.items():
        assert _rows(sel) == _rows(coord.branch_selectors[skill]), skill
    lines = [r for r in read_journal(journal.directory / "journal.jsonl") if r["learn"]]
    success = [r for r in lines if r.get("source") == "success"]
    assert len(success) == own and {r["human"] for r in success} == {False}
    journal.close()
    back = resume(tmp_path, skills=app.skills)
    for node, sel in coord.gtn.selectors.items():
        assert back.gtn.selectors[node].y == sel.y and torch.equal(back.gtn.selectors[node].X, sel.X), node
    assert back.branch_selectors["pick"].y == coord.branch_selectors["pick"].y

    # a pick selector taught the wrong side picks confidently to the step limit: nothing of it is taught
    app = StillMiss()
    inst = app.sample_instance(0, to_peg=False, standing=False)
    failing = make_coordinator(app, SimulatedOperator(app), CoordinatorConfig(max_steps=6, learn_from_success=True))
    chain = RelativeFrameChain(app.skills, facts=app.fact_schema)
    swapped = {"left": "right", "right": "left"}
    demos = {"pick": [(s, swapped[b]) for s, b in toy_demos(app)["pick"]]}
    failing.branch_selectors = build_branch_selectors(app.skills, demos, chain)
    before = list(failing.branch_selectors["pick"].y)
    f = failing.run_instance(inst)
    assert not f.success and f.confident_wrong_branches == 6
    assert failing.branch_selectors["pick"].y == before
    assert sum(sel.n_samples for sel in failing.gtn.selectors.values()) == f.network_queries
