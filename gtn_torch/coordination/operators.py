"""Operators: who answers the coordinator's queries (a simulated expert, a person, a journal).

Answers are plain names: a skill (or ``"stop"``) for the network, a branch for a skill. ``correct``
is the correction channel: called after a *confident* decision, it returns a different answer to
override it, or None to let it stand.
"""

from __future__ import annotations

import abc
import difflib
import random
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any, TextIO

from gtn_torch.backends.application import TaskFailedError
from gtn_torch.errors import GtnInputError
from gtn_torch.state import State

STOP = "stop"


class OperatorAborted(RuntimeError):
    """The operator ended the session (end of input, ``quit``, or a replay that ran out)."""


class Operator(abc.ABC):
    """Answers queries. ``candidates`` maps the known options to the selector's probabilities."""

    is_human = False

    @abc.abstractmethod
    def choose_skill(self, state: State, goal: State, candidates: Mapping[str, float]) -> str:
        """The next skill, or ``"stop"``."""

    @abc.abstractmethod
    def choose_branch(self, skill: str, state: State, goal: State, candidates: Mapping[str, float]) -> str:
        """The branch of ``skill`` to execute from ``state``."""

    def correct(
        self,
        kind: str,
        state: State,
        goal: State,
        decision: str,
        candidates: Mapping[str, float],
        skill: str | None = None,
    ) -> str | None:
        """Override a confident decision (``kind`` is ``"skill"`` or ``"branch"``); None keeps it."""
        return None

    def reject_skill(
        self, skill: str, state: State, goal: State, candidates: Mapping[str, float]
    ) -> str | None:
        """Asked for a branch of ``skill`` (chosen by the robot), name the skill (or ``"stop"``) that
        should run instead, or None to answer the branch question. ``candidates``: the branch
        probabilities. Default: None."""
        return None

    def on_step(self, episode: int, step: int) -> None:  # noqa: B027 - optional hook
        """Told before each step (replay and terminal operators use it)."""

    def notify(self, event: str, **info: Any) -> None:  # noqa: B027 - optional hook
        """Told what happens around the questions, so a console can explain; ignored by default.

        Events and their keyword arguments (all plain values):

        * ``"phase"``: ``phase`` (``"learning"`` | ``"test"``), ``n_episodes``.
        * ``"query"``: sent right before ``choose_skill`` / ``choose_branch``: ``phase``, ``episode``,
          ``step``, ``kind`` (``"skill"`` | ``"branch"``), ``node`` (the network node asking, for a
          skill), ``skill`` (for a branch), ``reason`` (``coordinator.QUERY_REASONS``: ``no_edges |
          low_confidence | few_samples | novel | no_progress``), ``candidates`` ({name: probability}),
          ``bound`` (the confidence bound), ``explanation`` ({feature name: contribution} or None), ``state``, ``goal``.
        * ``"decision"``: an autonomous (confident) choice: same keys as ``"query"`` plus ``choice``
          and ``confidence``; ``reason`` is ``"confident"`` or ``"single_branch"``.
        * ``"outcome"``: after a skill ran: ``phase``, ``episode``, ``step``, ``skill``, ``branch``,
          ``aborted``, ``effect_reached`` (bool or None when unknown).
        * ``"episode_end"``: ``phase``, ``episode``, ``success``, ``reason``, ``n_steps``.
        """


# --------------------------------------------------------------------- simulated
class SimulatedOperator(Operator):
    """Noise-free expert: answers with ``application.expert_decision(state, goal)``.

    A branch asked for a skill that is not the expert's next skill (after a wrong skill decision) is
    answered with the most probable candidate, else the skill's first branch.
    """

    def __init__(self, application: Any) -> None:
        self.application = application

    def truth(self, state: State, goal: State) -> tuple[str, str] | None:
        try:
            return self.application.expert_decision(state, goal)
        except TaskFailedError:
            return None  # nothing can recover the task: the person says "stop"

    def choose_skill(self, state: State, goal: State, candidates: Mapping[str, float]) -> str:
        d = self.truth(state, goal)
        return STOP if d is None else d[0]

    def choose_branch(self, skill: str, state: State, goal: State, candidates: Mapping[str, float]) -> str:
        d = self.truth(state, goal)
        if d is not None and d[0] == skill:
            return d[1]
        if candidates:
            return max(candidates, key=lambda k: candidates[k])
        return self.application.skills[skill].branches[0]

    def reject_skill(self, skill: str, state: State, goal: State, candidates: Mapping[str, float]) -> str | None:
        """The expert's next skill when it is not ``skill``."""
        right = self.choose_skill(state, goal, {})
        return right if right != skill else None


class NoisyOperator(SimulatedOperator):
    """Expert answers, each replaced with probability ``epsilon`` by a uniformly drawn wrong option
    (another skill or ``stop``; another branch of the skill). A branch question about a skill the robot
    chose is two answers here (:meth:`reject_skill` asks :meth:`choose_skill` first), each with its own
    slip: a right skill may be rejected for a wrong one."""

    def __init__(self, application: Any, epsilon: float, rng: random.Random | int | None = None) -> None:
        super().__init__(application)
        if not 0.0 <= epsilon <= 1.0:
            raise GtnInputError(f"epsilon: expected a probability in [0, 1], got {epsilon}")
        self.epsilon = float(epsilon)
        self.rng = rng if isinstance(rng, random.Random) else random.Random(rng)
        self.wrong_answers = 0

    def _maybe_wrong(self, truth: str, options: list[str]) -> str:
        others = [o for o in options if o != truth]
        if others and self.rng.random() < self.epsilon:
            self.wrong_answers += 1
            return self.rng.choice(others)
        return truth

    def choose_skill(self, state: State, goal: State, candidates: Mapping[str, float]) -> str:
        return self._maybe_wrong(
            super().choose_skill(state, goal, candidates), [*self.application.skills, STOP]
        )

    def choose_branch(self, skill: str, state: State, goal: State, candidates: Mapping[str, float]) -> str:
        truth = super().choose_branch(skill, state, goal, candidates)
        return self._maybe_wrong(truth, list(self.application.skills[skill].branches))


class CorrectiveOperator(NoisyOperator):
    """Expert who also watches confident decisions and overrides the wrong ones (``epsilon`` noise on
    query answers, default 0; corrections are always right)."""

    def __init__(
        self, application: Any, epsilon: float = 0.0, rng: random.Random | int | None = None
    ) -> None:
        super().__init__(application, epsilon, rng)

    def correct(self, kind, state, goal, decision, candidates, skill=None):
        d = self.truth(state, goal)
        if kind == "skill":
            right = STOP if d is None else d[0]
            return right if decision != right else None
        if kind == "branch":
            if d is None or d[0] != skill:
                return None  # the branch of a skill the expert would not run has no ground truth
            return d[1] if decision != d[1] else None
        raise GtnInputError(f"kind: expected 'skill' or 'branch', got {kind!r}")


# ---------------------------------------------------------------------- terminal
def _fmt_pose(p) -> str:
    v = [float(x) for x in p]
    pos = f"pos ({v[0]:+.3f}, {v[1]:+.3f}, {v[2]:+.3f})"
    return pos + f"  quat ({v[3]:+.2f}, {v[4]:+.2f}, {v[5]:+.2f}, {v[6]:+.2f})"


def state_summary(state: State, goal: State | None = None) -> str:
    """Short text: gripper, objects (current -> goal position), facts; names padded to the longest."""
    width = max([5, *(len(n) for n in state.objects)]) + 2
    lines = [f"  {'robot':<{width}}{_fmt_pose(state.ee_pose)}  gripper {state.gripper:.2f}"]
    for name, pose in state.objects.items():
        line = f"  {name:<{width}}{_fmt_pose(pose)}"
        if goal is not None and name in goal.objects:
            g = goal.objects[name]
            line += f"   goal pos ({float(g[0]):+.3f}, {float(g[1]):+.3f}, {float(g[2]):+.3f})"
        lines.append(line)
    if state.facts:
        lines.append(f"  {'facts':<{width}}" + ", ".join(f"{k}={v}" for k, v in state.facts.items()))
    if goal is not None and goal.facts:
        lines.append(f"  {'goal':<{width}}" + ", ".join(f"{k}={v}" for k, v in goal.facts.items()))
    return "\n".join(lines)


PHASE_WORDS = {"learning": "learning", "train": "learning", "test": "test"}


def reason_text(reason: str | None, candidates: Mapping[str, float], bound: float | None) -> str:
    """Why the robot asks, in words."""
    best = max(candidates.values()) if candidates else None
    if reason == "no_edges":
        return "this node has not been taught yet: it knows no next skill"
    if reason == "low_confidence":
        b = f" is not above the bound {bound:.2f}" if bound is not None else " is too low"
        return f"not confident: the best candidate's p={best:.2f}{b}" if best is not None else "not confident"
    if reason == "few_samples":
        return "confident, but the selector has seen too few examples to trust it"
    if reason == "novel":
        return "confident, but this situation is unlike every example taught here (novelty check)"
    if reason == "no_progress":
        return "confident, but this very choice was already tried here and left the scene as it was"
    return "reason not reported"


class TerminalOperator(Operator):
    """A person at a text terminal.

    Each question says the phase, which node asks and why (from the coordinator's ``notify("query")``),
    what drives the decision in words (``application.describe(state, goal)``; raw poses without an
    application) and the numbered options with the selector's probabilities. Option numbers are
    stable: the application's skill order then ``stop``, or the skill's branch order. The answer may
    be a name, a number, or Enter for the suggestion (the most probable candidate). ``?`` / ``help``
    explains every option (``application.describe_skills()``) and the commands; a typo is answered
    with a hint and the question is asked again. ``quit`` or end of input raises
    :class:`OperatorAborted` (the journal already holds every earlier answer: run again with the same
    output directory to resume). Between questions one line per autonomous decision and per outcome,
    and a banner when a phase starts.

    An answer that differs from a suggestion the selector was confident about (``p > bound``, asked
    because of ``few_samples`` / ``novel`` / ``no_progress``) is an override: it is announced and appended to
    ``overrides`` (and ``last_override`` says whether the latest answer was one), so a coordinator can
    count it as a correction. With ``confirm_confident=True`` confident decisions are shown too and may
    be overridden (the correction channel); Enter keeps them. A branch question about a skill the robot
    chose itself also lists the other skills: naming one says the skill is wrong (``reject_skill``).

    Args:
        skills: skill name -> SkillSpec (the valid skills and their branches).
        input_stream, output_stream: text streams (``sys.stdin`` / ``sys.stdout`` by default).
        confirm_confident: ask for a confirmation of confident decisions.
        max_attempts: invalid answers tolerated per question before aborting.
        application: optional :class:`~gtn_torch.backends.application.Application` for ``describe``
            and ``describe_skills``.
    """

    is_human = True

    def __init__(
        self,
        skills: Mapping[str, Any],
        input_stream: TextIO | None = None,
        output_stream: TextIO | None = None,
        confirm_confident: bool = False,
        max_attempts: int = 20,
        application: Any = None,
    ) -> None:
        self.skills = dict(skills)
        self.input = input_stream if input_stream is not None else sys.stdin
        self.output = output_stream if output_stream is not None else sys.stdout
        self.confirm_confident = bool(confirm_confident)
        self.max_attempts = int(max_attempts)
        self.application = application
        self._where = ""
        self._phase = "learning"
        self._query: dict[str, Any] | None = None
        self.overrides: list[dict[str, Any]] = []
        self.last_override = False
        self._pending_branch: tuple[str, str] | None = None  # (skill, branch) answered in reject_skill
        names = [*self.skills, STOP, *(b for spec in self.skills.values() for b in spec.branches)]
        self._width = max(len(n) for n in names) + 2

    @classmethod
    def for_application(cls, application: Any, **kwargs: Any) -> TerminalOperator:
        """A terminal operator that speaks the application's words (``describe``, ``describe_skills``)."""
        return cls(application.skills, application=application, **kwargs)

    # ------------------------------------------------------------ events
    def on_step(self, episode: int, step: int) -> None:
        self._where = f"[{PHASE_WORDS.get(self._phase, self._phase)} | episode {episode}, step {step}] "

    def notify(self, event: str, **info: Any) -> None:
        if event == "phase":
            self._phase = str(info.get("phase", self._phase))
            n = info.get("n_episodes")
            bar = "=" * 72
            if PHASE_WORDS.get(self._phase) == "test":
                text = (f"TEST PHASE: {n} new problems; nothing is learned, the robot acts alone and "
                        "notes where it would have asked")
            else:
                text = f"LEARNING PHASE: {n} problems; the robot asks when it is not sure, you answer"
            self._print(f"{bar}\n{text}\n{bar}")
        elif event == "query":
            self._query = dict(info)
            self._phase = str(info.get("phase", self._phase))
        elif event == "decision":
            self._phase = str(info.get("phase", self._phase))
            self._print(self._decision_line(info))
        elif event == "outcome":
            skill, branch = info.get("skill"), info.get("branch")
            reached = info.get("effect_reached")
            if info.get("aborted"):
                what = "aborted"
            elif reached is None:
                what = "done"
            else:
                what = "effect reached" if reached else "effect NOT reached"
            self._print(f"    ran {skill}/{branch}: {what}")
        elif event == "episode_end":
            ok = "SOLVED" if info.get("success") else f"not solved ({info.get('reason')})"
            self._print(
                f"--- {PHASE_WORDS.get(str(info.get('phase')), info.get('phase'))} episode "
                f"{info.get('episode')}: {ok} after {info.get('n_steps')} skills"
            )

    def _decision_line(self, info: Mapping[str, Any]) -> str:
        conf = info.get("confidence")
        conf_s = f"p={float(conf):.2f}" if conf is not None else ""
        reason = info.get("reason")
        # the test phase decides alone even where it would have asked: say so
        how = "confident" if reason in (None, "confident") else f"would have asked: {str(reason).replace('_', ' ')}"
        if info.get("kind") == "branch":
            if reason == "single_branch":
                return f"    robot: {info.get('skill')} has one branch: {info.get('choice')}"
            return f"    robot: branch of {info.get('skill')} -> {info.get('choice')} ({conf_s}, {how})"
        return f"    robot: at {info.get('node')} -> skill {info.get('choice')} ({conf_s}, {how})"

    # ------------------------------------------------------------ text
    def _print(self, text: str = "") -> None:
        self.output.write(text + "\n")
        self.output.flush()

    def _readline(self) -> str:
        line = self.input.readline()
        if line == "":  # EOF: a closed terminal or the end of a piped script
            self._print("\nend of input: stopping (answers so far are in the journal)")
            raise OperatorAborted("operator input ended (EOF)")
        return line.strip()

    def _situation(self, state: State, goal: State | None) -> None:
        describe = getattr(self.application, "describe", None)
        if describe is not None and goal is not None:
            for line in describe(state, goal):
                self._print(f"  - {line}")
        else:
            self._print(state_summary(state, goal))

    def _help(self, listing: list[str], kind: str, skill: str | None) -> None:
        texts = {}
        if self.application is not None and hasattr(self.application, "describe_skills"):
            texts = self.application.describe_skills()
        self._print("options:")
        for i, name in enumerate(listing, 1):
            if kind == "branch" and skill in texts:
                desc = texts[skill][1].get(name, "")
            elif name == STOP:
                desc = "the task is done (or cannot be finished): end the episode"
            else:
                desc = texts.get(name, ("", {}))[0]
                branches = texts.get(name, ("", {}))[1]
                more = "; ".join(f"{b}: {t}" for b, t in branches.items() if t)
                desc = f"{desc} [{more}]" if more else desc
            self._print(f"  {i:>2}. {name:<{self._width}}{desc}")
        self._print(
            "commands: a number or a name answers; Enter takes the suggestion; ? shows this help;\n"
            "          quit stops here (every answer so far is in the journal: run again with the same\n"
            "          output directory to resume)"
        )

    def _ask(
        self,
        question: str,
        state: State,
        goal: State | None,
        candidates: Mapping[str, float],
        options: list[str],
        suggestion: str | None,
        allow_keep: bool = False,
        kind: str = "skill",
        skill: str | None = None,
    ) -> str | None:
        listing = list(options) + [c for c in candidates if c not in options]  # stable numbers
        query = self._query if self._query is not None and self._query.get("kind") == kind else None
        self._query = None
        self._print(f"{self._where}{question}")
        if query is not None and not allow_keep:
            self._print(f"  why I ask: {reason_text(query.get('reason'), candidates, query.get('bound'))}")
            if query.get("explanation"):
                drivers = ", ".join(f"{name} ({value:+.2f})" for name, value in query["explanation"].items())
                self._print(f"  what drives my suggestion: {drivers}")
        self._situation(state, goal)
        self._show(listing, candidates, suggestion)
        self.last_override = False
        for _ in range(self.max_attempts):
            prompt = "answer (number or name, Enter = " + (f"'{suggestion}'" if suggestion else "no default")
            self.output.write(prompt + ", ? = help, quit): ")
            self.output.flush()
            ans = self._readline()
            choice = None
            if ans == "":
                if suggestion is None:
                    self._print("there is no suggestion here: type a name or a number")
                    continue
                choice = suggestion
            low = ans.lower()
            if choice is None and low in ("?", "help", "h"):
                self._help(listing, kind, skill)
                continue
            if choice is None and low in ("q", "quit", "exit", "abort"):
                self._print("stopping: every answer so far is in the journal; run the same command again "
                            "(same output directory) to resume")
                raise OperatorAborted("operator quit")
            if choice is None and ans.isdigit():
                k = int(ans)
                if not 1 <= k <= len(listing):
                    self._print(f"no option number {k}: choose 1..{len(listing)}")
                    continue
                choice = listing[k - 1]
            if choice is None:
                matches = [o for o in listing if o.lower() == low]
                if not matches:
                    close = difflib.get_close_matches(low, [o.lower() for o in listing], n=1)
                    hint = f"; did you mean '{close[0]}'?" if close else ""
                    self._print(f"unknown answer {ans!r}{hint} (type ? for the options)")
                    continue
                choice = matches[0]
            if allow_keep:
                return None if choice == suggestion else choice
            self._note_override(kind, skill, choice, suggestion, candidates, query)
            return choice
        raise OperatorAborted(f"no valid answer after {self.max_attempts} attempts")

    def _note_override(self, kind, skill, choice, suggestion, candidates, query) -> None:
        bound = query.get("bound") if query is not None else None
        if suggestion is None or choice == suggestion or bound is None:
            return
        p = float(candidates.get(suggestion, 0.0))
        if p > float(bound):
            self.last_override = True
            self.overrides.append(
                {"kind": kind, "skill": skill, "suggestion": suggestion, "answer": choice, "p": p, "bound": bound}
            )
            self._print(f"  noted: you overrode '{suggestion}' (p={p:.2f} > bound {float(bound):.2f}): a correction")

    def _show(self, listing: list[str], candidates: Mapping[str, float], suggestion: str | None) -> None:
        for i, name in enumerate(listing, 1):
            p = f"{candidates[name]:.2f}" if name in candidates else "  - "
            mark = "  <- suggestion" if name == suggestion else ""
            self._print(f"  {i:>2}. {name:<{self._width}}p={p}{mark}")

    def choose_skill(self, state: State, goal: State, candidates: Mapping[str, float]) -> str:
        sugg = max(candidates, key=lambda k: candidates[k]) if candidates else None
        node = self._query.get("node") if self._query else None
        question = f"Which skill next{f' after {node}' if node else ''}?"
        return self._ask(question, state, goal, candidates, [*self.skills, STOP], sugg)

    def choose_branch(self, skill: str, state: State, goal: State, candidates: Mapping[str, float]) -> str:
        pending, self._pending_branch = self._pending_branch, None
        if pending is not None and pending[0] == skill:
            return pending[1]
        sugg = max(candidates, key=lambda k: candidates[k]) if candidates else None
        branches = list(self.skills[skill].branches) if skill in self.skills else list(candidates)
        return self._ask(
            f"Which branch of {skill!r}?", state, goal, candidates, branches, sugg, kind="branch", skill=skill
        )

    def reject_skill(self, skill: str, state: State, goal: State, candidates: Mapping[str, float]) -> str | None:
        """One question: a branch of ``skill`` (kept for the ``choose_branch`` that follows), or another
        skill (or ``stop``) when ``skill`` is wrong."""
        sugg = max(candidates, key=lambda k: candidates[k]) if candidates else None
        branches = list(self.skills[skill].branches) if skill in self.skills else list(candidates)
        others = [k for k in self.skills if k != skill and k not in branches] + [STOP]
        answer = self._ask(
            f"Which branch of {skill!r}? (or name the skill to run instead, if {skill!r} is wrong)",
            state, goal, candidates, branches + others, sugg, kind="branch", skill=skill,
        )
        if answer in branches:
            self._pending_branch = (skill, answer)
            return None
        return answer

    def correct(self, kind, state, goal, decision, candidates, skill=None):
        if not self.confirm_confident:
            return None
        if kind == "skill":
            options = [*self.skills, STOP]
            question = f"The network chose skill {decision!r}. Enter keeps it, or give another:"
        else:
            options = list(self.skills[skill].branches) if skill in self.skills else list(candidates)
            question = (
                f"The branch selector chose {decision!r} for {skill!r}. Enter keeps it, or give another:"
            )
        return self._ask(question, state, goal, candidates, options, decision, allow_keep=True, kind=kind, skill=skill)


# ------------------------------------------------------------------------ replay
class ReplayOperator(Operator):
    """Replays the human answers of a journal file in order (``human: true`` lines).

    Queries must come in the journal's order and kind; a mismatch raises :class:`GtnInputError`
    naming the line. When the answers run out, ``fallback`` answers (if given) or
    :class:`OperatorAborted` is raised.
    """

    def __init__(self, path: str | Path, fallback: Operator | None = None) -> None:
        from gtn_torch.coordination.journal import read_journal

        self.path = Path(path)
        if not self.path.is_file():
            raise GtnInputError(f"{self.path}: no journal file to replay (expected a journal.jsonl of a run)")
        self.lines = [r for r in read_journal(self.path) if r.get("human")]
        self.pos = 0
        self.fallback = fallback
        self.episode = None
        self.step = None

    def on_step(self, episode: int, step: int) -> None:
        self.episode, self.step = episode, step
        if self.fallback is not None:
            self.fallback.on_step(episode, step)

    def _next(self, kind: str) -> str | None:
        if self.pos >= len(self.lines):
            return None
        rec = self.lines[self.pos]
        if rec.get("kind") != kind:
            raise GtnInputError(
                f"{self.path}: journal answer {self.pos} is of kind {rec.get('kind')!r} (episode "
                f"{rec.get('episode')}, step {rec.get('step')}), but the coordinator asks for {kind!r}"
            )
        self.pos += 1
        return rec["answer"]

    def remaining(self) -> int:
        return len(self.lines) - self.pos

    def choose_skill(self, state, goal, candidates):
        ans = self._next("skill")
        if ans is None:
            if self.fallback is None:
                raise OperatorAborted(f"{self.path}: no more journal answers to replay")
            return self.fallback.choose_skill(state, goal, candidates)
        return ans

    def choose_branch(self, skill, state, goal, candidates):
        ans = self._next("branch")
        if ans is None:
            if self.fallback is None:
                raise OperatorAborted(f"{self.path}: no more journal answers to replay")
            return self.fallback.choose_branch(skill, state, goal, candidates)
        return ans

    def correct(self, kind, state, goal, decision, candidates, skill=None):
        if self.pos < len(self.lines):
            rec = self.lines[self.pos]
            if rec.get("kind") == f"correct_{kind}" and (
                self.episode is None or (rec.get("episode") == self.episode and rec.get("step") == self.step)
            ):
                self.pos += 1
                return rec["answer"]
            return None
        if self.fallback is not None:
            return self.fallback.correct(kind, state, goal, decision, candidates, skill)
        return None
