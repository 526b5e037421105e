"""The main job end to end (Hydra compose API, small settings) and its TensorBoard output."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "experiments"))

import run as main_job  # noqa: E402


def make_cfg(tmp_path: Path, cache: Path, overrides: list[str]):
    with initialize_config_dir(config_dir=str(ROOT / "configs"), version_base="1.3"):
        cfg = compose(
            "run",
            overrides=[
                f"out_dir={tmp_path}",
                f"skills.cache_dir={cache}",
                f"logger.root_dir={tmp_path}/tb",
                "loop.progress=false",
                *overrides,
            ],
        )
    return cfg


@pytest.mark.parametrize("method", ["gtn", "ful", "tph", "tmp", "man"])
@pytest.mark.parametrize("task", ["assembly", "bin_sorting"])
def test_every_method_is_a_config_swap(tmp_path, task, method):
    cfg = make_cfg(tmp_path, tmp_path, [f"task={task}", f"method={method}"])
    assert cfg.method.name == method
    feature_target = cfg.features.branch._target_
    selector_target = cfg.selector.branch._target_
    assert feature_target.endswith("full_state") == (method == "ful")
    assert selector_target.endswith("precondition_selector_factory") == (method == "tph")
    OmegaConf.to_container(cfg.task, resolve=True)
    gtn = make_cfg(tmp_path, tmp_path, [f"task={task}", "method=gtn"])
    if method in ("ful", "tph"):  # an ablation changes one thing: edge selectors, bounds and novelty stay GTN's
        assert cfg.selector.edge == gtn.selector.edge and cfg.coordinator == gtn.coordinator
    assert cfg.skills.demo_seed == cfg.seed  # each seed records its own demonstrations


def event_tags(logdir: str) -> dict[str, list]:
    acc = EventAccumulator(logdir, size_guidance={"scalars": 0, "tensors": 0, "images": 0})
    acc.Reload()
    return {"scalars": acc.Tags()["scalars"], "images": acc.Tags()["images"], "tensors": acc.Tags()["tensors"]}


def test_end_to_end_bin_sorting_queries_fall_and_dashboard_is_written(tmp_path, demo_cache):
    """Coordination on the physical cell with the scripted skills (the oracle-skill ablation)."""
    cfg = make_cfg(
        tmp_path,
        demo_cache,
        [
            "task=bin_sorting",
            "skills.executor=expert",
            "skills.demos_per_branch=1",
            "loop.n_train=10",
            "loop.n_test=3",
            "loop.n_ood=2",
            "loop.figure_every=5",
        ],
    )
    summary = main_job.run(cfg)
    # the out-of-distribution phase ran on its own problems, from the cell's widened distribution
    records = [json.loads(line) for line in (tmp_path / "episodes.jsonl").read_text().splitlines()]
    assert [r["phase"] for r in records].count("ood") == summary["ood_n_test"] == 2
    assert 0.0 <= summary["ood_autonomous_success"] <= 1.0 and summary["ood_skill_executions"] > 0
    from gtn_torch.backends.mujoco.apps import make_application

    app = make_application("bin_sorting")
    ood = make_application("bin_sorting", {**app.params, **app.ood_params()})
    assert app.ood_params() and ood.params != app.params
    first, second = summary["blocks"][0], summary["blocks"][1]
    assert first["inputs_network"] + first["inputs_branch"] > second["inputs_network"] + second["inputs_branch"]
    assert summary["train_task_success"] >= 0.9
    tags = event_tags(summary["logdir"])
    for tag in (
        "train/inputs_network",
        "train/inputs_branch",
        "train/lowest_confidence",
        "train/success",
        "time/decision_ms",
        "test/success",
        "test/autonomous_success",
    ):
        assert tag in tags["scalars"], tag
    assert "network/figure" in tags["images"] and "selectors/branch_regions" in tags["images"]
    assert (tmp_path / "journal" / "journal.jsonl").exists()
    assert (tmp_path / "inputs_per_block.png").stat().st_size > 1000
    assert json.loads((tmp_path / "summary.json").read_text())["human_inputs"] == summary["human_inputs"]
    # the per-decision breakdown adds up to the coordinator's own counts
    from gtn_torch.reporting import decision_breakdown, load_episodes

    counts = decision_breakdown(load_episodes(tmp_path / "episodes.jsonl"))

    def total(phase, *fields):
        return sum(c[f] for (ph, _, _), c in counts.items() if ph == phase for f in fields)

    assert total("train", "asked", "corrected") == summary["human_inputs"]
    assert total("train", "confident_wrong") == summary["train_confident_wrong"]
    for phase in ("test", "ood"):
        assert total(phase, "would_ask") == summary[f"{phase}_would_ask"]
        assert total(phase, "confident_wrong") == summary[f"{phase}_confident_wrong"]
    import decisions  # experiments/decisions.py

    table = decisions.tables([tmp_path])
    assert "### bin_sorting, GTN: 1 runs" in table and "| edge at start |" in table


def test_end_to_end_assembly_with_learned_skills_runs(tmp_path, demo_cache):
    """The paper's system on the other cell: learned skills executed physically, a short run."""
    cfg = make_cfg(
        tmp_path,
        demo_cache,
        ["task=assembly", "skills.demos_per_branch=1", "loop.n_train=3", "loop.n_test=1", "loop.figure_every=0"],
    )
    summary = main_job.run(cfg)
    assert summary["human_inputs"] > 0  # an empty network must ask
    assert (tmp_path / "skills" / "library.json").exists()
    for key in ("human_inputs", "human_inputs_last5", "test_autonomous_success", "test_would_ask",
                "test_confident_wrong", "decision_ms", "refit_ms_median", "refit_ms_max", "demo_seed", "logdir"):
        assert key in summary
    assert "test_task_success" not in summary  # success with a human's help is never called task success


def test_custom_training_script_uses_modules_without_hydra(demo_cache, capsys):
    import custom_training

    results = custom_training.main(
        [
            "--task",
            "bin_sorting",
            "--episodes",
            "2",
            "--demos-per-branch",
            "1",
            "--cache",
            str(demo_cache),
            "--executor",
            "expert",
        ]
    )
    assert len(results) == 2 and all(r.success for r in results)
    assert results[0].network_queries > 0  # an empty network asks
    assert "digraph" in capsys.readouterr().out


def _kill_when_then_resume(command: list[str], journal: Path, ready) -> tuple[list[dict], list[dict]]:
    """Start the main job, SIGKILL it once ``ready(journal lines)`` holds, run it again to the end; the journal's
    lines before and after the resume."""
    import os
    import signal
    import subprocess
    import time

    from gtn_torch.coordination.journal import read_journal

    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    child = subprocess.Popen(command, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 240
    while time.monotonic() < deadline and child.poll() is None:
        if ready(read_journal(journal) if journal.exists() else []):
            break
        time.sleep(0.05)
    assert child.poll() is None, "the job ended before it could be killed"
    child.send_signal(signal.SIGKILL)
    child.wait()
    before = read_journal(journal)
    assert not (journal.parent.parent / "summary.json").exists()  # the run directory holds the journal folder
    subprocess.run(command, env=env, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, timeout=300)
    after = read_journal(journal)
    assert after[: len(before)] == before  # nothing taught is lost or rewritten
    return before, after


def test_killed_main_job_resumes_and_its_summary_covers_the_whole_run(tmp_path, demo_cache):
    """SIGKILL the main job mid-learning, resume it in the same directory: nothing taught is lost, and the
    summary counts every human input of the run (the journal's), not only those after the resume."""
    run_dir = tmp_path / "run"
    command = [
        sys.executable, str(ROOT / "experiments" / "run.py"), f"hydra.run.dir={run_dir}",
        "task=bin_sorting", "skills.executor=expert", "skills.demos_per_branch=1", "loop.n_train=6",
        "loop.n_test=1", "loop.figure_every=0", "loop.progress=false", f"skills.cache_dir={demo_cache}",
    ]
    _, after = _kill_when_then_resume(
        command, run_dir / "journal" / "journal.jsonl",
        lambda lines: sum(r.get("kind") == "episode_end" for r in lines) >= 2,
    )
    summary = json.loads((run_dir / "summary.json").read_text())
    taught = [r for r in after if r.get("human") and r.get("learn")]
    assert summary["human_inputs"] == len(taught) > 0
    assert summary["n_train"] == 6 and len(summary["blocks"]) == 2
    assert sum(b["inputs_network"] + b["inputs_branch"] for b in summary["blocks"]) == len(taught)


def test_a_job_killed_in_its_bootstrap_resumes_without_searching_a_problem_twice(tmp_path, demo_cache):
    """SIGKILL the main job once its first bootstrap problem is journaled with its samples (the kill then lands
    in the next search): the resumed job searches only the rest, and the summary reports every problem once,
    none of them as a human input."""
    run_dir = tmp_path / "run"
    command = [
        sys.executable, str(ROOT / "experiments" / "run.py"), f"hydra.run.dir={run_dir}",
        "task=assembly", "skills.executor=expert", "skills.demos_per_branch=1", "bootstrap.problems=3",
        "bootstrap.time_budget_s=4", "loop.n_train=1", "loop.n_test=1", "loop.figure_every=0", "loop.progress=false",
        f"skills.cache_dir={demo_cache}",
    ]

    def first_problem_taught(lines: list[dict]) -> bool:
        noted = [r["problem"] for r in lines if r.get("kind") == "bootstrap_problem"]
        return bool(noted) and sum(p["samples"] for p in noted) == sum(r.get("source") == "planner" for r in lines)

    _, after = _kill_when_then_resume(command, run_dir / "journal" / "journal.jsonl", first_problem_taught)
    problems = [r["problem"] for r in after if r.get("kind") == "bootstrap_problem"]
    assert [p["seed"] for p in problems] == [300_000, 300_001, 300_002]
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["bootstrap_problems"] == 3 and summary["bootstrap_seeds"] == [300_000, 300_001, 300_002]
    assert summary["bootstrap_samples"] == sum(p["samples"] for p in problems)
    planner_lines = [r for r in after if r.get("source") == "planner"]
    assert len(planner_lines) == summary["bootstrap_samples"] and not any(r["human"] for r in planner_lines)
    assert summary["human_inputs"] == sum(bool(r.get("human") and r.get("learn")) for r in after)


@pytest.mark.slow
def test_resume_runs_the_saved_config_refuses_contradictions_and_leaves_finished_runs(tmp_path, demo_cache):
    """A run killed after its second execution resumes from its journal with its own saved settings and
    ends exactly as an uninterrupted run; a contradicting override is refused; a finished run is left alone."""
    from gtn_torch.coordination.journal import read_journal
    from gtn_torch.errors import GtnInputError

    common = ["task=bin_sorting", "skills.executor=expert", "skills.demos_per_branch=1", "loop.n_test=1",
              "loop.figure_every=0", "loop.n_train=4", "coordinator.checkpoint_every=100"]
    journal = tmp_path / "journal" / "journal.jsonl"
    full = main_job.run(make_cfg(tmp_path, demo_cache, common))
    lines_full = read_journal(journal)
    # the state a kill right after the second execution leaves: the checkpoint written at start (it
    # covers no line: checkpoint_every is large), the journal and the episode records up to the second
    # execution, no summary
    ends = [i for i, r in enumerate(lines_full) if r["kind"] == "episode_end"]
    text = journal.read_text().split("\n")
    journal.write_text("\n".join(text[: ends[1] + 1]) + "\n")
    records = tmp_path / "episodes.jsonl"
    records.write_text("\n".join(records.read_text().split("\n")[:2]) + "\n")
    (tmp_path / "summary.json").unlink()
    with pytest.raises(GtnInputError, match="loop.n_train is 4.*loop.n_train = 6"):
        main_job.run(make_cfg(tmp_path, demo_cache, [*common[:-2], "loop.n_train=6"]), ["loop.n_train=6"])
    resumed = main_job.run(make_cfg(tmp_path, demo_cache, []), [])  # the README's resume: no overrides
    lines_resumed = read_journal(journal)
    strip = lambda lines: [{k: v for k, v in r.items() if k != "time"} for r in lines]  # noqa: E731
    assert strip(lines_resumed) == strip(lines_full)  # nothing taught is lost, rewritten or repeated
    assert {r["episode"] for r in lines_resumed if r["kind"] == "episode_end"} >= {0, 1, 2, 3}
    assert full["human_inputs"] > 0 and resumed["train_task_success"] == 1.0
    # a finished run: nothing is run and summary.json is not rewritten
    before = (tmp_path / "summary.json").read_bytes()
    again = main_job.run(make_cfg(tmp_path, demo_cache, []), [])
    assert (tmp_path / "summary.json").read_bytes() == before
    assert again["human_inputs"] == json.loads(before)["human_inputs"]


def test_a_bad_config_on_the_command_line_is_one_error_line_not_a_traceback(tmp_path):
    import os
    import subprocess

    command = [sys.executable, str(ROOT / "experiments" / "run.py"), "loop.n_test=0", f"hydra.run.dir={tmp_path}"]
    done = subprocess.run(
        command, env={**os.environ, "PYTHONPATH": str(ROOT)}, capture_output=True, text=True, timeout=120
    )
    assert done.returncode == 2
    assert "error: config: loop.n_test must be >= 1, got 0" in done.stderr
    assert "Traceback" not in done.stderr + done.stdout
