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


def test_terminal_enter_takes_the_suggestion_and_shows_the_summary():
    op, out = terminal("\n")
    assert op.choose_skill(INST.initial, INST.goal, CANDS) == "attach"
    text = out.getvalue()
    assert "Which skill next?" in text and "cap" in text and "standing=" in text
    # candidates first by probability, then every other option, numbered
    lines = [ln.strip() for ln in text.splitlines() if ln.strip()[:3].strip(". ").isdigit()]
    assert [ln.split()[1] for ln in lines] == ["attach", "drop", "pick", "re_orient", STOP]
    assert "<- suggestion" in lines[0]


def test_terminal_numbers_names_typos_help_case():
    op, out = terminal("pik\n9\n?\n3\n")
    assert op.choose_skill(INST.initial, INST.goal, CANDS) == "pick"  # option 3
    text = out.getvalue()
    assert "unknown answer 'pik'; did you mean 'pick'?" in text
    assert "no option number 9: choose 1..5" in text
    assert "options: attach, drop, pick, re_orient, stop" in text
    op, _ = terminal("  DROP \n")
    assert op.choose_skill(INST.initial, INST.goal, CANDS) == "drop"


def test_terminal_branch_and_no_suggestion():
    op, out = terminal("\nright\n")
    assert op.choose_branch("pick", INST.initial, INST.goal, {}) == "right"
    assert "there is no suggestion here" in out.getvalue()
    op, _ = terminal("1\n")
    assert op.choose_branch("pick", INST.initial, INST.goal, {"right": 0.4, "left": 0.6}) == "left"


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
