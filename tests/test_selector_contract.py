"""Contract every selector meets (gpytorch's base_kernel_test_case style), and the Bayesian selector
against independent references: scikit-learn (MAP), autograd (Laplace Hessian), sklearn's
calibration_curve (reliability bins)."""

from __future__ import annotations

import io
import json
import math

import numpy as np
import pytest
import torch
from sklearn.calibration import calibration_curve
from sklearn.linear_model import LogisticRegression

from gtn_torch.errors import GtnInputError, ModelFormatError
from gtn_torch.selectors import (
    BayesianLogisticSelector,
    LogisticSelector,
    Selector,
    expected_calibration_error,
    reliability_bins,
    selector_from_state,
)
from gtn_torch.selectors.bayesian import logistic_hessian, newton_map_logistic, posterior_covariance


def data(seed: int = 0, n: int = 24, d: int = 5, K: int = 3):
    rng = np.random.default_rng(seed)
    labels = np.arange(n) % K
    X = rng.normal(size=(n, d)) * 0.1
    X[:, 0] += 0.3 * labels
    return X, [f"c{k}" for k in labels], rng.normal(size=(10, d)) * 0.3


class SelectorContract:
    """Subclasses set ``make(classes=()) -> Selector``."""

    def make(self, classes=()) -> Selector:
        raise NotImplementedError

    def fitted(self) -> tuple[Selector, np.ndarray]:
        X, y, Xq = data()
        return self.make().fit(X, y), Xq

    def test_is_a_module(self):
        sel = self.make(["a"])
        assert isinstance(sel, torch.nn.Module) and "train_X" in dict(sel.named_buffers())

    def test_probabilities_are_a_distribution(self):
        sel, Xq = self.fitted()
        for x in Xq:
            p = sel.predict_proba(torch.tensor(x))
            assert p.shape == (3,) and bool(((p >= 0) & (p <= 1)).all())
            assert float(p.sum()) + sel.proba_other(torch.tensor(x)) == pytest.approx(1.0, abs=1e-12)
        batch = sel(torch.tensor(Xq))
        torch.testing.assert_close(batch[0], sel.predict_proba(torch.tensor(Xq[0])))

    def test_uniform_without_data(self):
        sel = self.make(["a", "b", "c"])
        p = sel.predict_proba(torch.zeros(2, dtype=torch.float64))
        torch.testing.assert_close(p, torch.full((3,), float(p[0]), dtype=torch.float64))
        assert float(p[0]) <= 1 / 3 + 1e-12

    def test_grows_classes_online(self):
        sel = self.make()
        sel.add_sample([0.0, 0.0], "a")
        sel.add_sample([1.0, 0.0], "b")
        assert sel.predict_proba([0.0, 0.0]).shape == (2,)
        sel.add_sample([0.0, 1.0], "c")
        p = sel.predict_proba([0.0, 1.0])
        assert sel.classes == ["a", "b", "c"] and p.shape == (3,) and int(p.argmax()) == 2

    def test_explain_adds_up_to_the_logit(self):
        sel, Xq = self.fitted()
        x = torch.tensor(Xq[0])
        ex = sel.explain(x)
        label = sel.predict(x)[0]
        W = sel.W[sel.fit_classes.index(label)]
        z = torch.cat([(x - sel.mean) / (sel.std if hasattr(sel, "std") else sel.scale), torch.ones(1).double()])
        assert sum(ex.values()) == pytest.approx(float(W @ z), abs=1e-10)
        assert self.make(["a"]).explain([0.0]) == {}

    def test_json_round_trip_is_exact(self):
        sel, Xq = self.fitted()
        again = selector_from_state(json.loads(json.dumps(sel.to_json_dict())))
        assert type(again) is type(sel) and again.hyperparameters() == sel.hyperparameters()
        for x in Xq:
            assert torch.equal(again.predict_proba(torch.tensor(x)), sel.predict_proba(torch.tensor(x)))

    def test_tensor_state_dict_round_trip(self):
        sel, Xq = self.fitted()
        buf = io.BytesIO()
        torch.save(sel.state_dict(), buf)
        buf.seek(0)
        fresh = self.make()
        fresh.load_state_dict(torch.load(buf, weights_only=True))
        assert fresh.classes == sel.classes and fresh.y == sel.y and torch.equal(fresh.X, sel.X)
        for x in Xq:
            assert torch.equal(fresh.predict_proba(torch.tensor(x)), sel.predict_proba(torch.tensor(x)))

    def test_state_from_a_differently_built_selector_is_refused(self):
        sel, _ = self.fitted()
        state = sel.to_json_dict()
        name = next(k for k, v in state["hyperparameters"].items() if isinstance(v, float))
        state["hyperparameters"][name] *= 2
        with pytest.raises(ModelFormatError, match=f"hyperparameters.{name}"):
            sel.load_json_dict(state)
        assert type(selector_from_state(state)) is type(sel)  # built with the state's own: fine

    def test_dtype_and_device(self):
        sel, Xq = self.fitted()
        p = sel.predict_proba(torch.tensor(Xq[0]))
        assert torch.equal(sel.to(torch.float64).cpu().predict_proba(torch.tensor(Xq[0])), p)
        with pytest.raises(GtnInputError, match="float64 on the CPU"):
            sel.float()
        with pytest.raises(GtnInputError, match="float64 on the CPU"):
            sel.to(torch.float16)
        assert sel.W.dtype == torch.float64  # a refused conversion changes nothing

    @pytest.mark.parametrize(
        ("field", "edit", "match"),
        [
            ("format_version", lambda s: s.update(format_version=99), "format_version"),
            ("y", lambda s: s["y"].__setitem__(0, "zzz"), "'y'"),
            ("classes", lambda s: s.update(classes=["c0", "c0", "c1"]), "classes"),
            ("W nan", lambda s: s["model"]["W"][0].__setitem__(0, math.nan), "model.W"),
            ("W shape", lambda s: s["model"]["W"].pop(), "model.W"),
            ("X inf", lambda s: s["X"][1].__setitem__(0, math.inf), "'X'"),
            ("X shape", lambda s: s["X"][1].pop(), "'X'"),
            ("missing", lambda s: s.pop("y"), "'y'"),
        ],
    )
    def test_bad_json_state_is_refused(self, field, edit, match):
        sel, _ = self.fitted()
        state = json.loads(json.dumps(sel.to_json_dict()))
        edit(state)
        with pytest.raises(ModelFormatError, match=match):
            selector_from_state(state)

    def test_bad_tensor_state_is_refused(self):
        sel, _ = self.fitted()
        state = sel.state_dict()
        state["W"] = state["W"].clone()
        state["W"][0, 0] = math.nan
        with pytest.raises(ModelFormatError, match="model.W"):
            self.make().load_state_dict(state)
        state = sel.state_dict()
        state["W"] = state["W"][:, :-1]
        with pytest.raises(ModelFormatError, match="model.W"):
            self.make().load_state_dict(state)

    def test_json_state_via_load_state_dict_is_deprecated_but_works(self):
        sel, Xq = self.fitted()
        fresh = self.make()
        with pytest.warns(DeprecationWarning, match="to_json_dict"):
            fresh.load_state_dict(sel.to_json_dict())
        assert torch.equal(fresh.predict_proba(torch.tensor(Xq[0])), sel.predict_proba(torch.tensor(Xq[0])))


class TestLogisticContract(SelectorContract):
    def make(self, classes=()):
        return LogisticSelector(classes, l2=0.5)


class TestBayesianContract(SelectorContract):
    def make(self, classes=()):
        return BayesianLogisticSelector(classes)


class TestBayesianClosedSetContract(SelectorContract):
    def make(self, classes=()):
        return BayesianLogisticSelector(classes, open_set=False, ard=False)


def test_is_module_subclass():
    assert issubclass(LogisticSelector, torch.nn.Module) and issubclass(BayesianLogisticSelector, torch.nn.Module)


# ------------------------------------------------------------------ Bayesian against references
def _design(sel: BayesianLogisticSelector) -> torch.Tensor:
    return sel._standardise(sel.X)


def _prec(sel: BayesianLogisticSelector) -> torch.Tensor:
    blk = sel._block_index(sel.dim)
    return torch.cat([sel.alpha[blk], torch.tensor([sel.intercept_precision], dtype=torch.float64)])


@pytest.mark.parametrize("ard", [False, True])
def test_map_matches_sklearn_with_the_same_prior(ard):
    X, y, _ = data(1, n=30, d=4)
    sel = BayesianLogisticSelector(ard=ard, blocks=[["a", 2], ["b", 2]]).fit(X, y)
    Z, prec = _design(sel).numpy(), _prec(sel).numpy()
    # N(0, 1/prec_j) priors = sklearn's unit L2 penalty on rescaled columns w'_j = sqrt(prec_j) w_j
    Zs = Z / np.sqrt(prec)
    for r, c in enumerate(sel.fit_classes + ["<absent>"] * sel.has_absent_row):
        t = np.array([yi == c for yi in y], dtype=float)
        if t.sum() == 0:  # an all-negative row: sklearn needs two classes; check the gradient instead
            w = sel.W[r].clone().requires_grad_(True)
            f = torch.nn.functional.binary_cross_entropy_with_logits(
                torch.tensor(Z) @ w, torch.tensor(t), reduction="sum") + 0.5 * (torch.tensor(prec) * w**2).sum()
            (g,) = torch.autograd.grad(f, w)
            assert float(g.abs().max()) < 1e-7
            continue
        clf = LogisticRegression(C=1.0, fit_intercept=False, tol=1e-12, max_iter=100_000).fit(Zs, t)
        np.testing.assert_allclose(sel.W[r].numpy(), clf.coef_[0] / np.sqrt(prec), atol=1e-5)


def test_laplace_covariance_is_the_inverse_autograd_hessian():
    X, y, _ = data(2, n=20, d=3)
    sel = BayesianLogisticSelector(blocks=[["p", 3]]).fit(X, y)
    Z, prec = _design(sel), _prec(sel)
    for r, c in enumerate(sel.fit_classes):
        t = torch.tensor([float(yi == c) for yi in y], dtype=torch.float64)

        def neg_log_post(w, t=t):
            return torch.nn.functional.binary_cross_entropy_with_logits(Z @ w, t, reduction="sum") + 0.5 * (
                prec * w**2
            ).sum()

        H = torch.autograd.functional.hessian(neg_log_post, sel.W[r])
        torch.testing.assert_close(logistic_hessian(Z, sel.W[r : r + 1], prec)[0], H)
        torch.testing.assert_close(sel.cov[r], torch.linalg.inv(H))


def test_wide_features_take_the_woodbury_form_and_agree():
    """Fewer samples than coordinates (the start node's edge feature): the n x n form's MAP weights match
    scikit-learn with the same prior and its covariance is the inverse autograd Hessian; both forms agree
    on a tall problem too."""
    X, y, _ = data(4, n=9, d=40)
    sel = BayesianLogisticSelector(blocks=[["a", 20], ["b", 20]]).fit(X, y)
    Z, prec = _design(sel), _prec(sel)
    assert Z.shape[0] < Z.shape[1]
    for r, c in enumerate(sel.fit_classes):
        t = np.array([yi == c for yi in y], dtype=float)
        Zs = Z.numpy() / np.sqrt(prec.numpy())
        clf = LogisticRegression(C=1.0, fit_intercept=False, tol=1e-12, max_iter=100_000).fit(Zs, t)
        np.testing.assert_allclose(sel.W[r].numpy(), clf.coef_[0] / np.sqrt(prec.numpy()), atol=1e-5)
        target = torch.tensor(t)

        def neg_log_post(w, t=target):
            return torch.nn.functional.binary_cross_entropy_with_logits(Z @ w, t, reduction="sum") + 0.5 * (
                prec * w**2
            ).sum()

        H = torch.autograd.functional.hessian(neg_log_post, sel.W[r])
        torch.testing.assert_close(sel.cov[r], torch.linalg.inv(H))
    for n, d in ((9, 40), (40, 6)):
        X, y, _ = data(5, n=n, d=d)
        Z = torch.cat([torch.tensor(X), torch.ones(n, 1, dtype=torch.float64)], 1)
        T = torch.tensor([[float(yi == c) for yi in y] for c in ("c0", "c1", "c2")])
        prec = torch.linspace(0.3, 3.0, d + 1, dtype=torch.float64)
        W = {dual: newton_map_logistic(Z, T, prec, dual=dual) for dual in (False, True)}
        torch.testing.assert_close(W[True], W[False], rtol=1e-9, atol=1e-9)
        torch.testing.assert_close(
            posterior_covariance(Z, W[False], prec, dual=True), posterior_covariance(Z, W[False], prec, dual=False)
        )


def test_a_block_constant_over_the_samples_keeps_its_prior():
    """ARD has no evidence on a block that never varied (MacKay's update is 0 / 0 there): it keeps its prior
    precision, whichever form solved the fit, so the confidence at a state where that block differs does
    not hinge on rounding."""
    X, y, _ = data(6, n=4, d=30)
    X[:, 10:20] = 0.25  # constant over the samples
    x = X[0].copy()
    x[10:20] = 0.5
    blocks = [["a", 10], ["constant", 10], ["b", 10]]
    out = {}
    for dual in (False, True):
        import gtn_torch.selectors.bayesian as bayesian

        original, bayesian._use_dual = bayesian._use_dual, (lambda Z, _d, dual=dual: dual)
        try:
            sel = BayesianLogisticSelector(blocks=blocks, scaled_prior=True).fit(X, y)
            out[dual] = (sel.alpha.clone(), sel.predict_proba(x))
        finally:
            bayesian._use_dual = original
        D = float((sel._standardise(torch.tensor(X))[:, :-1] ** 2).sum(1).mean().clamp_min(1.0))
        assert float(sel.alpha[1]) == pytest.approx(sel.prior_precision * D, rel=1e-12)
    torch.testing.assert_close(out[True][0], out[False][0])
    torch.testing.assert_close(out[True][1], out[False][1])


@pytest.mark.parametrize("combine", ["odds", "ovr"])
def test_predictive_is_the_probit_formula(combine):
    X, y, Xq = data(3)
    sel = BayesianLogisticSelector(combine=combine).fit(X, y)
    x = torch.tensor(Xq[0])
    z = sel._standardise(x)
    q = torch.stack([
        torch.sigmoid((sel.W[r] @ z) / torch.sqrt(1 + math.pi * (z @ sel.cov[r] @ z) / 8))
        for r in range(len(sel.fit_classes) + 1)  # the taught classes, then the unseen alternative
    ])
    s = q / (1 - q) if combine == "odds" else q
    torch.testing.assert_close(sel.predict_proba(x), s[:-1] / s.sum())
    assert sel.proba_other(x) == pytest.approx(float(s[-1] / s.sum()), abs=1e-12)


def test_confidence_falls_away_from_data_and_rises_with_answers():
    rng = np.random.default_rng(4)
    sel = BayesianLogisticSelector(open_set=False)
    conf = []
    for m in range(12):
        label = "l" if m % 2 == 0 else "r"
        x = np.array([-0.2 if label == "l" else 0.2, 0.0]) + rng.normal(size=2) * 0.02
        sel.add_sample(x, label)
        if m >= 1:
            conf.append(sel.predict([-0.2, 0.0])[1])
    assert conf[-1] > conf[0] and conf[-1] > 0.8
    near = sel.predict([-0.2, 0.0])[1]
    far = sel.predict([-0.2, 3.0])[1]  # an unseen coordinate far from the data
    assert far < near and far < 0.8


def test_single_taught_class_is_not_certain():
    sel = BayesianLogisticSelector()
    x = torch.tensor([0.1, 0.2], dtype=torch.float64)
    sel.add_sample(x, "a")
    p1 = sel.predict(x)[1]
    assert p1 < 0.85 and sel.proba_other(x) == pytest.approx(1 - p1)
    assert sel.predict(x + 0.05)[1] < 0.8  # one scale unit away it asks again
    for _ in range(2):
        sel.add_sample(x + 0.01, "a")
    assert sel.predict(x)[1] > 0.85  # consistent answers make it confident near them ...
    assert sel.predict(x + 1.0)[1] < 0.8  # ... but not far away
    # the plain logistic selector is certain after one answer (the paper's behaviour)
    assert LogisticSelector().fit(x[None], ["a"]).predict(x)[1] == 1.0


@pytest.mark.parametrize("d", [5, 100])
def test_scaled_prior_confidence_does_not_depend_on_the_feature_length(d):
    """A node taught one successor 4 times, at states spread by 4 cm per coordinate (moved fixtures), is
    confident at a new state of that spread whatever the feature's length, and unsure far from the data;
    with a prior per coordinate a 100-coordinate feature keeps it asking."""
    gen = torch.Generator().manual_seed(d)
    X = 0.04 * torch.randn(5, d, generator=gen, dtype=torch.float64)
    conf = {}
    for scaled in (True, False):
        sel = BayesianLogisticSelector(["a"], scaled_prior=scaled)
        for x in X[:4]:
            sel.add_sample(x, "a")
        conf[scaled] = (sel.predict(X[4])[1], sel.predict(X[4] + 0.5)[1])
    assert conf[True][0] > 0.85 and conf[True][1] < 0.7
    if d == 100:
        assert conf[False][0] < 0.8


def test_ard_finds_the_relevant_block_and_explain_adds_up():
    rng = np.random.default_rng(5)
    n = 20
    X = rng.normal(size=(n, 6)) * 0.1
    y = ["u" if v > 0 else "v" for v in X[:, 3]]  # only block "b" (columns 2-3) matters
    sel = BayesianLogisticSelector(blocks=[["a", 2], ["b", 2], ["c", 2]], open_set=False).fit(X, y)
    rel = sel.block_relevance()
    assert rel["b"] > rel["a"] and rel["b"] > rel["c"]
    x = torch.tensor(X[0])
    ex = sel.explain(x)
    r = sel.fit_classes.index(sel.predict(x)[0])
    assert sum(ex.values()) == pytest.approx(float(sel.W[r] @ sel._standardise(x)), abs=1e-12)
    assert max(("a", "b", "c"), key=lambda k: abs(ex[k])) == "b"
    with pytest.raises(GtnInputError, match="feature has 6 coordinates"):
        sel.set_blocks([["a", 5]])
    assert sel.block_layout(6)[1] == ("b", 2)  # a refused layout changes nothing


def test_block_precision_scale_is_the_prior_of_the_named_blocks():
    """Without ARD the fact block's prior precision is the prior times its factor (the MAP matches sklearn
    with those precisions); the group is the name's first component; the setting survives JSON."""
    X, y, _ = data(7, n=30, d=4)
    blocks = [["now/a->b/translation", 2], ["fact/face", 2]]
    sel = BayesianLogisticSelector(blocks=blocks, ard=False, open_set=False, block_precision_scale={"fact": 0.1})
    sel.fit(X, y)
    torch.testing.assert_close(sel.alpha, torch.tensor([1.0, 0.1], dtype=torch.float64))
    Z, prec = _design(sel).numpy(), _prec(sel).numpy()
    for r, c in enumerate(sel.fit_classes):
        t = np.array([yi == c for yi in y], dtype=float)
        clf = LogisticRegression(C=1.0, fit_intercept=False, tol=1e-12, max_iter=100_000).fit(Z / np.sqrt(prec), t)
        np.testing.assert_allclose(sel.W[r].numpy(), clf.coef_[0] / np.sqrt(prec), atol=1e-5)
    again = selector_from_state(json.loads(json.dumps(sel.to_json_dict())))
    assert again.block_precision_scale == {"fact": 0.1}
    torch.testing.assert_close(again.predict_proba(X[0]), sel.predict_proba(X[0]))


def test_a_fact_prior_keeps_chance_pose_coordinates_from_deciding():
    """One "flip" sample among six lies apart in every pose coordinate and has the fact "top": the evidence
    cannot tell the fact from the poses. Alike, the poses win (a "top" box at a usual pose: scan; a
    not-"top" box at the unusual pose: flip); with the facts' wider prior the fact decides both, and
    neither is sure from one sample."""
    rng = np.random.default_rng(0)
    n, frames = 6, 5
    pose = rng.normal(size=(n, 3 * frames)) * 0.02
    pose[0] += 0.3
    face = np.zeros((n, 3))
    face[:, 1] = 1.0
    face[0] = [1.0, 0.0, 0.0]
    X, y = np.concatenate([pose, face], 1), ["flip"] + ["scan"] * (n - 1)
    blocks = [[f"now/f{i}/translation", 3] for i in range(frames)] + [["fact/barcode_face", 3]]
    top_usual_pose = np.concatenate([np.zeros(3 * frames), [1.0, 0.0, 0.0]])
    other_unusual_pose = np.concatenate([np.full(3 * frames, 0.3), [0.0, 1.0, 0.0]])
    alike = BayesianLogisticSelector(blocks=blocks, scaled_prior=True).fit(X, y)
    facts_first = BayesianLogisticSelector(blocks=blocks, scaled_prior=True, block_precision_scale={"fact": 0.1})
    facts_first.fit(X, y)
    assert alike.predict(top_usual_pose)[0] == "scan" and alike.predict(other_unusual_pose)[0] == "flip"
    for x, truth in ((top_usual_pose, "flip"), (other_unusual_pose, "scan")):
        choice, p = facts_first.predict(x)
        assert choice == truth and 0.5 < p < 0.8
    assert facts_first.block_relevance()["fact/barcode_face"] > 2 * alike.block_relevance()["fact/barcode_face"]


def test_bayesian_bad_hyperparameters():
    with pytest.raises(GtnInputError, match="prior_precision"):
        BayesianLogisticSelector(prior_precision=-1)
    with pytest.raises(GtnInputError, match="blocks"):
        BayesianLogisticSelector(blocks=[["a", -1]])
    with pytest.raises(GtnInputError, match="alpha_bounds"):
        BayesianLogisticSelector(alpha_bounds=[2.0, 3.0])
    with pytest.raises(GtnInputError, match="without '/'"):
        BayesianLogisticSelector(block_precision_scale={"fact/face": 0.1})
    with pytest.raises(GtnInputError, match=r"block_precision_scale\['fact'\]"):
        BayesianLogisticSelector(block_precision_scale={"fact": 0.0})
    with pytest.raises(GtnInputError, match="mapping"):
        BayesianLogisticSelector(block_precision_scale=[0.1])


# ------------------------------------------------------------------------------- calibration
def test_reliability_bins_by_hand():
    conf = [0.1, 0.15, 0.9, 0.95, 0.5]
    ok = [0, 1, 1, 1, 0]
    b = reliability_bins(conf, ok, n_bins=2)
    assert b.count.tolist() == [3.0, 2.0]  # 0.5 falls in the first bin (right-closed)
    assert b.confidence.tolist() == pytest.approx([0.25, 0.925])
    assert b.accuracy.tolist() == pytest.approx([1 / 3, 1.0])
    ece = (3 * abs(1 / 3 - 0.25) + 2 * abs(1.0 - 0.925)) / 5
    assert expected_calibration_error(conf, ok, 2) == pytest.approx(ece)
    with pytest.raises(GtnInputError, match="confidence"):
        reliability_bins([1.5], [1])


def test_reliability_bins_match_sklearn():
    rng = np.random.default_rng(6)
    conf = rng.uniform(size=300)
    conf[:4] = [0.0, 0.1, 0.5, 1.0]  # bin edges
    ok = (rng.uniform(size=300) < conf**2).astype(float)
    frac, mean = calibration_curve(ok, conf, n_bins=10)
    b = reliability_bins(conf, ok, 10)
    keep = b.count > 0
    np.testing.assert_allclose(b.accuracy[keep].numpy(), frac, atol=1e-12)
    np.testing.assert_allclose(b.confidence[keep].numpy(), mean, atol=1e-12)


# ------------------------------------------------------------------ wiring: config -> GTN -> file
def test_bayesian_config_builds_gtn_edge_selectors_with_named_blocks(tmp_path):
    import yaml

    from gtn_torch.coordination.gtn import GeometricTaskNetwork
    from gtn_torch.features import EdgeFeature
    from gtn_torch.selectors.factories import bayesian_selector_factory
    from gtn_torch.skills.spec import SkillSpec
    from gtn_torch.state import State

    branch_cfg = yaml.safe_load(open("configs/selector/branch/bayesian.yaml"))
    edge_cfg = yaml.safe_load(open("configs/selector/edge/bayesian.yaml"))
    skills = {"pick": SkillSpec("pick", ("cap",), ("a", "b")), "drop": SkillSpec("drop", ("cap", "bin"))}
    feat = EdgeFeature.for_skills(skills, facts={"standing": "bool"})
    gtn = GeometricTaskNetwork(feat, selector_type=edge_cfg["selector_type"], selector_params=edge_cfg["params"])
    assert gtn.selector_type == "BayesianLogisticSelector" and "selector_type" not in gtn.selector_params
    rng = np.random.default_rng(0)

    def state(x):
        return State(ee_pose=[x, 0, 0.3, 1, 0, 0, 0], objects={"cap": [x, 0.1, 0, 1, 0, 0, 0],
                                                               "bin": [0.5, 0, 0, 1, 0, 0, 0]})

    goal = state(0.5)
    for _ in range(3):
        gtn.add_sample("start", gtn.edge_feature("start", state(rng.uniform(-0.1, 0.1)), goal), "pick")
    sel = gtn.selector("start")
    assert isinstance(sel, BayesianLogisticSelector)
    assert [n for n, _ in sel.block_layout(sel.dim)] == [n for n, _ in feat.blocks("start")]
    assert "to_goal/cap/translation" in sel.explain(gtn.edge_feature("start", state(0.0), goal))
    path = tmp_path / "gtn.json"
    gtn.save(path)
    again = GeometricTaskNetwork.load(path)
    h = gtn.edge_feature("start", state(0.02), goal)
    assert again.selector("start").proba_dict(h) == sel.proba_dict(h)
    branch = bayesian_selector_factory(**{k: v for k, v in branch_cfg.items() if not k.startswith("_")})
    assert branch(skills["pick"]).classes == ["a", "b"] and branch(skills["pick"]).open_set is False
