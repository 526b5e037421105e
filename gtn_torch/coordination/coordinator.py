"""Human-in-the-loop coordination (paper Alg. 1 with ExUpGtn and ExUpBrs).

For each task ``(s_0, s_G)``: start at node ``start``; while the task is not solved: choose the next
skill with the current node's edge selector (argmax if ``rho_e > rho_E``, else ask the operator, add
``(h(s, s_G), answer)``, add the edge, refit that node); choose the branch with the skill's branch
selector (argmax if ``rho_b > rho_B``, else ask, add ``(v(s), answer)``, refit); execute; observe.

Beyond the paper (algorithm.md §5, "known gap"):

* novelty check: a confident decision still becomes a query when the selector has fewer than
  ``min_samples`` samples or the feature is farther than ``novelty_threshold`` (standard units,
  :meth:`Selector.novelty`) from every training feature;
* correction channel: after a confident decision the operator's ``correct`` hook may override it;
  the override is learned like an answer and counted as a correction;
* a branch question can correct the skill: asked for the branch of a confidently chosen skill, the
  operator may say the skill itself is wrong (:meth:`Operator.reject_skill`), as a person shown "I will
  pick the box; how?" says "no, shift it out of the corner first". The skill they name is learned at the
  node (journaled as ``correct_skill``, counted as a correction) and its branch is decided next; the
  wrong skill's branch is not taught;
* no progress, no confidence: a decision that would repeat a (skill, branch) already executed in this
  episode from the same node and the same scene (:meth:`State.same_scene`: the try left the objects
  where they were, or a cycle brought them back) asks instead, however sure the selector is (reason
  ``no_progress``). For a skill of several branches the branch is asked, and the operator may reject
  the skill there; for a skill of one branch the skill. A choice the operator gave in that scene is
  retried without asking again (the skill, not the choice, failed). Without the rule a confident wrong
  choice loops to the step limit with nobody asked, and the node never learns;
* learn from success: with ``learn_from_success``, a learning execution that solves its task also teaches
  every decision the robot made itself there (each confident successor and branch, journaled
  ``human: false``, ``source: success``), as the solved task teaches its last node ``stop``. A choice that
  led to the goal is the answer a person would have confirmed; without it a node learns only where it was
  unsure, so its confidence rises only as far as the bound and the next state a little farther off asks
  again. A task that fails teaches nothing of its own choices;
* counts kept apart: network / branch queries, corrections, confident-but-wrong decisions
  (against ``ground_truth`` when available), wrong operator answers.

Test phase, ``frozen=True``: nothing is learned. With ``autonomous=True`` (the default test mode,
the paper's "full autonomy") nobody is asked: every decision acts on the selector's most probable
choice, and the decisions that would have asked are counted (``would_ask_*``). With
``autonomous=False`` (the "assisted" test mode) such decisions are answered by the operator and
count as queries of a frozen result; its success is never the task success.

Both decisions (next skill, branch) go through one step, :meth:`Coordinator._decide`.
:meth:`Coordinator.learn_from_solution` teaches a task solved without the operator (a planner's executed plan,
:mod:`gtn_torch.baselines.bootstrap`) as if every decision had been answered.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Collection, Mapping, Sequence
from typing import Any

from gtn_torch.backends.base import ExecutionOutcome, TaskInstance
from gtn_torch.coordination.gtn import START, STOP, GeometricTaskNetwork
from gtn_torch.coordination.journal import Journal
from gtn_torch.coordination.operators import Operator
from gtn_torch.errors import GtnInputError
from gtn_torch.features.extractors import FeatureExtractor
from gtn_torch.selectors.base import Selector
from gtn_torch.selectors.logistic import LogisticSelector
from gtn_torch.skills.spec import SkillSpec
from gtn_torch.state import State

ExecuteSkill = Callable[[str, str, State, State], ExecutionOutcome]  # (skill, branch, state, goal)
GroundTruth = Callable[[State, State], "tuple[str, str] | None"]
#: why a decision asks (or, in autonomous mode, would have asked)
QUERY_REASONS = ("no_edges", "low_confidence", "few_samples", "novel", "no_progress")


@dataclasses.dataclass
class CoordinatorConfig:
    """Knobs of the coordinator.

    Attributes:
        rho_edge, rho_branch: lower confidence bounds ``rho_E``, ``rho_B`` (confident iff ``rho > bound``).
        max_steps: skill executions per episode before giving up.
        min_samples: a selector with fewer samples asks even when confident (0 disables; the paper: 0).
        novelty_threshold: ask when :meth:`Selector.novelty` exceeds it (None disables; the paper: None).
        frozen: test phase, no learning.
        autonomous: nobody is asked: a decision that would query acts on the selector's own best
            choice and is counted as "would ask" (the test phase's default; the paper's "full autonomy").
        confirm_below: beyond the paper, against wrong answers: an answer the selector gives a probability
            below this is asked again (majority of three if the two disagree) before it is learned
            (None disables; the paper: None).
        ask_when_no_progress: beyond the paper: a decision that would repeat a try from the same node and
            scene asks (module docstring; the paper: False).
        same_scene_m, same_scene_rad: how far (m, rad) an object may be from its earlier pose for the scene
            to count as the same.
        learn_stop: when the task is solved, add the sample ``(h(s_G, s_G), stop)`` to the last node
            (the plan's final triple, eq. 7) without asking.
        learn_from_success: beyond the paper: a solved learning execution also teaches the decisions the
            robot made itself (module docstring; the paper: False).
        checkpoint_every: write a checkpoint every this many episodes (with a journal).
    """

    rho_edge: float = 0.8
    rho_branch: float = 0.8
    max_steps: int = 30
    min_samples: int = 0
    novelty_threshold: float | None = None
    frozen: bool = False
    autonomous: bool = False
    confirm_below: float | None = None
    ask_when_no_progress: bool = False
    same_scene_m: float = 0.02
    same_scene_rad: float = 0.25
    learn_stop: bool = True
    learn_from_success: bool = False
    checkpoint_every: int = 1

    def __post_init__(self) -> None:
        for name in ("rho_edge", "rho_branch"):
            v = getattr(self, name)
            if not 0.0 <= v < 1.0:
                raise GtnInputError(f"{name}: expected a confidence bound in [0, 1), got {v}")
        if self.max_steps < 1:
            raise GtnInputError(f"max_steps: expected >= 1, got {self.max_steps}")
        for name in ("same_scene_m", "same_scene_rad"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
                raise GtnInputError(f"{name}: expected a finite tolerance >= 0, got {v!r}")


@dataclasses.dataclass
class Decision:
    """The outcome of one decision step (a next skill or a branch); see :meth:`Coordinator._decide`."""

    kind: str  # "skill" | "branch"
    choice: str | None  # None: no candidate at all (autonomous mode at a node without edges)
    confidence: float  # probability of the selector's own best candidate (0.0 without candidates)
    reason: str  # confident | single_branch | one of QUERY_REASONS
    novelty: float
    queried: bool = False  # the operator answered
    would_ask: bool = False  # autonomous mode: below the bound (or novel), acted on anyway
    corrected: bool = False  # the operator overrode a confident choice
    correct: bool | None = None  # the final choice vs the ground truth (None: unknown)
    own_correct: bool | None = None  # the selector's own best choice vs the ground truth
    confirmations: int = 0  # extra questions asked to confirm a contradicting answer
    overrode: bool = False  # the operator's answer overrode a suggestion above the bound
    rejected_skill: str | None = None  # asked for a branch, the operator named another skill instead
    decision_s: float = 0.0
    refit_s: float = 0.0
    feature: Any = None  # what the selector decided on (``h``, ``v`` or the state); None for one branch

    @property
    def own_choice(self) -> bool:
        """The robot chose by itself, sure of it (a confident decision asks nobody; none corrected it)."""
        return self.reason == "confident" and not self.corrected


@dataclasses.dataclass
class _Sample:
    """One decision to teach without asking: ``answer`` at ``key`` (the node of a ``skill`` decision, the
    skill of a ``branch`` decision) for ``feature`` in ``state``."""

    step: int
    kind: str  # "skill" | "branch"
    key: str
    answer: str
    feature: Any
    state: State


@dataclasses.dataclass
class StepRecord:
    """One executed (or stopped) step. ``*_reason`` is ``confident``, ``single_branch`` or why the
    operator was asked (:data:`QUERY_REASONS`)."""

    step: int
    node: str
    skill: str
    branch: str | None
    edge_confidence: float
    branch_confidence: float
    edge_reason: str
    branch_reason: str | None
    edge_novelty: float
    branch_novelty: float
    edge_queried: bool
    branch_queried: bool
    skill_corrected: bool = False
    branch_corrected: bool = False
    skill_correct: bool | None = None  # the final decision vs ground truth (None: unknown)
    branch_correct: bool | None = None
    decision_time_s: float = 0.0
    refit_time_s: float = 0.0
    execution_aborted: bool = False
    # autonomous (test) mode: the operator is not consulted; these say the decision *would* have asked
    edge_would_ask: bool = False
    branch_would_ask: bool = False
    # the selector's own best choice vs ground truth, before any answer or correction (None: unknown)
    skill_own_correct: bool | None = None
    branch_own_correct: bool | None = None

    @property
    def lowest_confidence(self) -> float:
        return min(self.edge_confidence, self.branch_confidence)


@dataclasses.dataclass
class EpisodeResult:
    """Everything counted in one episode (see the module docstring for the definitions)."""

    episode: int
    success: bool
    reason: str  # solved | stop | max_steps
    frozen: bool
    steps: list[StepRecord]
    network_queries: int = 0
    branch_queries: int = 0
    skill_corrections: int = 0
    branch_corrections: int = 0
    confident_wrong_skills: int = 0
    confident_wrong_branches: int = 0
    wrong_skill_answers: int = 0
    wrong_branch_answers: int = 0
    would_ask_network: int = 0  # autonomous mode: decisions below the bound (or novel) that went ahead
    would_ask_branch: int = 0
    confirmations: int = 0  # repeated questions about a contradicting answer (each is a human input)
    suggestion_overrides: int = 0  # queries whose answer overrode a suggestion above the bound (corrections)
    wrong_would_ask: int = 0  # autonomous mode: would-ask decisions whose choice differs from the truth
    plan: list[tuple[str, str | None]] = dataclasses.field(default_factory=list)
    # method-specific numbers (e.g. TMP search time and rollouts, MAN rules fired); plain JSON values
    info: dict[str, Any] = dataclasses.field(default_factory=dict)

    @property
    def n_steps(self) -> int:
        return len(self.steps)

    @property
    def human_inputs(self) -> int:
        """Queries, corrections and confirmations."""
        return (
            self.network_queries + self.branch_queries + self.skill_corrections + self.branch_corrections
            + self.confirmations
        )

    @property
    def lowest_confidence(self) -> float:
        return min((s.lowest_confidence for s in self.steps), default=math.nan)

    @property
    def decision_times_s(self) -> list[float]:
        return [s.decision_time_s for s in self.steps]

    @property
    def refit_times_s(self) -> list[float]:
        return [s.refit_time_s for s in self.steps]

    def to_dict(self) -> dict:
        out = dataclasses.asdict(self)
        out.update(
            n_steps=self.n_steps,
            human_inputs=self.human_inputs,
            lowest_confidence=self.lowest_confidence,
        )
        return out


def build_branch_selectors(
    skills: Mapping[str, SkillSpec],
    demos: Mapping[str, Sequence[tuple[State, str]]],
    feature: FeatureExtractor,
    selector_factory: Callable[[SkillSpec], Selector] | None = None,
) -> dict[str, Selector]:
    """One branch selector per skill, fitted to the demonstrations' ``(start state, branch)`` pairs.

    Args:
        skills: name -> SkillSpec; every skill gets a selector over its declared branches.
        demos: skill -> list of (state at the start of a demo, its branch label).
        feature: the branch feature ``v`` (e.g. RelativeFrameChain), called ``feature(state, spec)``.
        selector_factory: ``spec -> Selector`` (default ``LogisticSelector(spec.branches)``).
    """
    factory = selector_factory or (lambda spec: LogisticSelector(spec.branches))
    unknown = set(demos) - set(skills)
    if unknown:
        raise GtnInputError(f"demos: skills {sorted(unknown)} are not in skills {sorted(skills)}")
    out: dict[str, Selector] = {}
    for name, spec in skills.items():
        sel = factory(spec)
        for i, (state, branch) in enumerate(demos.get(name, ())):
            if branch not in spec.branches:
                raise GtnInputError(f"demos[{name!r}][{i}]: branch {branch!r} not in {list(spec.branches)}")
            sel.add_sample(state if sel.needs_state else feature(state, spec), branch, refit=False)
        if sel.n_samples:
            sel.refit()
        out[name] = sel
    return out


class Coordinator:
    """Alg. 1. See the module docstring.

    Args:
        skills: name -> SkillSpec.
        gtn: the network (possibly empty).
        branch_selectors: skill -> selector (see :func:`build_branch_selectors`).
        branch_feature: ``v(state, spec)`` for the branch selectors.
        operator: answers queries (and may correct).
        execute_skill: ``(skill, branch, state) -> ExecutionOutcome``.
        is_solved: ``(state, goal) -> bool``.
        ground_truth: ``(state, goal) -> (skill, branch) | None`` for counting wrong decisions.
        config: :class:`CoordinatorConfig`.
        journal: if given, every taught answer is journaled before it is acted on, and checkpoints are
            written (one right away).
    """

    def __init__(
        self,
        skills: Mapping[str, SkillSpec],
        gtn: GeometricTaskNetwork,
        branch_selectors: Mapping[str, Selector],
        branch_feature: FeatureExtractor,
        operator: Operator,
        execute_skill: ExecuteSkill,
        is_solved: Callable[[State, State], bool],
        ground_truth: GroundTruth | None = None,
        config: CoordinatorConfig | None = None,
        journal: Journal | None = None,
    ) -> None:
        self.skills = dict(skills)
        missing = [s for s in self.skills if s not in branch_selectors]
        if missing:
            raise GtnInputError(f"branch_selectors: missing selectors for skills {missing}")
        self.gtn = gtn
        self.branch_selectors = dict(branch_selectors)
        self.branch_feature = branch_feature
        self.operator = operator
        self.execute_skill = execute_skill
        self.is_solved = is_solved
        self.ground_truth = ground_truth
        self.config = config or CoordinatorConfig()
        self.journal = journal
        self.episodes_run = 0
        if journal is not None and not journal.checkpoint_path.exists():
            self.checkpoint()

    @classmethod
    def for_application(
        cls, application: Any, gtn, branch_selectors, branch_feature, operator, execute_skill, **kw
    ):
        """Wire ``skills``, ``is_solved`` and ``ground_truth`` from an Application."""
        kw.setdefault("ground_truth", application.expert_decision)
        return cls(
            application.skills,
            gtn,
            branch_selectors,
            branch_feature,
            operator,
            execute_skill,
            application.is_solved,
            **kw,
        )

    # ------------------------------------------------------------ helpers
    def checkpoint(self, meta: Mapping[str, Any] | None = None) -> None:
        if self.journal is not None:
            self.journal.checkpoint(
                self.gtn, self.branch_selectors, {"episodes_run": self.episodes_run, **(meta or {})}
            )

    def _journal(self, **rec: Any) -> None:
        if self.journal is not None:
            self.journal.append(rec)

    def _truth(self, state: State, goal: State) -> tuple[str | None, str | None] | None:
        if self.ground_truth is None:
            return None
        d = self.ground_truth(state, goal)
        return (STOP, None) if d is None else (d[0], d[1])

    def _why_ask(self, sel: Selector, probs: Mapping[str, float], x: Any, rho: float) -> tuple[str, float]:
        if not probs:
            return "no_edges", math.inf
        if max(probs.values()) <= rho:
            return "low_confidence", math.nan
        if sel.n_samples < self.config.min_samples:
            return "few_samples", math.nan
        if self.config.novelty_threshold is not None:
            # per-class novelty (Selector.novelty_per_class) measures to the class about to be chosen
            best = max(probs, key=lambda k: probs[k])
            nov = sel.novelty(x, best) if getattr(sel, "novelty_per_class", False) else sel.novelty(x)
            if nov > self.config.novelty_threshold:
                return "novel", nov
            return "confident", nov
        return "confident", math.nan

    def _validate_skill(self, answer: str) -> str:
        if answer != STOP and answer not in self.skills:
            raise GtnInputError(f"operator answer: unknown skill {answer!r}; valid: {[*self.skills, STOP]}")
        return answer

    def _validate_branch(self, skill: str, answer: str) -> str:
        if answer not in self.skills[skill].branches:
            raise GtnInputError(
                f"operator answer: skill {skill!r} has no branch {answer!r}; valid: "
                f"{list(self.skills[skill].branches)}"
            )
        return answer

    # ------------------------------------------------------------- decision
    def _decide(
        self,
        kind: str,
        selector: Selector | None,
        probs: Mapping[str, float],
        x: Any,
        rho: float,
        truth: str | None,
        ctx: dict[str, Any],
        tried: Collection[str] = (),
    ) -> Decision:
        """One decision of Alg. 1, the same for the next skill (ExUpGtn) and for its branch (ExUpBrs).

        Confident (``max rho > bound`` and, beyond the paper, enough samples and not novel): act on the
        argmax, offer the operator the correction channel. Not confident: in learning and assisted modes
        ask the operator (journaled, then learned unless frozen); in autonomous mode act on the argmax
        anyway and record that the robot *would* have asked. ``ctx`` holds ``phase, episode, step, node,
        skill, state, goal, learn``; ``tried``: choices already executed from this node and scene in the
        episode (a confident one of them asks, ``no_progress``).
        """
        t0 = time.perf_counter()
        if selector is None:  # a skill with one branch: nothing to decide
            reason, novelty = "single_branch", math.nan
        else:
            reason, novelty = self._why_ask(selector, probs, x, rho)
        choice = max(probs, key=lambda k: probs[k]) if probs else None
        if reason == "confident" and choice in tried:
            reason = "no_progress"
        decision = Decision(
            kind=kind,
            choice=choice,
            confidence=max(probs.values()) if probs else 0.0,
            reason=reason,
            novelty=novelty,
            decision_s=time.perf_counter() - t0,
            feature=x if selector is not None else None,
        )
        explanation = self._explain(selector, x) if selector is not None else None
        event = {k: v for k, v in ctx.items() if k != "learn"}
        event.update(kind=kind, reason=reason, candidates=dict(probs), bound=rho, explanation=explanation)
        if truth is not None and choice is not None:
            decision.own_correct = choice == truth
        if reason in ("confident", "single_branch"):
            self.operator.notify("decision", **event, choice=choice, confidence=decision.confidence)
            if reason == "confident" and not self.config.autonomous:
                fix = self.operator.correct(kind, ctx["state"], ctx["goal"], choice, probs, skill=ctx["skill"])
                if fix is not None and fix != choice:
                    decision.choice, decision.corrected = self._validate(kind, ctx, fix), True
                    decision.refit_s += self._teach(f"correct_{kind}", ctx, decision.choice, x, probs, explanation)
        elif self.config.autonomous:
            decision.would_ask = True
            self.operator.notify("decision", **event, choice=choice, confidence=decision.confidence)
        else:
            self.operator.notify("query", **event)
            if kind == "branch" and ctx.get("skill_confident"):
                other = self.operator.reject_skill(ctx["skill"], ctx["state"], ctx["goal"], probs)
                if other is not None and other != ctx["skill"]:
                    decision.rejected_skill = self._validate_skill(other)
                    return decision
            answer = self._ask(kind, ctx, probs)
            decision.queried = True
            bound = self.config.confirm_below
            if bound is not None and probs.get(answer, 0.0) < bound and selector is not None and selector.n_samples:
                # The answer contradicts what the data say with confidence: ask again before learning it,
                # and take the majority of three when the two answers disagree.
                answers = [answer]
                while len(answers) < 3 and (len(answers) == 1 or answers[0] != answers[1]):
                    self.operator.notify("query", **dict(event, reason="confirm", previous=answers[-1]))
                    answers.append(self._ask(kind, ctx, probs))
                    self._journal(episode=ctx["episode"], step=ctx["step"], kind=f"confirm_{kind}",
                                  node=ctx["node"], skill=ctx["skill"], answer=answers[-1], features=None,
                                  state=None, candidates=probs, human=True, learn=ctx["learn"])
                decision.confirmations = len(answers) - 1
                answer = max(set(answers), key=lambda a: (answers.count(a), -answers[::-1].index(a)))
            decision.choice = answer
            # an answer against a suggestion above the bound (asked only for novelty or few samples)
            decision.overrode = choice is not None and answer != choice and decision.confidence > rho
            decision.refit_s += self._teach(kind, ctx, decision.choice, x, probs, explanation)
        if truth is not None and decision.choice is not None:
            decision.correct = decision.choice == truth
        return decision

    def _ask(self, kind: str, ctx: Mapping[str, Any], probs: Mapping[str, float]) -> str:
        if kind == "skill":
            answer = self.operator.choose_skill(ctx["state"], ctx["goal"], probs)
        else:
            answer = self.operator.choose_branch(ctx["skill"], ctx["state"], ctx["goal"], probs)
        return self._validate(kind, ctx, answer)

    def _validate(self, kind: str, ctx: Mapping[str, Any], answer: str) -> str:
        return self._validate_skill(answer) if kind == "skill" else self._validate_branch(ctx["skill"], answer)

    def _teach(
        self,
        journal_kind: str,
        ctx: Mapping[str, Any],
        answer: str,
        x: Any,
        probs: Mapping[str, float],
        explanation: Mapping[str, float] | None = None,
    ) -> float:
        """Journal an operator's answer (before acting on it) with what drove the robot's own suggestion,
        then learn it; returns the refit seconds."""
        args = (ctx["episode"], ctx["step"], journal_kind)
        if journal_kind.endswith("skill"):
            return self._teach_edge(*args, ctx["node"], answer, x, ctx["state"], probs, ctx["learn"], explanation)
        return self._teach_branch(*args, ctx["skill"], answer, x, ctx["state"], probs, ctx["learn"], explanation)

    @staticmethod
    def _explain(selector: Selector, x: Any, top: int = 5) -> dict[str, float] | None:
        """The largest contributions to the selector's decision, if it can say (``explain(x)``)."""
        explain = getattr(selector, "explain", None)
        if explain is None or x is None or isinstance(x, State) or not selector.n_samples:
            return None
        contributions = explain(x)
        ranked = sorted(contributions.items(), key=lambda kv: -abs(kv[1]))[:top]
        return {k: float(v) for k, v in ranked}

    @staticmethod
    def _count(res: EpisodeResult, decision: Decision, prefix: str) -> None:
        """Add one decision to the episode's counts (``prefix`` is ``network`` or ``branch``)."""
        wrong = decision.correct is False  # the final choice, after any answer
        plural = "skills" if prefix == "network" else "branches"
        kind = "skill" if prefix == "network" else "branch"
        res.confirmations += decision.confirmations
        res.suggestion_overrides += decision.overrode
        if decision.queried:
            setattr(res, f"{prefix}_queries", getattr(res, f"{prefix}_queries") + 1)
            if wrong:
                setattr(res, f"wrong_{kind}_answers", getattr(res, f"wrong_{kind}_answers") + 1)
        elif decision.would_ask:
            setattr(res, f"would_ask_{prefix}", getattr(res, f"would_ask_{prefix}") + 1)
            if wrong:
                res.wrong_would_ask += 1
        elif decision.reason == "confident":
            if decision.own_correct is False:
                setattr(res, f"confident_wrong_{plural}", getattr(res, f"confident_wrong_{plural}") + 1)
            if decision.corrected:
                setattr(res, f"{kind}_corrections", getattr(res, f"{kind}_corrections") + 1)

    # ------------------------------------------------------------- episode
    def run_instance(self, instance: TaskInstance, episode: int | None = None) -> EpisodeResult:
        return self.run_episode(instance.initial, instance.goal, episode)

    def run_episode(self, initial: State, goal: State, episode: int | None = None) -> EpisodeResult:
        """Solve one task ``(initial, goal)``; see the module docstring."""
        cfg = self.config
        learn = not cfg.frozen
        phase = "learning" if learn else "test"
        ep = self.episodes_run if episode is None else int(episode)
        res = EpisodeResult(episode=ep, success=False, reason="max_steps", frozen=cfg.frozen, steps=[])
        node, state = START, initial
        node_branch: str | None = None  # the branch node's skill just ran (the GTN's node_branches)
        # per execution: (node, scene before, skill, branch, whether the operator gave that choice)
        history: list[tuple[str, State, str, str, bool]] = []
        own: list[_Sample] = []  # the decisions the robot made itself, taught if the task is solved
        for step in range(cfg.max_steps + 1):
            if self.is_solved(state, goal):
                res.reason, res.success = "solved", True
                if learn:
                    touched = self._learn_unasked(ep, own, "success") if cfg.learn_from_success else set()
                    if cfg.learn_stop and node != START:
                        self._teach_stop(ep, step, node, state, goal, refit=False, branch=node_branch)
                        touched.add(("skill", node))
                    self._refit(touched)
                break
            if step == cfg.max_steps:
                break
            self.operator.on_step(ep, step)
            truth = self._truth(state, goal)
            ctx = dict(phase=phase, episode=ep, step=step, node=node, state=state, goal=goal, learn=learn)
            tried = self._tried_here(history, node, state)

            # ---- ExUpGtn: next skill, then ExUpBrs: its branch
            edge, probs, h = self._edge_step(node, state, goal, truth, ctx, tried, node_branch)
            self._count(res, edge, "network")
            skill, branch_decision = edge.choice, None
            if skill is not None and skill != STOP:
                confident = edge.reason == "confident" and not edge.corrected
                branch_decision = self._branch_step(skill, state, truth, ctx, confident, tried)
                if branch_decision.rejected_skill is not None:  # the branch question corrected the skill
                    skill = edge.choice = branch_decision.rejected_skill
                    edge.corrected, edge.correct = True, None if truth is None else skill == truth[0]
                    res.skill_corrections += 1
                    edge.refit_s += self._teach("correct_skill", dict(ctx, skill=None), skill, h, probs)
                    if skill != STOP:
                        branch_decision = self._branch_step(skill, state, truth, ctx, tried=tried)
                    else:
                        branch_decision = None
            if skill is None or skill == STOP:  # None: autonomous, at a node that never had a successor
                res.reason = "no_edges" if skill is None else "stop"
                res.steps.append(self._record(step, node, STOP, edge, None))
                break
            self._count(res, branch_decision, "branch")
            branch = branch_decision.choice
            if edge.own_choice:
                own.append(_Sample(step, "skill", node, skill, h, state))
            if branch_decision.own_choice:  # confident: a skill of several branches, so it has a feature
                own.append(_Sample(step, "branch", skill, branch, branch_decision.feature, state))

            # ---- execute and observe
            outcome = self.execute_skill(skill, branch, state, goal)
            decided = branch_decision if len(self.skills[skill].branches) > 1 else edge
            history.append((node, state, skill, branch, decided.queried or decided.corrected))
            res.plan.append((skill, branch))
            record = self._record(step, node, skill, edge, branch_decision)
            record.execution_aborted = bool(outcome.aborted)
            res.steps.append(record)
            self.operator.notify(
                "outcome", phase=phase, episode=ep, step=step, skill=skill, branch=branch,
                aborted=bool(outcome.aborted), effect_reached=outcome.info.get("effect_reached"),
            )
            state, node, node_branch = outcome.final_state, skill, branch

        self.episodes_run += 1
        self._journal(episode=ep, step=len(res.steps), kind="episode_end", node=None, skill=None, answer=None,
                      features=None, state=None, candidates=None, human=False, learn=False, success=res.success,
                      reason=res.reason, phase=phase)
        self.operator.notify("episode_end", phase=phase, episode=ep, success=res.success, reason=res.reason,
                             n_steps=res.n_steps)
        if self.journal is not None and learn and self.episodes_run % self.config.checkpoint_every == 0:
            self.checkpoint()
        return res

    def _tried_here(
        self, history: Sequence[tuple[str, State, str, str, bool]], node: str, state: State
    ) -> set[tuple[str, str]]:
        """The (skill, branch) pairs this episode already executed from ``node`` in the scene of ``state``,
        less those the operator gave there (empty unless ``ask_when_no_progress``)."""
        cfg = self.config
        if not cfg.ask_when_no_progress:
            return set()
        tried: set[tuple[str, str]] = set()
        given: set[tuple[str, str]] = set()
        for n, before, skill, branch, answered in history:
            if n == node and before.same_scene(state, cfg.same_scene_m, cfg.same_scene_rad):
                (given if answered else tried).add((skill, branch))
        return tried - given

    def _edge_step(
        self,
        node: str,
        state: State,
        goal: State,
        truth: tuple[str, str] | None,
        ctx: dict[str, Any],
        tried: Collection[tuple[str, str]] = (),
        node_branch: str | None = None,
    ) -> tuple[Decision, dict[str, float], Any]:
        """The next-skill decision at ``node`` (ExUpGtn); also returns the candidates and the feature ``h``.
        A skill of one branch in ``tried`` asks here (its branch has nothing to ask); ``node_branch``: the
        branch ``node``'s skill just ran."""
        t0 = time.perf_counter()
        probs, h = self.gtn.edge_probabilities(node, state, goal, node_branch)
        if h is None:
            h = self.gtn.edge_feature(node, state, goal, node_branch)
        feature_s = time.perf_counter() - t0
        truth_skill = None if truth is None else truth[0]
        repeat = {s for s, _ in tried if len(self.skills[s].branches) == 1}
        decision = self._decide(
            "skill", self.gtn.selector(node), probs, h, self.config.rho_edge, truth_skill, dict(ctx, skill=None),
            repeat,
        )
        decision.decision_s += feature_s
        return decision, probs, h

    def _branch_step(
        self,
        skill: str,
        state: State,
        truth: tuple[str, str] | None,
        ctx: dict[str, Any],
        skill_confident: bool = False,
        tried: Collection[tuple[str, str]] = (),
    ) -> Decision:
        """The branch decision for ``skill`` at ``state`` (ExUpBrs); one-branch skills have nothing to decide.
        ``skill_confident``: the robot chose ``skill`` itself, so a branch question may correct it;
        ``tried``: pairs already executed from this node and scene (a confident repeat asks)."""
        spec = self.skills[skill]
        bsel = self.branch_selectors[skill]
        t0 = time.perf_counter()
        if len(spec.branches) == 1:
            bsel_used, x, bprobs = None, None, {spec.branches[0]: 1.0}
        else:
            x = state if bsel.needs_state else self.branch_feature(state, spec)
            p = bsel.predict_proba(x)
            bprobs = {b: float(p[bsel.classes.index(b)]) if b in bsel.classes else 0.0 for b in spec.branches}
            bsel_used = bsel
        feature_s = time.perf_counter() - t0
        btruth = truth[1] if truth is not None and truth[0] == skill else None
        ctx = dict(ctx, skill=skill, skill_confident=skill_confident)
        repeat = {b for s, b in tried if s == skill} if bsel_used is not None else set()
        decision = self._decide("branch", bsel_used, bprobs, x, self.config.rho_branch, btruth, ctx, repeat)
        decision.decision_s += feature_s
        return decision

    @staticmethod
    def _record(step: int, node: str, skill: str, edge: Decision, branch: Decision | None) -> StepRecord:
        return StepRecord(
            step=step,
            node=node,
            skill=skill,
            branch=None if branch is None else branch.choice,
            edge_confidence=edge.confidence,
            branch_confidence=1.0 if branch is None else branch.confidence,
            edge_reason=edge.reason,
            branch_reason=None if branch is None else branch.reason,
            edge_novelty=edge.novelty,
            branch_novelty=math.nan if branch is None else branch.novelty,
            edge_queried=edge.queried,
            branch_queried=False if branch is None else branch.queried,
            skill_corrected=edge.corrected,
            branch_corrected=False if branch is None else branch.corrected,
            skill_correct=edge.correct,
            branch_correct=None if branch is None else branch.correct,
            decision_time_s=edge.decision_s + (0.0 if branch is None else branch.decision_s),
            refit_time_s=edge.refit_s + (0.0 if branch is None else branch.refit_s),
            edge_would_ask=edge.would_ask,
            branch_would_ask=False if branch is None else branch.would_ask,
            skill_own_correct=edge.own_correct,
            branch_own_correct=None if branch is None else branch.own_correct,
        )

    def _teach_edge(self, ep, step, kind, node, skill, h, state, probs, learn, explanation=None) -> float:
        """Journal a human's skill answer (before acting on it), then learn it; returns the refit seconds."""
        self._journal(episode=ep, step=step, kind=kind, node=node, skill=None, answer=skill, features=h,
                      state=state, candidates=probs, human=True, learn=learn, explanation=explanation)
        if not learn:
            return 0.0
        t0 = time.perf_counter()
        self.gtn.add_sample(node, h, skill)
        return time.perf_counter() - t0

    def _teach_branch(self, ep, step, kind, skill, branch, x, state, probs, learn, explanation=None) -> float:
        """Journal a human's branch answer (before acting on it), then learn it; returns the refit seconds."""
        feats = None if x is None or isinstance(x, State) else x
        self._journal(episode=ep, step=step, kind=kind, node=None, skill=skill, answer=branch, features=feats,
                      state=state, candidates=probs, human=True, learn=learn, explanation=explanation)
        if not learn:
            return 0.0
        t0 = time.perf_counter()
        self.branch_selectors[skill].add_sample(x, branch)
        return time.perf_counter() - t0

    def _teach_stop(self, ep: int, step: int, node: str, state: State, goal: State, refit: bool = True,
                    branch: str | None = None, **fields: Any) -> None:
        """Journal, then learn, the automatic sample ``(h(s, s_G), stop)`` at ``node`` of a solved task
        (``branch``: the one ``node``'s skill ran)."""
        h = self.gtn.edge_feature(node, state, goal, branch)
        self._journal(episode=ep, step=step, kind="stop", node=node, skill=None, answer=STOP, features=h, state=state,
                      candidates=None, human=False, learn=True, **fields)
        self.gtn.add_sample(node, h, STOP, refit=refit)

    def _learn_unasked(self, episode: int, samples: Sequence[_Sample], source: str) -> set[tuple[str, str]]:
        """Journal (``human: false``, ``source``), then learn, decisions nobody was asked for; refits nothing.
        Returns the touched selectors as ``(kind, key)`` for :meth:`_refit`."""
        for s in samples:
            features = None if isinstance(s.feature, State) else s.feature
            self._journal(episode=episode, step=s.step, kind=s.kind, node=s.key if s.kind == "skill" else None,
                          skill=s.key if s.kind == "branch" else None, answer=s.answer, features=features,
                          state=s.state, candidates=None, human=False, learn=True, source=source)
            if s.kind == "skill":
                self.gtn.add_sample(s.key, s.feature, s.answer, refit=False)
            else:
                self.branch_selectors[s.key].add_sample(s.feature, s.answer, refit=False)
        return {(s.kind, s.key) for s in samples}

    def _refit(self, touched: Collection[tuple[str, str]]) -> None:
        """Refit each touched selector once (the same optimum as refitting after every sample)."""
        for kind, key in touched:
            (self.gtn.selector(key) if kind == "skill" else self.branch_selectors[key]).refit()

    def note(self, kind: str, **fields: Any) -> None:
        """Journal a line that teaches nothing (``learn: false``), e.g. a bootstrap problem."""
        self._journal(episode=-1, step=0, kind=kind, node=None, skill=None, answer=None, features=None, state=None,
                      candidates=None, human=False, learn=False, **fields)

    def sample_count(self, steps: Sequence[tuple[State, str, str]]) -> int:
        """How many samples :meth:`learn_from_solution` teaches for ``steps``."""
        return sum(1 + (len(self.skills[skill].branches) > 1) for _, skill, _ in steps) + int(self.config.learn_stop)

    def learn_from_solution(
        self,
        steps: Sequence[tuple[State, str, str]],
        final: State,
        goal: State,
        source: str = "planner",
    ) -> int:
        """Learn the decisions of a task solved without the operator, e.g. a planner's executed plan.

        Every step teaches its node's edge selector the skill (``h(state, goal)``) and, for a skill of
        several branches, its branch selector the branch (``v(state)``); the solved ``final`` state teaches
        the last node ``stop`` (with ``learn_stop``). Each sample is journaled (``human: false``,
        ``source``) before it is learned, so it is replayed on resume and never counted as a human input;
        each touched selector is refitted once at the end.

        Args:
            steps: ``(state before, skill, branch)`` per executed skill, from the task's start.
            final: the state after the last step (it solves the task).
            goal: the task's goal.
            source: who solved it (journaled).

        Returns:
            the number of samples taught.
        """
        if not steps:
            raise GtnInputError("learn_from_solution: steps is empty (a task solved at its start teaches nothing)")
        if self.config.frozen:
            raise GtnInputError("learn_from_solution: the coordinator is frozen (a test phase learns nothing)")
        node, node_branch, samples = START, None, []
        for step, (state, skill, branch) in enumerate(steps):
            self._validate_skill(skill)
            self._validate_branch(skill, branch)
            h = self.gtn.edge_feature(node, state, goal, node_branch)
            samples.append(_Sample(step, "skill", node, skill, h, state))
            spec = self.skills[skill]
            if len(spec.branches) > 1:
                bsel = self.branch_selectors[skill]
                x = state if bsel.needs_state else self.branch_feature(state, spec)
                samples.append(_Sample(step, "branch", skill, branch, x, state))
            node, node_branch = skill, branch
        touched = self._learn_unasked(-1, samples, source)
        if self.config.learn_stop:
            self._teach_stop(-1, len(steps), node, final, goal, refit=False, branch=node_branch, source=source)
            touched.add(("skill", node))
        self._refit(touched)
        return self.sample_count(steps)

    def run(self, instances: Sequence[TaskInstance]) -> list[EpisodeResult]:
        return [self.run_instance(inst) for inst in instances]
