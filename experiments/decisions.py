"""Where the robot asks and errs: per decision (a node's edge selector, a skill's branch selector), per run.

    python experiments/decisions.py multirun/table1                  # every (task, method) below it
    python experiments/decisions.py multirun/table1 --phase ood      # the out-of-distribution problems

Reads each run's ``episodes.jsonl`` (and ``summary.json`` for its task, method and seed) and prints, per
(task, method), one Markdown table: for every decision, the human inputs in the learning phase and, in the
test (or OOD) phase, the decisions made, those it would have asked about and those it made sure and wrong,
each per run, then which seeds made the confident errors. The totals are the summaries' ``human_inputs``,
``*_would_ask`` and ``*_confident_wrong`` (:func:`gtn_torch.reporting.decision_breakdown`).
"""

from __future__ import annotations

import argparse
import sys
from collections import defaultdict
from pathlib import Path

from gtn_torch.errors import GtnInputError
from gtn_torch.reporting import decision_breakdown, load_episodes, load_summaries


def tables(run_dirs: list[Path], phase: str = "test") -> str:
    """One Markdown table per (task, method) of the runs below ``run_dirs``."""
    groups: dict[tuple[str, str], list[tuple[int, dict]]] = defaultdict(list)
    for d in run_dirs:
        for summary in load_summaries(d):
            episodes = Path(summary["_path"]).parent / "episodes.jsonl"
            if not episodes.exists():
                raise GtnInputError(f"{episodes}: missing (a run of experiments/run.py writes it)")
            counts = decision_breakdown(load_episodes(episodes))
            groups[(summary["task"], summary["method"])].append((int(summary["seed"]), counts))
    out = []
    for (task, method), runs in sorted(groups.items()):
        n = len(runs)
        decisions = sorted({key[1:] for _, counts in runs for key in counts})
        out.append(f"### {task}, {method.upper()}: {n} runs (seeds {', '.join(str(s) for s, _ in sorted(runs))})\n")
        out.append(f"| decision | learning: inputs / run | {phase}: decisions / run | would ask / run | "
                   "confident but wrong / run | wrong in seeds |")
        out.append("|---|---|---|---|---|---|")
        for kind, name in decisions:
            learning = [c.get(("train", kind, name), {}) for _, c in runs]
            held_out = [(s, c.get((phase, kind, name), {})) for s, c in runs]
            inputs = sum(c.get("asked", 0) + c.get("corrected", 0) for c in learning) / n
            mean = {f: sum(c.get(f, 0) for _, c in held_out) / n for f in ("decisions", "would_ask", "confident_wrong")}
            wrong_by_seed = sorted(((c["confident_wrong"], s) for s, c in held_out if c.get("confident_wrong")),
                                   reverse=True)
            seeds = ", ".join(f"{s} ({w})" for w, s in wrong_by_seed) or "-"
            label = f"{'edge at' if kind == 'edge' else 'branch of'} {name}"
            out.append(f"| {label} | {inputs:.2f} | {mean['decisions']:.2f} | {mean['would_ask']:.2f} | "
                       f"{mean['confident_wrong']:.2f} | {seeds} |")
        out.append("")
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("run_dirs", type=Path, nargs="+", help="run or sweep directories of experiments/run.py")
    parser.add_argument("--phase", choices=("test", "ood"), default="test", help="which held-out phase")
    args = parser.parse_args(argv)
    try:
        print(tables(args.run_dirs, args.phase))
    except (GtnInputError, OSError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
