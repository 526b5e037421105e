"""The main job: demonstrations -> skill models -> online human-in-the-loop learning -> frozen test.

    python experiments/run.py                      # bin sorting, GTN, simulated operator, 20 + 20 executions
    python experiments/run.py task=assembly        # the other application
    python experiments/run.py method=tph           # a baseline is a config swap
    python experiments/run.py operator=terminal    # you answer the robot's questions
    python experiments/run.py -m seed=0,1,2 hydra/launcher=joblib   # a local parallel sweep

Prints a summary table and, as its last line, one JSON object with the run's figures.
"""

from __future__ import annotations

import json
import logging
import math
import sys
import time
from pathlib import Path

import hydra
import torch
from hydra.core.hydra_config import HydraConfig
from hydra.utils import instantiate
from lightning.fabric import Fabric
from omegaconf import DictConfig, OmegaConf
from rich.console import Console
from rich.progress import Progress
from rich.table import Table

from gtn_torch.backends.mujoco.apps import make_application
from gtn_torch.baselines.bootstrap import bootstrap_from_planner, problems_done
from gtn_torch.baselines.tmp import TmpPlanner
from gtn_torch.config_checks import validate_run_config
from gtn_torch.coordination.coordinator import CoordinatorConfig
from gtn_torch.coordination.operators import OperatorAborted
from gtn_torch.errors import GtnInputError
from gtn_torch.loops.figures import branch_selector_regions, plot_inputs_per_block
from gtn_torch.loops.online import LoopConfig, OnlineLearningLoop, progress_columns
from gtn_torch.pipeline import SkillExecutor, prepare_demonstrations, start_states_by_skill
from gtn_torch.run_dir import open_run_dir
from gtn_torch.skills.library import SkillLibrary

log = logging.getLogger("gtn_torch.run")


def run(cfg: DictConfig, overrides: list[str] | None = None) -> dict:
    """Run one (task, method, seed) and return its summary (also used by tests and sweeps).

    ``overrides``: the command line's (resuming compares only these with the run directory's saved
    configuration; None compares everything). A finished run directory is not run again."""
    validate_run_config(cfg)
    run_dir = open_run_dir(cfg, overrides)  # held to the end: one writer per run directory
    if run_dir.finished_summary is not None:
        return run_dir.finished_summary
    cfg = run_dir.cfg
    torch.set_num_threads(int(cfg.threads))
    out_dir = Path(cfg.out_dir)
    app = make_application(cfg.task.name, OmegaConf.to_container(cfg.task.params, resolve=True))
    facts = app.fact_schema

    demos, demo_path = prepare_demonstrations(
        app, cfg.skills.cache_dir, cfg.skills.demos_per_branch, cfg.skills.demo_seed
    )
    t0 = time.perf_counter()
    library = SkillLibrary.fit(
        app.skills,
        demos,
        retrieval=OmegaConf.to_container(cfg.skills.retrieval, resolve=True),
        fitter=instantiate(cfg.skill_model),
    )
    skill_fit_s = time.perf_counter() - t0
    library.save(out_dir / "skills")
    log.info("learned %d skill models from %d demos in %.2f s", len(app.skills), len(demos), skill_fit_s)

    backend = app.make_backend()
    execute = SkillExecutor(backend, app, library, cfg.skills.executor)
    branch_feature = instantiate(cfg.features.branch)(skills=app.skills, facts=facts)
    edge_feature = instantiate(cfg.features.edge)(skills=app.skills, facts=facts)
    selector_factory = instantiate(cfg.selector.branch)(library=library, branch_feature=branch_feature)
    # Every method's factory takes these same pieces (see gtn_torch.pipeline's policies).
    policy = instantiate(cfg.method.policy)(
        app=app,
        demos=demos,
        library=library,
        backend=backend,
        executor=execute,
        operator=instantiate(cfg.operator)(app),
        branch_feature=branch_feature,
        edge_feature=edge_feature,
        branch_selector_factory=selector_factory,
        edge_selector_type=cfg.selector.edge.selector_type,
        edge_selector_params=OmegaConf.to_container(cfg.selector.edge.params, resolve=True),
        coordinator_config=CoordinatorConfig(**OmegaConf.to_container(cfg.coordinator, resolve=True)),
        journal_dir=out_dir / "journal",
        node_branch=bool(cfg.network.node_branch),
    )
    starts = start_states_by_skill(demos)
    seed_offset = int(cfg.seed) * 1_000_000
    bootstrap = bootstrap_network(cfg, app, backend, execute, policy, out_dir / "journal" / "journal.jsonl",
                                  seed_offset)
    loop_cfg = OmegaConf.to_container(cfg.loop, resolve=True)
    loop_cfg["train_seed"] += seed_offset
    loop_cfg["test_seed"] += seed_offset
    loop_cfg["ood_seed"] += seed_offset
    # the out-of-distribution split: the task's params with the cell's overrides on top
    ood_app = make_application(cfg.task.name, {**app.params, **app.ood_params()})
    loggers = [instantiate(logger) for logger in cfg.logger.loggers.values()]
    fabric = Fabric(**OmegaConf.to_container(cfg.fabric, resolve=True), loggers=loggers)
    loop = OnlineLearningLoop(
        policy,
        app.sample_instance,
        backend,
        config=LoopConfig(**loop_cfg),
        hparams=run_hparams(cfg),
        skill_executor=execute,
        extra_figures=(lambda c: {"selectors/branch_regions": branch_selector_regions(c, starts)})
        if hasattr(policy, "branch_selectors") else None,
        fabric=fabric,
        seed=int(cfg.seed),
        record_path=out_dir / "episodes.jsonl",
        journal_path=out_dir / "journal" / "journal.jsonl",
        sample_ood_instance=ood_app.sample_instance,
    )
    result = loop.run()
    summary = dict(result.summary)
    summary.update(bootstrap)
    summary.update(
        task=cfg.task.name,
        method=cfg.method.name,
        seed=int(cfg.seed),
        demo_seed=int(cfg.skills.demo_seed),
        seed_range=seed_range(cfg),
        executor=cfg.skills.executor,
        skill_fit_s=skill_fit_s,
        demos=len(demos),
        demo_file=str(demo_path),
        logdir=result.logdir,
    )
    blocks = summary["blocks"]
    fig = plot_inputs_per_block(
        {"skill": [b["inputs_network"] for b in blocks], "branch": [b["inputs_branch"] for b in blocks]},
        OmegaConf.to_container(cfg.task.paper_inputs_per_block, resolve=True),
        title=f"{cfg.task.name} / {cfg.method.name}: human inputs per 5 executions (paper hatched)",
    )
    fig.savefig(out_dir / "inputs_per_block.png")
    (out_dir / "summary.json").write_text(json.dumps(json_safe(summary), indent=2))
    return summary


def bootstrap_network(cfg: DictConfig, app, backend, executor, policy, journal_path: Path, seed_offset: int) -> dict:
    """Before the learning phase, ``bootstrap.problems`` simulated problems solved by the TMP search teach the
    network (beyond the paper; :mod:`gtn_torch.baselines.bootstrap`). Problems the journal already holds (a
    resumed run) are not searched again. Returns the summary's ``bootstrap_*`` figures (empty without one)."""
    n = int(cfg.bootstrap.problems)
    if n == 0 or not hasattr(policy, "learn_from_solution"):
        return {}
    done = problems_done(journal_path)
    planner = TmpPlanner(app, backend, executor, max_depth=int(cfg.bootstrap.max_depth),
                         time_budget_s=float(cfg.bootstrap.time_budget_s))
    seeds = [int(cfg.bootstrap.seed) + seed_offset + i for i in range(len(done), n)]
    with Progress(*progress_columns(), disable=not cfg.loop.progress, transient=False) as progress:
        bar = progress.add_task("bootstrap (TMP search)", total=n, completed=len(done), info="")

        def advance(problem) -> None:
            plan = "no plan" if problem.plan is None else f"{len(problem.plan)} skills"
            progress.update(bar, advance=1, info=f"{plan} in {problem.search_time_s:.0f} s, solved={problem.solved}")

        problems = done + bootstrap_from_planner(policy, planner, [app.sample_instance(s) for s in seeds], advance)
    policy.checkpoint({"bootstrap_problems": len(problems)})
    return {
        "bootstrap_problems": len(problems),
        "bootstrap_solved": sum(p.solved for p in problems),
        "bootstrap_samples": sum(p.samples for p in problems),
        "bootstrap_search_s": sum(p.search_time_s for p in problems),
        "bootstrap_seeds": [p.seed for p in problems],
    }


def seed_range(cfg: DictConfig) -> str:
    """``report`` when the run and demonstration seeds are both in the protocol's report range."""
    low = int(cfg.protocol.report_seed_min)
    return "report" if int(cfg.seed) >= low and int(cfg.skills.demo_seed) >= low else "tuning"


def run_hparams(cfg: DictConfig) -> dict:
    """The settings that matter for comparing runs (TensorBoard's HParams tab)."""
    edge = OmegaConf.to_container(cfg.selector.edge.params, resolve=True)
    return {
        "task": cfg.task.name,
        "method": cfg.method.name,
        "seed": int(cfg.seed),
        "demo_seed": int(cfg.skills.demo_seed),
        "operator": str(cfg.operator._target_).rsplit(".", 1)[-1],
        "executor": cfg.skills.executor,
        "features": str(cfg.features.branch._target_).rsplit(".", 1)[-1],
        "branch_selector": str(cfg.selector.branch._target_).rsplit(".", 1)[-1],
        "edge_selector": cfg.selector.edge.selector_type,
        "l2": float(edge.get("l2", float("nan"))),
        "rho_edge": float(cfg.coordinator.rho_edge),
        "rho_branch": float(cfg.coordinator.rho_branch),
        "novelty_threshold": cfg.coordinator.novelty_threshold,
        "confirm_below": cfg.coordinator.confirm_below,
        "min_samples": int(cfg.coordinator.min_samples),
        "max_steps": int(cfg.coordinator.max_steps),
        "n_train": int(cfg.loop.n_train),
        "n_test": int(cfg.loop.n_test),
        "n_ood": int(cfg.loop.get("n_ood", 0)),
        "test_mode": cfg.loop.test_mode,
        "demos_per_branch": int(cfg.skills.demos_per_branch),
        "bootstrap_problems": int(cfg.bootstrap.problems),
    }


def json_safe(value):
    """NaN / inf -> None, so the output is strict JSON."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, list):
        return [json_safe(v) for v in value]
    return value


def print_summary(summary: dict) -> None:
    console = Console()
    table = Table(title=f"{summary['task']} / {summary['method']} / seed {summary['seed']}")
    for col in ("executions", "network inputs", "branch inputs", "lowest confidence", "success"):
        table.add_column(col, justify="right")
    for b in summary["blocks"]:
        low = b["lowest_confidence"]
        table.add_row(
            b["executions"],
            str(b["inputs_network"]),
            str(b["inputs_branch"]),
            "-" if math.isnan(low) else f"{low:.2f}",
            f"{b['success']:.0%}",
        )
    console.print(table)
    if summary["test_mode"] == "autonomous":
        test = (
            f"test autonomous success {summary['test_autonomous_success']:.0%} over {summary['n_test']} problems "
            f"(would have asked {summary['test_would_ask']} times, {summary['test_would_ask_per_problem']:.2f} per "
            f"problem; confident but wrong {summary['test_confident_wrong']})"
        )
    else:
        test = (
            f"test ASSISTED success {summary['test_assisted_success']:.0%} (the operator answered "
            f"{summary['test_would_ask']} times: not autonomous)"
        )
    console.print(test)
    if summary.get("ood_n_test"):
        console.print(
            f"out of distribution: autonomous success {summary['ood_autonomous_success']:.0%} over "
            f"{summary['ood_n_test']} problems (would have asked {summary['ood_would_ask']} times, confident but "
            f"wrong {summary['ood_confident_wrong']}, skill success {summary['ood_skill_success']:.0%})"
        )
    console.print(
        f"learning: human inputs {summary['human_inputs']} over {summary['n_train']} executions (executions "
        f"{summary['last_block']}: {summary['human_inputs_last5']}), confident but wrong "
        f"{summary['train_confident_wrong']}; decision {summary['decision_ms']:.1f} ms (p95 "
        f"{summary['decision_ms_p95']:.1f}), refit {summary['refit_ms_median']:.1f} ms (max "
        f"{summary['refit_ms_max']:.1f}), skills learned in {summary['skill_fit_s']:.2f} s, test skill success "
        f"{summary['test_skill_success']:.0%}, solution {1e3 * summary['solution_s_per_task']:.0f} ms per task"
    )
    if summary.get("bootstrap_problems"):
        console.print(
            f"bootstrap: the TMP search solved {summary['bootstrap_solved']} of {summary['bootstrap_problems']} "
            f"simulated problems in {summary['bootstrap_search_s']:.0f} s and taught {summary['bootstrap_samples']} "
            "samples before the first question"
        )
    console.print(f"why the robot asked: {summary['query_reasons']}")
    console.print(f"TensorBoard: tensorboard --logdir {summary['logdir']}")


@hydra.main(version_base="1.3", config_path="../configs", config_name="run")
def main(cfg: DictConfig) -> float:
    try:
        summary = run(cfg, list(HydraConfig.get().overrides.task))
    except OperatorAborted as stop:
        print(f"stopped by the operator ({stop}); everything answered is in {Path(cfg.out_dir) / 'journal'}.")
        print(f"resume with: python experiments/run.py hydra.run.dir={cfg.out_dir}")
        return math.nan
    except GtnInputError as err:  # bad input: its message names the file or field, no traceback
        print(f"error: {err}", file=sys.stderr)
        raise SystemExit(2) from None
    print_summary(summary)
    bulky = ("blocks", "query_reasons", "test_decisions", "ood_decisions")
    print(json.dumps(json_safe({k: v for k, v in summary.items() if k not in bulky})))
    headline = summary["test_autonomous_success"] if summary["test_mode"] == "autonomous" else math.nan
    return float(headline)


if __name__ == "__main__":
    main()
