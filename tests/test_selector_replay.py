"""The offline selector replay (benchmarks/selector_replay.py): counts on a case whose answers are known,
the variants' parsing, and its refusal of report-seed runs."""

import json
import sys
from pathlib import Path

import pytest
import torch

from gtn_torch.errors import GtnInputError
from gtn_torch.selectors import BayesianLogisticSelector

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

from selector_replay import parse_variant, replay, run_selectors  # noqa: E402


def _run(seed: int, n: int = 12) -> BayesianLogisticSelector:
    """A branch selector taught ``n`` samples of two clusters far apart (x < 0: "left")."""
    g = torch.Generator().manual_seed(seed)
    sel = BayesianLogisticSelector(["left", "right"], open_set=False)
    for i in range(n):
        side = 1.0 if i % 2 else -1.0
        sel.add_sample(torch.tensor([side * 3.0]) + 0.1 * torch.randn(1, generator=g, dtype=torch.float64),
                       "right" if side > 0 else "left", refit=False)
    return sel


def test_replay_counts_every_other_runs_sample_and_finds_the_rule():
    runs = [_run(s) for s in range(3)]
    out = replay(runs, {}, ns=[1, 2, 12, 13])
    assert 13 not in out  # no run has 13 samples
    assert all(out[n]["decisions"] == 3 * 2 * 12 for n in (1, 2, 12))
    # one sample ("left"): it says "left" everywhere, sure only next to that sample, never where "right" lies
    assert out[1]["accuracy"] == 0.5 and out[1]["confident_wrong"] == 0.0 and 0.9 < out[1]["would_ask"] < 1.0
    # both clusters taught: each is right and sure of the far side; nothing is confidently wrong
    assert out[12] == {"accuracy": 1.0, "would_ask": 0.0, "confident_wrong": 0.0, "decisions": 72}
    # a prior so tight that the weights cannot move: still right, never sure
    tight = replay(runs, {"prior_precision": 1e3, "alpha_bounds": [1e3, 1e3], "intercept_precision": 1e3},
                   ns=[12])
    assert tight[12]["accuracy"] == 1.0 and tight[12]["would_ask"] == 1.0


def test_variants_parse_json_values_and_name_bad_ones():
    assert parse_variant("wide:intercept_precision=0.1,alpha_bounds=[0.1,100],ard=false") == (
        "wide", {"intercept_precision": 0.1, "alpha_bounds": [0.1, 100], "ard": False})
    with pytest.raises(GtnInputError, match="not key=value"):
        parse_variant("x:intercept_precision")
    with pytest.raises(GtnInputError, match="not JSON"):
        parse_variant("x:combine=odds")


def test_report_seed_runs_are_refused(tmp_path):
    (tmp_path / "summary.json").write_text(json.dumps({"seed": 10003}))
    with pytest.raises(GtnInputError, match="not a tuning seed"):
        run_selectors(tmp_path)
    with pytest.raises(GtnInputError, match="no summary.json"):
        run_selectors(tmp_path / "missing")


def test_a_variant_may_name_another_selector_type():
    """``selector_type`` swaps the class; the stored hyperparameters it does not take are dropped (the
    paper's logistic selector takes none of the Bayesian ones) and its decisions are its own."""
    from selector_replay import fresh

    from gtn_torch.selectors import LogisticSelector

    runs = [_run(s) for s in range(3)]
    made = fresh(runs[0], {"selector_type": "LogisticSelector", "l2": 0.5}, known_classes=True)
    assert type(made) is LogisticSelector and made.classes == ["left", "right"] and made.l2 == 0.5
    out = replay(runs, {"selector_type": "LogisticSelector"}, ns=[12])
    # the plain logistic regression separates the two clusters and is sure on both sides
    assert out[12] == {"accuracy": 1.0, "would_ask": 0.0, "confident_wrong": 0.0, "decisions": 72}
    with pytest.raises(GtnInputError, match="selector_type: expected one of"):
        fresh(runs[0], {"selector_type": "Oracle"}, known_classes=True)
