"""Journal and checkpoints: fsynced lines, torn tails, atomic checkpoints, resume after SIGKILL."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from test_coordinator import ToyApp, make_coordinator

from gtn_torch.coordination import Journal, SimulatedOperator, read_journal, resume
from gtn_torch.errors import GtnInputError, ModelFormatError

TESTS = Path(__file__).parent
N_EPISODES = 12

CHILD = f"""
import sys, time
sys.path.insert(0, {str(TESTS)!r})
from test_coordinator import ToyApp, make_coordinator
from gtn_torch.coordination import Journal, SimulatedOperator
app = ToyApp()
slow = lambda skill, branch, state, goal=None: (time.sleep(0.1), app.execute(skill, branch, state))[1]
coord = make_coordinator(app, SimulatedOperator(app), journal=Journal(sys.argv[1]))
coord.execute_skill = slow
for seed in range({N_EPISODES}):
    coord.run_instance(app.sample_instance(seed), episode=seed)
print("done")
"""


def test_append_read_and_torn_tail(tmp_path):
    with Journal(tmp_path) as j:
        assert j.append({"kind": "skill", "answer": "pick", "features": torch.tensor([1.5, 2.0])}) == 0
        j.append({"kind": "branch", "answer": "left"})
    path = tmp_path / "journal.jsonl"
    lines = read_journal(path)
    assert [r["seq"] for r in lines] == [0, 1] and lines[0]["features"] == [1.5, 2.0] and "time" in lines[0]
    with open(path, "a") as fh:
        fh.write('{"kind": "skill", "ans')  # a crash mid-write
    assert len(read_journal(path)) == 2
    with Journal(tmp_path) as j:  # reopening drops the torn tail and continues the numbering
        assert j.n_lines == 2
        assert j.append({"kind": "skill"}) == 2
    assert [r["seq"] for r in read_journal(path)] == [0, 1, 2]
    path.write_text('{"a": 1}\nnot json\n{"b": 2}\n')
    with pytest.raises(ModelFormatError, match="line 2"):
        read_journal(path)


def test_checkpoint_is_atomic_and_resume_rebuilds_in_process_state(tmp_path):
    app = ToyApp()
    with Journal(tmp_path) as j:
        coord = make_coordinator(app, SimulatedOperator(app), journal=j)
        assert (tmp_path / "checkpoint.json").exists()  # written at start
        for seed in range(5):
            coord.run_instance(app.sample_instance(seed))
    assert not [p for p in os.listdir(tmp_path) if ".tmp" in p]
    ckpt = json.loads((tmp_path / "checkpoint.json").read_text())
    assert ckpt["journal_lines"] == len(read_journal(tmp_path / "journal.jsonl"))
    state = resume(tmp_path)
    assert state.replayed == 0 and state.episodes_completed == [0, 1, 2, 3, 4]
    _assert_same_selectors(state.gtn.selectors, coord.gtn.selectors)
    _assert_same_selectors(state.branch_selectors, coord.branch_selectors)
    state.journal.close()
    with pytest.raises(GtnInputError, match="does not exist"):
        resume(tmp_path / "nothing")


def _assert_same_selectors(a, b, prefix_only=False):
    assert set(a) <= set(b) if prefix_only else set(a) == set(b)
    for k, sa in a.items():
        sb = b[k]
        n = sa.n_samples
        assert sa.y == sb.y[:n] if prefix_only else sa.y == sb.y, k
        torch.testing.assert_close(sa.X, sb.X[:n], rtol=0, atol=0)


def test_sigkill_mid_run_then_resume_loses_nothing(tmp_path):
    app = ToyApp()
    killed_dir = tmp_path / "killed"
    proc = subprocess.Popen(
        [sys.executable, "-c", CHILD, str(killed_dir)],
        env={**os.environ, "OMP_NUM_THREADS": "1"},
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    journal = killed_dir / "journal.jsonl"
    deadline = time.monotonic() + 120
    try:
        # kill in the middle of an episode: right after an answer, which a 100 ms skill execution follows
        # (after a "stop" line the episode_end line follows at once: killing there is a race)
        while time.monotonic() < deadline:
            lines = read_journal(journal) if journal.exists() else []
            ends = [r for r in lines if r["kind"] == "episode_end"]
            if len(ends) >= 3 and lines[-1]["kind"] in ("skill", "branch"):
                break
            assert proc.poll() is None, proc.stderr.read().decode()
            time.sleep(0.005)
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait(timeout=30)
    assert proc.returncode == -signal.SIGKILL
    lines = read_journal(journal)
    learned = [r for r in lines if r.get("learn")]
    assert learned and lines[-1]["kind"] != "episode_end"

    state = resume(killed_dir)
    ckpt_lines = json.loads((killed_dir / "checkpoint.json").read_text())["journal_lines"]
    assert state.replayed == len(lines) - ckpt_lines > 0  # some answers came only from the journal

    # an uninterrupted run of the same episodes: the resumed data is exactly its prefix
    full = make_coordinator(app, SimulatedOperator(app))
    for seed in range(N_EPISODES):
        full.run_instance(app.sample_instance(seed), episode=seed)
    _assert_same_selectors(state.gtn.selectors, full.gtn.selectors, prefix_only=True)
    _assert_same_selectors(state.branch_selectors, full.branch_selectors, prefix_only=True)
    # nothing taught is lost: every journaled answer is in the rebuilt selectors
    demos = sum(s.n_samples for s in make_coordinator(app, SimulatedOperator(app)).branch_selectors.values())
    n_resumed = sum(s.n_samples for s in state.gtn.selectors.values()) + sum(
        s.n_samples for s in state.branch_selectors.values()
    )
    assert n_resumed == demos + len(learned)
    # and the rebuilt fits equal fresh fits on the same data
    inst = app.sample_instance(500)
    for node, sel in state.gtn.selectors.items():
        probs, h = state.gtn.edge_probabilities(node, inst.initial, inst.goal)
        fresh = type(sel)(**sel.hyperparameters()).fit(sel.X, sel.y)
        torch.testing.assert_close(sel.predict_proba(h), fresh.predict_proba(h), rtol=0, atol=1e-8)

    # continue where it stopped: the interrupted episode runs again, later ones follow
    coord = make_coordinator(app, SimulatedOperator(app), journal=state.journal)
    coord.gtn, coord.branch_selectors = state.gtn, state.branch_selectors
    todo = [e for e in range(N_EPISODES) if e not in state.episodes_completed]
    assert todo[0] == len(state.episodes_completed)
    for e in todo:
        coord.run_instance(app.sample_instance(e), episode=e)
    state.journal.close()
    ends = [r["episode"] for r in read_journal(journal) if r["kind"] == "episode_end"]
    assert sorted(ends) == list(range(N_EPISODES))


def test_one_process_may_reopen_its_journal_and_closing_frees_it_for_another(tmp_path):
    """The lock keeps other processes out, not this one (a journal, then a resume of it); the last close drops it."""
    probe = (
        "import sys\nfrom gtn_torch.coordination import Journal\n"
        "try:\n    Journal(sys.argv[1]).close(); print('free')\nexcept Exception as e:\n    print(type(e).__name__)\n"
    )

    def other_process_sees() -> str:
        env = {**os.environ, "PYTHONPATH": str(TESTS.parent)}
        out = subprocess.run([sys.executable, "-c", probe, str(tmp_path)], capture_output=True, env=env, timeout=120)
        return out.stdout.decode().strip()

    first = Journal(tmp_path)
    second = Journal(tmp_path)  # same process: allowed
    first.close()
    second.close()
    assert other_process_sees() == "free"  # (held, it is refused: see test_bad_inputs' kill tests)
