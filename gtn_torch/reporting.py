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

#: The headline metrics of Table I, in table order: (summary key, header, digits). Success is measured in the
#: autonomous test phase (no operator); ``{n_train}``, ``{last_block}``, ``{n_test}`` are filled from the runs.
METRICS = (
    ("test_autonomous_success", "autonomous task success", 2),
    ("test_skill_success", "skill success", 2),
    ("test_would_ask_per_problem", "would ask / problem", 2),
    ("test_confident_wrong", "confident but wrong ({n_test} problems)", 1),
    ("ood_autonomous_success", "OOD autonomous success", 2),
    ("ood_skill_success", "OOD skill success", 2),
    ("ood_would_ask_per_problem", "OOD would ask / problem", 2),
    ("human_inputs", "human inputs ({n_train} exec.)", 1),
    ("human_inputs_last5", "inputs exec. {last_block}", 1),
    ("solution_s_per_task", "solution [s / task]", 3),
    ("skill_fit_s", "skill learning [s]", 2),
    ("refit_ms_median", "selector refit [ms]", 2),
)
#: Metrics of some runs only, kept in ``table1.json`` (not in the table): the bootstrap from the search.
EXTRA_METRICS = ("bootstrap_problems", "bootstrap_solved", "bootstrap_samples", "bootstrap_search_s")
#: Keys a summary must have to enter the table (older summaries lack the autonomous metrics).
REQUIRED = ("task", "method", "seed", "test_autonomous_success", "n_test", "n_train")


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
        data.setdefault("operator", operator_of(p.parent / "run_config.yaml"))
        out.append(data)
    return out


#: What :func:`decision_breakdown` counts per decision and phase.
DECISION_COUNTS = ("decisions", "asked", "corrected", "would_ask", "confident_wrong")


def decision_breakdown(records: Iterable[dict[str, Any]]) -> dict[tuple[str, str, str], dict[str, int]]:
    """Where a run asks and errs: counts per ``(phase, kind, name)`` from ``episodes.jsonl`` records.

    ``kind`` is ``"edge"`` (``name``: the node whose edge selector chose the skill) or ``"branch"`` (``name``:
    the skill whose branch selector chose); a skill with one branch makes no branch decision. Counts
    (:data:`DECISION_COUNTS`): ``asked`` (the operator was asked), ``corrected`` (not asked, but the operator
    corrected it, e.g. a skill put right by the answer to its branch question), ``would_ask`` (unsure, with
    nobody to ask: the test and OOD phases), ``confident_wrong`` (the selector was sure and its own choice was
    wrong; a branch only after a right skill). Summed over a run's decisions, ``asked + corrected`` of the
    learning phase is its ``human_inputs`` and the others its ``*_would_ask`` and ``*_confident_wrong``.
    Records written before steps kept ``*_own_correct`` count a sure choice as wrong when the final one is
    wrong or was corrected, which differs only where a noisy operator corrected a right choice.
    """
    out: dict[tuple[str, str, str], dict[str, int]] = {}

    def add(key, queried: bool, corrected: bool, would: bool, reason: str | None, wrong: bool) -> None:
        c = out.setdefault(key, dict.fromkeys(DECISION_COUNTS, 0))
        c["decisions"] += 1
        c["asked"] += bool(queried)
        c["corrected"] += bool(corrected) and not queried
        c["would_ask"] += bool(would) and not queried
        c["confident_wrong"] += (not queried and not would and reason == "confident" and wrong)

    def own_wrong(s: dict[str, Any], kind: str) -> bool:
        if f"{kind}_own_correct" in s:
            return s[f"{kind}_own_correct"] is False
        return s[f"{kind}_correct"] is False or bool(s[f"{kind}_corrected"])

    for rec in records:
        phase = rec["phase"]
        for s in rec["result"]["steps"]:
            add((phase, "edge", s["node"]), s["edge_queried"], s["skill_corrected"], s["edge_would_ask"],
                s["edge_reason"], own_wrong(s, "skill"))
            if s["branch_reason"] not in (None, "single_branch"):
                add((phase, "branch", s["skill"]), s["branch_queried"], s["branch_corrected"],
                    s["branch_would_ask"], s["branch_reason"], own_wrong(s, "branch"))
    return out


#: The fields of a step record that :func:`decision_breakdown` reads.
STEP_FIELDS = ("node", "skill", "edge_queried", "skill_corrected", "edge_would_ask", "edge_reason", "skill_correct",
               "branch_queried", "branch_corrected", "branch_would_ask", "branch_reason", "branch_correct")


def load_episodes(path: str | Path) -> list[dict[str, Any]]:
    """The records of one run's ``episodes.jsonl``, each checked for the fields the breakdown reads."""
    path = Path(path)
    out = []
    for n, line in enumerate(path.read_text().splitlines(), 1):
        try:
            rec = json.loads(line)
        except json.JSONDecodeError as err:
            raise GtnInputError(f"{path}, line {n}: not valid JSON ({err})") from None
        result = rec.get("result") if isinstance(rec, dict) else None
        steps = result.get("steps") if isinstance(result, dict) else None
        if not isinstance(steps, list) or "phase" not in rec:
            raise GtnInputError(f"{path}, line {n}: expected an episode record with 'phase' and 'result.steps'")
        for i, step in enumerate(steps):
            missing = [f for f in STEP_FIELDS if f not in step]
            if missing:
                raise GtnInputError(f"{path}, line {n}, step {i}: fields {missing} missing")
        out.append(rec)
    return out


def operator_of(run_config: Path) -> str | None:
    """Who answered in a run, from its saved ``run_config.yaml``: the operator's class and its numeric
    settings, e.g. ``"NoisyOperator(epsilon=0.05)"``; None without a readable file."""
    import yaml

    try:
        op = (yaml.safe_load(run_config.read_text()) or {}).get("operator") or {}
    except (OSError, yaml.YAMLError):
        return None
    if not isinstance(op, dict) or "_target_" not in op:
        return None
    settings = ", ".join(f"{k}={v}" for k, v in op.items() if not k.startswith("_") and k != "rng")
    name = str(op["_target_"]).rsplit(".", 1)[-1]
    return f"{name}({settings})" if settings else name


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


#: Table order: the paper's method, its ablations, the baselines; other names (variants) after them.
METHOD_ORDER = ("gtn", "ful", "tph", "tmp", "man")


def _method_rank(method: str) -> tuple[int, str]:
    return (METHOD_ORDER.index(method) if method in METHOD_ORDER else len(METHOD_ORDER), method)


def group(summaries: Iterable[dict]) -> dict[tuple[str, str], list[dict]]:
    out: dict[tuple[str, str], list[dict]] = defaultdict(list)
    for s in summaries:
        out[(s["task"], s["method"])].append(s)
    keys = sorted(out, key=lambda k: (k[0], _method_rank(k[1])))
    return {k: sorted(out[k], key=lambda r: r["seed"]) for k in keys}


def _one(runs: Sequence[dict], key: str) -> Any:
    values = {r.get(key) for r in runs}
    return values.pop() if len(values) == 1 else None


def results_entries(groups: dict[tuple[str, str], list[dict]]) -> list[dict[str, Any]]:
    """One entry per (task, method): its seed list, sizes and every metric's mean and 95% half-width."""
    entries = []
    for (task, method), runs in groups.items():
        metrics = {}
        extra = [k for k in EXTRA_METRICS if any(r.get(k) is not None for r in runs)]
        for key in [k for k, _, _ in METRICS] + extra:
            m, h, n = mean_ci([math.nan if r.get(key) is None else float(r[key]) for r in runs])
            metrics[key] = {"mean": _finite(m), "ci95": _finite(h), "n": n}
        entries.append(
            {
                "task": task,
                "method": method,
                "seeds": [int(r["seed"]) for r in runs],
                "demo_seeds": [int(r.get("demo_seed", r["seed"])) for r in runs],
                "n_test": min(int(r["n_test"]) for r in runs),
                "n_train": _one(runs, "n_train"),
                "last_block": _one(runs, "last_block"),
                "executor": _one(runs, "executor"),
                "operator": _one(runs, "operator"),
                "metrics": metrics,
                "calibration": calibration(runs),
            }
        )
    return entries


def pooled_decisions(runs: Sequence[dict], kind: str) -> tuple[list[float], list[float]]:
    """Confidence and correctness of every held-out decision of one selector kind, pooled over runs."""
    rows = [row for r in runs for row in (r.get("test_decisions") or {}).get(kind, [])]
    return [c for c, _ in rows], [a for _, a in rows]


def calibration(runs: Sequence[dict], n_bins: int = 10) -> dict[str, Any]:
    """Per selector kind (``edge``, ``branch``): decisions, ECE pooled over the runs' test phases, and
    the reliability bins (count, mean confidence, accuracy)."""
    from gtn_torch.selectors.calibration import reliability_bins

    out: dict[str, Any] = {}
    for kind in ("edge", "branch"):
        confidence, correct = pooled_decisions(runs, kind)
        if not confidence:
            continue
        bins = reliability_bins(confidence, correct, n_bins=n_bins)
        out[kind] = {
            "decisions": len(confidence),
            "ece": _finite(bins.ece),
            "accuracy": _finite(sum(correct) / len(correct)),
            "bins": {
                "count": [int(n) for n in bins.count.tolist()],
                "confidence": [_finite(v) for v in bins.confidence.tolist()],
                "accuracy": [_finite(v) for v in bins.accuracy.tolist()],
            },
        }
    return out


def plot_reliability(entries: Sequence[dict[str, Any]], path: Path) -> None:
    """Reliability diagrams of the held-out decisions, one panel per (task, selector kind)."""
    tasks = sorted({e["task"] for e in entries})
    fig, axes = plt.subplots(len(tasks), 2, figsize=(10, 4.2 * len(tasks)), dpi=100, squeeze=False)
    for row, task in enumerate(tasks):
        for col, kind in enumerate(("edge", "branch")):
            ax = axes[row, col]
            ax.plot([0, 1], [0, 1], color="grey", lw=0.8, ls=":")
            for colour, e in enumerate(x for x in entries if x["task"] == task):
                cal = e.get("calibration", {}).get(kind)
                if not cal:
                    continue
                pts = [(c, a) for c, a, n in zip(cal["bins"]["confidence"], cal["bins"]["accuracy"],
                                                  cal["bins"]["count"]) if n]
                ax.plot([c for c, _ in pts], [a for _, a in pts], "-o", color=f"C{colour}", ms=4,
                        label=f"{e['method'].upper()} (ECE {cal['ece']:.2f}, {cal['decisions']} decisions)")
            ax.set_title(f"{task}: {kind} selectors, held-out decisions", fontsize=9)
            ax.set_xlabel("confidence of the choice")
            ax.set_ylabel("fraction correct")
            ax.set_xlim(0, 1)
            ax.set_ylim(0, 1.02)
            ax.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def _finite(x: float) -> float | None:
    return None if x is None or not math.isfinite(x) else float(x)


def _fmt(mean: float | None, half: float | None, digits: int) -> str:
    if mean is None:
        return "-"
    return f"{mean:.{digits}f}" if half is None else f"{mean:.{digits}f} ± {half:.{digits}f}"


def markdown_from_results(results: dict[str, Any]) -> str:
    """Table I as Markdown from a ``table1.json`` document (the README's table is exactly this)."""
    entries = results["entries"]
    if not entries:
        raise GtnInputError("results: no entries")
    sizes = {
        "n_train": "/".join(sorted({str(e["n_train"]) for e in entries if e["method"] not in ("tmp", "man")})) or "0",
        "n_test": "/".join(sorted({str(e["n_test"]) for e in entries})),
        "last_block": "/".join(sorted({str(e["last_block"]) for e in entries if e["last_block"]})) or "-",
    }
    head = ["task", "method", "seeds"] + [h.format(**sizes) for _, h, _ in METRICS]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for e in entries:
        seeds = e["seeds"]
        seed_text = f"{len(seeds)} ({seeds[0]}-{seeds[-1]})" if len(seeds) > 1 else str(seeds[0])
        cells = [e["task"], e["method"].upper() + ("*" if "kept_from" in e else ""), seed_text]
        for key, _, digits in METRICS:
            metric = e["metrics"].get(key, {"mean": None, "ci95": None})  # older files lack newer metrics
            cells.append(_fmt(metric["mean"], metric["ci95"], digits))
        lines.append("| " + " | ".join(cells) + " |")
    lines.append("")
    lines.append(
        "Mean ± half-width of the 95% Student-t interval over seeds. Success, would-ask and confident-but-wrong "
        "are measured in the autonomous test phase (no operator; held-out problems); OOD: the out-of-distribution "
        "phase (wider fixture ranges, cases never demonstrated), autonomous too."
    )
    kept = sorted({c for e in entries if "kept_from" in e for c in _origin_commits(e["kept_from"], e)})
    if kept:
        lines.append(
            "\n\\* Carried over from an earlier report (code " + ", ".join(c[:7] for c in kept) + "; `kept_from` in "
            "`table1.json` gives its command)."
        )
    return "\n".join(lines)


def _origin_commits(origin: dict[str, Any], entry: dict[str, Any]) -> list[str]:
    """The commits of the sweep directories an entry came from (those whose path names its task and method,
    else every commit of that report)."""
    commits = origin.get("code_commits") or {}
    own = [c for d, c in commits.items() if c and f"{entry['task']}/{entry['method']}" in d]
    return own or [c for c in commits.values() if c] or ([origin["code_commit"]] if origin.get("code_commit") else [])


def replace_marked_section(text: str, name: str, content: str) -> str:
    """Replace what lies between ``<!-- name:begin -->`` and ``<!-- name:end -->`` in ``text``."""
    begin, end = f"<!-- {name}:begin -->", f"<!-- {name}:end -->"
    if begin not in text or end not in text:
        raise GtnInputError(f"no section marked {begin} ... {end}")
    head, rest = text.split(begin, 1)
    _, tail = rest.split(end, 1)
    return f"{head}{begin}\n{content}\n{end}{tail}"


def marked_section(text: str, name: str) -> str:
    begin, end = f"<!-- {name}:begin -->", f"<!-- {name}:end -->"
    if begin not in text or end not in text:
        raise GtnInputError(f"no section marked {begin} ... {end}")
    return text.split(begin, 1)[1].split(end, 1)[0].strip("\n")


def write_csv(entries: list[dict[str, Any]], path: Path) -> None:
    fields = ["task", "method", "seeds", "n_test"] + [f"{k}{s}" for k, _, _ in METRICS for s in ("", "_ci95")]
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=fields)
        writer.writeheader()
        for e in entries:
            row = {"task": e["task"], "method": e["method"], "seeds": " ".join(map(str, e["seeds"])),
                   "n_test": e["n_test"]}
            for key, _, _ in METRICS:
                row[key], row[f"{key}_ci95"] = e["metrics"][key]["mean"], e["metrics"][key]["ci95"]
            writer.writerow(row)


def plot_fig8(groups: dict[tuple[str, str], list[dict]], path: Path) -> None:
    """Inputs per block (skill, branch) and the lowest confidence per block, mean ± 95% CI, paper beside."""
    tasks = sorted({t for t, _ in groups})
    fig, axes = plt.subplots(2, len(tasks), figsize=(5.5 * len(tasks), 7), dpi=100, squeeze=False)
    for col, task in enumerate(tasks):
        ax_in, ax_conf = axes[0, col], axes[1, col]
        methods = sorted({m for _, m in groups}, key=_method_rank)
        for method in (m for t, m in groups if t == task):
            colour = methods.index(method)  # one colour per method in every panel
            runs = groups[(task, method)]
            n_blocks = max(len(r["blocks"]) for r in runs)
            if n_blocks == 0 or not any(r.get("human_inputs") for r in runs):
                continue  # a method that learns nothing from a human (TMP, MAN) has no curve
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
        labels = max((r["blocks"] for (t, _), rs in groups.items() if t == task for r in rs), key=len)
        for ax in (ax_in, ax_conf):
            ax.set_xticks(range(len(labels)))
            ax.set_xticklabels([b["executions"] for b in labels], rotation=45 if len(labels) > 6 else 0, fontsize=8)
            ax.set_xlabel("executions")
            ax.legend(fontsize=7)
        ax_conf.axhline(0.8, color="grey", lw=0.8, ls=":")
        ax_conf.set_ylim(0, 1.05)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def kept_entries(earlier: dict[str, Any], rerun: Iterable[tuple[str, str]]) -> list[dict[str, Any]]:
    """The entries of an earlier ``table1.json`` document whose (task, method) was not rerun, each with
    ``kept_from``: the earlier report's command and commits (an entry kept twice keeps its first origin)."""
    if not isinstance(earlier, dict) or not isinstance(earlier.get("entries"), list):
        raise GtnInputError("the earlier table1.json: expected an object with a list 'entries'")
    rerun = set(rerun)
    meta = earlier.get("meta") or {}
    origin = {k: meta.get(k) for k in ("command", "code_commit", "code_commits")}
    out = []
    for i, e in enumerate(earlier["entries"]):
        if not isinstance(e, dict) or not {"task", "method", "metrics"} <= e.keys():
            raise GtnInputError(f"the earlier table1.json: entries[{i}] needs 'task', 'method' and 'metrics'")
        if (e["task"], e["method"]) not in rerun:
            out.append({**e, "kept_from": e.get("kept_from", origin)})
    return out


def report(
    sweep_dirs: str | Path | Sequence[str | Path],
    out_dir: str | Path | None = None,
    meta: dict | None = None,
    keep: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Write ``table1.json``, ``table1.md``, ``table1.csv`` and ``fig8.png`` into ``out_dir`` (default: the
    first sweep dir) from every ``summary.json`` below ``sweep_dirs``.

    ``keep``: an earlier ``table1.json`` document; its (task, method) entries that the sweeps do not rerun
    enter the table as they were (marked, with their origin), e.g. a baseline whose code did not change.
    Fig. 8 is drawn from the sweeps' runs only.

    Returns:
        The ``table1.json`` document: ``{"meta": ..., "entries": [{task, method, seeds, n_test, metrics}]}``.
    """
    dirs = [sweep_dirs] if isinstance(sweep_dirs, str | Path) else list(sweep_dirs)
    out = Path(out_dir or dirs[0])
    out.mkdir(parents=True, exist_ok=True)
    summaries = [s for d in dirs for s in load_summaries(d)]
    for s in summaries:
        missing = [k for k in REQUIRED if k not in s]
        if missing:
            raise GtnInputError(f"{s['_path']}: fields {missing} missing (made by an older experiments/run.py?)")
    groups = group(summaries)
    entries = results_entries(groups) + (kept_entries(keep, groups) if keep is not None else [])
    entries.sort(key=lambda e: (e["task"], _method_rank(e["method"])))
    results = {"meta": dict(meta or {}), "entries": entries}
    (out / "table1.json").write_text(json.dumps(results, indent=1) + "\n")
    (out / "table1.md").write_text(markdown_from_results(results) + "\n")
    write_csv(results["entries"], out / "table1.csv")
    plot_fig8(groups, out / "fig8.png")
    plot_reliability(results["entries"], out / "reliability.png")
    return results
