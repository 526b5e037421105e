"""Journal of taught answers and checkpoints of what was learned, for crash-safe teaching.

* ``journal.jsonl``: one JSON object per line for every answer that teaches something (a human
  answer, a correction, an automatic stop sample) and one per finished episode. Each line is
  flushed and fsynced **before** the coordinator acts on it, so a crash never loses an answer the
  robot already used. A torn last line (a crash mid-write) is dropped on reading and on reopening:
  its answer was never acted on.
* ``checkpoint.json``: the GTN and all branch selectors plus the number of journal lines it covers,
  written atomically (temporary file, fsync, ``os.replace``).
* :func:`resume` loads the checkpoint and replays the journal lines after it: the selectors' data
  end up exactly as in an uninterrupted run up to the crash.

Line fields: ``seq, episode, step, kind, node, skill, answer, features, state, candidates, human,
learn, time``; ``kind`` is ``skill | branch | correct_skill | correct_branch | stop | episode_end``.
"""

from __future__ import annotations

import dataclasses
import json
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


def read_journal(path: str | os.PathLike) -> list[dict]:
    """All complete lines of a journal file (a torn last line is ignored; a bad line inside raises)."""
    path = Path(path)
    if not path.exists():
        return []
    raw = path.read_text(encoding="utf-8")
    lines = raw.split("\n")
    complete = lines[:-1]  # the text after the last newline is a torn (or empty) tail
    out = []
    for i, line in enumerate(complete):
        if not line.strip():
            continue
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError as err:
            raise ModelFormatError(f"{path}: line {i + 1} is not JSON ({err})") from None
    return out


class Journal:
    """Append-only, fsynced JSON-lines journal plus atomic checkpoints in ``directory``."""

    def __init__(self, directory: str | os.PathLike, fsync: bool = True) -> None:
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        self.path = self.directory / JOURNAL_NAME
        self.checkpoint_path = self.directory / CHECKPOINT_NAME
        self.do_fsync = bool(fsync)
        self._drop_torn_tail()
        self.n_lines = len(read_journal(self.path))
        self._fh = open(self.path, "a", encoding="utf-8")  # noqa: SIM115 - kept open for appends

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


def resume(
    directory: str | os.PathLike,
    selector_kwargs: Mapping[str, Mapping[str, Any]] | None = None,
    gtn_loader: Callable[[Mapping], GeometricTaskNetwork] | None = None,
) -> ResumeState:
    """Rebuild the exact learned state from ``directory``'s checkpoint and the journal lines after it.

    Args:
        selector_kwargs: per skill, extra constructor arguments for branch selectors that JSON cannot
            hold (``{"pick": {"loglik_fn": ...}}`` for the precondition selector).
        gtn_loader: custom GTN loader (default ``GeometricTaskNetwork.from_state_dict``).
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
    gtn = (gtn_loader or GeometricTaskNetwork.from_state_dict)(ckpt["gtn"])
    kwargs = selector_kwargs or {}
    branch = {
        k: selector_from_state(s, **dict(kwargs.get(k, {}))) for k, s in ckpt["branch_selectors"].items()
    }
    lines = read_journal(directory / JOURNAL_NAME)
    start = int(ckpt["journal_lines"])
    if start > len(lines):
        raise ModelFormatError(f"{ckpt_path}: covers {start} journal lines but the journal has {len(lines)}")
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
