"""Selectors: logistic OvR against scikit-learn; degenerate cases; novelty; persistence; TPH."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch
from sklearn.linear_model import LogisticRegression
from sklearn.multiclass import OneVsRestClassifier

from gtn_torch.errors import GtnInputError, ModelFormatError
from gtn_torch.selectors import GaussianPreconditionSelector, LogisticSelector, selector_from_state
from gtn_torch.state import State


def make_data(seed: int, n: int, d: int, K: int):
    rng = np.random.default_rng(seed)
    labels = rng.integers(0, K, n)
    labels[:K] = np.arange(K)  # every class present
    X = rng.normal(size=(n, d)) * rng.uniform(0.01, 3.0, d) + rng.normal(size=d)
    X[:, 0] += 1.5 * labels  # some signal
    X[:, 1] -= 0.8 * (labels == 1)
    return X, [f"c{k}" for k in labels], rng.normal(size=(15, d)) * 2


def sklearn_proba(X, y, Xq, l2, min_std):
    mean = X.mean(0)
    std = np.maximum(X.std(0), min_std)  # the same standardisation (population std, floored)
    clf = OneVsRestClassifier(LogisticRegression(C=1.0 / l2, tol=1e-12, max_iter=100_000))
    clf.fit((X - mean) / std, y)
    return clf.predict_proba((Xq - mean) / std), list(clf.classes_)


@pytest.mark.parametrize(("K", "l2", "d"), [(2, 1.0, 5), (3, 0.3, 12), (4, 2.0, 28), (5, 0.05, 7)])
def test_logistic_matches_sklearn_ovr(K, l2, d):
    X, y, Xq = make_data(K, 60, d, K)
    sel = LogisticSelector(l2=l2).fit(X, y)
    ref, classes = sklearn_proba(X, y, Xq, l2, sel.min_std)
    got = np.stack([sel.predict_proba(torch.tensor(x)).numpy() for x in Xq])
    order = [sel.classes.index(c) for c in classes]
    np.testing.assert_allclose(got[:, order], ref, atol=1e-4)
    np.testing.assert_allclose(got.sum(1), 1.0, atol=1e-12)


def test_newton_reaches_the_optimum():
    """Gradient of the stated objective is ~0 at the solution (independent of sklearn's tolerance)."""
    X, y, _ = make_data(0, 40, 6, 3)
    sel = LogisticSelector(l2=0.7).fit(X, y)
    W = sel.W.clone().requires_grad_(True)
    Z = torch.cat([(torch.tensor(X) - sel.mean) / sel.std, torch.ones(40, 1, dtype=torch.float64)], 1)
    T = torch.tensor([[1.0 if c == k else 0.0 for c in y] for k in sel.fit_classes], dtype=torch.float64)
    logits = W @ Z.T
    f = (
        torch.nn.functional.binary_cross_entropy_with_logits(logits, T, reduction="sum")
        + 0.35 * W[:, :-1].pow(2).sum()
    )
    (g,) = torch.autograd.grad(f, W)
    assert float(g.abs().max()) < 1e-8


def test_degenerate_cases():
    sel = LogisticSelector(classes=["a", "b", "c"])
    x = torch.tensor([0.3, -1.0], dtype=torch.float64)
    torch.testing.assert_close(sel.predict_proba(x), torch.full((3,), 1 / 3, dtype=torch.float64))
    assert sel.novelty(x) == math.inf
    sel.add_sample(x, "b")  # one sample, one class
    assert sel.predict_proba(x * 100).tolist() == [0.0, 1.0, 0.0]
    sel.add_sample(x, "b")
    assert sel.predict(x) == ("b", 1.0)
    sel.add_sample(x + 1, "c")  # two populated classes; "a" has none and gets 0
    p = sel.predict_proba(x)
    assert p[0] == 0 and abs(float(p.sum()) - 1) < 1e-12 and p[1] > p[2]
    # one sample of each of two classes: well defined
    two = LogisticSelector().fit(np.array([[0.0], [1.0]]), ["u", "v"])
    p0 = two.predict_proba(torch.tensor([0.0], dtype=torch.float64))
    assert p0[0] > 0.5 and torch.isfinite(p0).all()
    # zero-dimensional features (a skill without objects or facts): intercept only = class frequencies
    z = LogisticSelector().fit(np.zeros((4, 0)), ["u", "u", "u", "v"])
    pz = z.predict_proba(torch.zeros(0, dtype=torch.float64))
    assert pz[0] / pz[1] == pytest.approx(0.75 / 0.25)  # OvR: sigmoid(b_k) = share of class k


def test_online_add_sample_equals_batch_fit():
    X, y, Xq = make_data(3, 30, 4, 3)
    batch = LogisticSelector().fit(X, y)
    online = LogisticSelector()
    for xi, yi in zip(X, y):
        online.add_sample(torch.tensor(xi), yi)
    assert online.classes == batch.classes
    for xq in Xq:
        torch.testing.assert_close(
            online.predict_proba(torch.tensor(xq)), batch.predict_proba(torch.tensor(xq))
        )


def test_novelty_is_min_chebyshev_distance_in_scaled_units():
    X, y, Xq = make_data(4, 20, 3, 2)
    sel = LogisticSelector(novelty_floor=0.1).fit(X, y)
    scale = np.maximum(X.std(0), 0.1)
    for xq in Xq:
        ref = np.min(np.max(np.abs(xq - X) / scale, axis=1))
        assert sel.novelty(torch.tensor(xq)) == pytest.approx(ref, rel=1e-12)
    assert sel.novelty(torch.tensor(X[3])) == 0.0


def test_state_dict_round_trip_through_json():
    X, y, Xq = make_data(5, 25, 4, 3)
    sel = LogisticSelector(l2=0.5, min_std=1e-2).fit(X, y)
    again = selector_from_state(json.loads(json.dumps(sel.to_json_dict())))
    assert isinstance(again, LogisticSelector) and again.l2 == 0.5 and again.min_std == 1e-2
    assert again.y == sel.y and torch.equal(again.X, sel.X)
    for xq in Xq:
        assert torch.equal(again.predict_proba(torch.tensor(xq)), sel.predict_proba(torch.tensor(xq)))
    bad = sel.to_json_dict()
    bad["format_version"] = 99
    with pytest.raises(ModelFormatError, match="format_version"):
        selector_from_state(bad)


def test_bad_inputs():
    sel = LogisticSelector()
    sel.add_sample([0.0, 1.0], "a")
    with pytest.raises(GtnInputError, match=r"expected a feature of shape \(2,\), got \(3,\)"):
        sel.add_sample([0.0, 1.0, 2.0], "b")
    with pytest.raises(GtnInputError, match="non-finite"):
        sel.predict_proba([math.nan, 0.0])
    with pytest.raises(GtnInputError, match="l2"):
        LogisticSelector(l2=0.0)
    with pytest.raises(GtnInputError, match="X"):
        LogisticSelector().fit(np.zeros((3, 2)), ["a", "b"])


def _state(x: float) -> State:
    return State(ee_pose=[x, 0, 0, 1, 0, 0, 0])


def test_gaussian_precondition_selector():
    # two branches with 1-D Gaussian "first components" at -1 and +1 (std 0.5)
    def loglik(state: State) -> dict[str, float]:
        x = float(state.ee_pose[0])
        return {
            b: -0.5 * ((x - m) / 0.5) ** 2 - math.log(0.5 * math.sqrt(2 * math.pi))
            for b, m in [("l", -1), ("r", 1)]
        }

    sel = GaussianPreconditionSelector(["l", "r"], loglik)
    assert sel.needs_state
    p = sel.predict_proba(_state(0.3))
    ref = torch.softmax(torch.tensor([loglik(_state(0.3))["l"], loglik(_state(0.3))["r"]]), 0)
    torch.testing.assert_close(p, ref.double())
    assert sel.predict(_state(-2.0))[0] == "l" and sel.predict(_state(0.1))[0] == "r"
    sel.add_sample(_state(0.5), "l")  # recorded, does not change the likelihood model
    torch.testing.assert_close(sel.predict_proba(_state(0.3)), p)
    assert sel.n_samples == 1 and sel.novelty(_state(5.0)) == 0.0
    again = selector_from_state(json.loads(json.dumps(sel.to_json_dict())), loglik_fn=loglik)
    assert again.y == ["l"] and torch.equal(again.predict_proba(_state(0.3)), p)
    with pytest.raises(GtnInputError, match="expects a State"):
        sel.predict_proba(torch.zeros(3))
    with pytest.raises(GtnInputError, match="loglik_fn"):
        GaussianPreconditionSelector(["l"], None)


def test_per_class_novelty_is_min_over_that_class():
    X, y, Xq = make_data(6, 20, 3, 3)
    sel = LogisticSelector(novelty_floor=0.1, novelty_per_class=True).fit(X, y)
    scale = np.maximum(X.std(0), 0.1)
    labels = np.array(y)
    for xq in Xq:
        for c in sel.classes:
            rows = X[labels == c]
            ref = np.min(np.max(np.abs(xq - rows) / scale, axis=1))
            assert sel.novelty(torch.tensor(xq), c) == pytest.approx(ref, rel=1e-12)
        assert sel.novelty(torch.tensor(xq)) == pytest.approx(
            np.min(np.max(np.abs(xq - X) / scale, axis=1)), rel=1e-12
        )
    assert sel.novelty(torch.tensor(Xq[0]), "never_seen") == float("inf")
    again = selector_from_state(json.loads(json.dumps(sel.to_json_dict())))
    assert again.novelty_per_class is True
