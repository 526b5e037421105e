"""Operators: terminal dialogue through StringIO, simulated / noisy / corrective, replay."""

from __future__ import annotations

import io

import pytest
from test_coordinator import ToyApp, make_coordinator

from gtn_torch.coordination import (
    STOP,
    CorrectiveOperator,
    Journal,
    NoisyOperator,
    OperatorAborted,
    ReplayOperator,
    SimulatedOperator,
    TerminalOperator,
    read_journal,
)
from gtn_torch.errors import GtnInputError

APP = ToyApp()
INST = APP.sample_instance(0)


def terminal(answers: str, **kw) -> tuple[TerminalOperator, io.StringIO]:
    out = io.StringIO()
    return TerminalOperator(APP.skills, io.StringIO(answers), out, **kw), out


CANDS = {"drop": 0.3, "attach": 0.6}


def option_lines(text: str) -> list[str]:
    return [ln.strip() for ln in text.splitlines() if ln.strip()[:3].strip(". ").isdigit()]


def test_terminal_enter_takes_the_suggestion_and_shows_the_summary():
    op, out = terminal("\n")
    assert op.choose_skill(INST.initial, INST.goal, CANDS) == "attach"
    text = out.getvalue()
    assert "Which skill next?" in text and "cap" in text and "standing=" in text
    # stable numbers: the application's skill order, then stop (not sorted by probability)
    lines = option_lines(text)
    assert [ln.split()[1] for ln in lines] == [*APP.skills, STOP]
    assert "<- suggestion" in lines[[*APP.skills].index("attach")]


def test_terminal_option_numbers_do_not_change_between_prompts():
    listings = []
    for cands in (CANDS, {"pick": 0.9, "drop": 0.05}, {}):
        op, out = terminal("\n" if cands else "1\n")
        op.choose_skill(INST.initial, INST.goal, cands)
        listings.append([ln.split()[:2] for ln in option_lines(out.getvalue())])
    assert listings[0] == listings[1] == listings[2]


def test_terminal_numbers_names_typos_help_case():
    op, out = terminal("pik\n9\n?\n3\n")
    assert op.choose_skill(INST.initial, INST.goal, CANDS) == [*APP.skills, STOP][2]  # option 3
    text = out.getvalue()
    assert "unknown answer 'pik'; did you mean 'pick'?" in text
    assert "no option number 9: choose 1..5" in text
    assert "options:" in text and "quit stops here" in text and "resume" in text
    op, _ = terminal("  DROP \n")
    assert op.choose_skill(INST.initial, INST.goal, CANDS) == "drop"


def test_terminal_branch_and_no_suggestion():
    op, out = terminal("\nright\n")
    assert op.choose_branch("pick", INST.initial, INST.goal, {}) == "right"
    assert "there is no suggestion here" in out.getvalue()
    op, _ = terminal("1\n")  # option 1 is the skill's first branch, whatever the probabilities
    first = APP.skills["pick"].branches[0]
    assert op.choose_branch("pick", INST.initial, INST.goal, {"right": 0.4, "left": 0.6}) == first


def test_terminal_eof_and_quit_abort_cleanly():
    op, out = terminal("pik\n")  # a typo, then the input ends
    with pytest.raises(OperatorAborted, match="EOF"):
        op.choose_skill(INST.initial, INST.goal, CANDS)
    assert "end of input" in out.getvalue()
    op, _ = terminal("quit\n")
    with pytest.raises(OperatorAborted, match="quit"):
        op.choose_skill(INST.initial, INST.goal, CANDS)
    op, _ = terminal("x\n" * 5, max_attempts=3)
    with pytest.raises(OperatorAborted, match="3 attempts"):
        op.choose_skill(INST.initial, INST.goal, CANDS)


def test_terminal_branch_question_can_name_another_skill():
    """One prompt: a branch answers the question (kept for the coordinator's choose_branch, not asked
    twice), a skill's name says the robot's skill is wrong; option numbers run branches, then skills."""
    op, out = terminal("right\n")
    assert op.reject_skill("pick", INST.initial, INST.goal, {"left": 0.5, "right": 0.5}) is None
    assert op.choose_branch("pick", INST.initial, INST.goal, {}) == "right"
    assert out.getvalue().count("Which branch of 'pick'?") == 1 and "if 'pick' is wrong" in out.getvalue()
    listing = [ln.split()[1] for ln in option_lines(out.getvalue())]
    assert listing == ["left", "right", *(k for k in APP.skills if k != "pick"), STOP]
    op, _ = terminal("drop\nleft\n")
    assert op.reject_skill("pick", INST.initial, INST.goal, {"left": 0.5, "right": 0.5}) == "drop"
    assert op.choose_branch("pick", INST.initial, INST.goal, {}) == "left"  # nothing pending: asked


def test_terminal_correction_channel():
    op, _ = terminal("\n")  # Enter keeps the confident decision
    assert op.correct("skill", INST.initial, INST.goal, "attach", CANDS) is None
    op, out = terminal("drop\n", confirm_confident=True)
    assert op.correct("skill", INST.initial, INST.goal, "attach", CANDS) == "drop"
    assert "The network chose skill 'attach'" in out.getvalue()
    op, _ = terminal("\n", confirm_confident=True)
    assert (
        op.correct("branch", INST.initial, INST.goal, "left", {"left": 0.9, "right": 0.1}, skill="pick")
        is None
    )


def test_simulated_noisy_corrective():
    sim = SimulatedOperator(APP)
    truth = APP.expert_decision(INST.initial, INST.goal)
    assert sim.choose_skill(INST.initial, INST.goal, {}) == truth[0]
    assert sim.choose_branch("pick", INST.initial, INST.goal, {}) == truth[1]
    assert sim.choose_branch("drop", INST.initial, INST.goal, {}) == "default"  # not the expert's skill
    assert sim.correct("skill", INST.initial, INST.goal, "drop", {}) is None  # no correction channel
    noisy = NoisyOperator(APP, epsilon=1.0, rng=0)
    answers = {noisy.choose_skill(INST.initial, INST.goal, {}) for _ in range(50)}
    assert truth[0] not in answers and answers <= {*APP.skills, STOP} and noisy.wrong_answers == 50
    assert NoisyOperator(APP, epsilon=0.0, rng=0).choose_skill(INST.initial, INST.goal, {}) == truth[0]
    with pytest.raises(GtnInputError, match="epsilon"):
        NoisyOperator(APP, epsilon=1.5)
    corr = CorrectiveOperator(APP)
    assert corr.correct("skill", INST.initial, INST.goal, "drop", {}) == truth[0]
    assert corr.correct("skill", INST.initial, INST.goal, truth[0], {}) is None
    wrong = "left" if truth[1] == "right" else "right"
    assert corr.correct("branch", INST.initial, INST.goal, wrong, {}, skill="pick") == truth[1]
    assert corr.correct("branch", INST.initial, INST.goal, "default", {}, skill="drop") is None


def test_replay_operator_reproduces_a_journaled_session(tmp_path):
    live_dir, replay_dir = tmp_path / "live", tmp_path / "replay"
    with Journal(live_dir) as j:
        live = make_coordinator(APP, CorrectiveOperator(APP), journal=j)
        live_results = [live.run_instance(APP.sample_instance(s)) for s in range(6)]
    replay_op = ReplayOperator(live_dir / "journal.jsonl")
    with Journal(replay_dir) as j:
        rep = make_coordinator(APP, replay_op, journal=j)
        rep_results = [rep.run_instance(APP.sample_instance(s)) for s in range(6)]
    assert replay_op.remaining() == 0
    assert [r.plan for r in rep_results] == [r.plan for r in live_results]
    assert [r.human_inputs for r in rep_results] == [r.human_inputs for r in live_results]
    for k, sel in live.gtn.selectors.items():
        assert rep.gtn.selectors[k].y == sel.y
    strip = [{k: v for k, v in r.items() if k != "time"} for r in read_journal(live_dir / "journal.jsonl")]
    again = [{k: v for k, v in r.items() if k != "time"} for r in read_journal(replay_dir / "journal.jsonl")]
    assert strip == again
    # out of answers -> abort (or a fallback)
    with pytest.raises(OperatorAborted, match="no more journal answers"):
        replay_op.choose_skill(INST.initial, INST.goal, {})
    fb = ReplayOperator(live_dir / "journal.jsonl", fallback=SimulatedOperator(APP))
    fb.pos = len(fb.lines)
    assert fb.choose_skill(INST.initial, INST.goal, {}) == APP.expert_decision(INST.initial, INST.goal)[0]
    # a kind mismatch names the line
    mismatch = ReplayOperator(live_dir / "journal.jsonl")
    with pytest.raises(GtnInputError, match="journal answer 0 is of kind 'skill'"):
        mismatch.choose_branch("pick", INST.initial, INST.goal, {})


def test_terminal_says_phase_node_and_why_it_asks():
    op, out = terminal("\n")
    op.notify("phase", phase="learning", n_episodes=3)
    op.on_step(0, 1)
    op.notify("query", phase="learning", episode=0, step=1, kind="skill", node="pick", reason="low_confidence",
              candidates=CANDS, bound=0.8, explanation=None, state=INST.initial, goal=INST.goal)
    op.choose_skill(INST.initial, INST.goal, CANDS)
    text = out.getvalue()
    assert "LEARNING PHASE: 3 problems" in text
    assert "[learning | episode 0, step 1] Which skill next after pick?" in text
    assert "why I ask: not confident: the best candidate's p=0.60 is not above the bound 0.80" in text
    op.notify("phase", phase="test", n_episodes=2)
    op.on_step(0, 0)
    op.notify("decision", phase="test", episode=0, step=0, kind="skill", node="start", reason="confident",
              candidates={"pick": 0.97}, bound=0.8, choice="pick", confidence=0.97)
    op.notify("decision", phase="test", episode=0, step=0, kind="branch", skill="pick", reason="confident",
              candidates={"left": 0.91, "right": 0.09}, bound=0.8, choice="left", confidence=0.91)
    op.notify("decision", phase="test", episode=0, step=1, kind="skill", node="pick", reason="low_confidence",
              candidates={"drop": 0.55, "attach": 0.45}, bound=0.8, choice="drop", confidence=0.55)
    assert "robot: at pick -> skill drop (p=0.55, would have asked: low confidence)" in out.getvalue()
    op.notify("outcome", phase="test", episode=0, step=0, skill="pick", branch="left", aborted=False,
              effect_reached=False)
    op.notify("episode_end", phase="test", episode=0, success=True, reason="solved", n_steps=3)
    text = out.getvalue()
    assert "TEST PHASE: 2 new problems" in text
    assert "robot: at start -> skill pick (p=0.97, confident)" in text
    assert "robot: branch of pick -> left (p=0.91, confident)" in text
    assert "ran pick/left: effect NOT reached" in text
    assert "test episode 0: SOLVED after 3 skills" in text


def test_terminal_override_of_a_confident_suggestion_is_reported():
    cands = {"attach": 0.95, "drop": 0.05}
    for answer, overridden in (("drop\n", True), ("\n", False), ("attach\n", False)):
        op, out = terminal(answer)
        op.notify("query", kind="skill", node="pick", reason="novel", candidates=cands, bound=0.8, phase="learning")
        got = op.choose_skill(INST.initial, INST.goal, cands)
        assert got == answer.strip() or (answer == "\n" and got == "attach")
        assert op.last_override is overridden and len(op.overrides) == int(overridden)
        assert ("a correction" in out.getvalue()) is overridden
        assert "unlike every example" in out.getvalue()
    # below the bound a different answer is an ordinary answer, not an override
    op, _ = terminal("drop\n")
    op.notify("query", kind="skill", node="pick", reason="low_confidence", candidates=CANDS, bound=0.8)
    assert op.choose_skill(INST.initial, INST.goal, CANDS) == "drop" and not op.overrides


def test_terminal_long_names_keep_their_columns():
    from gtn_torch.skills.spec import SkillSpec

    skills = {"a_very_long_skill_name": SkillSpec("a_very_long_skill_name", ("cap",)), "go": SkillSpec("go", ("cap",))}
    out = io.StringIO()
    op = TerminalOperator(skills, io.StringIO("\n"), out)
    op.choose_skill(INST.initial, INST.goal, {"go": 0.5, "a_very_long_skill_name": 0.5})
    lines = option_lines(out.getvalue())
    cols = {ln.index("p=") for ln in lines}
    assert len(cols) == 1 and all(ln.split()[1] + " " in ln for ln in lines)


def test_terminal_with_an_application_describes_in_words_and_explains_in_help():
    from gtn_torch.backends.mujoco.apps.bin_sorting import BinSorting, pick_branch, wall_distances

    app = BinSorting()
    seen = set()
    for seed in range(40):
        inst = app.sample_instance(seed)
        lines = app.describe(inst.initial, inst.goal)
        skill, branch = app.expert_decision(inst.initial, inst.goal)
        box, src = inst.initial.object_pose("box").numpy(), inst.initial.object_pose("source_bin").numpy()
        text = " | ".join(lines)
        # the named region agrees with the expert's decision rules (an independent classification)
        if skill == "press_shift":
            c = branch[-2:]
            assert f"({'+' if c[0] == 'p' else '-'}x, {'+' if c[1] == 'p' else '-'}y) corner" in text
        elif pick_branch(box, src) == "centre":
            assert "centre region" in text
        else:
            wall = pick_branch(box, src)[-2:]
            assert f"near the {'+' if wall[1] == 'p' else '-'}{wall[0]} wall" in text
            assert f"{100 * wall_distances(box, src)[wall]:.1f}" in text
        face = inst.initial.facts["barcode_face"]
        assert {"top": "barcode up", "bottom": "barcode down", "side": "barcode on a side"}[face] in text
        seen.add(skill)
    assert seen == {"press_shift", "pick_bin"}
    out = io.StringIO()
    op = TerminalOperator(app.skills, io.StringIO("?\n2\n"), out, application=app)
    inst = app.sample_instance(0)
    assert op.choose_branch("pick_bin", inst.initial, inst.goal, {}) == app.skills["pick_bin"].branches[1]
    text = out.getvalue()
    assert "pos (" not in text and "- box: in the source bin" in text
    assert "the box is near the -x wall: the tool tilts away from it" in text


def test_assembly_describe_names_orientation_and_boundary():
    from gtn_torch.backends.mujoco.apps.assembly import Assembly

    app = Assembly()
    for seed in range(30):
        inst = app.sample_instance(seed)
        text = " | ".join(app.describe(inst.initial, inst.goal))
        case = inst.info["case"]
        expected = {"lying_left": "opening toward +y", "lying_right": "opening toward -y",
                    "standing_boundary": "at the boundary", "standing": "cap standing"}[case]
        assert expected in text, (case, text)
        assert ("inspection ok" in text) is bool(inst.initial.facts["inspection_ok"])


def test_replay_refuses_a_missing_file(tmp_path):
    with pytest.raises(GtnInputError, match="nothing.jsonl: no journal file"):
        ReplayOperator(tmp_path / "nothing.jsonl")
