"""TMP and MAN baselines: search vs brute force, budgets, rule files, agreement with the expert, physics."""

from __future__ import annotations

import itertools
import math
import textwrap
from pathlib import Path

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from gtn_torch.backends.application import Application
from gtn_torch.backends.base import Backend, ExecutionOutcome, TaskInstance
from gtn_torch.backends.mujoco.apps import make_application
from gtn_torch.baselines import ManualPolicy, RuleSet, TmpPlanner, agreement, state_changed, state_key
from gtn_torch.baselines.tmp import safe_truth
from gtn_torch.errors import GtnInputError
from gtn_torch.pipeline import SkillExecutor
from gtn_torch.skills.spec import SkillSpec
from gtn_torch.state import State

RULES = Path(__file__).resolve().parents[1] / "gtn_torch" / "baselines" / "rules"
IDENT = [1.0, 0.0, 0.0, 0.0]


def _state(x: float, facts=None, ee_x: float = 0.0, gripper: float = 0.0) -> State:
    return State(
        ee_pose=[ee_x, 0.0, 0.5, *IDENT], gripper=gripper, objects={"o": [x, 0.0, 0.0, *IDENT]}, facts=facts or {}
    )


# ---------------------------------------------------------------------------------------------------
# A toy world (pure Python) where the search can be checked against brute-force enumeration
# ---------------------------------------------------------------------------------------------------


class _ToyApp(Application):
    """One object on a line (cm). move/plus|minus|jump: +1, -1, +3 cm (jump aborts beyond 4 cm);
    wave: only the arm moves; paint: sets the fact ``painted``. Goal: the goal's x and paint state."""

    name = "toy"

    @classmethod
    def default_params(cls):
        return {}

    @property
    def skills(self):
        return {
            "wave": SkillSpec("wave", ("o",)),
            "move": SkillSpec("move", ("o",), ("plus", "minus", "jump")),
            "paint": SkillSpec("paint", ("o",)),
        }

    @property
    def tolerances(self):
        return {"x_m": 1e-4}

    def sample_instance(self, seed):
        return TaskInstance(_state(0.0, {"painted": False}), _state(0.01 * seed, {"painted": True}), seed)

    def is_solved(self, state, goal):
        return (
            abs(state.objects["o"][0].item() - goal.objects["o"][0].item()) < 1e-4
            and state.facts["painted"] == goal.facts["painted"]
        )

    def is_failed(self, state, goal):
        return state.objects["o"][0].item() < -0.015  # fell off the left end

    def expert_decision(self, state, goal):
        return None if self.is_solved(state, goal) else ("paint", "default")

    def skill_effect_reached(self, skill, branch, before, after, goal=None):
        return True

    def expert_reference(self, skill, branch, state, goal, rng=None):
        raise NotImplementedError

    def make_backend(self):
        return _ToyBackend()


class _ToyBackend(Backend):
    def __init__(self):
        self.state = _state(0.0, {"painted": False})

    def observe(self):
        return self.state

    def execute(self, reference):
        raise NotImplementedError

    def reset(self, instance):
        self.state = instance.initial
        return self.state

    def save_state(self):
        return self.state.to_dict()

    def restore_state(self, snapshot):
        self.state = State.from_dict(snapshot)


def _toy_step(x: float, painted: bool, skill: str, branch: str) -> tuple[float, bool, bool, float]:
    """(x, painted, aborted, ee_x) after one skill: the toy world's physics."""
    if skill == "wave":
        return x, painted, False, 0.3
    if skill == "paint":
        return x, True, False, 0.0
    dx = {"plus": 0.01, "minus": -0.01, "jump": 0.03}[branch]
    return x + dx, painted, branch == "jump" and x + dx > 0.04 + 1e-9, 0.0


def _toy_executor(backend: _ToyBackend):
    calls = []

    def execute(skill, branch, state, goal=None):
        calls.append((skill, branch))
        s = backend.state
        x, painted, aborted, ee_x = _toy_step(s.objects["o"][0].item(), s.facts["painted"], skill, branch)
        backend.state = _state(x, {"painted": painted}, ee_x=ee_x)
        return ExecutionOutcome(backend.state, 0.0, 1.0, aborted=aborted)

    execute.calls = calls
    return execute


def _brute_force(app: _ToyApp, goal: State, max_depth: int):
    """The first shortest solving sequence in candidate (lexicographic) order, no aborted step inside."""
    pairs = app.skill_branches()
    for depth in range(1, max_depth + 1):
        for seq in itertools.product(pairs, repeat=depth):
            x, painted, ok = 0.0, False, True
            for k, (skill, branch) in enumerate(seq):
                x, painted, aborted, _ = _toy_step(x, painted, skill, branch)
                s = _state(x, {"painted": painted})
                if aborted or (k < depth - 1 and (app.is_solved(s, goal) or app.is_failed(s, goal))):
                    ok = False
                    break
            if ok and app.is_solved(_state(x, {"painted": painted}), goal):
                return list(seq)
    return None


@pytest.mark.parametrize("target_cm", [0, 1, 2, 3, 4, 6, -1, -3])
def test_tmp_search_matches_brute_force_on_toy_world(target_cm):
    app = _ToyApp()
    be = app.make_backend()
    ex = _toy_executor(be)
    inst = app.sample_instance(target_cm)
    planner = TmpPlanner(app, be, ex, max_depth=4, time_budget_s=60.0)
    res = planner.run_instance(inst, episode=3)
    truth = _brute_force(app, inst.goal, 4)
    assert res.info["plan_length"] == (None if truth is None else len(truth))
    if truth is None:  # 6 cm needs 5 skills (a second jump aborts); -3 cm passes -2 cm, a dead end
        assert not res.success and res.reason == "no_plan" and res.plan == []
        assert not res.info["searches"][0]["budget_exhausted"]
        if target_cm < 0:
            assert res.info["searches"][0]["pruned"]["failed"] > 0
        return
    assert res.plan == [tuple(p) for p in truth]
    assert res.success and res.reason == "solved" and res.episode == 3
    assert res.network_queries == res.branch_queries == 0 and res.human_inputs == 0
    assert len(res.steps) == len(truth)
    assert res.steps[0].decision_time_s == pytest.approx(res.info["search_time_s"])
    # every non-root node is expanded with all 5 pairs: waves never survive (unchanged), memo prunes repeats
    pruned = res.info["searches"][0]["pruned"]
    assert pruned["unchanged"] >= 1
    n_search = res.info["rollouts"]
    assert len(ex.calls) == n_search + len(truth)  # the real execution follows the search


def test_tmp_budget_and_rollout_cap_on_toy_world():
    app = _ToyApp()
    be = app.make_backend()
    ex = _toy_executor(be)
    res = TmpPlanner(app, be, ex, max_depth=6, max_rollouts=7).run_instance(app.sample_instance(6))
    s = res.info["searches"][0]
    assert (s["rollouts"], s["budget_exhausted"], res.success, res.plan) == (7, True, False, [])
    # already solved: no search, no step
    res = TmpPlanner(app, be, ex).run_instance(
        TaskInstance(_state(0.0, {"painted": True}), _state(0.0, {"painted": True}), 0)
    )
    assert res.success and res.plan == [] and res.info["rollouts"] == 0


def test_tmp_argument_validation():
    app = _ToyApp()
    be = app.make_backend()
    for kw, field in [
        ({"max_depth": 0}, "max_depth"),
        ({"time_budget_s": 0.0}, "time_budget_s"),
        ({"max_rollouts": 0}, "max_rollouts"),
        ({"candidates": [("move", "sideways")]}, "candidates"),
    ]:
        with pytest.raises(GtnInputError, match=field):
            TmpPlanner(app, be, _toy_executor(be), **kw)


def test_state_changed_and_key():
    a = _state(0.0, {"f": 1})
    assert not state_changed(a, _state(0.0009, {"f": 1}, ee_x=0.3, gripper=1.0))  # the arm alone moved
    assert state_changed(a, _state(0.0011, {"f": 1}))
    assert state_changed(a, _state(0.0, {"f": 2}))
    turned = State(ee_pose=a.ee_pose, objects={"o": [0, 0, 0, *Rotation.from_euler("z", 1.5, degrees=True)
                                                      .as_quat(scalar_first=True)]}, facts={"f": 1})
    assert state_changed(a, turned) and not state_changed(a, turned, rot_deg=2.0)
    assert state_key(a, 0.005, 5.0) == state_key(_state(0.002, {"f": 1}, ee_x=0.2), 0.005, 5.0)
    assert state_key(a, 0.005, 5.0) != state_key(_state(0.003, {"f": 1}), 0.005, 5.0)
    assert state_key(a, 0.005, 5.0) != state_key(_state(0.0, {"f": 1}, gripper=1.0), 0.005, 5.0)


# ---------------------------------------------------------------------------------------------------
# TMP on the MuJoCo applications with the scripted skills
# ---------------------------------------------------------------------------------------------------


def _find(app, pred, start=0):
    for seed in range(start, start + 400):
        inst = app.sample_instance(seed)
        if pred(inst.info):
            return inst
    raise AssertionError("no instance with the wanted case")


def _expert_plan(app, be, inst):
    ex = SkillExecutor(be, app, kind="expert")
    goal = inst.goal
    s, plan = be.reset(inst), []
    for _ in range(8):
        d = app.expert_decision(s, inst.goal)
        if d is None:
            return plan
        plan.append(d)
        s = ex(*d, s, goal).final_state
    raise AssertionError("the expert did not solve the instance")


@pytest.fixture(scope="module")
def assembly():
    app = make_application("assembly")
    return app, app.make_backend()


@pytest.fixture(scope="module")
def bin_sorting():
    app = make_application("bin_sorting")
    return app, app.make_backend()


def _check_tmp_solves(app, be, inst, max_depth, budget):
    expert = _expert_plan(app, be, inst)
    planner = TmpPlanner(app, be, SkillExecutor(be, app, kind="expert"), max_depth=max_depth, time_budget_s=budget)
    res = planner.run_instance(inst, 0)
    assert res.success, (res.reason, res.plan, res.info)
    # the plan is as short as the expert's and uses the same skills (a branch may differ where both work)
    assert len(res.plan) == len(expert) == res.info["plan_length"]
    assert [s for s, _ in res.plan] == [s for s, _ in expert]
    assert app.is_solved(be.observe(), inst.goal)  # the real execution, not the rollout, left it solved
    assert res.info["rollouts"] >= len(expert) and res.info["search_time_s"] > 0
    assert res.network_queries == res.branch_queries == 0
    return res


def test_tmp_finds_assembly_plan(assembly):
    app, be = assembly
    inst = _find(app, lambda i: i["case"] == "standing" and i["target"] == "peg")
    res = _check_tmp_solves(app, be, inst, max_depth=3, budget=120.0)
    assert res.steps[1].decision_time_s == 0.0 and res.steps[0].decision_time_s > 0


def test_tmp_respects_time_budget(bin_sorting):
    app, be = bin_sorting
    inst = _find(app, lambda i: i["case"].startswith("corner") and i["barcode"] == "top")  # 5 skills
    res = TmpPlanner(app, be, SkillExecutor(be, app, kind="expert"), time_budget_s=1e-3).run_instance(inst)
    s = res.info["searches"][0]
    assert not res.success and res.reason == "no_plan" and res.plan == [] and res.steps == []
    assert s["budget_exhausted"] and s["rollouts"] <= 1
    res = TmpPlanner(app, be, SkillExecutor(be, app, kind="expert"), max_rollouts=3).run_instance(inst)
    assert res.info["rollouts"] == 3 and not res.success


@pytest.mark.slow
def test_tmp_finds_bin_sorting_plan(bin_sorting):
    """Box next to a wall, barcode on a side, product B: pick_bin(wall), scan, sort (78 rollouts, ~10 s
    on an idle core)."""
    app, be = bin_sorting
    inst = _find(app, lambda i: i["case"].startswith("wall") and i["barcode"] == "side" and i["product"] == "B")
    res = _check_tmp_solves(app, be, inst, max_depth=3, budget=300.0)
    assert res.plan[0] == ("pick_bin", inst.info["case"])


@pytest.mark.slow
def test_tmp_finds_bin_sorting_plan_centre(bin_sorting):
    app, be = bin_sorting
    inst = _find(app, lambda i: i["case"] == "centre" and i["barcode"] != "top" and i["product"] == "A")
    _check_tmp_solves(app, be, inst, max_depth=3, budget=300.0)


# ---------------------------------------------------------------------------------------------------
# MAN: rule files
# ---------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("name, n", [("assembly", 12), ("bin_sorting", 13)])
def test_rule_files_load(name, n):
    app = make_application(name)
    rs = RuleSet(RULES / f"{name}.yaml", app)
    assert len(rs) == n == ManualPolicy(RULES / f"{name}.yaml", app, lambda *a: None).n_rules
    pairs = set(app.skill_branches())
    assert all((r.skill, r.branch) in pairs for r in rs.rules)
    # every (skill, branch) the expert can decide has a rule naming it
    assert {(r.skill, r.branch) for r in rs.rules} == pairs


_GOOD_RULE = """
  - name: r0
    when:
      gripper: true
      facts: {scanned: false}
      poses: [{of: box, frame: source_bin, x: [0.0, 0.1], roll: [[170, 180], [-180, -170]]}]
    then: {skill: pick_bin, branch: centre}
"""


@pytest.mark.parametrize(
    "old, new, where",
    [
        ("branch: centre", "branch: middle", r"\(r1\)\.then\.branch.*no branch 'middle'"),
        ("skill: pick_bin, branch: centre", "skill: grab", r"\(r1\)\.then\.skill.*unknown skill"),
        ("skill: pick_bin, branch: centre", "skill: pick_bin", r"\(r1\)\.then\.branch.*name one"),
        ("x: [0.0, 0.1]", "x: [0.1, 0.0]", r"poses\[0\]\.x.*lo <= hi"),
        ("x: [0.0, 0.1]", "x: [0.0]", r"poses\[0\]\.x.*interval"),
        ("roll: [[170, 180], [-180, -170]]", "pitch: [80, 100]", r"poses\[0\]\.pitch.*\[-90, 90\]"),
        ("frame: source_bin", "frame: bin", r"poses\[0\]\.frame.*unknown frame 'bin'"),
        ("of: box", "of: crate", r"poses\[0\]\.of.*unknown subject 'crate'"),
        ("x: [0.0, 0.1]", "height: [0.0, 0.1]", r"poses\[0\].*unknown fields \['height'\]"),
        ("{scanned: false}", "{scaned: false}", r"when\.facts\.scaned.*unknown fact"),
        ("gripper: true", "gripper: closed", r"when\.gripper"),
        ("when:", "if:", r": unknown fields \['if'\]"),
        ("name: r1", "name: r0", r"\.name.*duplicate name 'r0'"),
        (", x: [0.0, 0.1], roll: [[170, 180], [-180, -170]]", "", r"poses\[0\]: no bounds"),
    ],
)
def test_rule_file_errors_name_file_rule_and_field(tmp_path, old, new, where):
    app = make_application("bin_sorting")
    f = tmp_path / "bad_rules.yaml"
    second = _GOOD_RULE.replace("name: r0", "name: r1")
    assert old in second
    f.write_text("format_version: 1\napplication: bin_sorting\nrules:\n" + _GOOD_RULE + second.replace(old, new))
    with pytest.raises(GtnInputError, match=r"bad_rules\.yaml: rules\[1\]" + ".*" + where):
        RuleSet(f, app)
    # the unmodified file is valid
    f.write_text("format_version: 1\napplication: bin_sorting\nrules:\n" + _GOOD_RULE + second)
    assert len(RuleSet(f, app)) == 2


@pytest.mark.parametrize(
    "text, where",
    [
        ("rules: [a: 1", "not valid YAML"),
        ("- 1\n- 2", "top level: expected a mapping"),
        ("format_version: 2\napplication: bin_sorting\nrules: []", "format_version: expected 1"),
        ("format_version: 1\napplication: assembly\nrules: [{name: a, then: {skill: scan}}]",
         "application: rules are for"),
        ("format_version: 1\napplication: bin_sorting\nrules: []", "rules: expected a non-empty list"),
        ("format_version: 1\napplication: bin_sorting\nrule: []", r"top level: unknown fields \['rule'\]"),
    ],
)
def test_rule_file_top_level_errors(tmp_path, text, where):
    f = tmp_path / "top.yaml"
    f.write_text(text)
    with pytest.raises(GtnInputError, match=r"top\.yaml: " + where):
        RuleSet(f, make_application("bin_sorting"))
    with pytest.raises(GtnInputError, match="cannot read"):
        RuleSet(tmp_path / "missing.yaml")


def test_rule_engine_frames_euler_and_unions(tmp_path):
    """Pose conditions against an independent computation with rotation matrices."""
    f = tmp_path / "r.yaml"
    f.write_text(textwrap.dedent("""
        format_version: 1
        application: toy
        rules:
          - name: near_tool_turned
            when:
              gripper: true
              facts: {painted: [true]}
              poses:
                - {of: o, frame: tool, dist: [0.0, 0.05], yaw: [[170, 180], [-180, -170]]}
                - {of: tool, z: [0.4, 0.6]}
            then: {skill: move, branch: plus}
          - name: fallback
            then: {skill: paint, branch: default}
    """))
    rs = RuleSet(f)
    rng = np.random.default_rng(0)
    hits = 0
    for _ in range(300):
        r_tool = Rotation.random(random_state=rng)
        yaw = (rng.uniform(150, 210) + 180) % 360 - 180  # around the wrap at +-180, both sides of 170
        r_obj = r_tool * Rotation.from_euler("z", yaw, degrees=True)
        off = rng.uniform(-0.04, 0.04, 3)
        tool = np.array([0.1, 0.2, rng.uniform(0.3, 0.7)])
        obj = tool + r_tool.as_matrix() @ off
        s = State(
            ee_pose=[*tool, *r_tool.as_quat(scalar_first=True)],
            gripper=float(rng.random() < 0.8),
            objects={"o": [*obj, *r_obj.as_quat(scalar_first=True)]},
            facts={"painted": bool(rng.random() < 0.8)},
        )
        expect = (
            s.gripper > 0.5 and s.facts["painted"] and np.linalg.norm(off) <= 0.05
            and abs(yaw) >= 170 and 0.4 <= tool[2] <= 0.6
        )
        got = rs.match(s)
        assert got.name == ("near_tool_turned" if expect else "fallback")
        hits += expect
    assert 10 < hits < 290
    # a fact given as 1 must not match True (bool is an int in Python)
    s = State(ee_pose=[0, 0, 0.5, *IDENT], gripper=1.0, objects={"o": [0, 0, 0.5, 0, 0, 0, 1]}, facts={"painted": 1})
    assert rs.match(s).name == "fallback" and dict(rs.explain(s))["near_tool_turned"] == "facts.painted"


# ---------------------------------------------------------------------------------------------------
# MAN vs the expert, and physically
# ---------------------------------------------------------------------------------------------------


def _visited_states(app, be, seeds, off_nominal_rng=None):
    """States the expert passes through on ``seeds`` (and, with an rng, one random other action's
    outcome from each of them: states off the nominal path)."""
    ex = SkillExecutor(be, app, kind="expert")
    pairs, off = [], []
    cands = app.skill_branches()
    for seed in seeds:
        inst = app.sample_instance(seed)
        goal = inst.goal
        s = be.reset(inst)
        for _ in range(8):
            pairs.append((s, inst.goal))
            d = safe_truth(app, s, inst.goal)
            if not isinstance(d, tuple):
                break
            if off_nominal_rng is not None:
                alt = cands[off_nominal_rng.integers(len(cands))]
                if alt != d:
                    snap = be.save_state()
                    off.append((ex(*alt, s, goal).final_state, inst.goal))
                    be.restore_state(snap)
            s = ex(*d, s, goal).final_state
    return pairs, off


@pytest.mark.parametrize("name", ["assembly", "bin_sorting"])
def test_man_agrees_with_expert_and_solves(name, assembly, bin_sorting):
    app, be = assembly if name == "assembly" else bin_sorting
    pol = ManualPolicy(RULES / f"{name}.yaml", app, SkillExecutor(be, app, kind="expert"))
    initial = [(i.initial, i.goal) for i in (app.sample_instance(s) for s in range(1000, 1300))]
    visited, _ = _visited_states(app, be, range(4))
    rep = agreement(pol, app, initial + visited)
    print(name, "agreement", rep)
    assert rep["n"] >= 300 and rep["rate"] >= 0.9, rep
    assert rep["solved_states"] == 4  # the last visited state of each run
    # physically: the rules alone solve instances (the scripted skills execute them)
    for seed in (20, 21):
        res = pol.run_instance(app.sample_instance(seed), be, seed)
        assert res.success, (res.reason, res.plan, res.info)
        assert app.is_solved(be.observe(), app.sample_instance(seed).goal)
        assert res.network_queries == res.branch_queries == 0
        assert len(res.info["rules_fired"]) == len(res.plan) == len(res.steps)
        assert res.confident_wrong_skills == res.confident_wrong_branches == 0


def test_man_reports_where_rules_fail(assembly):
    """A lying cap turned 90 deg about its own axis (lying on another side wall): the designer's
    opening rules (written from the demonstrations' Euler angles) do not cover the held cap."""
    app, be = assembly
    inst = _find(app, lambda i: i["case"].startswith("lying") and i["target"] == "peg")
    cap = inst.initial.objects["cap"].numpy().copy()
    cap[3:] = (Rotation.from_quat(cap[3:], scalar_first=True) * Rotation.from_euler("z", 90, degrees=True)).as_quat(
        scalar_first=True
    )
    objs = dict(inst.initial.objects)
    objs["cap"] = torch.tensor(cap)
    turned = TaskInstance(
        State(inst.initial.ee_pose, inst.initial.gripper, objs, inst.initial.facts), inst.goal, inst.seed, inst.info
    )
    pol = ManualPolicy(RULES / "assembly.yaml", app, SkillExecutor(be, app, kind="expert"))
    res = pol.run_instance(turned, be)
    assert not res.success and res.reason == "no_rule" and res.plan == [("pick", "lying")]
    explain = dict(res.info["no_rule_explain"])
    assert explain["held_lying_top_opening_left"] in ("poses[0].pitch", "poses[0].yaw")
    # the expert knows what to do there
    assert safe_truth(app, be.observe(), turned.goal)[0] == "re_orient"


@pytest.mark.slow
@pytest.mark.parametrize("name", ["assembly", "bin_sorting"])
def test_man_agreement_many_states(name):
    app = make_application(name)
    be = app.make_backend()
    pol = ManualPolicy(RULES / f"{name}.yaml", app, SkillExecutor(be, app, kind="expert"))
    visited, off = _visited_states(app, be, range(40), np.random.default_rng(0))
    rep_v, rep_o = agreement(pol, app, visited), agreement(pol, app, off)
    print(name, "visited", rep_v, "off-nominal", rep_o)
    assert rep_v["rate"] >= 0.9 and not math.isnan(rep_o["rate"])
    wins = sum(pol.run_instance(app.sample_instance(s), be, s).success for s in range(100, 120))
    print(name, "MAN solved", wins, "/ 20")
    assert wins >= 16


@pytest.mark.slow
def test_man_stress_caps_turned_about_their_axis():
    """Lying caps turned by k * 90 deg about their own axis (a square cap lies on any side wall): the
    designer's held-cap opening rules miss some; every miss is a missing rule, never a wrong action."""
    app = make_application("assembly")
    be = app.make_backend()
    ex = SkillExecutor(be, app, kind="expert")
    pol = ManualPolicy(RULES / "assembly.yaml", app, ex)
    rng = np.random.default_rng(5)
    pairs = []
    for seed in range(24):
        inst = app.sample_instance(seed)
        cap = inst.initial.objects["cap"].numpy().copy()
        turn = Rotation.from_euler("z", 90 * int(rng.integers(4)), degrees=True)
        cap[3:] = (Rotation.from_quat(cap[3:], scalar_first=True) * turn).as_quat(scalar_first=True)
        objs = dict(inst.initial.objects)
        objs["cap"] = torch.tensor(cap)
        turned = TaskInstance(
            State(inst.initial.ee_pose, inst.initial.gripper, objs, inst.initial.facts), inst.goal, seed, inst.info
        )
        goal = turned.goal
        s = be.reset(turned)
        for _ in range(6):
            pairs.append((s, inst.goal))
            d = safe_truth(app, s, inst.goal)
            if not isinstance(d, tuple):
                break
            s = ex(*d, s, goal).final_state
    rep = agreement(pol, app, pairs)
    print("assembly, turned caps", rep)
    assert rep["no_rule"] == rep["n"] - rep["agree"]
    assert all(k.startswith("re_orient/") and k.endswith("-> none") for k in rep["disagreements"])


def test_bootstrap_teaches_a_planned_solution_and_the_robot_repeats_it(assembly, tmp_path):
    """A standing cap bound for the peg: the TMP search's plan is executed for real, its decisions are taught
    (journaled after the problem's line, as not human), the SkillExecutor's phases keep them out of the
    learning phase's figures, and frozen, with nobody to ask, the robot solves the problem in the simulator."""
    from gtn_torch.baselines.bootstrap import bootstrap_from_planner, problems_done
    from gtn_torch.coordination import CoordinatorConfig, SimulatedOperator
    from gtn_torch.coordination.gtn import START, STOP
    from gtn_torch.coordination.journal import read_journal
    from gtn_torch.features import EdgeFeature, RelativeFrameChain
    from gtn_torch.pipeline import build_coordinator
    from gtn_torch.selectors import LogisticSelector

    app, be = assembly
    inst = _find(app, lambda i: i["case"] == "standing" and i["target"] == "peg")
    execute = SkillExecutor(be, app, kind="expert")
    coord = build_coordinator(
        app, [], execute, SimulatedOperator(app), RelativeFrameChain(app.skills, facts=app.fact_schema),
        EdgeFeature.for_skills(app.skills, facts=app.fact_schema), lambda spec: LogisticSelector(spec.branches),
        journal_dir=tmp_path,
    )
    planner = TmpPlanner(app, be, execute, max_depth=3, time_budget_s=120.0)
    seen = []
    [problem] = bootstrap_from_planner(coord, planner, [inst], on_problem=seen.append)
    expert = _expert_plan(app, be, inst)
    # the plan uses the expert's skills (a branch may differ where both work: a top grasp holds a standing cap too)
    assert problem.solved and seen == [problem] and problem.rollouts >= len(expert)
    assert [s for s, _ in problem.plan] == [s for s, _ in expert] == ["pick", "attach"]
    assert problem.samples == len(expert) + 1 + 1  # two edges, one pick branch, stop
    assert set(coord.gtn.edge_list()) == {(START, "pick"), ("pick", "attach"), ("attach", STOP)}
    assert coord.branch_selectors["pick"].y == [problem.plan[0][1]]
    lines = read_journal(tmp_path / "journal.jsonl")
    assert lines[0]["kind"] == "bootstrap_problem" and not any(r["human"] for r in lines)
    assert [r["kind"] for r in lines[1:]] == ["skill", "branch", "skill", "stop"]
    assert problems_done(tmp_path / "journal.jsonl") == [problem]
    assert {r["phase"] for r in execute.records} == {"search", "bootstrap"} and execute.phase == "train"
    coord.config = CoordinatorConfig(frozen=True, autonomous=True)
    r = coord.run_episode(be.reset(inst), inst.goal)
    assert r.success and r.plan == problem.plan and r.would_ask_network == r.would_ask_branch == 0
