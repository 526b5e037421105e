"""Benchmark: learned-skill success under the expert's decisions, per cell and demonstration seed.

For each cell and each demo seed the demonstrations are recorded (or loaded from the cache,
:func:`gtn_torch.pipeline.prepare_demonstrations`), one TP-HSMM per skill is fitted
(:meth:`SkillLibrary.fit`), and ``--problems`` instances (seeds ``--problem-seed0 + i``, disjoint from the
demos' ``seed * 100_000 + i``) are run with the expert's decisions and the learned skills executing: a
task stops at the first skill whose effect is not reached. Counted: effects reached per (skill, branch),
per demo seed, and tasks solved.

Tuning uses demo seeds below 10000 and problem seeds 5000-5999 (the default); never report seeds.

Run: ``python benchmarks/learned_skills.py [--cells assembly,bin_sorting] [--demo-seeds 1,2,3]
[--problems 20] [--demos-per-branch 3] [--problem-seed0 5000]
[--carry-rotation-rule frames|spread] [--release-ramp-steps N]`` (the last two override the library's
module constants, for ablations). The demos are cached under ``$GTN_CACHE`` (default
``~/.cache/gtn_torch``; the main job's cache, so its demos are shared). The LAST line is one JSON object:
``{"learned_skill_success": {cell: {mean, worst_seed, worst, per_seed, per_branch, tasks_solved,
demos_per_branch, demo_seeds, problems}}, "record_s_per_demo": {...}}``.
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import time

import torch

from gtn_torch.backends.application import expert_rollout
from gtn_torch.backends.mujoco.apps import make_application
from gtn_torch.pipeline import prepare_demonstrations
from gtn_torch.skills.library import SkillLibrary


def run_problems(app, lib, seeds, progress=None, task=None, failures=None):
    """The expert's decisions, the learned skills executing: (ok, total) Counters per (skill, branch) and
    tasks solved. ``failures`` (a list) gets ``(problem seed, step, skill, branch)`` of each failed effect."""
    backend = app.make_backend()
    ok, total, solved = collections.Counter(), collections.Counter(), 0
    for seed in seeds:
        run = expert_rollout(app, backend, app.sample_instance(seed), reference=lib.reference,
                             stop_at_missed_effect=True)
        for step_index, step in enumerate(run.steps):
            total[step.decision] += 1
            ok[step.decision] += step.effect_reached
            if not step.effect_reached and failures is not None:
                failures.append((seed, step_index, *step.decision))
        solved += int(run.solved)
        if progress is not None:
            progress.advance(task)
    return ok, total, solved


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cells", default="assembly,bin_sorting")
    ap.add_argument("--demo-seeds", default="1,2,3")
    ap.add_argument("--problems", type=int, default=20)
    ap.add_argument("--demos-per-branch", type=int, default=3)
    ap.add_argument("--problem-seed0", type=int, default=5000)
    ap.add_argument("--carry-rotation-rule", default=None, help="library.CARRY_ROTATION_RULE (frames|spread)")
    ap.add_argument("--release-ramp-steps", type=int, default=None, help="library.RELEASE_RAMP_STEPS (0: none)")
    ap.add_argument("--speed-limit-margin", type=float, default=None,
                    help="library.SPEED_LIMIT_MARGIN (0: no retiming of references)")
    ap.add_argument("--cache", default=os.environ.get("GTN_CACHE", os.path.expanduser("~/.cache/gtn_torch")))
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    import gtn_torch.skills.library as library

    if args.speed_limit_margin is not None:
        library.SPEED_LIMIT_MARGIN = args.speed_limit_margin or None
    if args.carry_rotation_rule is not None:
        library.CARRY_ROTATION_RULE = args.carry_rotation_rule
    if args.release_ramp_steps is not None:
        library.RELEASE_RAMP_STEPS = args.release_ramp_steps
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
    from rich.table import Table

    cells = [c for c in args.cells.split(",") if c]
    demo_seeds = [int(s) for s in args.demo_seeds.split(",") if s]
    problems = list(range(args.problem_seed0, args.problem_seed0 + args.problems))
    console = Console(stderr=True)
    result, record_cost = {}, {}
    for cell in cells:
        app = make_application(cell)
        per_seed, tasks = {}, {}
        ok_all, tot_all = collections.Counter(), collections.Counter()
        fails: dict[int, list] = {}
        for ds in demo_seeds:
            t0 = time.perf_counter()
            demos, path = prepare_demonstrations(app, args.cache, args.demos_per_branch, ds)
            dt = time.perf_counter() - t0
            if dt > 5.0:  # recorded now (a cached load takes well under a second)
                record_cost.setdefault(cell, []).append(dt / max(len(demos), 1))
            lib = SkillLibrary.fit(app.skills, demos)
            fails[ds] = []
            with Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                          console=console, transient=True) as bar:
                task = bar.add_task(f"{cell} demo seed {ds}", total=len(problems))
                ok, total, solved = run_problems(app, lib, problems, bar, task, fails[ds])
            ok_all.update(ok)
            tot_all.update(total)
            per_seed[ds] = sum(ok.values()) / max(sum(total.values()), 1)
            tasks[ds] = solved / len(problems)
            console.print(f"{cell} demo seed {ds}: skill success {per_seed[ds]:.3f}, tasks {solved}/{len(problems)}, "
                          f"failures {fails[ds]}")
        worst_seed = min(per_seed, key=per_seed.get)
        per_branch = {f"{s}/{b}": {"ok": ok_all[(s, b)], "total": tot_all[(s, b)]} for s, b in sorted(tot_all)}
        result[cell] = {
            "mean": sum(per_seed.values()) / len(per_seed),
            "worst_seed": worst_seed,
            "worst": per_seed[worst_seed],
            "per_seed": per_seed,
            "per_branch": per_branch,
            "tasks_solved": tasks,
            "failures": {str(k): v for k, v in fails.items()},
            "demos_per_branch": args.demos_per_branch,
            "demo_seeds": demo_seeds,
            "problems": len(problems),
            "carry_rotation_rule": library.CARRY_ROTATION_RULE,
            "release_ramp_steps": library.RELEASE_RAMP_STEPS,
            "speed_limit_margin": library.SPEED_LIMIT_MARGIN,
        }
        table = Table(title=f"{cell}: learned-skill success, expert decisions ({len(problems)} problems per demo seed)")
        table.add_column("skill/branch")
        for ds in demo_seeds:
            table.add_column(f"seed {ds}")
        table.add_column("all")
        by_seed = collections.defaultdict(lambda: collections.Counter())
        for ds in demo_seeds:
            for _seed, _step, s, b in fails[ds]:
                by_seed[f"{s}/{b}"][ds] += 1
        for key, v in per_branch.items():
            table.add_row(key, *[f"-{by_seed[key][ds]}" if by_seed[key][ds] else "" for ds in demo_seeds],
                          f"{v['ok']}/{v['total']}")
        table.add_row("skill success", *[f"{per_seed[ds]:.3f}" for ds in demo_seeds], f"{result[cell]['mean']:.3f}")
        table.add_row("tasks solved", *[f"{tasks[ds]:.2f}" for ds in demo_seeds], "")
        Console().print(table)
    out = {"learned_skill_success": result,
           "record_s_per_demo": {k: sum(v) / len(v) for k, v in record_cost.items()}}
    print(json.dumps(out, default=lambda o: o.item() if hasattr(o, "item") else str(o)))
    return out


if __name__ == "__main__":
    main()
