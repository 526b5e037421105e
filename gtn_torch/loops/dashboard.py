"""TensorBoard dashboards for online human-in-the-loop learning.

Tags (one point per execution; the x-axis is the execution index, not an optimiser step):

- ``train/inputs_network``, ``train/inputs_branch``, ``train/inputs_total``: human inputs per execution.
- ``train/lowest_confidence``: the lowest confidence of any decision in the execution (Fig. 8, bottom).
- ``train/success``, ``train/steps``, ``train/corrections``, ``train/confident_wrong``.
- ``time/decision_ms`` (median per execution), ``time/refit_ms`` (largest per execution).
- ``test/*``: the frozen test phase, one point per test problem, plus ``test/task_success`` at the end.
"""

from __future__ import annotations

import statistics
from collections.abc import Sequence

from torch.utils.tensorboard import SummaryWriter

from gtn_torch.coordination.coordinator import EpisodeResult

LAYOUT = {
    "Human in the loop": {
        "human inputs per execution": ["Multiline", [r"train/inputs_(network|branch|total)"]],
        "lowest confidence per execution": ["Multiline", [r"train/lowest_confidence"]],
        "corrections and confident-but-wrong": ["Multiline", [r"train/(corrections|confident_wrong)"]],
        "task success": ["Multiline", [r"(train|test)/success"]],
    },
    "Timing": {
        "decision and refit [ms]": ["Multiline", [r"time/(decision|refit)_ms"]],
    },
    "Frozen test phase": {
        "needs a human / lowest confidence": ["Multiline", [r"test/(needs_human|lowest_confidence)"]],
    },
}


def write_layout(writer: SummaryWriter) -> None:
    """Register the custom-scalars layout (once per run directory)."""
    writer.add_custom_scalars(LAYOUT)


def episode_metrics(result: EpisodeResult, prefix: str) -> dict[str, float]:
    """The scalars logged for one execution, under ``prefix`` ("train" or "test")."""
    decisions = result.decision_times_s
    refits = result.refit_times_s
    lowest = result.lowest_confidence
    metrics = {
        f"{prefix}/success": float(result.success),
        f"{prefix}/steps": float(result.n_steps),
        f"{prefix}/lowest_confidence": float(lowest) if lowest == lowest else 0.0,
        f"{prefix}/confident_wrong": float(result.confident_wrong_skills + result.confident_wrong_branches),
        f"{prefix}/corrections": float(result.skill_corrections + result.branch_corrections),
    }
    if prefix == "train":
        metrics |= {
            "train/inputs_network": float(result.network_queries),
            "train/inputs_branch": float(result.branch_queries),
            "train/inputs_total": float(result.human_inputs),
        }
        if decisions:
            metrics["time/decision_ms"] = 1e3 * statistics.median(decisions)
        if refits:
            metrics["time/refit_ms"] = 1e3 * max(refits)
    else:
        metrics[f"{prefix}/needs_human"] = float(result.network_queries + result.branch_queries)
    return metrics


def log_episode(writer: SummaryWriter, result: EpisodeResult, phase: str, step: int) -> None:
    """Write everything about one execution of ``phase`` ("train" or "test") at x = ``step``."""
    for tag, value in episode_metrics(result, phase).items():
        writer.add_scalar(tag, value, global_step=step)


def summary_table(
    results: Sequence[EpisodeResult], block: int = 5, inputs: Sequence[tuple[int, int]] | None = None
) -> list[dict[str, float]]:
    """Per block of ``block`` executions: inputs (network, branch), lowest confidence, success rate.

    ``inputs``: per execution ``(network, branch)`` human inputs, when counted elsewhere (the journal of
    a resumed run); default: the results' queries plus corrections.
    """
    if inputs is None:
        inputs = [(r.network_queries + r.skill_corrections, r.branch_queries + r.branch_corrections) for r in results]
    rows = []
    for start in range(0, len(results), block):
        chunk = results[start : start + block]
        counts = inputs[start : start + block]
        lows = [r.lowest_confidence for r in chunk if r.lowest_confidence == r.lowest_confidence]
        rows.append(
            {
                "executions": f"{start + 1}-{start + len(chunk)}",
                "inputs_network": sum(n for n, _ in counts),
                "inputs_branch": sum(b for _, b in counts),
                "lowest_confidence": min(lows) if lows else float("nan"),
                "success": sum(r.success for r in chunk) / len(chunk),
            }
        )
    return rows
