"""The paper's system end to end, small: demonstrations recorded in MuJoCo, skills learned by EM, Alg. 1
with the simulated operator, then an autonomous test phase (nobody answers). Bounds have a margin below
what this setting measured on its tuning seed (autonomous success 0.6, 12 confident-but-wrong decisions
in 10 problems, skill success 0.65): a regression of the method, not noise, breaks them."""

from __future__ import annotations

from test_main_job import main_job, make_cfg


def test_learned_skills_and_coordination_work_autonomously(tmp_path, demo_cache):
    cfg = make_cfg(
        tmp_path,
        demo_cache,
        ["task=assembly", "seed=1", "loop.n_train=12", "loop.n_test=10", "loop.figure_every=0"],
    )
    summary = main_job.run(cfg)
    assert summary["executor"] == "learned" and summary["test_mode"] == "autonomous"
    assert summary["n_test"] == 10 and summary["test_assisted_success"] != summary["test_assisted_success"]  # NaN
    assert summary["test_autonomous_success"] >= 0.3
    assert summary["test_confident_wrong"] <= 20
    assert summary["test_skill_success"] >= 0.4
    blocks = summary["blocks"]
    first, last = blocks[0], blocks[-1]
    assert first["inputs_network"] + first["inputs_branch"] > last["inputs_network"] + last["inputs_branch"]
