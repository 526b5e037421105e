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
        "blocks": blocks,
        "human_inputs": sum(inputs) + 4,
        "test_task_success": 0.9 + 0.05 * seed,
        "test_skill_success": 1.0,
        "solution_ms": 10.0 + seed,
        "skill_fit_s": 1.0,
        "refit_ms": 2.0,
        "human_inputs_last5": inputs[-1] + 1,
        "test_needs_human": 0,
        "confident_wrong": 0,
    }


def test_report_writes_table_csv_and_figure(tmp_path):
    for seed in range(2):
        for method in ("gtn", "tph"):
            d = tmp_path / "bin_sorting" / method / f"seed{seed}"
            d.mkdir(parents=True)
            (d / "summary.json").write_text(json.dumps(_summary("bin_sorting", method, seed, [5, 3, 1, 0])))
    result = report(tmp_path)
    assert result["bin_sorting"]["gtn"]["task_success"] == pytest.approx(0.925)
    assert result["bin_sorting"]["tph"]["seeds"] == 2
    assert "| bin_sorting | gtn | 2 |" in (tmp_path / "table1.md").read_text()
    assert (tmp_path / "table1.csv").read_text().startswith("task,method,seeds")
    assert (tmp_path / "fig8.png").stat().st_size > 10_000


def test_report_names_a_directory_without_summaries(tmp_path):
    with pytest.raises(GtnInputError, match="no summary.json"):
        report(tmp_path)
    (tmp_path / "x").mkdir()
    (tmp_path / "x" / "summary.json").write_text("{not json")
    with pytest.raises(GtnInputError, match="not valid JSON"):
        report(tmp_path)
