"""Offline replay of the selectors on the decisions tuning runs recorded (no simulator; seconds).

Every run directory of ``experiments/run.py`` ends with a journal checkpoint holding each selector's samples
in the order they were learned (a branch selector's demonstrations first, then the answers). For one cell's
tuning runs this fits, per selector (``edge:<node>``, ``branch:<skill>``) and per ``n``, a fresh selector of
each setting on one run's first ``n`` samples and asks it about every sample of the other runs (other
demonstrations, other problems, the same feature and the same decision rule), over every run in turn. It
prints the share of those decisions whose best choice is right, that would ask (confidence <= the bound) and
that are confident but wrong. The other runs' samples are the decisions their robots asked about (and their
demonstrations), so they lean to the hard ones: compare settings with it, do not read it as a test success.

A setting is the stored selector's type and hyperparameters with overrides:
``--variant NAME:key=value,key=value`` (values are JSON, e.g. ``intercept_precision=0.1``,
``alpha_bounds=[0.1,100]``; ``selector_type="LogisticSelector"`` swaps the selector's class, keeping the stored
hyperparameters it takes). Report-seed runs (seed >= 10000) are refused: this is a tuning tool.

Run: ``python benchmarks/selector_replay.py RUN_DIR... [--selector branch:pick_bin] [--n 10,20,30]
[--variant wide:intercept_precision=0.1]``; the last line is JSON
``{"selector_replay": {selector: {variant: {n: {accuracy, would_ask, confident_wrong, decisions}}}}, ...}``.
"""

from __future__ import annotations

import argparse
import inspect
import json
from collections.abc import Mapping, Sequence
from pathlib import Path

import torch

from gtn_torch.coordination.gtn import GeometricTaskNetwork
from gtn_torch.coordination.journal import CHECKPOINT_NAME, JOURNAL_NAME, read_journal_lines
from gtn_torch.errors import GtnInputError
from gtn_torch.selectors.base import SELECTORS, Selector, selector_from_state

REPORT_SEED0 = 10000


def run_selectors(run_dir: str | Path) -> dict[str, Selector]:
    """``{"edge:<node>" | "branch:<skill>": selector}`` of a finished run's final checkpoint."""
    run_dir = Path(run_dir)
    summary = run_dir / "summary.json"
    if not summary.exists():
        raise GtnInputError(f"{run_dir}: no summary.json (not a finished run of experiments/run.py)")
    seed = json.loads(summary.read_text(encoding="utf-8")).get("seed")
    if not isinstance(seed, int) or seed >= REPORT_SEED0:
        raise GtnInputError(f"{summary}: seed {seed!r} is not a tuning seed (< {REPORT_SEED0}); replay tunes")
    journal = run_dir / "journal"
    ckpt = json.loads((journal / CHECKPOINT_NAME).read_text(encoding="utf-8"))
    later = read_journal_lines(journal / JOURNAL_NAME)[ckpt.get("journal_lines", 0):]
    taught = [line for line, rec in later if rec.get("learn")]
    if taught:  # the test phase only ends episodes; a sample after the checkpoint would be missing here
        raise GtnInputError(f"{journal / JOURNAL_NAME}: lines {taught[:3]}... teach after the last checkpoint")
    gtn = GeometricTaskNetwork.from_state_dict(ckpt["gtn"])
    out = {f"edge:{node}": gtn.selector(node) for node in ckpt["gtn"]["selectors"]}
    out.update({f"branch:{k}": selector_from_state(s) for k, s in ckpt["branch_selectors"].items()})
    return out


def fresh(selector: Selector, overrides: Mapping[str, object], known_classes: bool) -> Selector:
    """An untrained selector of ``selector``'s type and hyperparameters, with ``overrides``; it starts with
    ``selector``'s classes if ``known_classes`` (a skill's branches are known from the start), else with
    none (a node's successors appear as they are taught). ``overrides["selector_type"]`` names another
    registered type: the stored hyperparameters it does not take are dropped."""
    overrides = dict(overrides)
    kind = type(selector)
    if "selector_type" in overrides:
        name = overrides.pop("selector_type")
        if name not in SELECTORS:
            raise GtnInputError(f"selector_type: expected one of {sorted(SELECTORS)}, got {name!r}")
        kind = SELECTORS[name]
    takes = inspect.signature(kind.__init__).parameters
    params = {k: v for k, v in selector.hyperparameters().items() if k in takes}
    return kind(list(selector.classes) if known_classes else [], **{**params, **overrides})


def replay(
    selectors: Sequence[Selector],
    overrides: Mapping[str, object],
    ns: Sequence[int],
    bound: float = 0.8,
    known_classes: bool = True,
) -> dict[int, dict[str, float]]:
    """Per ``n``: fit on each selector's first ``n`` samples, decide every sample of the others.

    Args:
        selectors: the same decision's selector from each run (features of one layout).
        overrides: hyperparameters changed from the stored ones.
        ns: training sizes; a run with fewer samples does not train at that size.
        bound: a decision asks when its best probability is <= ``bound``.
        known_classes: see :func:`fresh` (True for branch selectors, False for edge selectors).
    Returns:
        ``{n: {"accuracy", "would_ask", "confident_wrong", "decisions"}}`` (shares of the decisions; sizes
        no run reached are left out).
    """
    data = [(s.X, s.y) for s in selectors]
    out: dict[int, dict[str, float]] = {}
    for n in ns:
        right = asks = wrong = total = 0
        for i, (X, y) in enumerate(data):
            if len(y) < n or n < 1:
                continue
            sel = fresh(selectors[i], overrides, known_classes)
            sel.fit(X[:n], y[:n])
            for j, (Xo, yo) in enumerate(data):
                if j == i:
                    continue
                for x, label in zip(Xo, yo, strict=True):
                    choice, p = sel.predict(x)
                    total += 1
                    right += choice == label
                    if p <= bound:
                        asks += 1
                    elif choice != label:
                        wrong += 1
        if total:
            out[n] = {"accuracy": right / total, "would_ask": asks / total, "confident_wrong": wrong / total,
                      "decisions": total}
    return out


def parse_variant(text: str) -> tuple[str, dict[str, object]]:
    name, _, body = text.partition(":")
    if not name:
        raise GtnInputError(f"--variant {text!r}: expected NAME:key=value,...")
    overrides: dict[str, object] = {}
    for item in filter(None, _split_top(body)):
        key, eq, value = item.partition("=")
        if not eq:
            raise GtnInputError(f"--variant {text!r}: {item!r} is not key=value")
        try:
            overrides[key.strip()] = json.loads(value)
        except json.JSONDecodeError:
            raise GtnInputError(f"--variant {text!r}: the value of {key!r} is not JSON: {value!r}") from None
    return name, overrides


def _split_top(body: str) -> list[str]:
    """Split on commas outside brackets (``alpha_bounds=[0.1,100],ard=false``)."""
    parts, depth, cur = [], 0, ""
    for ch in body:
        if ch in "[{":
            depth += 1
        elif ch in "]}":
            depth -= 1
        if ch == "," and depth == 0:
            parts.append(cur)
            cur = ""
        else:
            cur += ch
    return [*parts, cur]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", nargs="+", help="run directories of one cell (tuning seeds)")
    ap.add_argument("--selector", action="append", help="edge:<node> / branch:<skill> (default: every one)")
    ap.add_argument("--n", default="5,10,15,20,25,30", help="training sizes")
    ap.add_argument("--variant", action="append", default=[], help="NAME:key=value,... (JSON values)")
    ap.add_argument("--bound", type=float, default=0.8)
    args = ap.parse_args()
    torch.set_num_threads(1)
    runs = [run_selectors(r) for r in args.runs]
    names = args.selector or sorted(set.intersection(*(set(r) for r in runs)))
    variants = [("stored", {})] + [parse_variant(v) for v in args.variant]
    ns = [int(a) for a in args.n.split(",")]
    result: dict[str, dict] = {}
    for name in names:
        missing = [a for a, r in zip(args.runs, runs, strict=True) if name not in r]
        if missing:
            raise GtnInputError(f"{name}: not a selector of {missing}")
        sels = [r[name] for r in runs]
        if len({s.X.shape[1] for s in sels if s.n_samples}) > 1:
            raise GtnInputError(f"{name}: the runs' features differ in size; replay compares one layout")
        result[name] = {}
        print(f"{name} ({', '.join(str(s.n_samples) for s in sels)} samples per run)")
        print(f"  {'variant':16s} {'n':>4s} {'right':>7s} {'would ask':>10s} {'conf. wrong':>12s} {'decisions':>10s}")
        for vname, overrides in variants:
            rows = replay(sels, overrides, ns, args.bound, known_classes=name.startswith("branch:"))
            result[name][vname] = rows
            for n, r in rows.items():
                print(f"  {vname:16s} {n:4d} {r['accuracy']:7.3f} {r['would_ask']:10.3f} "
                      f"{r['confident_wrong']:12.3f} {r['decisions']:10d}")
    print(json.dumps({"selector_replay": result, "runs": args.runs, "bound": args.bound}))


if __name__ == "__main__":
    main()
