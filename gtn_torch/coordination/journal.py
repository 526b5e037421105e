"""Journal of taught answers and checkpoints of what was learned, for crash-safe teaching.

* ``journal.jsonl``: one JSON object per line for every answer that teaches something (a human
  answer, a correction, an automatic stop sample) and one per finished episode. Each line is
  flushed and fsynced **before** the coordinator acts on it, so a crash never loses an answer the
  robot already used. A torn last line (a crash mid-write) is dropped on reading and on reopening:
  its answer was never acted on.
* ``checkpoint.json``: the GTN and all branch selectors plus the number of journal lines it covers,
  written atomically (temporary file, fsync, ``os.replace``).
* :func:`resume` loads the checkpoint and replays the journal lines after it: the selectors' data
  end up exactly as in an uninterrupted run up to the crash. Every replayed line is checked first
  (:func:`check_record`: ``seq`` continues without gap or repeat, known skills / branches / nodes,
  feature length, finite values); a bad line raises naming the file and line number.
* One writer per directory: :class:`Journal` holds an exclusive ``fcntl`` lock on ``.lock`` in its
  directory (:func:`lock_directory`); a second process gets :class:`DirectoryLockedError` naming the
  directory and the holder's pid. The kernel drops the lock when the holder dies (even by SIGKILL).

Line fields: ``seq, episode, step, kind, node, skill, answer, features, state, candidates, human,
learn, time`` (and ``source`` where a planner, not a person, taught it); ``kind`` is ``skill | branch |
correct_skill | correct_branch | stop | episode_end | confirm_skill | confirm_branch | bootstrap_problem``.
"""

from __future__ import annotations

import dataclasses
import errno
import fcntl
import json
import math
import os
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import torch

from gtn_torch.coordination.gtn import GeometricTaskNetwork, atomic_write_text
from gtn_torch.errors import GtnInputError, ModelFormatError
from gtn_torch.selectors.base import Selector, selector_from_state
from gtn_torch.state import State

JOURNAL_NAME = "journal.jsonl"
CHECKPOINT_NAME = "checkpoint.json"
FORMAT_VERSION = 1
EDGE_KINDS = ("skill", "correct_skill", "stop")
BRANCH_KINDS = ("branch", "correct_branch")
#: lines that are recorded but never replayed (the coordinator's learning of a confirmed answer is
#: the ``skill`` / ``branch`` line that follows them; a bootstrap problem's, its samples' lines)
RECORD_KINDS = ("episode_end", "confirm_skill", "confirm_branch", "bootstrap_problem")


LOCK_NAME = ".lock"


class DirectoryLockedError(GtnInputError):
    """Another process writes to this directory."""


class DirectoryLock:
    """An exclusive ``fcntl.flock`` on ``<directory>/.lock`` held by this process (see :func:`lock_directory`)."""

    def __init__(self, directory: Path, fd: int) -> None:
        self.directory, self._fd, self._count = directory, fd, 1

    def release(self) -> None:
        """Drop one hold; the lock is released when the last hold of this process is dropped."""
        if self._count <= 0:
            return
        self._count -= 1
        if self._count == 0:
            _HELD.pop(self.directory, None)
            os.close(self._fd)


# directory -> lock held by this process: a process may open several writers on its own directory
# (a journal, then a resume of it); the lock keeps other processes out.
_HELD: dict[Path, DirectoryLock] = {}


def lock_directory(directory: str | os.PathLike, what: str = "run directory") -> DirectoryLock:
    """Take the single-writer lock of ``directory`` (created if missing) or raise
    :class:`DirectoryLockedError` naming the directory and the pid that holds it."""
    directory = Path(directory).resolve()
    directory.mkdir(parents=True, exist_ok=True)
    held = _HELD.get(directory)
    if held is not None:
        held._count += 1
        return held
    path = directory / LOCK_NAME
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError as err:
        try:
            holder = os.pread(fd, 64, 0).decode(errors="replace").strip()
        finally:
            os.close(fd)
        if err.errno not in (errno.EAGAIN, errno.EACCES, errno.EWOULDBLOCK):
            raise GtnInputError(f"{directory}: cannot lock the {what}: {err}") from None
        who = f"process {holder}" if holder.isdigit() else "another process"
        raise DirectoryLockedError(
            f"{directory}: this {what} is in use by {who} (lock file {path}); one writer at a time: "
            "wait for it to finish or use another directory"
        ) from None
    os.ftruncate(fd, 0)
    os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
    lock = DirectoryLock(directory, fd)
    _HELD[directory] = lock
    return lock


def read_journal(path: str | os.PathLike, missing_ok: bool = True) -> list[dict]:
    """All complete lines of a journal file (a torn last line is ignored; a bad line inside raises).

    ``missing_ok=False``: a missing file raises :class:`GtnInputError` (a replay of a file that is not
    there must not silently replay nothing)."""
    return [rec for _, rec in read_journal_lines(path, missing_ok)]


def read_journal_lines(path: str | os.PathLike, missing_ok: bool = True) -> list[tuple[int, dict]]:
    """``[(line number (1-based), record)]`` of the complete lines; a line that is not a JSON object
    raises :class:`ModelFormatError` naming the file and line. A missing file has no lines (or raises
    with ``missing_ok=False``)."""
    path = Path(path)
    if not path.is_file():
        if path.exists() or not missing_ok:
            raise GtnInputError(f"{path}: no such journal file")
        return []
    raw = path.read_text(encoding="utf-8")
    lines = raw.split("\n")
    complete = lines[:-1]  # the text after the last newline is a torn (or empty) tail
    out = []
    for i, line in enumerate(complete):
        if not line.strip():
            continue
        try:
            rec = json.loads(line)
        except json.JSONDecodeError as err:
            raise ModelFormatError(f"{path}: line {i + 1} is not JSON ({err})") from None
        if not isinstance(rec, dict):
            raise ModelFormatError(f"{path}: line {i + 1}: expected a JSON object, got {type(rec).__name__}")
        out.append((i + 1, rec))
    return out


class Journal:
    """Append-only, fsynced JSON-lines journal plus atomic checkpoints in ``directory``."""

    def __init__(self, directory: str | os.PathLike, fsync: bool = True) -> None:
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        self.path = self.directory / JOURNAL_NAME
        self.checkpoint_path = self.directory / CHECKPOINT_NAME
        self.do_fsync = bool(fsync)
        self._lock = lock_directory(self.directory, "journal directory")
        try:
            self._drop_torn_tail()
            self.n_lines = len(read_journal(self.path))
            self._fh = open(self.path, "a", encoding="utf-8")  # noqa: SIM115 - kept open for appends
        except BaseException:
            self._lock.release()
            raise

    def _drop_torn_tail(self) -> None:
        if not self.path.exists():
            return
        data = self.path.read_bytes()
        if data and not data.endswith(b"\n"):
            with open(self.path, "r+b") as fh:
                fh.truncate(data.rfind(b"\n") + 1)

    def append(self, record: Mapping[str, Any]) -> int:
        """Write one line (adds ``seq`` and ``time``), flush and fsync; returns its ``seq``."""
        rec = dict(record)
        rec["seq"] = self.n_lines
        rec.setdefault("time", time.time())
        line = json.dumps(rec, default=_json_default)
        self._fh.write(line + "\n")
        self._fh.flush()
        if self.do_fsync:
            os.fsync(self._fh.fileno())
        self.n_lines += 1
        return rec["seq"]

    def checkpoint(
        self,
        gtn: GeometricTaskNetwork,
        branch_selectors: Mapping[str, Selector],
        meta: Mapping[str, Any] | None = None,
    ) -> Path:
        """Atomically write the GTN and branch selectors covering all journal lines so far."""
        state = {
            "format": "gtn_torch.checkpoint",
            "format_version": FORMAT_VERSION,
            "journal_lines": self.n_lines,
            "gtn": gtn.state_dict(),
            "branch_selectors": {k: s.to_json_dict() for k, s in branch_selectors.items()},
            "meta": dict(meta or {}),
        }
        atomic_write_text(self.checkpoint_path, json.dumps(state, default=_json_default))
        return self.checkpoint_path

    def close(self) -> None:
        if not self._fh.closed:
            self._fh.close()
            self._lock.release()

    def __enter__(self) -> Journal:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


def _json_default(obj: Any) -> Any:
    if isinstance(obj, torch.Tensor):
        return obj.tolist()
    if isinstance(obj, State):
        return obj.to_dict()
    raise TypeError(f"cannot write {type(obj).__name__} to the journal")


@dataclasses.dataclass
class ResumeState:
    """What :func:`resume` rebuilt.

    Attributes:
        gtn, branch_selectors: the learned state after checkpoint + replayed lines.
        journal: the reopened journal (append to it to continue).
        meta: the checkpoint's ``meta``.
        replayed: number of journal lines applied after the checkpoint.
        episodes_completed: episode ids with an ``episode_end`` line.
        last_line: the last journal line (or None).
    """

    gtn: GeometricTaskNetwork
    branch_selectors: dict[str, Selector]
    journal: Journal
    meta: dict
    replayed: int
    episodes_completed: list[int]
    last_line: dict | None


def _finite_vector(value: Any, where: str, field: str, dim: int | None) -> None:
    if not isinstance(value, list) or not all(
        isinstance(v, int | float) and not isinstance(v, bool) for v in value
    ):
        raise ModelFormatError(f"{where}: field {field!r} must be a list of numbers, got {value!r:.80}")
    if dim is not None and len(value) != dim:
        raise ModelFormatError(f"{where}: field {field!r} has length {len(value)}, the feature extractor gives {dim}")
    if not all(math.isfinite(v) for v in value):
        raise ModelFormatError(f"{where}: field {field!r} has non-finite values")


def _data_dim(sel: Selector) -> int | None:
    return int(sel.X.shape[1]) if sel.n_samples and sel.X.dim() == 2 else None


def check_record(
    rec: Mapping[str, Any],
    where: str,
    gtn: GeometricTaskNetwork,
    branch_selectors: Mapping[str, Selector],
    skills: Mapping[str, Any] | None = None,
) -> None:
    """Check one learning journal line against the application before it is replayed.

    ``skills`` (name -> spec with ``branches``) is the application's; without it the branch
    selectors' skills and classes stand for it. Raises :class:`ModelFormatError` starting with ``where``
    (file and line) for an unknown kind, skill, branch or node, a feature of the wrong length or
    non-finite values.
    """
    kind = rec.get("kind")
    if kind in RECORD_KINDS or not rec.get("learn", False):
        return
    if kind not in EDGE_KINDS + BRANCH_KINDS:  # a learning line that would not be replayed: a silent loss
        raise ModelFormatError(
            f"{where}: unknown learning kind {kind!r}; expected one of {EDGE_KINDS + BRANCH_KINDS + RECORD_KINDS}"
        )
    known = set(skills) if skills is not None else set(branch_selectors)
    from gtn_torch.coordination.gtn import START, STOP

    if kind in EDGE_KINDS:
        node, answer = rec.get("node"), rec.get("answer")
        if node != START and node not in known:
            raise ModelFormatError(f"{where}: node {node!r} is not a skill of the application {sorted(known)}")
        if answer != STOP and answer not in known:
            raise ModelFormatError(
                f"{where}: answer {answer!r} is not a skill of the application {sorted(known)} nor {STOP!r}"
            )
        if kind == "stop" and answer != STOP:
            raise ModelFormatError(f"{where}: a 'stop' line must answer {STOP!r}, got {answer!r}")
        try:
            dim = gtn.feature_dim(node)
        except Exception:  # an extractor that cannot size this node: use the node's own data
            dim = _data_dim(gtn.selectors[node]) if node in gtn.selectors else None
        _finite_vector(rec.get("features"), where, "features", dim)
        return
    skill, answer = rec.get("skill"), rec.get("answer")
    if skill not in known or skill not in branch_selectors:
        raise ModelFormatError(f"{where}: skill {skill!r} is not a skill of the application {sorted(known)}")
    sel = branch_selectors[skill]
    branches = list(skills[skill].branches) if skills is not None else list(sel.classes)
    if answer not in branches:
        raise ModelFormatError(f"{where}: branch {answer!r} is not a branch of skill {skill!r} {branches}")
    if sel.needs_state:
        state = rec.get("state")
        if not isinstance(state, Mapping):
            raise ModelFormatError(f"{where}: field 'state' must be a state object, got {state!r:.80}")
        try:
            State.from_dict(state)
        except GtnInputError as err:
            raise ModelFormatError(f"{where}: field 'state': {err}") from None
    else:
        _finite_vector(rec.get("features"), where, "features", _data_dim(sel))


def apply_record(
    rec: Mapping[str, Any],
    gtn: GeometricTaskNetwork,
    branch_selectors: Mapping[str, Selector],
    refit: bool = True,
) -> str | None:
    """Teach one journal line to the GTN / branch selectors; returns the touched selector key
    (``"edge:<node>"`` or ``"branch:<skill>"``) or None for non-learning lines."""
    kind = rec.get("kind")
    if not rec.get("learn", False) or kind not in EDGE_KINDS + BRANCH_KINDS:
        return None
    if kind in EDGE_KINDS:
        gtn.add_sample(
            rec["node"], torch.tensor(rec["features"], dtype=torch.float64), rec["answer"], refit=refit
        )
        return f"edge:{rec['node']}"
    skill = rec["skill"]
    if skill not in branch_selectors:
        raise ModelFormatError(f"journal line {rec.get('seq')}: no branch selector for skill {skill!r}")
    sel = branch_selectors[skill]
    x = (
        State.from_dict(rec["state"])
        if sel.needs_state
        else torch.tensor(rec["features"], dtype=torch.float64)
    )
    sel.add_sample(x, rec["answer"], refit=refit)
    return f"branch:{skill}"


def _check_checkpoint(
    path: Path, gtn: GeometricTaskNetwork, branch: Mapping[str, Selector], skills: Mapping[str, Any] | None
) -> None:
    """The checkpoint's network and selectors name only the application's skills and branches."""
    from gtn_torch.coordination.gtn import START, STOP

    known = set(skills) if skills is not None else set(branch)
    if skills is not None:
        extra = sorted(set(branch) - known)
        if extra:
            raise ModelFormatError(f"{path}: branch selectors for skills {extra} the application does not have")
        missing = sorted(known - set(branch))
        if missing:
            raise ModelFormatError(f"{path}: no branch selector for the application's skills {missing}")
        for name, sel in branch.items():
            unknown = sorted(set(sel.classes) - set(skills[name].branches))
            if unknown:
                raise ModelFormatError(
                    f"{path}: branch selector of {name!r} has branches {unknown} the skill does not have "
                    f"{list(skills[name].branches)}"
                )
    unknown_nodes = sorted(set(gtn.nodes) - known - {START, STOP})
    if unknown_nodes:
        raise ModelFormatError(
            f"{path}: network nodes {unknown_nodes} are not skills of the application {sorted(known)}"
        )


def resume(
    directory: str | os.PathLike,
    selector_kwargs: Mapping[str, Mapping[str, Any]] | None = None,
    gtn_loader: Callable[[Mapping], GeometricTaskNetwork] | None = None,
    skills: Mapping[str, Any] | None = None,
) -> ResumeState:
    """Rebuild the exact learned state from ``directory``'s checkpoint and the journal lines after it.

    Args:
        selector_kwargs: per skill, extra constructor arguments for branch selectors that JSON cannot
            hold (``{"pick": {"loglik_fn": ...}}`` for the precondition selector).
        gtn_loader: custom GTN loader (default ``GeometricTaskNetwork.from_state_dict``).
        skills: the application's skills (name -> ``SkillSpec``): the checkpoint's nodes and
            selectors and every replayed line are checked against them (without: against the
            checkpoint's branch selectors).

    Raises:
        ModelFormatError: a checkpoint or journal line that does not fit (names the file and line).
    """
    directory = Path(directory)
    ckpt_path = directory / CHECKPOINT_NAME
    if not ckpt_path.exists():
        raise GtnInputError(f"resume: {ckpt_path} does not exist (the coordinator writes one at start)")
    try:
        ckpt = json.loads(ckpt_path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as err:
        raise ModelFormatError(f"{ckpt_path}: not JSON ({err})") from None
    if ckpt.get("format") != "gtn_torch.checkpoint" or ckpt.get("format_version") != FORMAT_VERSION:
        raise ModelFormatError(
            f"{ckpt_path}: expected format 'gtn_torch.checkpoint' version {FORMAT_VERSION}, got "
            f"{ckpt.get('format')!r} version {ckpt.get('format_version')!r}"
        )
    if not isinstance(ckpt.get("journal_lines"), int) or ckpt["journal_lines"] < 0:
        raise ModelFormatError(f"{ckpt_path}: field 'journal_lines' must be an integer >= 0, got "
                               f"{ckpt.get('journal_lines')!r}")
    for field in ("gtn", "branch_selectors"):
        if not isinstance(ckpt.get(field), Mapping):
            raise ModelFormatError(f"{ckpt_path}: field {field!r} must be an object, got {ckpt.get(field)!r:.80}")
    try:
        gtn = (gtn_loader or GeometricTaskNetwork.from_state_dict)(ckpt["gtn"])
        kwargs = selector_kwargs or {}
        branch = {
            k: selector_from_state(s, **dict(kwargs.get(k, {}))) for k, s in ckpt["branch_selectors"].items()
        }
    except ModelFormatError as err:
        raise ModelFormatError(f"{ckpt_path}: {err}") from None
    _check_checkpoint(ckpt_path, gtn, branch, skills)
    numbered = read_journal_lines(directory / JOURNAL_NAME)
    journal_path = directory / JOURNAL_NAME
    for k, (line_no, rec) in enumerate(numbered):
        # a repeated line (a duplicated sample) or a gap (a lost one) is never replayed silently
        if rec.get("seq") != k:
            raise ModelFormatError(
                f"{journal_path}: line {line_no} has seq {rec.get('seq')!r}, expected {k} (a repeated or missing line)"
            )
        if rec.get("kind") == "episode_end" and (
            isinstance(rec.get("episode"), bool) or not isinstance(rec.get("episode"), int)
        ):
            raise ModelFormatError(f"{journal_path}: line {line_no}: field 'episode' must be an integer")
    lines = [rec for _, rec in numbered]
    start = ckpt["journal_lines"]
    if start > len(lines):
        raise ModelFormatError(f"{ckpt_path}: covers {start} journal lines but the journal has {len(lines)}")
    for line_no, rec in numbered[start:]:
        check_record(rec, f"{journal_path}: line {line_no}", gtn, branch, skills)
    touched: set[str] = set()
    for rec in lines[start:]:
        key = apply_record(rec, gtn, branch, refit=False)
        if key:
            touched.add(key)
    for key in touched:  # one refit per touched selector gives the same optimum as refitting each time
        kind, name = key.split(":", 1)
        (gtn.selectors[name] if kind == "edge" else branch[name]).refit()
    episodes = sorted({int(r["episode"]) for r in lines if r.get("kind") == "episode_end"})
    journal = Journal(directory)
    return ResumeState(
        gtn=gtn,
        branch_selectors=branch,
        journal=journal,
        meta=dict(ckpt.get("meta", {})),
        replayed=len(lines) - start,
        episodes_completed=episodes,
        last_line=lines[-1] if lines else None,
    )
