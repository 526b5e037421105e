"""Table I / Fig. 8 aggregation: intervals against scipy, files written, bad sweep dirs named."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy import stats

from gtn_torch.errors import GtnInputError
from gtn_torch.reporting import mean_ci, report


def test_mean_ci_matches_scipy_t_interval():
    x = np.array([3.0, 5.0, 4.0, 8.0, 6.5])
    m, h, n = mean_ci(x)
    lo, hi = stats.t.interval(0.95, len(x) - 1, loc=x.mean(), scale=stats.sem(x))
    assert n == 5 and m == pytest.approx(x.mean()) and h == pytest.approx((hi - lo) / 2)
    assert mean_ci([float("nan"), 2.0])[:1] == (2.0,)


def _summary(task, method, seed, inputs):
    blocks = [
        {
            "executions": f"{5 * b + 1}-{5 * b + 5}",
            "inputs_network": inputs[b],
            "inputs_branch": 1,
            "lowest_confidence": 0.2 * b,
            "success": 1.0,
        }
        for b in range(4)
    ]
    return {
        "task": task,
        "method": method,
        "seed": seed,
        "demo_seed": seed,
        "n_train": 20,
        "n_test": 50,
        "last_block": "16-20",
        "blocks": blocks,
        "human_inputs": sum(inputs) + 4,
        "test_autonomous_success": 0.9 + 0.05 * (seed - 10000),
        "test_skill_success": 1.0,
        "test_would_ask_per_problem": 0.1,
        "test_confident_wrong": 0,
        "solution_s_per_task": 0.01,
        "skill_fit_s": 1.0,
        "refit_ms_median": 2.0,
        "human_inputs_last5": inputs[-1] + 1,
    }


def test_report_writes_json_table_csv_and_figure(tmp_path):
    for seed in (10000, 10001):
        for method in ("gtn", "tph"):
            d = tmp_path / "bin_sorting" / method / f"seed{seed}"
            d.mkdir(parents=True)
            summary = _summary("bin_sorting", method, seed, [5, 3, 1, 0])
            if method == "gtn":
                summary |= {"bootstrap_problems": 10, "bootstrap_samples": 20 + seed - 10000}
            (d / "summary.json").write_text(json.dumps(summary))
            if method == "gtn":  # who answered comes from the run's saved configuration
                target = "gtn_torch.coordination.operators.NoisyOperator"
                op = f"operator:\n  _target_: {target}\n  epsilon: 0.05\n  rng: 1\n"
                (d / "run_config.yaml").write_text(f"seed: {seed}\n{op}")
    result = report(tmp_path, meta={"machine": "test"})
    gtn = next(e for e in result["entries"] if e["method"] == "gtn")
    assert gtn["seeds"] == [10000, 10001] and gtn["n_test"] == 50
    assert gtn["operator"] == "NoisyOperator(epsilon=0.05)"
    tph = next(e for e in result["entries"] if e["method"] == "tph")
    assert tph["operator"] is None and "bootstrap_samples" not in tph["metrics"]
    assert gtn["metrics"]["bootstrap_samples"]["mean"] == 20.5 and "bootstrap_solved" not in gtn["metrics"]
    assert gtn["metrics"]["test_autonomous_success"]["mean"] == pytest.approx(0.925)
    lo, hi = stats.t.interval(0.95, 1, loc=0.925, scale=stats.sem([0.9, 0.95]))
    assert gtn["metrics"]["test_autonomous_success"]["ci95"] == pytest.approx((hi - lo) / 2)
    assert json.loads((tmp_path / "table1.json").read_text()) == result
    table = (tmp_path / "table1.md").read_text()
    assert "| bin_sorting | GTN | 2 (10000-10001) |" in table
    assert "human inputs (20 exec.)" in table and "inputs exec. 16-20" in table  # headers from the runs
    assert (tmp_path / "table1.csv").read_text().startswith("task,method,seeds")
    assert (tmp_path / "fig8.png").stat().st_size > 10_000


def test_report_refuses_summaries_without_the_autonomous_metrics(tmp_path):
    old = _summary("assembly", "gtn", 10000, [1, 1, 1, 1])
    del old["test_autonomous_success"]
    (tmp_path / "a").mkdir()
    (tmp_path / "a" / "summary.json").write_text(json.dumps(old))
    with pytest.raises(GtnInputError, match="test_autonomous_success"):
        report(tmp_path)


def test_readme_section_is_replaced_between_its_markers():
    from gtn_torch.reporting import marked_section, replace_marked_section

    text = "intro\n<!-- table1:begin -->\nold\n<!-- table1:end -->\nrest"
    new = replace_marked_section(text, "table1", "| new |")
    assert marked_section(new, "table1") == "| new |" and new.endswith("rest") and new.startswith("intro")
    with pytest.raises(GtnInputError, match="table1"):
        replace_marked_section("no markers", "table1", "x")


def test_report_names_a_directory_without_summaries(tmp_path):
    with pytest.raises(GtnInputError, match="no summary.json"):
        report(tmp_path)
    (tmp_path / "x").mkdir()
    (tmp_path / "x" / "summary.json").write_text("{not json")
    with pytest.raises(GtnInputError, match="not valid JSON"):
        report(tmp_path)


def test_report_keeps_an_earlier_reports_entries_that_were_not_rerun(tmp_path):
    sweep = tmp_path / "sweep"
    for seed in (10000, 10001):
        d = sweep / "assembly" / "gtn" / f"seed{seed}"
        d.mkdir(parents=True)
        (d / "summary.json").write_text(json.dumps(_summary("assembly", "gtn", seed, [4, 2, 1, 0])))
    earlier_dir = tmp_path / "earlier"
    for method in ("gtn", "man"):
        d = earlier_dir / "assembly" / method / "seed10000"
        d.mkdir(parents=True)
        (d / "summary.json").write_text(json.dumps(_summary("assembly", method, 10000, [9, 9, 9, 9])))
    commits = {f"/old/multirun/assembly/{m}": c for m, c in (("gtn", "a" * 40), ("man", "b" * 40))}
    earlier = report(earlier_dir, tmp_path / "out0", meta={"command": "old", "code_commits": commits})

    result = report(sweep, tmp_path / "out1", keep=earlier)
    assert [(e["task"], e["method"]) for e in result["entries"]] == [("assembly", "gtn"), ("assembly", "man")]
    gtn, man = result["entries"]
    assert gtn["seeds"] == [10000, 10001] and "kept_from" not in gtn  # the rerun replaces the earlier entry
    assert man["metrics"] == earlier["entries"][1]["metrics"]
    assert man["kept_from"] == {"command": "old", "code_commit": None, "code_commits": commits}
    table = (tmp_path / "out1" / "table1.md").read_text()
    assert "| assembly | MAN* |" in table and "| assembly | GTN |" in table
    assert "code bbbbbbb;" in table and "aaaaaaa" not in table  # the commit of MAN's own sweep directory
    again = report(sweep, tmp_path / "out2", meta={"command": "new"}, keep=result)
    assert again["entries"][1]["kept_from"] == man["kept_from"]  # kept twice: still its first origin
    with pytest.raises(GtnInputError, match="entries"):
        report(sweep, tmp_path / "out3", keep={"meta": {}})
    with pytest.raises(GtnInputError, match=r"entries\[0\] needs 'task', 'method' and 'metrics'"):
        report(sweep, tmp_path / "out3", keep={"entries": [{"task": "assembly"}]})


def _step(node, skill, *, edge=("confident", False, False, False, True), branch=None):
    """A step record: ``edge`` / ``branch`` = (reason, queried, corrected, would_ask, correct)."""
    b = branch or (None, False, False, False, None)
    return {"node": node, "skill": skill, "edge_reason": edge[0], "edge_queried": edge[1],
            "skill_corrected": edge[2], "edge_would_ask": edge[3], "skill_correct": edge[4],
            "branch_reason": b[0], "branch_queried": b[1], "branch_corrected": b[2],
            "branch_would_ask": b[3], "branch_correct": b[4]}


def test_decision_breakdown_counts_each_decision_where_it_was_made(tmp_path):
    from gtn_torch.reporting import decision_breakdown, load_episodes

    train = [
        _step("start", "pick", edge=("low_confidence", True, False, False, True),
              branch=("low_confidence", True, False, False, True)),
        _step("pick", "drop", edge=("confident", False, True, False, True),  # put right by its branch question
              branch=("low_confidence", True, False, False, True)),
        _step("drop", "stop", edge=("confident", False, False, False, False)),  # sure and wrong while learning
    ]
    test = [
        _step("start", "pick", branch=("confident", False, False, False, False)),  # sure, wrong branch
        _step("pick", "attach", edge=("low_confidence", False, False, True, False),  # unsure: not "confident"
              branch=("single_branch", False, False, False, True)),  # one branch: no decision
    ]
    lines = [{"phase": "train", "result": {"steps": train}}, {"phase": "test", "result": {"steps": test}}]
    path = tmp_path / "episodes.jsonl"
    path.write_text("\n".join(json.dumps(r) for r in lines) + "\n")
    counts = decision_breakdown(load_episodes(path))
    zero = {"decisions": 0, "asked": 0, "corrected": 0, "would_ask": 0, "confident_wrong": 0}
    assert counts == {
        ("train", "edge", "start"): zero | {"decisions": 1, "asked": 1},
        ("train", "branch", "pick"): zero | {"decisions": 1, "asked": 1},
        ("train", "edge", "pick"): zero | {"decisions": 1, "corrected": 1, "confident_wrong": 1},
        ("train", "branch", "drop"): zero | {"decisions": 1, "asked": 1},
        ("train", "edge", "drop"): zero | {"decisions": 1, "confident_wrong": 1},
        ("test", "edge", "start"): zero | {"decisions": 1},
        ("test", "branch", "pick"): zero | {"decisions": 1, "confident_wrong": 1},
        ("test", "edge", "pick"): zero | {"decisions": 1, "would_ask": 1},
    }
    # a noisy operator's branch answer "corrected" a right skill: with the own choice recorded it is no error
    wrongly_corrected = _step("pick", "drop", edge=("confident", False, True, False, False),
                              branch=("low_confidence", True, False, False, True))
    old = decision_breakdown([{"phase": "train", "result": {"steps": [wrongly_corrected]}}])
    recorded = wrongly_corrected | {"skill_own_correct": True}
    new = decision_breakdown([{"phase": "train", "result": {"steps": [recorded]}}])
    assert old[("train", "edge", "pick")]["confident_wrong"] == 1  # older records: final choice wrong or corrected
    assert new[("train", "edge", "pick")] == zero | {"decisions": 1, "corrected": 1}
    del train[1]["edge_reason"]
    path.write_text(json.dumps(lines[0]) + "\n")
    with pytest.raises(GtnInputError, match=r"line 1, step 1: fields \['edge_reason'\] missing"):
        load_episodes(path)
    path.write_text("[1, 2]\n")
    with pytest.raises(GtnInputError, match="line 1: expected an episode record"):
        load_episodes(path)
