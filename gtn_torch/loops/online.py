"""The online learning loop of Alg. 1 on Lightning Fabric: one step = one execution (task instance).

A ``LightningModule`` + ``Trainer`` counts optimiser steps and batches; this loop's unit is an episode
(execute, maybe ask, refit), so it uses Fabric only for what it is good at here: loggers, seeding and
``log_dict``. Learning phase: ``n_train`` executions with the operator answering every query. Test
phase: ``n_test`` held-out problems (a separate seed stream) with learning frozen.
"""

from __future__ import annotations

import dataclasses
import statistics
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import matplotlib.pyplot as plt
from lightning.fabric import Fabric
from lightning.fabric.loggers import TensorBoardLogger
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from gtn_torch.backends.base import Backend, TaskInstance
from gtn_torch.coordination.coordinator import Coordinator, EpisodeResult
from gtn_torch.loops.dashboard import log_episode, summary_table, write_layout


@dataclasses.dataclass
class LoopConfig:
    """Sizes and seed streams of one run.

    Attributes:
        n_train: executions in the learning phase (the paper: 20).
        n_test: held-out problems in the frozen test phase.
        train_seed, test_seed: first instance seed of each phase (separate streams).
        figure_every: draw the network every this many executions (0: only at the end).
        progress: show a progress bar.
    """

    n_train: int = 20
    n_test: int = 20
    train_seed: int = 0
    test_seed: int = 100_000
    figure_every: int = 5
    progress: bool = True


@dataclasses.dataclass
class LoopResult:
    train: list[EpisodeResult]
    test: list[EpisodeResult]
    summary: dict[str, Any]
    logdir: str


class OnlineLearningLoop:
    """Run the learning and test phases of one (task family, method, seed) and log them.

    Args:
        coordinator: the policy: the Alg. 1 coordinator (already holds the branch selectors learned from
            demos), or any object with ``run_episode(initial, goal, episode) -> EpisodeResult`` (the TMP
            and MAN baselines; they have no network to draw and nothing to freeze).
        sample_instance: ``seed -> TaskInstance``.
        backend: the robot cell; reset to each instance before the coordinator runs it.
        logdir: TensorBoard root directory.
        config: :class:`LoopConfig`.
        hparams: flat dict logged with the final metrics (hparams plugin).
        extra_figures: ``coordinator -> {tag: figure}`` called at the end (e.g. decision regions).
        skill_executor: optional object with ``begin_phase(name)`` and ``summary(phase) -> dict`` (e.g.
            :class:`gtn_torch.pipeline.SkillExecutor`): its skill success and reference times join the
            summary.
    """

    def __init__(
        self,
        coordinator: Coordinator,
        sample_instance: Callable[[int], TaskInstance],
        backend: Backend,
        logdir: str | Path,
        config: LoopConfig | None = None,
        hparams: dict[str, Any] | None = None,
        extra_figures: Callable[[Coordinator], dict[str, plt.Figure]] | None = None,
        run_name: str = "online",
        skill_executor: Any = None,
    ) -> None:
        self.skill_executor = skill_executor
        self.coordinator = coordinator
        self.sample_instance = sample_instance
        self.backend = backend
        self.config = config or LoopConfig()
        self.hparams = dict(hparams or {})
        self.extra_figures = extra_figures
        self.logger = TensorBoardLogger(root_dir=str(logdir), name=run_name, version=0, default_hp_metric=False)
        self.fabric = Fabric(accelerator="cpu", devices=1, loggers=[self.logger])
        self.writer = self.logger.experiment

    @property
    def logdir(self) -> str:
        return self.logger.log_dir

    def _draw_network(self, step: int) -> None:
        if getattr(self.coordinator, "gtn", None) is None:  # a non-learning baseline has no network
            return
        fig, ax = plt.subplots(figsize=(6, 4.5), dpi=100)
        self.coordinator.gtn.draw(ax)
        self.writer.add_figure("network/figure", fig, global_step=step, close=True)
        self.writer.add_text("network/dot", "```\n" + self.coordinator.gtn.to_dot() + "\n```", global_step=step)

    def _freeze(self, frozen: bool) -> None:
        config = getattr(self.coordinator, "config", None)
        if config is not None and hasattr(config, "frozen"):
            config.frozen = frozen

    def _phase(self, name: str) -> None:
        if self.skill_executor is not None:
            self.skill_executor.begin_phase(name)

    def _episode(self, instance: TaskInstance, index: int) -> EpisodeResult:
        observed = self.backend.reset(instance)
        return self.coordinator.run_episode(observed, instance.goal, episode=index)

    def run(self) -> LoopResult:
        cfg = self.config
        write_layout(self.writer)
        train: list[EpisodeResult] = []
        test: list[EpisodeResult] = []
        first = getattr(self.coordinator, "episodes_run", 0)  # > 0 when resumed from a journal
        t0 = time.perf_counter()
        columns = (
            TextColumn("{task.description}"),
            BarColumn(),
            MofNCompleteColumn(),
            TimeElapsedColumn(),
            TextColumn("{task.fields[info]}"),
        )
        with Progress(*columns, disable=not cfg.progress, transient=False) as progress:
            bar = progress.add_task("learning", total=cfg.n_train, completed=first, info="")
            self._freeze(False)
            self._phase("train")
            for index in range(first, cfg.n_train):
                result = self._episode(self.sample_instance(cfg.train_seed + index), index)
                train.append(result)
                log_episode(self.writer, result, "train", index)
                if cfg.figure_every and (index + 1) % cfg.figure_every == 0:
                    self._draw_network(index)
                progress.update(
                    bar,
                    advance=1,
                    info=f"inputs {result.human_inputs}, "
                    f"lowest conf {result.lowest_confidence:.2f}, ok={result.success}",
                )
            self._draw_network(cfg.n_train)
            self._freeze(True)
            self._phase("test")
            bar = progress.add_task("frozen test", total=cfg.n_test, info="")
            for index in range(cfg.n_test):
                result = self._episode(self.sample_instance(cfg.test_seed + index), index)
                test.append(result)
                log_episode(self.writer, result, "test", index)
                progress.update(bar, advance=1, info=f"ok={result.success}")
            self._freeze(False)
        summary = self._summary(train, test, time.perf_counter() - t0)
        if self.skill_executor is not None:
            for phase in ("train", "test"):
                summary |= {f"{phase}_{k}": v for k, v in self.skill_executor.summary(phase).items()}
            summary["solution_ms"] = summary["decision_ms_mean"] + self.skill_executor.summary()["retrieval_ms"]
        self.fabric.log_dict({"test/task_success": summary["test_task_success"]}, step=cfg.n_train)
        if self.extra_figures is not None:
            for tag, fig in self.extra_figures(self.coordinator).items():
                self.writer.add_figure(tag, fig, global_step=cfg.n_train, close=True)
        final = {k: v for k, v in summary.items() if isinstance(v, int | float)}
        self.logger.log_hyperparams(self.hparams, metrics={f"final/{k}": v for k, v in final.items()})
        self.logger.finalize("success")
        return LoopResult(train=train, test=test, summary=summary, logdir=self.logdir)

    @staticmethod
    def _summary(train: list[EpisodeResult], test: list[EpisodeResult], wall_s: float) -> dict[str, Any]:
        decisions = [t for r in train + test for t in r.decision_times_s]
        refits = [t for r in train for t in r.refit_times_s if t > 0]  # steps that refit
        last5 = train[-5:]
        reasons: dict[str, int] = {}
        for step in (s for r in train for s in r.steps):
            for kind, reason, asked in (
                ("network", step.edge_reason, step.edge_queried),
                ("branch", step.branch_reason, step.branch_queried),
            ):
                if asked:
                    key = f"{kind}:{reason}"
                    reasons[key] = reasons.get(key, 0) + 1
        return {
            "query_reasons": reasons,
            "human_inputs": sum(r.human_inputs for r in train),
            "human_inputs_network": sum(r.network_queries for r in train),
            "human_inputs_branch": sum(r.branch_queries for r in train),
            "human_inputs_last5": sum(r.human_inputs for r in last5),
            "train_task_success": sum(r.success for r in train) / max(len(train), 1),
            "test_task_success": sum(r.success for r in test) / max(len(test), 1),
            "test_needs_human": sum(r.network_queries + r.branch_queries for r in test),
            "confident_wrong": sum(r.confident_wrong_skills + r.confident_wrong_branches for r in train + test),
            "corrections": sum(r.skill_corrections + r.branch_corrections for r in train),
            "decision_ms": 1e3 * statistics.median(decisions) if decisions else float("nan"),
            # a search baseline spends its whole search on a task's first decision: the mean shows it
            "decision_ms_mean": 1e3 * statistics.fmean(decisions) if decisions else float("nan"),
            "decision_ms_p95": 1e3 * sorted(decisions)[int(0.95 * (len(decisions) - 1))] if decisions else float("nan"),
            "refit_ms": 1e3 * statistics.median(refits) if refits else float("nan"),
            "wall_s": wall_s,
            "blocks": summary_table(train),
        }
