"""One validation pass over the main job's configuration, before any expensive work.

:func:`validate_run_config` checks types, ranges and required values of the keys the main job
(``experiments/run.py``) reads, and raises :class:`GtnInputError` naming the config key, the value
and what was expected. It takes a plain mapping or an OmegaConf ``DictConfig``; interpolations that
only Hydra can resolve (``${hydra:...}``) are never resolved here, so it also runs on a config
composed with Hydra's compose API.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import InterpolationResolutionError, MissingMandatoryValue

from gtn_torch.errors import GtnInputError

_MISSING = object()
EXECUTORS = ("learned", "expert")
TEST_MODES = ("autonomous", "assisted")


def _get(cfg: Any, key: str, default: Any = _MISSING) -> Any:
    """``cfg[a][b]...`` for ``key = "a.b..."``; a missing required key raises naming it."""
    node = cfg
    for part in key.split("."):
        try:
            if isinstance(node, DictConfig):
                if part not in node:
                    raise KeyError(part)
                node = node[part]
            elif isinstance(node, Mapping):
                node = node[part]
            else:
                raise KeyError(part)
        except KeyError:
            if default is not _MISSING:
                return default
            raise GtnInputError(f"config: required key {key!r} is missing") from None
        except MissingMandatoryValue:
            raise GtnInputError(f"config: {key} is required (it is '???'); set it with {key}=...") from None
        except InterpolationResolutionError as err:
            raise GtnInputError(f"config: {key} cannot be resolved: {err}") from None
    if isinstance(node, DictConfig):
        return OmegaConf.to_container(node, resolve=False)
    return node


def _int(cfg: Any, key: str, minimum: int | None = None, default: Any = _MISSING) -> int:
    v = _get(cfg, key, default)
    if isinstance(v, bool) or not isinstance(v, int):
        raise GtnInputError(f"config: {key} must be an integer, got {v!r} ({type(v).__name__})")
    if minimum is not None and v < minimum:
        raise GtnInputError(f"config: {key} must be >= {minimum}, got {v}")
    return v


def _number(cfg: Any, key: str, default: Any = _MISSING, allow_none: bool = False) -> float | None:
    v = _get(cfg, key, default)
    if v is None and allow_none:
        return None
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(float(v)):
        expected = "a finite number or null" if allow_none else "a finite number"
        raise GtnInputError(f"config: {key} must be {expected}, got {v!r}")
    return float(v)


def _bool(cfg: Any, key: str, default: Any = _MISSING) -> bool:
    v = _get(cfg, key, default)
    if not isinstance(v, bool):
        raise GtnInputError(f"config: {key} must be true or false, got {v!r} ({type(v).__name__})")
    return v


def _str(cfg: Any, key: str, default: Any = _MISSING) -> str:
    v = _get(cfg, key, default)
    if not isinstance(v, str) or not v:
        raise GtnInputError(f"config: {key} must be a non-empty string, got {v!r}")
    return v


def _mapping(cfg: Any, key: str, default: Any = _MISSING) -> dict:
    v = _get(cfg, key, default)
    if not isinstance(v, Mapping):
        raise GtnInputError(f"config: {key} must be a mapping, got {v!r} ({type(v).__name__})")
    return dict(v)


def _check_task(cfg: Any) -> None:
    from gtn_torch.backends.mujoco.apps import APPLICATIONS

    name = _str(cfg, "task.name")
    if name not in APPLICATIONS:
        raise GtnInputError(f"config: task.name must be one of {sorted(APPLICATIONS)}, got {name!r}")
    params = _mapping(cfg, "task.params", {})
    known = APPLICATIONS[name].default_params()
    unknown = sorted(set(params) - set(known))
    if unknown:
        raise GtnInputError(f"config: task.params has unknown keys {unknown} for {name}; known keys: {sorted(known)}")
    for key, value in params.items():
        if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(float(value)):
            raise GtnInputError(f"config: task.params.{key} must be a finite number, got {value!r}")
    try:  # the application's own range checks (probabilities, sums), cheap: no scene is built
        APPLICATIONS[name](params)
    except GtnInputError as err:
        raise GtnInputError(f"config: task.params: {err}") from None


def _check_selectors(cfg: Any) -> None:
    edge = _get(cfg, "selector.edge", None)
    if edge is None:  # an older layout without a separate edge selector group
        return
    from gtn_torch.selectors.base import SELECTORS

    kind = _str(cfg, "selector.edge.selector_type")
    if kind not in SELECTORS:
        raise GtnInputError(f"config: selector.edge.selector_type must be one of {sorted(SELECTORS)}, got {kind!r}")
    if SELECTORS[kind].needs_state:
        raise GtnInputError(f"config: selector.edge.selector_type {kind} needs states; edge selectors take features")
    _mapping(cfg, "selector.edge.params", {})


def _check_operator(cfg: Any) -> None:
    op = _mapping(cfg, "operator")
    target = str(op.get("_target_", ""))
    if target.endswith("replay_operator") or target.endswith("ReplayOperator"):
        path = op.get("path")
        if path in (None, "", "???"):
            raise GtnInputError("config: operator.path is required with operator=replay (a journal.jsonl file)")
        if not isinstance(path, str) or not Path(path).is_file():
            raise GtnInputError(f"config: operator.path: journal file {path!r} does not exist")
        fallback = op.get("fallback", "simulated")
        if fallback not in ("simulated", None):
            raise GtnInputError(f"config: operator.fallback must be 'simulated' or null, got {fallback!r}")
    if "epsilon" in op:
        eps = _number(cfg, "operator.epsilon")
        if not 0.0 <= eps <= 1.0:
            raise GtnInputError(f"config: operator.epsilon must be a probability in [0, 1], got {eps}")


def _check_known_keys(cfg: Any, key: str, known: set[str]) -> None:
    unknown = sorted(set(_mapping(cfg, key)) - known)
    if unknown:
        raise GtnInputError(f"config: {key} has unknown keys {unknown}; known keys: {sorted(known)}")


def validate_run_config(cfg: Mapping | DictConfig) -> None:
    """Check the main job's configuration; raise :class:`GtnInputError` naming the first bad key.

    Checked: ``seed`` (int), ``threads`` (>= 1), ``task.name`` and ``task.params`` (known keys, the
    application's ranges), ``skills.*`` (executor, ``demos_per_branch >= 1``, ``demo_seed``, fit options),
    ``coordinator.*`` (rho bounds in [0, 1), ``max_steps >= 1``, ``min_samples >= 0``, ``novelty_threshold``
    null or > 0, ``checkpoint_every >= 1``, the switches booleans), ``features.*.fact_joint`` and
    ``network.node_branch`` (booleans), ``loop.*`` (``n_train >= 0``, ``n_test >= 1``, ``n_ood >= 0``,
    ``block >= 1``, ``test_mode``, seeds, ``figure_every >= 0``), ``bootstrap.*`` (``problems >= 0``,
    ``seed``, ``max_depth >= 1``, ``time_budget_s > 0``), ``method.name``, ``coordinator.confirm_below``
    (null or in (0, 1)), the edge selector type, and the operator (``replay`` needs an existing
    ``operator.path``; ``epsilon`` in [0, 1]).
    """
    if not isinstance(cfg, Mapping | DictConfig):
        raise GtnInputError(f"config: expected a mapping, got {type(cfg).__name__}")
    import dataclasses

    from gtn_torch.coordination.coordinator import CoordinatorConfig
    from gtn_torch.loops.online import LoopConfig

    _int(cfg, "seed", minimum=0)
    _int(cfg, "threads", minimum=1)
    _check_task(cfg)
    _str(cfg, "method.name")

    executor = _str(cfg, "skills.executor")
    if executor not in EXECUTORS:
        raise GtnInputError(f"config: skills.executor must be one of {list(EXECUTORS)}, got {executor!r}")
    _int(cfg, "skills.demos_per_branch", minimum=1)
    _int(cfg, "skills.demo_seed", minimum=0)
    fit = _mapping(cfg, "skill_model", {})
    if "max_iter" in fit:
        _int(cfg, "skill_model.max_iter", minimum=1)
    for key in ("reg", "shrinkage"):
        if key in fit and _number(cfg, f"skill_model.{key}") < 0:
            raise GtnInputError(f"config: skill_model.{key} must be >= 0, got {fit[key]}")
    if "shrinkage" in fit and fit["shrinkage"] > 1:
        raise GtnInputError(f"config: skill_model.shrinkage must be in [0, 1], got {fit['shrinkage']}")
    _mapping(cfg, "skills.retrieval", {})

    _check_known_keys(cfg, "coordinator", {f.name for f in dataclasses.fields(CoordinatorConfig)})
    for key in ("coordinator.rho_edge", "coordinator.rho_branch"):
        v = _number(cfg, key)
        if not 0.0 <= v < 1.0:
            raise GtnInputError(f"config: {key} must be a confidence bound in [0, 1), got {v}")
    _int(cfg, "coordinator.max_steps", minimum=1)
    _int(cfg, "coordinator.min_samples", minimum=0, default=0)
    nov = _number(cfg, "coordinator.novelty_threshold", default=None, allow_none=True)
    if nov is not None and nov <= 0:
        raise GtnInputError(f"config: coordinator.novelty_threshold must be null or > 0, got {nov}")
    _int(cfg, "coordinator.checkpoint_every", minimum=1, default=1)
    confirm = _number(cfg, "coordinator.confirm_below", default=None, allow_none=True)
    if confirm is not None and not 0.0 < confirm < 1.0:
        raise GtnInputError(f"config: coordinator.confirm_below must be null or a probability in (0, 1), got {confirm}")
    for key in ("frozen", "learn_stop", "autonomous", "ask_when_no_progress", "learn_from_success"):
        if _get(cfg, f"coordinator.{key}", None) is not None:
            _bool(cfg, f"coordinator.{key}")
    if _get(cfg, "network", None) is not None:
        _check_known_keys(cfg, "network", {"node_branch"})
    if _get(cfg, "network.node_branch", None) is not None:
        _bool(cfg, "network.node_branch")
    for group in ("branch", "edge"):
        if _get(cfg, f"features.{group}.fact_joint", None) is not None:
            _bool(cfg, f"features.{group}.fact_joint")

    _check_known_keys(cfg, "loop", {f.name for f in dataclasses.fields(LoopConfig)})
    _int(cfg, "bootstrap.problems", minimum=0, default=0)
    _int(cfg, "bootstrap.seed", minimum=0, default=300_000)
    _int(cfg, "bootstrap.max_depth", minimum=1, default=6)
    budget = _number(cfg, "bootstrap.time_budget_s", default=60.0)
    if budget <= 0:
        raise GtnInputError(f"config: bootstrap.time_budget_s must be > 0, got {budget}")
    _int(cfg, "loop.n_train", minimum=0)
    _int(cfg, "loop.n_test", minimum=1)
    _int(cfg, "loop.train_seed", minimum=0)
    _int(cfg, "loop.test_seed", minimum=0)
    _int(cfg, "loop.n_ood", minimum=0, default=0)
    _int(cfg, "loop.ood_seed", minimum=0, default=200_000)
    _int(cfg, "loop.figure_every", minimum=0, default=0)
    _int(cfg, "loop.block", minimum=1, default=5)
    mode = _get(cfg, "loop.test_mode", "autonomous")
    if mode not in TEST_MODES:
        raise GtnInputError(f"config: loop.test_mode must be one of {list(TEST_MODES)}, got {mode!r}")
    _bool(cfg, "loop.progress", default=True)
    _check_selectors(cfg)
    _check_operator(cfg)
