"""The whole pipeline as plain functions: demonstrations -> skill models -> coordinator -> online loop.

Hydra entry points (``experiments/``) and users' own scripts compose these; nothing here imports
Hydra. Each function takes ready objects (an ``Application``, a ``SkillLibrary``, feature extractors,
selector factories) so every ablation is a different argument, not a different code path.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import logging
import os
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

from gtn_torch.backends.application import Application, TaskFailedError
from gtn_torch.backends.base import Backend, ExecutionOutcome
from gtn_torch.coordination.coordinator import Coordinator, CoordinatorConfig, build_branch_selectors
from gtn_torch.coordination.gtn import GeometricTaskNetwork
from gtn_torch.coordination.journal import Journal, resume
from gtn_torch.coordination.operators import Operator
from gtn_torch.data import Demonstration, load_demonstrations, save_demonstrations
from gtn_torch.errors import GtnInputError
from gtn_torch.features.extractors import FeatureExtractor
from gtn_torch.selectors.base import Selector
from gtn_torch.selectors.precondition import GaussianPreconditionSelector
from gtn_torch.skills.library import SkillLibrary
from gtn_torch.skills.spec import SkillSpec
from gtn_torch.state import State

log = logging.getLogger(__name__)

ExecuteSkill = Callable[[str, str, State, State], ExecutionOutcome]  # (skill, branch, state, goal)


def prepare_demonstrations(
    app: Application, cache_dir: str | Path, demos_per_branch: int = 2, seed: int = 0
) -> tuple[list[Demonstration], Path]:
    """Load the application's demonstrations from ``cache_dir``, or record them with the scripted
    demonstrator and save them there first (HDF5; the file name holds application, demonstrator version,
    a digest of the problem distribution's params, count and seed, so demos of another distribution are
    never reused)."""
    from gtn_torch.backends.mujoco.demonstrator import DEMONSTRATOR_VERSION, generate_demonstrations

    params = hashlib.sha1(json.dumps(app.params, sort_keys=True).encode()).hexdigest()[:8]
    name = f"{app.name}_demos_v{DEMONSTRATOR_VERSION}_p{params}_n{demos_per_branch}_seed{seed}.h5"
    path = Path(cache_dir) / name
    path.parent.mkdir(parents=True, exist_ok=True)
    # Parallel sweep jobs share the cache: one records while the others wait on the lock, and the
    # file appears atomically, so nobody reads a half-written one.
    with open(path.with_suffix(".lock"), "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if path.exists():
            return load_demonstrations(path, skills=app.skills), path
        log.info("recording %d demonstrations per branch of %s (seed %d)", demos_per_branch, app.name, seed)
        t0 = time.perf_counter()
        demos = generate_demonstrations(app, seed=seed, demos_per_branch=demos_per_branch)
        tmp = path.with_suffix(f".{os.getpid()}.tmp")
        save_demonstrations(tmp, demos)
        os.replace(tmp, path)
        log.info("recorded %d demonstrations in %.1f s -> %s", len(demos), time.perf_counter() - t0, path)
    return demos, path


def start_states_by_skill(demos: Sequence[Demonstration]) -> dict[str, list[tuple[State, str]]]:
    """skill -> [(state at the start of a demonstration, its branch)]: the branch selectors' first data."""
    out: dict[str, list[tuple[State, str]]] = {}
    for demo in demos:
        out.setdefault(demo.skill, []).append((demo.states()[0], demo.branch))
    return out


class SkillExecutor:
    """``(skill, branch, state, goal) -> ExecutionOutcome`` on ``backend``, with per-execution records.

    ``kind="learned"`` retrieves the reference from the learned skill models (the paper's system);
    ``kind="expert"`` uses the application's scripted skills (an oracle ablation that isolates the
    coordination from skill learning). Every execution is recorded with its phase (set by the loop
    through :meth:`begin_phase`), the reference's computation time and whether the skill reached its
    effect (the application's physical test), for the skill-success and solution-time metrics.
    """

    def __init__(self, backend: Backend, app: Application, library: SkillLibrary | None = None, kind: str = "learned"):
        if kind not in ("learned", "expert"):
            raise GtnInputError(f"SkillExecutor: kind must be 'learned' or 'expert', got {kind!r}")
        if kind == "learned" and library is None:
            raise GtnInputError("SkillExecutor: kind='learned' needs a SkillLibrary")
        self.backend, self.app, self.library, self.kind = backend, app, library, kind
        self.phase = "train"
        self.records: list[dict[str, Any]] = []

    def begin_phase(self, phase: str) -> None:
        self.phase = phase

    def reference(self, skill: str, branch: str, state: State, goal: State):
        if self.kind == "learned":
            return self.library.reference(skill, branch, state, goal)
        return self.app.expert_reference(skill, branch, state, goal)

    def __call__(self, skill: str, branch: str, state: State, goal: State) -> ExecutionOutcome:
        t0 = time.perf_counter()
        reference = self.reference(skill, branch, state, goal)
        retrieval_s = time.perf_counter() - t0
        outcome = self.backend.execute(reference)
        effect = bool(self.app.skill_effect_reached(skill, branch, state, outcome.final_state, goal))
        outcome.info["effect_reached"] = effect
        self.records.append(
            {
                "phase": self.phase,
                "skill": skill,
                "branch": branch,
                "effect": effect,
                "retrieval_s": retrieval_s,
                "aborted": outcome.aborted,
                "tracking_rmse_m": outcome.tracking_rmse_m,
            }
        )
        return outcome

    def summary(self, phase: str | None = None) -> dict[str, float]:
        """Skill success rate and median reference time (of one phase, or all)."""
        recs = [r for r in self.records if phase is None or r["phase"] == phase]
        if not recs:
            return {"skill_success": float("nan"), "retrieval_ms": float("nan"), "skill_executions": 0}
        times = sorted(r["retrieval_s"] for r in recs)
        return {
            "skill_success": sum(r["effect"] for r in recs) / len(recs),
            "retrieval_ms": 1e3 * times[len(times) // 2],
            "skill_executions": len(recs),
        }


def safe_ground_truth(app: Application) -> Callable[[State, State], tuple[str, str] | None]:
    """The application's expert decision, with an unrecoverable state reported as "stop"."""

    def truth(state: State, goal: State) -> tuple[str, str] | None:
        try:
            return app.expert_decision(state, goal)
        except TaskFailedError:
            return None

    return truth


def logistic_selector_factory(
    library: SkillLibrary | None = None, branch_feature: FeatureExtractor | None = None, **params: Any
) -> Callable[[SkillSpec], Selector]:
    """``spec -> LogisticSelector`` over the skill's branches (the paper's branch selector)."""
    from gtn_torch.selectors.logistic import LogisticSelector

    return lambda spec: LogisticSelector(spec.branches, **params)


def precondition_selector_factory(
    library: SkillLibrary | None = None, branch_feature: FeatureExtractor | None = None, **params: Any
) -> Callable[[SkillSpec], Selector]:
    """``spec -> GaussianPreconditionSelector``: each branch's first-component likelihood (TPH).

    With ``branch_feature`` the selector applies the shared novelty rule to ``v(state)``, as GTN's does.
    """
    if library is None:
        raise GtnInputError("the precondition (TPH) branch selector needs the learned SkillLibrary")

    def make(spec: SkillSpec) -> Selector:
        return GaussianPreconditionSelector(spec.branches, **precondition_callables(library, branch_feature, spec),
                                            **params)

    return make


def precondition_callables(
    library: SkillLibrary, branch_feature: FeatureExtractor | None, spec: SkillSpec
) -> dict[str, Callable]:
    """The non-JSON constructor arguments of a TPH selector (also needed to rebuild one on resume)."""
    out: dict[str, Callable] = {"loglik_fn": lambda state: library.branch_start_loglik(spec.name, state)}
    if branch_feature is not None:
        out["feature_fn"] = lambda state: branch_feature(state, spec)
    return out


def build_coordinator(
    app: Application,
    demos: Sequence[Demonstration],
    execute_skill: ExecuteSkill,
    operator: Operator,
    branch_feature: FeatureExtractor,
    edge_feature: FeatureExtractor,
    branch_selector_factory: Callable[[SkillSpec], Selector],
    edge_selector_params: Mapping[str, Any] | None = None,
    edge_selector_type: str = "LogisticSelector",
    config: CoordinatorConfig | None = None,
    journal_dir: str | Path | None = None,
    resume_if_possible: bool = True,
    node_branch: bool = False,
) -> Coordinator:
    """Alg. 1 for ``app``: branch selectors from the demos, an empty GTN, and (optionally) a journal.

    ``node_branch``: the edge selector of a skill of several branches also sees the branch it just ran
    (the network's ``node_branches``).

    With ``journal_dir`` holding a checkpoint and ``resume_if_possible``, the GTN and selectors are
    rebuilt from checkpoint + journal, so a killed run continues with everything it was taught.
    """
    journal = None
    if journal_dir is not None and resume_if_possible and (Path(journal_dir) / "checkpoint.json").exists():
        kwargs = {}
        probe = branch_selector_factory(next(iter(app.skills.values())))
        if isinstance(probe, GaussianPreconditionSelector):
            kwargs = {}
            for name, spec in app.skills.items():
                made = branch_selector_factory(spec)
                kwargs[name] = {"loglik_fn": made.loglik_fn, "feature_fn": made.feature_fn}
        state = resume(journal_dir, selector_kwargs=kwargs, skills=app.skills)
        gtn, selectors, journal = state.gtn, state.branch_selectors, state.journal
        log.info("resumed from %s: %d journal lines replayed", journal_dir, state.replayed)
        episodes_done = len(state.episodes_completed)
    else:
        node_branches = {n: spec.branches for n, spec in app.skills.items() if len(spec.branches) > 1}
        gtn = GeometricTaskNetwork(
            edge_feature, selector_type=edge_selector_type, selector_params=dict(edge_selector_params or {}),
            node_branches=node_branches if node_branch else None,
        )
        selectors = build_branch_selectors(
            app.skills, start_states_by_skill(demos), branch_feature, branch_selector_factory
        )
        if journal_dir is not None:
            journal = Journal(journal_dir)
        episodes_done = 0
    coordinator = Coordinator.for_application(
        app,
        gtn,
        selectors,
        branch_feature,
        operator,
        execute_skill,
        ground_truth=safe_ground_truth(app),
        config=config,
        journal=journal,
    )
    coordinator.episodes_run = episodes_done
    return coordinator


def terminal_operator(application: Application, **kwargs: Any) -> Operator:
    """A person at this terminal answers (same call signature as the simulated operators)."""
    from gtn_torch.coordination.operators import TerminalOperator

    return TerminalOperator.for_application(application, **kwargs)


def replay_operator(application: Application, path: str, fallback: str | None = "simulated") -> Operator:
    """Replay the answers of a journal file; questions it has no answer for go to the simulated operator."""
    from gtn_torch.coordination.operators import ReplayOperator, SimulatedOperator

    return ReplayOperator(path, fallback=SimulatedOperator(application) if fallback == "simulated" else None)


# ------------------------------------------------------------------------------------------ policies
# Every method is a factory with this one keyword signature (unused arguments ignored), so a method
# is a config swap: ``method.policy._target_`` names the factory.


def gtn_policy(
    app: Application,
    demos: Sequence[Demonstration],
    executor: ExecuteSkill,
    operator: Operator,
    branch_feature: FeatureExtractor,
    edge_feature: FeatureExtractor,
    branch_selector_factory: Callable[[SkillSpec], Selector],
    edge_selector_params: Mapping[str, Any] | None = None,
    edge_selector_type: str = "LogisticSelector",
    coordinator_config: CoordinatorConfig | None = None,
    journal_dir: str | Path | None = None,
    node_branch: bool = False,
    **_unused: Any,
) -> Coordinator:
    """GTN, FUL and TPH: Alg. 1 with the given features and selectors (see :func:`build_coordinator`)."""
    return build_coordinator(
        app,
        demos,
        executor,
        operator,
        branch_feature,
        edge_feature,
        branch_selector_factory,
        edge_selector_params=edge_selector_params,
        edge_selector_type=edge_selector_type,
        config=coordinator_config,
        journal_dir=journal_dir,
        node_branch=node_branch,
    )


def tmp_policy(
    app: Application,
    backend: Backend,
    executor: ExecuteSkill,
    max_depth: int = 6,
    time_budget_s: float = 600.0,
    **_unused: Any,
):
    """TMP: search over (skill, branch) sequences with simulated rollouts for every task, no learning."""
    from gtn_torch.baselines.tmp import TmpPlanner

    return TmpPlanner(app, backend, executor, max_depth=max_depth, time_budget_s=time_budget_s)


def manual_policy(app: Application, executor: ExecuteSkill, rules: str | None = None, **_unused: Any):
    """MAN: hand-written rules (YAML) choose skill and branch; ``rules=None`` takes the shipped file
    ``gtn_torch/baselines/rules/<application>.yaml``."""
    from gtn_torch.baselines.manual import ManualPolicy

    path = Path(rules) if rules else Path(__file__).parent / "baselines" / "rules" / f"{app.name}.yaml"
    return ManualPolicy(path, app, executor)
