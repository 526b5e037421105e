"""The online learning loop of Alg. 1 on Lightning Fabric: one step = one execution (task instance).

A ``LightningModule`` + ``Trainer`` counts optimiser steps and batches; this loop's unit is an episode
(execute, maybe ask, refit), so it uses Fabric for what it is good at here: the accelerator, seeding
and loggers. Learning phase: ``n_train`` executions with the operator answering every query. Test
phase: ``n_test`` held-out problems (a separate seed stream) with learning frozen and, by default,
**no operator** (``test_mode="autonomous"``): the robot acts on its own most probable choice at every
decision, and the decisions where it would have asked are counted. ``test_mode="assisted"`` lets the
operator answer those; its success is reported as ``test_assisted_success``, never as task success.
An out-of-distribution phase (``n_ood`` problems from ``sample_ood_instance``: wider fixture ranges,
cases never demonstrated) follows the test phase under the same rules and is reported apart (``ood_*``).

Every finished execution is appended to ``episodes.jsonl`` (when ``record_path`` is given) and the
human inputs are counted from the journal, so a run resumed after a crash reports the whole run.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import statistics
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import matplotlib.pyplot as plt
import numpy as np
from lightning.fabric import Fabric
from lightning.fabric.loggers import Logger, TensorBoardLogger
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from gtn_torch.backends.base import Backend, TaskInstance
from gtn_torch.coordination.coordinator import Coordinator, EpisodeResult, StepRecord
from gtn_torch.coordination.journal import read_journal
from gtn_torch.errors import GtnInputError
from gtn_torch.loops.dashboard import final_metrics, hparams_from_config, log_episode, summary_table, write_layout

TEST_MODES = ("autonomous", "assisted")
HUMAN_KINDS_NETWORK = ("skill", "correct_skill", "confirm_skill")
HUMAN_KINDS_BRANCH = ("branch", "correct_branch", "confirm_branch")


def progress_columns() -> tuple:
    """The columns of the loop's progress bars (description, bar, done / total, elapsed, a line of info)."""
    return (TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
            TextColumn("{task.fields[info]}"))


@dataclasses.dataclass
class LoopConfig:
    """Sizes and seed streams of one run.

    Attributes:
        n_train: executions in the learning phase (the paper: 20).
        n_test: held-out problems in the frozen test phase.
        train_seed, test_seed: first instance seed of each phase (separate streams).
        test_mode: ``autonomous`` (no operator in the test phase) or ``assisted``.
        n_ood, ood_seed: problems and first seed of the out-of-distribution phase (0: none).
        block: executions per block of the per-block table (the paper's Fig. 8: 5).
        figure_every: draw the network every this many executions (0: only at the end).
        progress: show a progress bar.
    """

    n_train: int = 20
    n_test: int = 20
    train_seed: int = 0
    test_seed: int = 100_000
    test_mode: str = "autonomous"
    n_ood: int = 0
    ood_seed: int = 200_000
    block: int = 5
    figure_every: int = 5
    progress: bool = True

    def __post_init__(self) -> None:
        if self.test_mode not in TEST_MODES:
            raise GtnInputError(f"loop.test_mode: expected one of {TEST_MODES}, got {self.test_mode!r}")
        if self.n_train < 0 or self.n_test < 1 or self.block < 1 or self.n_ood < 0:
            raise GtnInputError(
                f"loop: expected n_train >= 0, n_test >= 1, n_ood >= 0, block >= 1; got {self.n_train}, "
                f"{self.n_test}, {self.n_ood}, {self.block}"
            )


@dataclasses.dataclass
class LoopResult:
    train: list[EpisodeResult]
    test: list[EpisodeResult]
    summary: dict[str, Any]
    logdir: str
    ood: list[EpisodeResult] = dataclasses.field(default_factory=list)


def episode_from_dict(data: dict[str, Any]) -> EpisodeResult:
    """Rebuild an :class:`EpisodeResult` from :meth:`EpisodeResult.to_dict` (derived keys ignored)."""
    fields = {f.name for f in dataclasses.fields(EpisodeResult)}
    step_fields = {f.name for f in dataclasses.fields(StepRecord)}
    kwargs = {k: v for k, v in data.items() if k in fields}
    kwargs["steps"] = [StepRecord(**{k: v for k, v in s.items() if k in step_fields}) for s in data["steps"]]
    kwargs["plan"] = [tuple(p) for p in data.get("plan", [])]
    return EpisodeResult(**kwargs)


class OnlineLearningLoop:
    """Run the learning and test phases of one (task family, method, seed) and log them.

    Args:
        coordinator: the policy: the Alg. 1 coordinator (already holds the branch selectors learned from
            demos), or any object with ``run_episode(initial, goal, episode) -> EpisodeResult`` (the TMP
            and MAN baselines; they have no network to draw and nothing to freeze).
        sample_instance: ``seed -> TaskInstance``.
        backend: the robot cell; reset to each instance before the coordinator runs it.
        logdir: TensorBoard root directory (used when ``loggers`` is None).
        config: :class:`LoopConfig`.
        hparams: flat dict logged with the final metrics (hparams plugin).
        extra_figures: ``coordinator -> {tag: figure}`` called at the end (e.g. decision regions).
        skill_executor: optional object with ``begin_phase(name)``, ``records`` and
            ``summary(phase) -> dict`` (e.g. :class:`gtn_torch.pipeline.SkillExecutor`): its skill success
            and reference times join the summary.
        fabric: a ready :class:`lightning.fabric.Fabric` (its loggers are used); default: CPU with a
            TensorBoard logger under ``logdir``.
        seed: passed to ``Fabric.seed_everything`` before anything runs (None: not seeded).
        record_path: ``episodes.jsonl`` of this run: finished executions are appended (fsynced) and read
            back on resume.
        journal_path: the coordinator's ``journal.jsonl``: human inputs are counted from it, so answers
            given before a crash count too.
        sample_ood_instance: ``seed -> TaskInstance`` of the out-of-distribution phase (needed when
            ``config.n_ood > 0``).
    """

    def __init__(
        self,
        coordinator: Coordinator,
        sample_instance: Callable[[int], TaskInstance],
        backend: Backend,
        logdir: str | Path | None = None,
        config: LoopConfig | None = None,
        hparams: dict[str, Any] | None = None,
        extra_figures: Callable[[Coordinator], dict[str, plt.Figure]] | None = None,
        run_name: str = "online",
        skill_executor: Any = None,
        fabric: Fabric | None = None,
        seed: int | None = None,
        record_path: str | Path | None = None,
        journal_path: str | Path | None = None,
        sample_ood_instance: Callable[[int], TaskInstance] | None = None,
    ) -> None:
        self.skill_executor = skill_executor
        self.sample_ood_instance = sample_ood_instance
        self.coordinator = coordinator
        self.sample_instance = sample_instance
        self.backend = backend
        self.config = config or LoopConfig()
        if self.config.n_ood > 0 and sample_ood_instance is None:
            raise GtnInputError("OnlineLearningLoop: loop.n_ood > 0 needs a sample_ood_instance")
        self.hparams = dict(hparams or {})
        self.extra_figures = extra_figures
        if fabric is None:
            if logdir is None:
                raise GtnInputError("OnlineLearningLoop: give a Fabric with loggers or a logdir")
            logger = TensorBoardLogger(root_dir=str(logdir), name=run_name, version=0, default_hp_metric=False)
            fabric = Fabric(accelerator="cpu", devices=1, loggers=[logger])
        self.fabric = fabric
        if seed is not None:
            self.fabric.seed_everything(int(seed))
        tensorboard = [lg for lg in fabric.loggers if isinstance(lg, TensorBoardLogger)]
        if not tensorboard:
            raise GtnInputError("OnlineLearningLoop: the Fabric needs a TensorBoardLogger for the dashboards")
        self.logger: TensorBoardLogger = tensorboard[0]
        self.writer = self.logger.experiment
        self.record_path = None if record_path is None else Path(record_path)
        self.journal_path = None if journal_path is None else Path(journal_path)

    @property
    def logdir(self) -> str:
        return self.logger.log_dir

    @property
    def loggers(self) -> list[Logger]:
        return list(self.fabric.loggers)

    def _draw_network(self, step: int) -> None:
        if getattr(self.coordinator, "gtn", None) is None:  # a non-learning baseline has no network
            return
        fig = self.coordinator.gtn.draw()  # sized to the network
        self.writer.add_figure("network/figure", fig, global_step=step, close=True)
        self.writer.add_text("network/dot", "```\n" + self.coordinator.gtn.to_dot() + "\n```", global_step=step)

    @property
    def bounds(self) -> tuple[float, float] | None:
        """``(rho_edge, rho_branch)`` of a coordinator (None for a baseline without bounds)."""
        config = getattr(self.coordinator, "config", None)
        if config is None or not hasattr(config, "rho_edge"):
            return None
        return float(config.rho_edge), float(config.rho_branch)

    def _set_mode(self, test: bool) -> None:
        config = getattr(self.coordinator, "config", None)
        if config is not None and hasattr(config, "frozen"):
            config.frozen = test
            config.autonomous = test and self.config.test_mode == "autonomous"

    def _phase(self, name: str, n: int) -> None:
        if self.skill_executor is not None:
            self.skill_executor.begin_phase(name)
        operator = getattr(self.coordinator, "operator", None)
        if operator is not None:
            phase = {"train": "learning", "test": "test", "ood": "out-of-distribution test"}[name]
            operator.notify("phase", phase=phase, n_episodes=n)

    # ---------------------------------------------------------------------------------- records
    def _load_records(self) -> dict[str, tuple[list[EpisodeResult], list[float]]]:
        """Executions finished before a resume: phase -> (results, per-task solution seconds)."""
        phases: dict[str, tuple[list[EpisodeResult], list[float]]] = {p: ([], []) for p in ("train", "test", "ood")}
        if self.record_path is None or not self.record_path.exists():
            return phases
        for number, line in enumerate(self.record_path.read_text(encoding="utf-8").split("\n")[:-1], 1):
            if not line.strip():
                continue
            try:
                rec = json.loads(line)
                result = episode_from_dict(rec["result"])
            except (json.JSONDecodeError, KeyError, TypeError) as err:
                raise GtnInputError(f"{self.record_path}: line {number} is not an episode record ({err})") from None
            if rec.get("phase") not in phases:
                raise GtnInputError(f"{self.record_path}: line {number} has an unknown phase {rec.get('phase')!r}")
            results, solution = phases[rec["phase"]]
            results.append(result)
            solution.append(float(rec["solution_s"]))
        return phases

    def _append_record(self, phase: str, result: EpisodeResult, solution_s: float) -> None:
        if self.record_path is None:
            return
        line = json.dumps({"phase": phase, "solution_s": solution_s, "result": result.to_dict()}, default=_plain)
        with open(self.record_path, "a", encoding="utf-8") as fh:
            fh.write(line + "\n")
            fh.flush()
            os.fsync(fh.fileno())

    def _run_one(self, instance: TaskInstance, index: int) -> tuple[EpisodeResult, float]:
        """One execution and its solution time: decisions plus reference computation (a search
        baseline reports its own, failed searches at their budget, in ``info['solution_time_s']``)."""
        first = len(self.skill_executor.records) if self.skill_executor is not None else 0
        observed = self.backend.reset(instance)
        result = self.coordinator.run_episode(observed, instance.goal, episode=index)
        deciding = result.info.get("solution_time_s", sum(result.decision_times_s))
        retrieval = 0.0
        if self.skill_executor is not None:
            retrieval = sum(r["retrieval_s"] for r in self.skill_executor.records[first:] if r["phase"] != "search")
        return result, float(deciding) + retrieval

    # ------------------------------------------------------------------------------------- run
    def run(self) -> LoopResult:
        cfg = self.config
        write_layout(self.writer, *(self.bounds or (None, None)))
        records = self._load_records()
        train, _ = records["train"]
        test, solution_s = records["test"]
        ood, ood_solution_s = records["ood"]
        t0 = time.perf_counter()
        with Progress(*progress_columns(), disable=not cfg.progress, transient=False) as progress:
            bar = progress.add_task("learning", total=cfg.n_train, completed=len(train), info="")
            self._set_mode(test=False)
            self._phase("train", cfg.n_train)
            for index in range(len(train), cfg.n_train):
                result, _ = self._run_one(self.sample_instance(cfg.train_seed + index), index)
                train.append(result)
                self._append_record("train", result, math.nan)
                log_episode(self.writer, result, "train", index, bounds=self.bounds)
                if cfg.figure_every and (index + 1) % cfg.figure_every == 0:
                    self._draw_network(index)
                progress.update(
                    bar,
                    advance=1,
                    info=f"inputs {result.human_inputs}, "
                    f"lowest conf {result.lowest_confidence:.2f}, ok={result.success}",
                )
            self._draw_network(cfg.n_train)
            self._set_mode(test=True)
            self._held_out_phase(progress, "test", "test", cfg.n_test, cfg.test_seed, self.sample_instance, test,
                                 solution_s)
            if cfg.n_ood:
                self._held_out_phase(progress, "ood", "out-of-distribution", cfg.n_ood, cfg.ood_seed,
                                     self.sample_ood_instance, ood, ood_solution_s)
            self._set_mode(test=False)
        summary = self.summarise(train, test, solution_s, time.perf_counter() - t0)
        if ood:
            ood_metrics = self.held_out_metrics(ood, ood_solution_s)
            summary |= {"ood_" + k.removeprefix("test_"): v for k, v in ood_metrics.items()}
        if self.skill_executor is not None:
            for phase in ("train", "test") + (("ood",) if ood else ()):
                summary |= {f"{phase}_{k}": v for k, v in self.skill_executor.summary(phase).items()}
        headline = "test_autonomous_success" if cfg.test_mode == "autonomous" else "test_assisted_success"
        self.fabric.log_dict({f"test/{headline[5:]}": summary[headline]}, step=cfg.n_train)
        if self.extra_figures is not None:
            for tag, fig in self.extra_figures(self.coordinator).items():
                self.writer.add_figure(tag, fig, global_step=cfg.n_train, close=True)
        for logger in self.loggers:
            logger.log_hyperparams(hparams_from_config(self.hparams), metrics=final_metrics(summary))
            logger.finalize("success")
        return LoopResult(train=train, test=test, summary=summary, logdir=self.logdir, ood=ood)

    def _held_out_phase(
        self,
        progress: Progress,
        phase: str,
        label: str,
        n: int,
        seed0: int,
        sample: Callable[[int], TaskInstance],
        results: list[EpisodeResult],
        solution_s: list[float],
    ) -> None:
        """Run the frozen ``phase`` ("test" or "ood") up to ``n`` problems from seed ``seed0``, appending to
        ``results`` / ``solution_s`` (which hold what finished before a resume)."""
        self._phase(phase, n)
        bar = progress.add_task(f"{label} ({self.config.test_mode})", total=n, completed=len(results), info="")
        for index in range(len(results), n):
            result, seconds = self._run_one(sample(seed0 + index), index)
            results.append(result)
            solution_s.append(seconds)
            self._append_record(phase, result, seconds)
            log_episode(self.writer, result, phase, index, bounds=self.bounds)
            progress.update(bar, advance=1, info=f"ok={result.success}")

    # --------------------------------------------------------------------------------- summary
    def _journal_records(self) -> list[dict] | None:
        """The coordinator's journal lines (None without a journal), read once per summary."""
        if self.journal_path is None or not self.journal_path.exists():
            return None
        return read_journal(self.journal_path)

    @staticmethod
    def _journal_inputs(records: Sequence[dict]) -> dict[int, tuple[int, int]]:
        """Learning-phase human inputs per episode ``{episode: (network, branch)}`` from journal lines."""
        counts: dict[int, list[int]] = {}
        for rec in records:
            if not (rec.get("human") and rec.get("learn")):
                continue
            kind = rec.get("kind")
            slot = 0 if kind in HUMAN_KINDS_NETWORK else 1 if kind in HUMAN_KINDS_BRANCH else None
            if slot is not None:
                counts.setdefault(int(rec["episode"]), [0, 0])[slot] += 1
        return {ep: (n, b) for ep, (n, b) in counts.items()}

    def summarise(
        self, train: Sequence[EpisodeResult], test: Sequence[EpisodeResult], solution_s: Sequence[float], wall_s: float
    ) -> dict[str, Any]:
        cfg = self.config
        records = self._journal_records()
        if records is not None:  # answers given before a crash are in the journal, not in the records
            journal = self._journal_inputs(records)
            per_episode = [journal.get(r.episode, (0, 0)) for r in train]
        else:
            per_episode = [
                (r.network_queries + r.skill_corrections, r.branch_queries + r.branch_corrections) for r in train
            ]
        blocks = summary_table(train, block=cfg.block, inputs=per_episode)
        decisions = [t for r in list(train) + list(test) for t in r.decision_times_s]
        refits = [t for r in train for t in r.refit_times_s if t > 0]  # steps that refit
        reasons: dict[str, int] = {}
        for step in (s for r in train for s in r.steps):
            for kind, reason, asked in (
                ("network", step.edge_reason, step.edge_queried),
                ("branch", step.branch_reason, step.branch_queried),
            ):
                if asked:
                    reasons[f"{kind}:{reason}"] = reasons.get(f"{kind}:{reason}", 0) + 1
        last = blocks[-1] if blocks else None
        return {
            "n_train": len(train),
            "test_mode": cfg.test_mode,
            "query_reasons": reasons,
            "human_inputs": sum(n + b for n, b in per_episode),
            "human_inputs_network": sum(n for n, _ in per_episode),
            "human_inputs_branch": sum(b for _, b in per_episode),
            # the last block of the learning phase (the paper's executions 16-20 for n_train = 20)
            "human_inputs_last5": (last["inputs_network"] + last["inputs_branch"]) if last else 0,
            "last_block": last["executions"] if last else None,
            # corrections of confident decisions, and answers that overrode a suggestion above the bound
            # beyond the paper (coordinator.learn_from_success): the robot's own choices a solved execution taught
            "success_samples": sum(bool(r.get("learn")) and r.get("source") == "success" for r in records or ()),
            "corrections": sum(r.skill_corrections + r.branch_corrections + r.suggestion_overrides for r in train),
            "train_task_success": sum(r.success for r in train) / len(train) if train else math.nan,
            "train_confident_wrong": sum(r.confident_wrong_skills + r.confident_wrong_branches for r in train),
            **self.held_out_metrics(test, solution_s),
            "decision_ms": 1e3 * statistics.median(decisions) if decisions else math.nan,
            # a search baseline spends its whole search on a task's first decision: the mean shows it
            "decision_ms_mean": 1e3 * statistics.fmean(decisions) if decisions else math.nan,
            "decision_ms_p95": 1e3 * _quantile(decisions, 0.95),
            "refit_ms_median": 1e3 * statistics.median(refits) if refits else math.nan,
            "refit_ms_max": 1e3 * max(refits) if refits else math.nan,
            "wall_s": wall_s,
            "blocks": blocks,
        }

    def held_out_metrics(self, results: Sequence[EpisodeResult], solution_s: Sequence[float]) -> dict[str, Any]:
        """The figures of held-out problems, named for the test phase (the OOD phase's summary carries
        them as ``ood_<name without test_>``)."""
        autonomous = self.config.test_mode == "autonomous"
        n = len(results)
        would_ask = sum(r.would_ask_network + r.would_ask_branch for r in results)
        asked = sum(r.network_queries + r.branch_queries for r in results)
        success = sum(r.success for r in results) / n if n else math.nan
        steps = [s for r in results for s in r.steps]
        return {
            "n_test": n,
            "test_autonomous_success": success if autonomous else math.nan,
            "test_assisted_success": math.nan if autonomous else success,
            "test_would_ask": would_ask if autonomous else asked,
            "test_would_ask_per_problem": (would_ask if autonomous else asked) / n if n else math.nan,
            "test_confident_wrong": sum(r.confident_wrong_skills + r.confident_wrong_branches for r in results),
            "test_wrong_decisions": sum((s.skill_correct is False) + (s.branch_correct is False) for s in steps),
            "test_no_edges": sum(r.reason == "no_edges" for r in results),
            "solution_s_per_task": statistics.median(solution_s) if solution_s else math.nan,
            "solution_s_per_task_p95": _quantile(list(solution_s), 0.95),
            # held-out decisions for calibration: [confidence of the choice, correct vs the ground truth]
            "test_decisions": _decisions(results),
        }


def _decisions(results: Sequence[EpisodeResult]) -> dict[str, list[list[float]]]:
    """Test-phase decisions with a known ground truth, per selector kind: ``[confidence, correct]``."""
    out: dict[str, list[list[float]]] = {"edge": [], "branch": []}
    for step in (s for r in results for s in r.steps):
        if step.skill_correct is not None and step.edge_reason != "no_edges":
            out["edge"].append([step.edge_confidence, float(step.skill_correct)])
        if step.branch_correct is not None and step.branch_reason not in (None, "single_branch"):
            out["branch"].append([step.branch_confidence, float(step.branch_correct)])
    return out


def _quantile(values: Sequence[float], q: float) -> float:
    """Linear-interpolation quantile (numpy's default); NaN without values."""
    return float(np.quantile(np.asarray(values, dtype=float), q)) if len(values) else math.nan


def _plain(obj: Any) -> Any:
    """JSON fallback for episode records (floats NaN stay NaN: Python's JSON reads them back)."""
    if hasattr(obj, "tolist"):
        return obj.tolist()
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")
