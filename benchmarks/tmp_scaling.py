"""TMP's search time and solved fraction by plan length, beside GTN's solution time per task.

    OMP_NUM_THREADS=1 python benchmarks/tmp_scaling.py [--per-length 2] [--budget 120] \
        [--gtn-sweep multirun/table1] [--out docs/results]

For each cell, problems are drawn from the report seeds (the default distribution, and for bin sorting
also its longest family: a cornered box with the barcode on top, product B, five skills) until each plan
length has ``--per-length`` problems; a problem's plan length is the number of skills the ground-truth
operator needs with the scripted skills. TMP (``gtn_torch.baselines.tmp.TmpPlanner``) searches each with the
scripted skills too, so the figure measures the search, not skill failures. GTN's solution time per task
(decisions plus trajectory retrieval) comes from a Table I sweep's test episodes, grouped by the length of
the plan it executed. Writes ``tmp_scaling.json`` and ``tmp_scaling.png``; the last line printed is the JSON
``{"tmp_solve_s_by_plan_length": {cell: {length: median s}}, ...}``.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from collections import defaultdict
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from rich.progress import track  # noqa: E402

from gtn_torch.backends.application import expert_rollout  # noqa: E402
from gtn_torch.backends.mujoco.apps import make_application  # noqa: E402
from gtn_torch.baselines.tmp import TmpPlanner  # noqa: E402
from gtn_torch.pipeline import SkillExecutor  # noqa: E402

# bin sorting's longest family: press_shift, pick_bin, flip, scan, sort
LONG_FAMILIES = {"bin_sorting": {"p_corner": 1.0, "p_wall": 0.0, "p_barcode_top": 1.0, "p_barcode_bottom": 0.0,
                                 "p_product_a": 0.0}}


def expert_plan_length(app, backend, instance, max_steps: int = 12) -> int | None:
    """Skills the ground-truth operator needs with the scripted skills (None: it does not solve it)."""
    run = expert_rollout(app, backend, instance, max_steps=max_steps)
    return len(run.plan) if run.stop == "solved" else None


# the plan lengths each cell's problems have (ground truth with scripted skills)
PLAN_LENGTHS = {"assembly": (2, 3, 4), "bin_sorting": (3, 4, 5)}


def problems_by_length(cell: str, per_length: int, seed0: int, max_draws: int = 40) -> dict[int, list]:
    """Plan length -> up to ``per_length`` (params, instance) pairs from seeds ``seed0, seed0 + 1, ...`` of the
    default distribution, then of the cell's long family (if any) for the lengths still missing."""
    families = [{}] + ([LONG_FAMILIES[cell]] if cell in LONG_FAMILIES else [])
    out: dict[int, list] = defaultdict(list)
    wanted = PLAN_LENGTHS[cell]
    for params in families:
        app = make_application(cell, params)
        backend = app.make_backend()
        for seed in range(seed0, seed0 + max_draws):
            if all(len(out[k]) >= per_length for k in wanted):
                break
            inst = app.sample_instance(seed)
            length = expert_plan_length(app, backend, inst)
            if length and len(out[length]) < per_length:
                out[length].append((params, inst))
    return dict(sorted((k, v) for k, v in out.items() if v))


def tmp_times(cell: str, problems: dict[int, list], budget_s: float) -> dict[int, list[dict]]:
    out: dict[int, list[dict]] = {}
    for length, items in problems.items():
        rows = []
        for params, inst in track(items, description=f"TMP {cell}, plans of {length} skills"):
            app = make_application(cell, params)
            backend = app.make_backend()
            planner = TmpPlanner(app, backend, SkillExecutor(backend, app, kind="expert"), time_budget_s=budget_s)
            t0 = time.perf_counter()
            found = planner.search(backend.reset(inst), inst.goal)
            rows.append({
                "seed": inst.seed, "params": params, "solved": found.plan is not None,
                "search_s": time.perf_counter() - t0, "rollouts": found.rollouts,
                "plan_length_found": None if found.plan is None else len(found.plan),
            })
        out[length] = rows
    return out


def gtn_times(sweep: Path | None) -> dict[str, dict[int, list[float]]]:
    """cell -> executed plan length -> GTN's solution seconds of solved test problems (from episodes.jsonl)."""
    out: dict[str, dict[int, list[float]]] = defaultdict(lambda: defaultdict(list))
    if sweep is None:
        return out
    for path in sorted(sweep.glob("*/gtn/seed*/episodes.jsonl")):
        cell = path.parts[-4]
        for line in path.read_text().splitlines():
            rec = json.loads(line)
            if rec["phase"] == "test" and rec["result"]["success"]:
                out[cell][len(rec["result"]["plan"])].append(float(rec["solution_s"]))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cells", default="assembly,bin_sorting")
    parser.add_argument("--per-length", type=int, default=2)
    parser.add_argument("--budget", type=float, default=120.0, help="TMP's time budget per search (s)")
    parser.add_argument("--seed0", type=int, default=10000, help="first problem seed (report range)")
    parser.add_argument("--gtn-sweep", type=Path, default=None, help="a Table I sweep directory (GTN's times)")
    parser.add_argument("--out", type=Path, default=None, help="folder for tmp_scaling.json / .png")
    parser.add_argument("--tmp-json", type=Path, default=None,
                        help="reuse TMP's measurements from this tmp_scaling.json (only GTN's times are read anew)")
    parser.add_argument("--note", default=None, help="recorded with the results, e.g. what else ran on the machine")
    parser.add_argument("--gtn-sweeps", type=Path, nargs="*", default=(), help="more Table I sweep directories")
    args = parser.parse_args()
    gtn = gtn_times(args.gtn_sweep)
    for sweep in args.gtn_sweeps:
        for cell, by_length in gtn_times(sweep).items():
            for length, times in by_length.items():
                gtn[cell][length].extend(times)
    result: dict = {"budget_s": args.budget, "per_length": args.per_length, "seed0": args.seed0,
                    "skills": "scripted", "cells": {}}
    if args.tmp_json is not None:
        result = json.loads(args.tmp_json.read_text())
        for cell, data in result["cells"].items():
            for length, entry in data.items():
                times = gtn[cell].get(int(length), [])
                entry["gtn_solution_s_median"] = statistics.median(times) if times else None
                entry["gtn_problems"] = len(times)
    if args.note:
        result["note"] = args.note
    for cell in args.cells.split(",") if args.tmp_json is None else ():
        problems = problems_by_length(cell, args.per_length, args.seed0)
        rows = tmp_times(cell, problems, args.budget)
        result["cells"][cell] = {
            str(length): {
                "tmp_search_s": [r["search_s"] for r in rs],
                "tmp_search_s_median": statistics.median(r["search_s"] for r in rs),
                "tmp_solved": sum(r["solved"] for r in rs) / len(rs),
                "tmp_rollouts": [r["rollouts"] for r in rs],
                "seeds": [r["seed"] for r in rs],
                "families": [r["params"] or "default" for r in rs],
                "gtn_solution_s_median": statistics.median(gtn[cell][length]) if gtn[cell].get(length) else None,
                "gtn_problems": len(gtn[cell].get(length, [])),
            }
            for length, rs in rows.items()
        }
    headline = {
        "tmp_solve_s_by_plan_length": {
            c: {k: v["tmp_search_s_median"] for k, v in d.items()} for c, d in result["cells"].items()
        },
        "tmp_solved_by_plan_length": {
            c: {k: v["tmp_solved"] for k, v in d.items()} for c, d in result["cells"].items()
        },
    }
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "tmp_scaling.json").write_text(json.dumps(result, indent=2))
        plot(result, args.out / "tmp_scaling.png")
    print(json.dumps(headline))


def plot(result: dict, path: Path) -> None:
    fig, axes = plt.subplots(1, len(result["cells"]), figsize=(5 * len(result["cells"]), 3.6), squeeze=False)
    for ax, (cell, data) in zip(axes[0], result["cells"].items()):
        lengths = [int(k) for k in data]
        for k, v in data.items():
            ax.scatter([int(k)] * len(v["tmp_search_s"]), v["tmp_search_s"], color="tab:red", alpha=0.5, s=18)
            ax.annotate(f"{v['tmp_solved']:.0%}", (int(k), max(v["tmp_search_s"])), textcoords="offset points",
                        xytext=(6, 4), fontsize=8, color="tab:red")
        ax.plot(lengths, [v["tmp_search_s_median"] for v in data.values()], "-o", color="tab:red",
                label="TMP search (median; % solved)")
        gl = [(int(k), v["gtn_solution_s_median"]) for k, v in data.items() if v["gtn_solution_s_median"]]
        if gl:
            ax.plot(*zip(*gl), "-s", color="tab:blue", label="GTN solution (median)")
        ax.axhline(result["budget_s"], color="gray", ls=":", lw=1, label=f"TMP budget {result['budget_s']:.0f} s")
        ax.set_yscale("log")
        ax.set_xticks(lengths)
        ax.set_xlabel("plan length (skills)")
        ax.set_ylabel("seconds per task")
        ax.set_title(cell.replace("_", " "))
        ax.legend(fontsize=7, loc="center right")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    main()
