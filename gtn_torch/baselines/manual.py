"""MAN baseline of the paper's Table I: hand-written rules choose the next (skill, branch).

A designer writes the rules in YAML from the task description: thresholds on object coordinates
(metres, in the world or in a fixture's frame), distances, Euler-angle bounds (degrees) and perceived
facts. The first rule whose conditions all hold names the next ``(skill, branch)``; when no rule
matches, the episode fails with reason ``no_rule`` (and ``info`` says where).

Rule file schema (``format_version: 1``; loaded with a safe YAML loader that refuses repeated keys,
validated on load; every error names the file, the rule index and the field; fact values are checked
against the application's ``fact_schema``)::

    format_version: 1
    application: bin_sorting        # must equal Application.name
    description: free text          # optional
    rules:                          # non-empty list, tried in order; first match wins
      - name: corner_pp             # unique
        note: free text             # optional
        when:                       # all conditions must hold; omitted = always true
          gripper: true             # true = closed / suction on (command > 0.5), false = open / off
          facts:                    # perceived facts: a value, or a list of allowed values
            scanned: false
            barcode_face: [bottom, side]
          poses:                    # list of pose conditions
            - of: box               # the subject: an object name or "tool" (the end effector)
              frame: source_bin     # "world" (default), "tool" or an object name
              x: [0.07, 0.13]       # metres, the subject's position in the frame, closed interval
              y: [0.07, 0.13]
              z: [0.0, 0.08]
              dist: [0.0, 0.05]     # metres, distance from the frame's origin
              roll: [-15, 15]       # degrees: Rotation.as_euler("xyz") of the subject in the frame
              pitch: [-15, 15]      #   roll, yaw in [-180, 180], pitch in [-90, 90]
              yaw: [[170, 180], [-180, -170]]   # a list of intervals = their union (wrapping)
        then: {skill: press_shift, branch: corner_pp}   # branch may be left out for a 1-branch skill

Euler angles are scipy's extrinsic ``xyz`` convention (``R = Rz(yaw) Ry(pitch) Rx(roll)``), as a
designer reads them off a robot's pose display: they are ambiguous near pitch = +-90 deg (gimbal lock),
which is one reason such rules miss corner cases.
"""

from __future__ import annotations

import math
import time
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from scipy.spatial.transform import Rotation

from gtn_torch.backends.application import Application
from gtn_torch.backends.base import Backend, TaskInstance
from gtn_torch.baselines.tmp import ExecuteSkill, baseline_step, count_wrong, safe_truth
from gtn_torch.coordination.coordinator import EpisodeResult
from gtn_torch.coordination.gtn import START
from gtn_torch.errors import GtnInputError
from gtn_torch.state import State

FORMAT_VERSION = 1
_TOP_KEYS = {"format_version", "application", "description", "rules"}
_RULE_KEYS = {"name", "note", "when", "then"}
_WHEN_KEYS = {"gripper", "facts", "poses"}
_POSE_KEYS = {"of", "frame", "x", "y", "z", "dist", "roll", "pitch", "yaw"}
_LENGTH_FIELDS = ("x", "y", "z", "dist")
_ANGLE_FIELDS = {"roll": (-180.0, 180.0), "pitch": (-90.0, 90.0), "yaw": (-180.0, 180.0)}
TOOL, WORLD = "tool", "world"

Intervals = tuple[tuple[float, float], ...]


def _err(path: str, where: str, msg: str) -> GtnInputError:
    return GtnInputError(f"{path}: {where}: {msg}")


class _StrictLoader(yaml.SafeLoader):
    """``yaml.safe_load`` that refuses a key given twice in one mapping (plain YAML keeps the last one
    silently: a second ``when:`` would drop the first's conditions)."""


def _no_duplicates(loader: yaml.SafeLoader, node: yaml.MappingNode, deep: bool = False) -> dict:
    seen: dict[Any, int] = {}
    for key_node, _ in node.value:
        key = loader.construct_object(key_node, deep=deep)
        try:
            if key in seen:
                raise yaml.constructor.ConstructorError(
                    None, None, f"key {key!r} given twice (first on line {seen[key] + 1})", key_node.start_mark
                )
        except TypeError:  # an unhashable key: the default constructor reports it
            break
        seen[key] = key_node.start_mark.line
    return loader.construct_mapping(node, deep=deep)


_StrictLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _no_duplicates)


def _unknown(raw: Mapping, allowed: set[str]) -> list[str]:
    """Unknown keys (any type: a YAML key may be a number) as sortable text."""
    return sorted(repr(k) if not isinstance(k, str) else k for k in raw if k not in allowed)


def _intervals(value: Any, path: str, where: str, lim: tuple[float, float] | None) -> Intervals:
    """``[lo, hi]`` or ``[[lo, hi], ...]`` -> tuple of (lo, hi) with lo <= hi (within ``lim``)."""
    def one(v: Any) -> tuple[float, float]:
        if (
            not isinstance(v, list | tuple)
            or len(v) != 2
            or not all(isinstance(x, int | float) and not isinstance(x, bool) for x in v)
        ):
            raise _err(path, where, f"expected an interval [lo, hi] of two numbers, got {v!r}")
        lo, hi = float(v[0]), float(v[1])
        if not (math.isfinite(lo) and math.isfinite(hi)) or lo > hi:
            raise _err(path, where, f"expected finite lo <= hi, got [{lo}, {hi}]")
        if lim is not None and (lo < lim[0] or hi > lim[1]):
            raise _err(path, where, f"angles must lie in [{lim[0]:g}, {lim[1]:g}] deg, got [{lo:g}, {hi:g}]")
        return lo, hi

    if isinstance(value, list | tuple) and value and all(isinstance(v, list | tuple) for v in value):
        return tuple(one(v) for v in value)
    return (one(value),)


def _inside(v: float, ivs: Intervals) -> bool:
    return any(lo <= v <= hi for lo, hi in ivs)


class PoseCondition:
    """Bounds on one subject's pose in one frame (see the module docstring)."""

    def __init__(self, raw: Mapping[str, Any], path: str, where: str, names: set[str] | None) -> None:
        if not isinstance(raw, Mapping):
            raise _err(path, where, f"expected a mapping, got {type(raw).__name__}")
        unknown = _unknown(raw, _POSE_KEYS)
        if unknown:
            raise _err(path, where, f"unknown fields {unknown}; allowed: {sorted(_POSE_KEYS)}")
        if "of" not in raw or not isinstance(raw["of"], str):
            raise _err(path, f"{where}.of", f"expected the subject's name (an object or 'tool'), got {raw.get('of')!r}")
        self.of: str = raw["of"]
        self.frame: str = raw.get("frame", WORLD)
        if not isinstance(self.frame, str):
            raise _err(path, f"{where}.frame", f"expected 'world', 'tool' or an object name, got {self.frame!r}")
        if names is not None:
            if self.of != TOOL and self.of not in names:
                raise _err(path, f"{where}.of", f"unknown subject {self.of!r}; known: {sorted(names | {TOOL})}")
            if self.frame not in (WORLD, TOOL) and self.frame not in names:
                raise _err(path, f"{where}.frame", f"unknown frame {self.frame!r}; known: "
                           f"{sorted(names | {TOOL, WORLD})}")
        if self.of == self.frame:
            raise _err(path, where, f"subject and frame are both {self.of!r}")
        self.bounds: dict[str, Intervals] = {}
        for f in _LENGTH_FIELDS:
            if f in raw:
                self.bounds[f] = _intervals(raw[f], path, f"{where}.{f}", None)
        for f, lim in _ANGLE_FIELDS.items():
            if f in raw:
                self.bounds[f] = _intervals(raw[f], path, f"{where}.{f}", lim)
        if not self.bounds:
            raise _err(path, where, f"no bounds given (need one of {[*_LENGTH_FIELDS, *_ANGLE_FIELDS]})")

    @staticmethod
    def _pose(state: State, name: str) -> tuple[np.ndarray, Rotation] | None:
        if name == WORLD:
            return np.zeros(3), Rotation.identity()
        p = state.ee_pose if name == TOOL else state.objects.get(name)
        if p is None:
            return None
        a = p.detach().cpu().numpy()
        return a[:3], Rotation.from_quat(a[3:], scalar_first=True)

    def values(self, state: State) -> dict[str, float] | None:
        """The subject's coordinates in the frame: x, y, z, dist (m), roll, pitch, yaw (deg); None if absent."""
        s, f = self._pose(state, self.of), self._pose(state, self.frame)
        if s is None or f is None:
            return None
        rel = f[1].inv().apply(s[0] - f[0])
        with warnings.catch_warnings():  # gimbal lock: scipy warns and picks one split; the rules see it
            warnings.simplefilter("ignore", UserWarning)
            e = (f[1].inv() * s[1]).as_euler("xyz", degrees=True)
        return {"x": rel[0], "y": rel[1], "z": rel[2], "dist": float(np.linalg.norm(rel)),
                "roll": e[0], "pitch": e[1], "yaw": e[2]}

    def first_failure(self, state: State) -> str | None:
        """None when the condition holds, else the name of the first field that fails."""
        v = self.values(state)
        if v is None:
            return "missing"
        for f, ivs in self.bounds.items():
            if not _inside(float(v[f]), ivs):
                return f
        return None


class Rule:
    """One rule: conditions (AND) and the ``(skill, branch)`` it names."""

    def __init__(self, raw: Any, index: int, path: str, app: Application | None,
                 names: set[str] | None, fact_names: set[str] | None,
                 fact_schema: Mapping[str, Any] | None = None) -> None:
        where = f"rules[{index}]"
        if not isinstance(raw, Mapping):
            raise _err(path, where, f"expected a mapping, got {type(raw).__name__}")
        unknown = _unknown(raw, _RULE_KEYS)
        if unknown:
            raise _err(path, where, f"unknown fields {unknown}; allowed: {sorted(_RULE_KEYS)}")
        name = raw.get("name")
        if not isinstance(name, str) or not name:
            raise _err(path, f"{where}.name", f"expected a non-empty string, got {name!r}")
        self.name, self.index = name, index
        where = f"rules[{index}] ({name})"
        then = raw.get("then")
        if not isinstance(then, Mapping) or "skill" not in then or set(then) - {"skill", "branch"}:
            raise _err(path, f"{where}.then", f"expected {{skill: ..., branch: ...}}, got {then!r}")
        self.skill = then["skill"]
        self.branch = then.get("branch")
        if not isinstance(self.skill, str) or not self.skill:
            raise _err(path, f"{where}.then.skill", f"expected a skill name, got {self.skill!r}")
        if self.branch is not None and (not isinstance(self.branch, str) or not self.branch):
            raise _err(path, f"{where}.then.branch", f"expected a branch name, got {self.branch!r}")
        if app is not None:
            if self.skill not in app.skills:
                raise _err(path, f"{where}.then.skill", f"unknown skill {self.skill!r}; skills: {sorted(app.skills)}")
            branches = app.skills[self.skill].branches
            if self.branch is None:
                if len(branches) != 1:
                    raise _err(path, f"{where}.then.branch",
                               f"skill {self.skill!r} has branches {list(branches)}; name one")
                self.branch = branches[0]
            elif self.branch not in branches:
                raise _err(path, f"{where}.then.branch",
                           f"skill {self.skill!r} has no branch {self.branch!r}; its branches: {list(branches)}")
        elif not isinstance(self.branch, str):
            raise _err(path, f"{where}.then.branch", "a branch is needed when no application is given")
        when = raw.get("when") or {}
        if not isinstance(when, Mapping):
            raise _err(path, f"{where}.when", f"expected a mapping, got {type(when).__name__}")
        unknown = _unknown(when, _WHEN_KEYS)
        if unknown:
            raise _err(path, f"{where}.when", f"unknown fields {unknown}; allowed: {sorted(_WHEN_KEYS)}")
        self.gripper: bool | None = when.get("gripper")
        if self.gripper is not None and not isinstance(self.gripper, bool):
            raise _err(path, f"{where}.when.gripper", f"expected true (closed/on) or false, got {self.gripper!r}")
        facts = when.get("facts") or {}
        if not isinstance(facts, Mapping):
            raise _err(path, f"{where}.when.facts", f"expected a mapping fact -> value(s), got {facts!r}")
        self.facts: dict[str, tuple] = {}
        for k, v in facts.items():
            if fact_names is not None and k not in fact_names:
                raise _err(path, f"{where}.when.facts.{k}", f"unknown fact; known: {sorted(map(str, fact_names))}")
            vals = tuple(v) if isinstance(v, list | tuple) else (v,)
            if not vals or not all(isinstance(x, bool | int | float | str) for x in vals):
                raise _err(path, f"{where}.when.facts.{k}", f"expected a value or a list of values, got {v!r}")
            kind = (fact_schema or {}).get(k)
            # a value perception never reports would make the rule silently never match
            if kind == "bool" and not all(isinstance(x, bool) for x in vals):
                raise _err(path, f"{where}.when.facts.{k}", f"expected true or false, got {v!r}")
            if isinstance(kind, list | tuple):
                bad = [x for x in vals if x not in kind]
                if bad:
                    raise _err(path, f"{where}.when.facts.{k}", f"values {bad} are not reported; known: {list(kind)}")
            self.facts[k] = vals
        poses = when.get("poses") or []
        if not isinstance(poses, list):
            raise _err(path, f"{where}.when.poses", f"expected a list of pose conditions, got {type(poses).__name__}")
        self.poses = [PoseCondition(p, path, f"{where}.when.poses[{i}]", names) for i, p in enumerate(poses)]

    def first_failure(self, state: State) -> str | None:
        """None when the rule matches ``state``, else the first failing condition (``gripper``,
        ``facts.<name>`` or ``poses[i].<field>``)."""
        if self.gripper is not None and (state.gripper > 0.5) != self.gripper:
            return "gripper"
        for k, vals in self.facts.items():
            if k not in state.facts or not any(_fact_eq(state.facts[k], v) for v in vals):
                return f"facts.{k}"
        for i, p in enumerate(self.poses):
            f = p.first_failure(state)
            if f is not None:
                return f"poses[{i}].{f}"
        return None


def _fact_eq(a: Any, b: Any) -> bool:
    # bool is an int in Python: True must not equal 1.0 here
    if isinstance(a, bool) or isinstance(b, bool):
        return isinstance(a, bool) and isinstance(b, bool) and a == b
    return a == b


class RuleSet:
    """A validated rule file.

    Args:
        path: the YAML file.
        app: when given, skills/branches, object names and fact names are checked against it (names
            from ``app.sample_instance(0)``) and ``application`` must equal ``app.name``.
    """

    def __init__(self, path: str | Path, app: Application | None = None) -> None:
        self.path = Path(path)
        p = str(self.path)
        try:
            text = self.path.read_text()
        except OSError as e:
            raise GtnInputError(f"{p}: cannot read the rule file ({e})") from None
        try:
            raw = yaml.load(text, Loader=_StrictLoader)  # noqa: S506 - a SafeLoader subclass
        except yaml.YAMLError as e:
            raise GtnInputError(f"{p}: not valid YAML: {e}") from None
        if not isinstance(raw, Mapping):
            raise _err(p, "top level", f"expected a mapping, got {type(raw).__name__}")
        unknown = _unknown(raw, _TOP_KEYS)
        if unknown:
            raise _err(p, "top level", f"unknown fields {unknown}; allowed: {sorted(_TOP_KEYS)}")
        version = raw.get("format_version")
        if isinstance(version, bool) or version != FORMAT_VERSION:
            raise _err(p, "format_version", f"expected {FORMAT_VERSION}, got {raw.get('format_version')!r}")
        self.application = raw.get("application")
        if not isinstance(self.application, str):
            raise _err(p, "application", f"expected the application's name, got {self.application!r}")
        names = fact_names = fact_schema = None
        if app is not None:
            if self.application != app.name:
                raise _err(p, "application", f"rules are for {self.application!r}, the application is {app.name!r}")
            probe = app.sample_instance(0)
            names = set(probe.initial.objects)
            fact_names = set(probe.initial.facts) | set(probe.goal.facts)
            fact_schema = dict(app.fact_schema)
        self.description = str(raw.get("description", ""))
        rules = raw.get("rules")
        if not isinstance(rules, list) or not rules:
            raise _err(p, "rules", f"expected a non-empty list of rules, got {rules!r}")
        self.rules = [Rule(r, i, p, app, names, fact_names, fact_schema) for i, r in enumerate(rules)]
        seen: dict[str, int] = {}
        for r in self.rules:
            if r.name in seen:
                raise _err(p, f"rules[{r.index}].name", f"duplicate name {r.name!r} (also rules[{seen[r.name]}])")
            seen[r.name] = r.index

    def __len__(self) -> int:
        return len(self.rules)

    def match(self, state: State) -> Rule | None:
        """The first rule matching ``state``, or None."""
        for r in self.rules:
            if r.first_failure(state) is None:
                return r
        return None

    def explain(self, state: State) -> list[tuple[str, str | None]]:
        """``(rule name, first failing condition or None)`` for every rule: why each did (not) match."""
        return [(r.name, r.first_failure(state)) for r in self.rules]


class ManualPolicy:
    """MAN: follow the first matching hand-written rule; see the module docstring.

    Args:
        rules_path: the YAML rule file (validated against ``app`` on load).
        app: the application (``is_solved``; ``expert_decision`` only to count wrong decisions).
        execute_skill: ``(skill, branch, state, goal) -> ExecutionOutcome`` on the backend given to
            :meth:`run_episode`.
        max_steps: skill executions per episode before giving up.
    """

    def __init__(self, rules_path: str | Path, app: Application, execute_skill: ExecuteSkill,
                 max_steps: int = 12) -> None:
        if max_steps < 1:
            raise GtnInputError(f"ManualPolicy: max_steps must be >= 1, got {max_steps!r}")
        self.rules = RuleSet(rules_path, app)
        self.app = app
        self.execute_skill = execute_skill
        self.max_steps = int(max_steps)

    @property
    def n_rules(self) -> int:
        return len(self.rules)

    def decide(self, state: State, goal: State | None = None) -> tuple[str, str] | None:
        """The ``(skill, branch)`` of the first matching rule, or None when no rule matches.

        ``goal`` is accepted for symmetry with ``Application.expert_decision``; the rules read the
        goal's consequences from the perceived facts (inspection verdict, product).
        """
        r = self.rules.match(state)
        return None if r is None else (r.skill, r.branch)

    def run_instance(self, instance: TaskInstance, backend: Backend, episode: int = 0) -> EpisodeResult:
        """Lay out ``instance`` on ``backend``, then :meth:`run_episode`."""
        return self.run_episode(backend.reset(instance), instance.goal, episode)

    def run_episode(self, initial: State, goal: State, episode: int = 0) -> EpisodeResult:
        """Follow the rules from the laid-out ``initial`` state until solved, no rule matches or
        ``max_steps`` (the same interface as the coordinator's).

        ``reason``: ``solved``, ``no_rule`` or ``max_steps``. ``info``: ``rules_fired`` (names, in order),
        ``n_rules`` and, for ``no_rule``, ``no_rule_state`` (the state, ``State.to_dict()``) and
        ``no_rule_explain`` (each rule's first failing condition there).
        """
        state = initial
        res = EpisodeResult(episode=int(episode), success=False, reason="max_steps", frozen=True, steps=[])
        fired: list[str] = []
        info: dict[str, Any] = {"method": "manual", "n_rules": self.n_rules}
        node = START
        for step in range(self.max_steps + 1):
            if self.app.is_solved(state, goal):
                res.success, res.reason = True, "solved"
                break
            if step == self.max_steps:
                break
            t0 = time.perf_counter()
            rule = self.rules.match(state)
            dt = time.perf_counter() - t0
            if rule is None:
                res.reason = "no_rule"
                info["no_rule_state"] = state.to_dict()
                info["no_rule_explain"] = self.rules.explain(state)
                break
            truth = safe_truth(self.app, state, goal)
            outcome = self.execute_skill(rule.skill, rule.branch, state, goal)
            fired.append(rule.name)
            res.plan.append((rule.skill, rule.branch))
            res.steps.append(baseline_step(step, node, rule.skill, rule.branch, truth, dt, outcome.aborted, "rule"))
            state, node = outcome.final_state, rule.skill
        count_wrong(res)
        info["rules_fired"] = fired
        res.info = info
        return res


def agreement(policy: ManualPolicy, app: Application, states: Sequence[tuple[State, State]]) -> dict[str, Any]:
    """Compare ``policy.decide`` with ``app.expert_decision`` on ``(state, goal)`` pairs.

    Returns a dict: ``n`` (pairs with an expert decision, i.e. not solved and not failed), ``agree``,
    ``rate``, ``no_rule`` (of those, how many no rule matched), ``disagreements`` (list of
    ``(expert, man)`` counts as ``{"expert -> man": count}``), ``failed_states`` / ``failed_with_rule``
    (states the expert declares unrecoverable, and on how many a rule still fired), ``solved_states``.
    """
    n = agree = no_rule = failed = failed_rule = solved = 0
    dis: dict[str, int] = {}
    for state, goal in states:
        truth = safe_truth(app, state, goal)
        man = policy.decide(state, goal)
        if truth is None:
            solved += 1
            continue
        if truth == "failed":
            failed += 1
            failed_rule += man is not None
            continue
        n += 1
        if man == tuple(truth):
            agree += 1
            continue
        no_rule += man is None
        key = f"{truth[0]}/{truth[1]} -> {'none' if man is None else f'{man[0]}/{man[1]}'}"
        dis[key] = dis.get(key, 0) + 1
    return {
        "n": n,
        "agree": agree,
        "rate": agree / n if n else math.nan,
        "no_rule": no_rule,
        "disagreements": dict(sorted(dis.items(), key=lambda kv: -kv[1])),
        "failed_states": failed,
        "failed_with_rule": failed_rule,
        "solved_states": solved,
    }
