"""Aggregate a sweep into the paper's Table I and Fig. 8, with 95% intervals over seeds.

Every job of a sweep writes ``summary.json`` (see ``experiments/run.py``); this module reads them,
groups by (task, method) and writes a Markdown and a CSV table and PNG figures.
"""

from __future__ import annotations

import csv
import json
import math
from collections import defaultdict
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from scipy import stats  # noqa: E402

from gtn_torch.errors import GtnInputError  # noqa: E402

#: The paper's Table I (one hardware run, 8-core Xeon): learning s, solution s, skill / task success.
PAPER_TABLE1 = {
    "gtn": {"learning_s": 1.5, "solution_s": 0.2, "skill_success": 0.95, "task_success": 0.90},
    "tph": {"learning_s": 0.1, "solution_s": 0.8, "skill_success": 0.80, "task_success": 0.60},
    "ful": {"learning_s": 10.0, "solution_s": 0.5, "skill_success": 0.30, "task_success": 0.20},
    "tmp": {"learning_s": float("nan"), "solution_s": 300.0, "skill_success": 0.60, "task_success": 0.50},
    "man": {"learning_s": float("nan"), "solution_s": 0.1, "skill_success": 0.90, "task_success": 0.90},
}
#: The paper's Fig. 8, human inputs per block of 5 executions (read off, +-1).
PAPER_FIG8 = {
    "assembly": {"skill": [16, 12, 5, 2], "branch": [4, 2, 1, 0]},
    "bin_sorting": {"skill": [23, 14, 3, 1], "branch": [10, 6, 2, 2]},
}

#: Table columns: (summary key, header, scale).
COLUMNS = (
    ("skill_fit_s", "skill learning [s]", 1.0),
    ("refit_ms", "selector refit [ms]", 1.0),
    ("solution_ms", "solution [ms]", 1.0),
    ("test_skill_success", "skill success", 1.0),
    ("test_task_success", "task success", 1.0),
    ("human_inputs", "human inputs (20 exec.)", 1.0),
    ("human_inputs_last5", "inputs exec. 16-20", 1.0),
    ("test_needs_human", "test: needs a human", 1.0),
    ("confident_wrong", "confident but wrong", 1.0),
)


def load_summaries(sweep_dir: str | Path) -> list[dict[str, Any]]:
    """Every ``summary.json`` below ``sweep_dir`` (one per job)."""
    paths = sorted(Path(sweep_dir).rglob("summary.json"))
    if not paths:
        raise GtnInputError(f"{sweep_dir}: no summary.json below it (is it a sweep directory of experiments/run.py?)")
    out = []
    for p in paths:
        try:
            data = json.loads(p.read_text())
        except json.JSONDecodeError as err:
            raise GtnInputError(f"{p}: not valid JSON ({err})") from None
        for key in ("task", "method", "seed"):
            if key not in data:
                raise GtnInputError(f"{p}: field {key!r} missing")
        data["_path"] = str(p)
        out.append(data)
    return out


def mean_ci(values: Sequence[float], level: float = 0.95) -> tuple[float, float, int]:
    """Mean and half-width of the Student-t interval; NaNs are dropped. Returns (mean, half, n)."""
    x = np.asarray([v for v in values if v is not None and not math.isnan(v)], dtype=float)
    n = len(x)
    if n == 0:
        return float("nan"), float("nan"), 0
    if n == 1:
        return float(x[0]), float("nan"), 1
    half = stats.t.ppf(0.5 + level / 2, n - 1) * x.std(ddof=1) / math.sqrt(n)
    return float(x.mean()), float(half), n


def group(summaries: Iterable[dict]) -> dict[tuple[str, str], list[dict]]:
    out: dict[tuple[str, str], list[dict]] = defaultdict(list)
    for s in summaries:
        out[(s["task"], s["method"])].append(s)
    return dict(sorted(out.items()))


def table_rows(groups: dict[tuple[str, str], list[dict]]) -> list[dict[str, Any]]:
    rows = []
    for (task, method), runs in groups.items():
        row: dict[str, Any] = {"task": task, "method": method, "seeds": len(runs)}
        for key, _, scale in COLUMNS:
            m, h, _ = mean_ci([float("nan") if r.get(key) is None else r[key] * scale for r in runs])
            row[key] = m
            row[f"{key}_ci95"] = h
        rows.append(row)
    return rows


def _fmt(m: float, h: float) -> str:
    if math.isnan(m):
        return "-"
    digits = 2 if abs(m) < 10 else 1
    return f"{m:.{digits}f}" if math.isnan(h) else f"{m:.{digits}f} ± {h:.{digits}f}"


def markdown_table(rows: list[dict[str, Any]]) -> str:
    head = ["task", "method", "seeds"] + [h for _, h, _ in COLUMNS]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        cells = [r["task"], r["method"], str(r["seeds"])] + [_fmt(r[k], r[f"{k}_ci95"]) for k, _, _ in COLUMNS]
        lines.append("| " + " | ".join(cells) + " |")
    lines.append("")
    lines.append("Mean ± half-width of the 95% Student-t interval over seeds (frozen test phase for success).")
    return "\n".join(lines)


def write_csv(rows: list[dict[str, Any]], path: Path) -> None:
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)


def plot_fig8(groups: dict[tuple[str, str], list[dict]], path: Path) -> None:
    """Inputs per block (skill, branch) and the lowest confidence per block, mean ± 95% CI, paper beside."""
    tasks = sorted({t for t, _ in groups})
    fig, axes = plt.subplots(2, len(tasks), figsize=(5.5 * len(tasks), 7), dpi=100, squeeze=False)
    for col, task in enumerate(tasks):
        ax_in, ax_conf = axes[0, col], axes[1, col]
        for colour, method in enumerate(sorted(m for t, m in groups if t == task)):
            runs = groups[(task, method)]
            n_blocks = max(len(r["blocks"]) for r in runs)
            if n_blocks == 0:  # a method without a learning phase (TMP, MAN) asks nobody
                continue
            x = np.arange(n_blocks)
            for series, key, style in (("skill", "inputs_network", "-o"), ("branch", "inputs_branch", "--s")):
                stats_ = [mean_ci([r["blocks"][b][key] for r in runs if b < len(r["blocks"])]) for b in x]
                m = np.array([s[0] for s in stats_])
                h = np.nan_to_num(np.array([s[1] for s in stats_]))
                ax_in.errorbar(x, m, yerr=h, fmt=style, color=f"C{colour}", capsize=3, label=f"{method}: {series}")
            lows = [mean_ci([r["blocks"][b]["lowest_confidence"] for r in runs if b < len(r["blocks"])]) for b in x]
            ax_conf.errorbar(
                x,
                [v[0] for v in lows],
                yerr=np.nan_to_num([v[1] for v in lows]),
                fmt="-o",
                color=f"C{colour}",
                capsize=3,
                label=method,
            )
        paper = PAPER_FIG8.get(task)
        if paper:
            ax_in.plot(range(4), paper["skill"], "k:", marker="x", label="paper: skill")
            ax_in.plot(range(4), paper["branch"], "k-.", marker="+", label="paper: branch")
        ax_in.set_title(f"{task}: human inputs per 5 executions")
        ax_conf.set_title(f"{task}: lowest confidence per 5 executions")
        for ax in (ax_in, ax_conf):
            ax.set_xticks(range(4))
            ax.set_xticklabels(["1-5", "6-10", "11-15", "16-20"])
            ax.legend(fontsize=7)
        ax_conf.axhline(0.8, color="grey", lw=0.8, ls=":")
        ax_conf.set_ylim(0, 1.05)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def report(sweep_dir: str | Path, out_dir: str | Path | None = None) -> dict[str, Any]:
    """Write ``table1.md``, ``table1.csv`` and ``fig8.png`` into ``out_dir`` (default: the sweep dir).

    Returns:
        ``{task: {method: {task_success, skill_success, human_inputs, solution_ms, seeds}}}`` (means).
    """
    out = Path(out_dir or sweep_dir)
    out.mkdir(parents=True, exist_ok=True)
    groups = group(load_summaries(sweep_dir))
    rows = table_rows(groups)
    (out / "table1.md").write_text(markdown_table(rows) + "\n")
    write_csv(rows, out / "table1.csv")
    plot_fig8(groups, out / "fig8.png")
    result: dict[str, Any] = {}
    for r in rows:
        result.setdefault(r["task"], {})[r["method"]] = {
            "task_success": r["test_task_success"],
            "skill_success": r["test_skill_success"],
            "human_inputs": r["human_inputs"],
            "solution_ms": r["solution_ms"],
            "seeds": r["seeds"],
        }
    return result
