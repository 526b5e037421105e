"""The main job's run directory: one writer, its own saved configuration, finished runs left alone.

:func:`open_run_dir` is called first thing by ``experiments/run.py``:

* it takes the directory's single-writer lock (a second process is refused, naming the holder's pid);
* a fresh directory gets ``run_config.yaml`` (the resolved configuration, plain YAML) and
  ``run_overrides.yaml`` (the command-line overrides that made it);
* a directory that already holds a run (``run_config.yaml`` or a journal checkpoint) is a resume:
  the saved configuration is what runs, and an override that contradicts it (another task, method,
  features, seed, loop length, ...) is refused naming the key and both values; only
  :data:`MUTABLE_KEYS` (threads, progress display, the operator, ...) may change on resume;
* a finished run (``summary.json`` exists: the main job writes it last) is not run again: its
  summary is returned as it is and the file is not touched.

Hydra is not imported here: the caller passes the override strings (``HydraConfig.get().overrides.task``).
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

from gtn_torch.coordination.gtn import atomic_write_text
from gtn_torch.coordination.journal import CHECKPOINT_NAME, DirectoryLock, lock_directory
from gtn_torch.errors import GtnInputError, ModelFormatError

log = logging.getLogger(__name__)

RUN_CONFIG_NAME = "run_config.yaml"
RUN_OVERRIDES_NAME = "run_overrides.yaml"
SUMMARY_NAME = "summary.json"
#: keys that may differ on resume: they change neither what is taught nor what is measured
#: (``operator``: a person may take over a simulated run, or the other way round).
MUTABLE_KEYS = (
    "threads", "loop.progress", "loop.figure_every", "operator", "logger", "out_dir", "skills.cache_dir"
)
_ABSENT = object()


@dataclasses.dataclass
class RunDir:
    """What :func:`open_run_dir` found.

    Attributes:
        path: the run directory.
        cfg: the configuration to run (the saved one on resume).
        resumed: the directory already held this run.
        finished_summary: the saved ``summary.json`` of a finished run (then nothing is to be done).
        lock: the directory's single-writer lock (held while this object lives; :meth:`close` drops it).
    """

    path: Path
    cfg: DictConfig
    resumed: bool
    finished_summary: dict | None
    lock: DirectoryLock

    def close(self) -> None:
        self.lock.release()

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:  # interpreter shutdown
            pass


def _unsafe_json(value: Any) -> Any:
    """None -> NaN (the inverse of the main job's ``json_safe``) so a saved summary prints like a fresh one."""
    if value is None:
        return math.nan
    if isinstance(value, dict):
        return {k: _unsafe_json(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_unsafe_json(v) for v in value]
    return value


def _override_key(override: str) -> str | None:
    """``"+loop.n_train=3"`` -> ``"loop.n_train"``; ``"task=assembly"`` -> ``"task"``; Hydra's own -> None."""
    text = override.strip().lstrip("~+")
    key = text.split("=", 1)[0].split("@", 1)[0].strip().replace("/", ".")
    if not key or key == "hydra" or key.startswith("hydra."):
        return None
    return key


def _mutable(key: str) -> bool:
    return any(key == m or key.startswith(m + ".") for m in MUTABLE_KEYS)


def _select(cfg: DictConfig, key: str) -> Any:
    value = OmegaConf.select(cfg, key, default=_ABSENT, throw_on_missing=False)
    return OmegaConf.to_container(value, resolve=False) if OmegaConf.is_config(value) else value


def _leaves(container: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(container, Mapping):
        out: dict[str, Any] = {}
        for k, v in container.items():
            out.update(_leaves(v, f"{prefix}{k}."))
        return out if out or not prefix else {prefix[:-1]: {}}
    return {prefix[:-1]: container}


def _resolved(cfg: DictConfig | Mapping) -> DictConfig:
    """The configuration with interpolations resolved; outside a Hydra job (``${hydra:...}`` cannot
    resolve) each such value is kept as its interpolation text."""
    cfg = OmegaConf.create(cfg) if not isinstance(cfg, DictConfig) else cfg
    try:
        return OmegaConf.create(OmegaConf.to_container(cfg, resolve=True))
    except OmegaConfBaseException:
        pass
    out = OmegaConf.create(OmegaConf.to_container(cfg, resolve=False))
    for key in _leaves(OmegaConf.to_container(out)):
        try:
            value = OmegaConf.select(cfg, key, throw_on_missing=False)
        except OmegaConfBaseException:
            continue
        if not OmegaConf.is_config(value):
            OmegaConf.update(out, key, value, merge=False)
    return out


def open_run_dir(
    cfg: DictConfig | Mapping,
    overrides: Sequence[str] | None = None,
    directory: str | os.PathLike | None = None,
    journal_subdir: str = "journal",
) -> RunDir:
    """Lock ``directory`` (default ``cfg.out_dir``), then start, resume or report a finished run.

    Args:
        cfg: the configuration the job was started with.
        overrides: the command-line overrides (``HydraConfig.get().overrides.task``). Only these keys
            are compared with a saved run's values, so defaults never count as contradictions. None
            (a programmatic call): every key outside :data:`MUTABLE_KEYS` is compared.
        journal_subdir: where the run keeps its journal (a checkpoint there marks a started run).

    Raises:
        GtnInputError: an override contradicts the saved run (names the key and both values), or
            the directory is in use by another process.
        ModelFormatError: an unreadable ``run_config.yaml``.
    """
    cfg = OmegaConf.create(cfg) if not isinstance(cfg, DictConfig) else cfg
    if directory is None:
        try:
            directory = cfg.out_dir
        except OmegaConfBaseException as err:
            raise GtnInputError(f"config: out_dir cannot be resolved: {err}") from None
    path = Path(directory)
    lock = lock_directory(path, "run directory")
    try:
        return _open_locked(path, cfg, overrides, journal_subdir, lock)
    except BaseException:
        lock.release()
        raise


def _open_locked(
    path: Path, cfg: DictConfig, overrides: Sequence[str] | None, journal_subdir: str, lock: DirectoryLock
) -> RunDir:
    config_path = path / RUN_CONFIG_NAME
    summary_path = path / SUMMARY_NAME
    started = config_path.exists() or (path / journal_subdir / CHECKPOINT_NAME).exists()
    if summary_path.exists():
        try:
            summary = json.loads(summary_path.read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError):
            log.warning("%s is unreadable (killed while writing it?): resuming the run", summary_path)
        else:
            log.warning("%s: this run is finished (%s exists); nothing to do", path, summary_path)
            saved = _load_saved(config_path) if config_path.exists() else cfg
            return RunDir(path, saved, True, _unsafe_json(summary), lock)
    if not started:
        _save(path, _resolved(cfg), overrides)
        return RunDir(path, cfg, False, None, lock)
    if not config_path.exists():
        log.warning("%s has a journal but no %s: resuming with this configuration unchecked", path, RUN_CONFIG_NAME)
        _save(path, _resolved(cfg), overrides)
        return RunDir(path, cfg, True, None, lock)
    saved = _load_saved(config_path)
    merged = _merge_checked(path, saved, _resolved(cfg), overrides)
    log.info("%s: resuming with its saved configuration (%s)", path, config_path)
    return RunDir(path, merged, True, None, lock)


def _load_saved(config_path: Path) -> DictConfig:
    try:
        saved = OmegaConf.load(config_path)
    except Exception as err:  # YAML scanner / parser errors come in several types
        raise ModelFormatError(f"{config_path}: cannot read the saved run configuration: {err}") from None
    if not isinstance(saved, DictConfig):
        raise ModelFormatError(f"{config_path}: expected a mapping, got {type(saved).__name__}")
    return saved


def _saved_overrides(path: Path) -> list[str]:
    p = path / RUN_OVERRIDES_NAME
    if not p.exists():
        return []
    try:
        data = OmegaConf.to_container(OmegaConf.load(p))
    except Exception as err:
        raise ModelFormatError(f"{p}: cannot read the saved overrides: {err}") from None
    if not isinstance(data, list):
        raise ModelFormatError(f"{p}: expected a list of override strings")
    return [str(o) for o in data]


def _save(path: Path, cfg: DictConfig, overrides: Sequence[str] | None) -> None:
    path.mkdir(parents=True, exist_ok=True)
    atomic_write_text(path / RUN_CONFIG_NAME, OmegaConf.to_yaml(cfg))
    atomic_write_text(path / RUN_OVERRIDES_NAME, OmegaConf.to_yaml(OmegaConf.create(list(overrides or []))))


def _merge_checked(path: Path, saved: DictConfig, new: DictConfig, overrides: Sequence[str] | None) -> DictConfig:
    if overrides is None:
        keys = sorted(set(_leaves(OmegaConf.to_container(saved))) | set(_leaves(OmegaConf.to_container(new))))
        compare = [(k, None) for k in keys]
    else:
        compare = [(k, o) for o in overrides if (k := _override_key(o)) is not None]
    earlier = None
    take: dict[str, Any] = {}
    for key, override in compare:
        new_v, old_v = _select(new, key), _select(saved, key)
        if _mutable(key):
            if new_v is not _ABSENT:
                take[key] = new_v
            continue
        if new_v is _ABSENT and old_v is _ABSENT and override is not None:
            # a config group without a node of its own (``experiment=...``): compare the override text
            earlier = _saved_overrides(path) if earlier is None else earlier
            if override.strip() not in earlier:
                raise GtnInputError(
                    f"{path}: resuming a run started with overrides {earlier}; {override!r} was not one of them "
                    f"(start a new run directory for other settings)"
                )
            continue
        if new_v != old_v:
            if isinstance(new_v, Mapping) and isinstance(old_v, Mapping):  # a group: name the leaf that differs
                a, b = _leaves(old_v, key + "."), _leaves(new_v, key + ".")
                key = next(k for k in sorted(set(a) | set(b)) if a.get(k, _ABSENT) != b.get(k, _ABSENT))
                old_v, new_v = a.get(key, _ABSENT), b.get(key, _ABSENT)
            shown = lambda v: "(absent)" if v is _ABSENT else repr(v)  # noqa: E731
            raise GtnInputError(
                f"{path}: resuming a run whose {key} is {shown(old_v)} (saved in {RUN_CONFIG_NAME}), but this "
                f"command sets {key} = {shown(new_v)}; resume without it, or use another run directory"
            )
    merged = OmegaConf.create(OmegaConf.to_container(saved))
    for key, value in take.items():
        OmegaConf.update(merged, key, value, merge=False, force_add=True)
    return merged
