"""TensorBoard dashboards for online human-in-the-loop learning.

One point per execution; the x-axis is the execution index within its phase, not an optimiser step.
The learning phase and the frozen test phase write to different tags, so they never share a chart.

Learning phase (``phase="train"``):

- ``confidence/<node>``: the confidence of the edge decision at network node ``<node>`` (e.g.
  ``confidence/start``, ``confidence/pick``). A node that decides several times in one execution
  logs its **lowest** confidence of that execution; a node that made no decision (or had no edges
  to choose from, reason ``no_edges``) writes nothing, so "no decision" is a gap, never a 0.
- ``confidence/branch/<skill>``: the same for the branch selector of ``<skill>`` (single-branch
  skills make no branch decision and log nothing).
- ``confidence/bound_edge``, ``confidence/branch/bound_branch``: the bounds ``rho_E`` / ``rho_B``
  as their own series (written by :func:`log_episode` when it is given ``bounds``).
- ``queries/<node>/<reason>``, ``queries/branch/<skill>/<reason>``: cumulative count of the queries
  that node asked, by reason (``coordinator.QUERY_REASONS``).
- ``train/inputs_network``, ``train/inputs_branch``, ``train/corrections``, ``train/inputs_total``:
  human inputs of the execution (one chart each).
- ``train/success``, ``train/steps``, ``train/confident_wrong``, ``train/lowest_confidence`` (over
  the decisions the execution really made).
- ``time/decision_ms`` (median per execution), ``time/refit_ms_max`` (largest per execution).

Test phase (``phase="test"``, nothing learned, the robot acts alone): ``test_confidence/...`` and
``test_would_ask/...`` (cumulative, the decisions that would have asked, by reason) with the same
layout, plus ``test/success``, ``test/steps``, ``test/would_ask`` and ``test/lowest_confidence``.
The out-of-distribution phase (``phase="ood"``) writes the same under ``ood_confidence/``,
``ood_would_ask/`` and ``ood/``.

Final metrics belong in the hparams record (:func:`hparams_from_config`, :func:`final_metrics`), not
in one single-point chart each.
"""

from __future__ import annotations

import math
import statistics
import weakref
from collections.abc import Mapping, Sequence
from typing import Any

from torch.utils.tensorboard import SummaryWriter

from gtn_torch.coordination.coordinator import QUERY_REASONS, EpisodeResult, StepRecord

PHASES = ("train", "test", "ood")
# phase -> (confidence prefix, query-count prefix)
_PREFIX = {
    "train": ("confidence", "queries"),
    "test": ("test_confidence", "test_would_ask"),
    "ood": ("ood_confidence", "ood_would_ask"),
}
# cumulative query counts per writer and phase: {(phase, tag): count}
_COUNTS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _layout(bound_note: str) -> dict:
    edge = r"^confidence/(?!branch/)[^/]+$"
    branch = r"^confidence/branch/[^/]+$"
    return {
        "Confidence per decision node (learning)": {
            f"edge selectors: each node's decision ({bound_note})": ["Multiline", [edge]],
            f"branch selectors: each skill's decision ({bound_note})": ["Multiline", [branch]],
        },
        "Queries per node (learning, cumulative)": {
            "network nodes: queries by reason": ["Multiline", [r"^queries/(?!branch/)[^/]+/[^/]+$"]],
            "branch selectors: queries by reason": ["Multiline", [r"^queries/branch/[^/]+/[^/]+$"]],
        },
        "Human inputs per execution (learning)": {
            "network queries": ["Multiline", [r"^train/inputs_network$"]],
            "branch queries": ["Multiline", [r"^train/inputs_branch$"]],
            "corrections": ["Multiline", [r"^train/corrections$"]],
            "total (queries + corrections)": ["Multiline", [r"^train/inputs_total$"]],
        },
        "Outcome (learning)": {
            "task solved (1) or not (0)": ["Multiline", [r"^train/success$"]],
            "skills executed": ["Multiline", [r"^train/steps$"]],
            "confident but wrong decisions": ["Multiline", [r"^train/confident_wrong$"]],
        },
        "Frozen test phase": {
            f"edge selectors: confidence ({bound_note})": ["Multiline", [r"^test_confidence/(?!branch/)[^/]+$"]],
            f"branch selectors: confidence ({bound_note})": ["Multiline", [r"^test_confidence/branch/[^/]+$"]],
            "would have asked, by node and reason (cumulative)": ["Multiline", [r"^test_would_ask/.+$"]],
            "task solved (1) or not (0)": ["Multiline", [r"^test/success$"]],
            "decisions that would have asked": ["Multiline", [r"^test/would_ask$"]],
        },
        "Timing": {
            "decision [ms], median per execution": ["Multiline", [r"^time/decision_ms$"]],
            "refit [ms], largest per execution": ["Multiline", [r"^time/refit_ms_max$"]],
        },
    }


def write_layout(writer: SummaryWriter, rho_edge: float | None = None, rho_branch: float | None = None) -> None:
    """Register the custom-scalars layout (once per run directory).

    With the bounds given, the chart titles name them; the bound series themselves are written by
    :func:`log_episode` (``bounds=``).
    """
    if rho_edge is None and rho_branch is None:
        note = "bound: series bound_*, hparams rho_edge / rho_branch"
    else:
        note = f"bound rho_E={rho_edge}, rho_B={rho_branch}"
    writer.add_custom_scalars(_layout(note))


def _edge_decided(s: StepRecord) -> bool:
    return s.edge_reason != "no_edges"


def _branch_decided(s: StepRecord) -> bool:
    return s.branch is not None and s.branch_reason not in (None, "single_branch")


def node_confidences(result: EpisodeResult) -> tuple[dict[str, float], dict[str, float]]:
    """``({node: lowest edge confidence}, {skill: lowest branch confidence})`` of the decisions the
    execution made; nodes and skills without a decision are absent."""
    edges: dict[str, float] = {}
    branches: dict[str, float] = {}
    for s in result.steps:
        if _edge_decided(s):
            edges[s.node] = min(edges.get(s.node, math.inf), float(s.edge_confidence))
        if _branch_decided(s):
            branches[s.skill] = min(branches.get(s.skill, math.inf), float(s.branch_confidence))
    return edges, branches


def query_reasons(result: EpisodeResult, phase: str) -> dict[str, int]:
    """Queries of one execution by node and reason, as tag suffixes: ``{"<node>/<reason>": n,
    "branch/<skill>/<reason>": n}``. In the test phase: the decisions that *would* have asked."""
    counts: dict[str, int] = {}
    test = phase != "train"
    for s in result.steps:
        # a frozen phase that still hands the question to an operator marks it queried: count both
        if (s.edge_queried or (test and s.edge_would_ask)) and s.edge_reason in QUERY_REASONS:
            key = f"{s.node}/{s.edge_reason}"
            counts[key] = counts.get(key, 0) + 1
        if (s.branch_queried or (test and s.branch_would_ask)) and s.branch_reason in QUERY_REASONS:
            key = f"branch/{s.skill}/{s.branch_reason}"
            counts[key] = counts.get(key, 0) + 1
    return counts


def _lowest_decided(result: EpisodeResult) -> float:
    edges, branches = node_confidences(result)
    return min([*edges.values(), *branches.values()], default=math.nan)


def episode_metrics(
    result: EpisodeResult, phase: str, bounds: tuple[float, float] | None = None
) -> dict[str, float]:
    """The scalars of one execution of ``phase`` ("train", "test" or "ood"), without the cumulative counts."""
    if phase not in PHASES:
        raise ValueError(f"phase: expected one of {PHASES}, got {phase!r}")
    conf, _ = _PREFIX[phase]
    edges, branches = node_confidences(result)
    metrics = {f"{conf}/{n}": v for n, v in edges.items()}
    metrics |= {f"{conf}/branch/{k}": v for k, v in branches.items()}
    if bounds is not None:
        metrics[f"{conf}/bound_edge"] = float(bounds[0])
        metrics[f"{conf}/branch/bound_branch"] = float(bounds[1])
    metrics[f"{phase}/success"] = float(result.success)
    metrics[f"{phase}/steps"] = float(result.n_steps)
    lowest = _lowest_decided(result)
    if math.isfinite(lowest):
        metrics[f"{phase}/lowest_confidence"] = lowest
    if phase == "train":
        metrics |= {
            "train/confident_wrong": float(result.confident_wrong_skills + result.confident_wrong_branches),
            "train/inputs_network": float(result.network_queries),
            "train/inputs_branch": float(result.branch_queries),
            "train/corrections": float(result.skill_corrections + result.branch_corrections),
            "train/inputs_total": float(result.human_inputs),
        }
        decisions = result.decision_times_s
        refits = result.refit_times_s
        if decisions:
            metrics["time/decision_ms"] = 1e3 * statistics.median(decisions)
        if refits:
            metrics["time/refit_ms_max"] = 1e3 * max(refits)
    else:
        metrics[f"{phase}/would_ask"] = float(result.would_ask_network + result.would_ask_branch)
    return metrics


def log_episode(
    writer: SummaryWriter,
    result: EpisodeResult,
    phase: str,
    step: int,
    bounds: tuple[float, float] | None = None,
) -> None:
    """Write everything about one execution of ``phase`` ("train" or "test") at x = ``step``.

    Args:
        bounds: ``(rho_edge, rho_branch)`` to draw the bounds beside the confidences (optional).
    """
    for tag, value in episode_metrics(result, phase, bounds).items():
        writer.add_scalar(tag, value, global_step=step)
    # cumulative counts: every counter seen so far is written at every execution (a step curve)
    counts = _COUNTS.setdefault(writer, {})
    _, qprefix = _PREFIX[phase]
    for key, n in query_reasons(result, phase).items():
        tag = f"{qprefix}/{key}"
        counts[tag] = counts.get(tag, 0) + n
    for tag, n in counts.items():
        if tag.startswith(qprefix + "/"):
            writer.add_scalar(tag, float(n), global_step=step)


# ------------------------------------------------------------------ hparams
HPARAM_KEYS = (
    "task",
    "method",
    "seed",
    "demo_seed",
    "operator",
    "executor",
    "features",
    "branch_selector",
    "edge_selector",
    "l2",
    "rho_edge",
    "rho_branch",
    "novelty_threshold",
    "confirm_below",
    "min_samples",
    "max_steps",
    "n_train",
    "n_test",
    "n_ood",
    "test_mode",
    "demos_per_branch",
)
FINAL_KEYS = (
    "test_autonomous_success",
    "test_assisted_success",
    "ood_autonomous_success",
    "test_skill_success",
    "test_would_ask_per_problem",
    "test_confident_wrong",
    "train_task_success",
    "train_confident_wrong",
    "human_inputs",
    "human_inputs_network",
    "human_inputs_branch",
    "human_inputs_last5",
    "corrections",
    "decision_ms",
    "refit_ms_median",
)


def _hparam_value(value: Any) -> int | float | str | bool:
    if isinstance(value, bool | int | float | str):
        return value
    return "none" if value is None else str(value)


def hparams_from_config(flat: Mapping[str, Any], keys: Sequence[str] = HPARAM_KEYS) -> dict[str, Any]:
    """The settings that matter, from a flat config ``{"coordinator.rho_edge": 0.8, ...}`` (or a plain
    ``{"rho_edge": 0.8}``): matched by the last dotted component; None becomes ``"none"`` and other
    values that TensorBoard's hparams cannot hold become strings."""
    out: dict[str, Any] = {}
    for full, value in flat.items():
        leaf = str(full).rsplit(".", 1)[-1]
        if leaf in keys and leaf not in out:
            out[leaf] = _hparam_value(value)
    return {k: out[k] for k in keys if k in out}


def final_metrics(summary: Mapping[str, Any], keys: Sequence[str] = FINAL_KEYS) -> dict[str, float]:
    """The final autonomous metrics for ``log_hyperparams(..., metrics=...)``, under the one tag group
    ``final/`` and only the handful that compare runs (not every summary number)."""
    out = {}
    for k in keys:
        v = summary.get(k)
        if isinstance(v, bool | int | float) and math.isfinite(float(v)):
            out[f"final/{k}"] = float(v)
    return out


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
