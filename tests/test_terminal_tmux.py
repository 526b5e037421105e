"""The terminal operator in a real terminal: the main job under tmux, answered with send-keys.

Drives ``python experiments/run.py operator=terminal ...`` (scripted skills, one learning episode),
reads the screen with capture-pane, asks for help, answers one question by number, then quits and
checks that the answer is in the journal (what a resumed run replays).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(shutil.which("tmux") is None, reason="tmux is not installed"),
]


def wait_for(sock: str, text: str, timeout: float = 240.0, count: int = 1) -> str:
    end = time.monotonic() + timeout
    screen = ""
    while time.monotonic() < end:
        now = subprocess.run(
            ["tmux", "-L", sock, "capture-pane", "-p", "-t", "op", "-S", "-400"],
            capture_output=True, text=True, check=False,
        ).stdout
        screen = now or screen  # once the session has ended, report its last screen
        if screen.count(text) >= count:
            return screen
        time.sleep(0.5)
    raise AssertionError(f"{text!r} did not appear on the screen; it shows:\n{screen[-3000:]}")


def keys(sock: str, *k: str) -> None:
    subprocess.run(["tmux", "-L", sock, "send-keys", "-t", "op", *k], check=True)


def test_terminal_operator_in_tmux(tmp_path, demo_cache):
    sock = f"gtn-test-{os.getpid()}"
    run_dir = tmp_path / "run"
    cmd = (
        f"cd {ROOT} && PYTHONPATH={ROOT} GTN_CACHE={demo_cache} {sys.executable} experiments/run.py "
        f"operator=terminal skills.executor=expert loop.n_train=1 loop.n_test=1 "
        f"loop.progress=false hydra.run.dir={run_dir}; echo RUN-EXITED; sleep 30"
    )
    subprocess.run(["tmux", "-L", sock, "new-session", "-d", "-s", "op", "-x", "200", "-y", "60", cmd], check=True)
    try:
        screen = wait_for(sock, "answer (")
        assert "[learning | episode 0, step 0] Which skill next" in screen
        assert " 1. pick_bin" in screen and " 7. stop" in screen  # stable numbers: the skill order
        keys(sock, "?", "Enter")
        screen = wait_for(sock, "quit stops here")
        assert "resume" in screen
        keys(sock, "1", "Enter")
        screen = wait_for(sock, "answer (", count=3)  # help re-prompt, then the next question
        assert "step 1]" in screen or "Which branch of 'pick_bin'" in screen
        keys(sock, "quit", "Enter")
        screen = wait_for(sock, "RUN-EXITED")
        assert "every answer so far is in the journal" in screen
    finally:
        subprocess.run(["tmux", "-L", sock, "kill-server"], check=False)
    answers = [json.loads(line) for line in (run_dir / "journal" / "journal.jsonl").read_text().splitlines()]
    human = [a for a in answers if a.get("human")]
    assert human and human[0]["kind"] == "skill" and human[0]["answer"] == "pick_bin"
