"""Bayesian one-vs-rest logistic selector: Laplace posterior, probit (MacKay) predictive, ARD over blocks.

Features are standardised with one notion of scale, ``z_j = (x_j - mean_j) / s_j``,
``s_j = sqrt(std_j^2 + scale_floor^2)`` (population std of the training features). ``scale_floor`` (feature
units, default 0.05: 5 cm, or 0.05 of a quaternion / one-hot unit) is the smallest spread taken as
meaningful: with 1-25 samples the empirical std of a coordinate is often ~0, and a bare std would make a
tiny difference look huge. The prior on the weights is stated in these units.

Per row ``r`` (class ``k`` versus the rest), with ``z~ = (z, 1)``:

    w_r ~ N(0, diag(1 / alpha_block(j)), intercept ~ N(0, 1 / intercept_precision),
    p(t_mr = 1 | w_r) = sigma(w_r . z~_m),   t_mr = [y_m = k].

The MAP weights come from a batched Newton solve; the Laplace posterior is ``N(w_MAP, H_r^-1)`` with
``H_r = Z~^T diag(p(1 - p)) Z~ + diag(alpha)``. The predictive of row ``r`` at ``x`` is MacKay's probit
approximation ``q_r = sigma(mu / sqrt(1 + pi s^2 / 8))``, ``mu = w_r . z~``, ``s^2 = z~^T H_r^-1 z~``: the
variance grows away from the data, so the confidence falls there, and it shrinks as answers arrive.

**A prior stated for the logit, not per coordinate.** With ``scaled_prior`` every weight's
prior precision is ``alpha_b * D``, ``D = max(1, mean_m ||z_m||^2)`` the mean squared norm of the
standardised training features: the logit's prior variance over the data is then ``1 / alpha_b`` whatever
the feature's length (a linear-kernel Gaussian process normalised by its dimension). Without it a new
state's predictive variance grows with the number of coordinates it differs in: with a 100-coordinate
feature and a handful of answers a node with one successor, taught again and again, still asked (the
new state is off the span of the few answers in most coordinates). A state far outside the data
(``||z||^2 >> D``) still gets a wide predictive. ARD's upper bound scales with ``D``, its lower bound
does not, so a block that separates the classes can be as relevant as without the scaling.

**One distribution from the rows.** The rows are independent binary models ("is it class k?"); exactly one
answer is right, so ``combine="odds"`` conditions on that event: ``p_k ~ q_k / (1 - q_k)`` (the product of
row ``k`` true and all others false, divided by the factor common to all classes). Normalising the ``q_k``
themselves (``combine="ovr"``, scikit-learn's OvR) adds up the "rest" mass of every row and leaves even
well-taught multi-class nodes near 0.7; on synthetic decision streams (benchmarks/selector_calibration.py)
its ECE was 0.21 against 0.05 for the odds.

**Classes without samples, and the unseen alternative.** A class with no sample is a row whose targets are
all 0: it is fitted like the others (its intercept goes down as samples of other classes arrive) and all
such classes share that row. With ``open_set=True`` (edge selectors: a node may have a successor not yet
taught) one more such row stands for "an alternative not in ``classes``", normalised with the classes, so
``predict_proba`` sums to ``1 - proba_other(x)``. This is what keeps a node with one taught successor
asking: with the defaults, after one answer P = 0.80 at that very feature and 0.78 one ``scale_floor``
away (so it asks again), after two answers 0.89 there, and 0.6 half a metre away: far from the answers
both rows fall back towards their prior. Branch selectors have a closed set of branches (``open_set=False``).

**Relevance (ARD).** The prior precisions are shared by the blocks of the feature (each relative frame's
translation / rotation, each fact; :meth:`set_blocks`, or one block per coordinate). With two or more taught
classes they are set by MacKay's evidence fixed point ``alpha_b = gamma_b / ||w_b||^2``,
``gamma_b = sum_{r, j in b} (1 - alpha_b (H_r^-1)_jj)`` over the taught rows, clipped to ``alpha_bounds``,
alternating with the Laplace fit (``ard_iters``): blocks that do not separate the classes get a tight prior
and stop driving the decision (and its uncertainty), so a few answers per node generalise over the frames
that do not matter. A block constant over the samples has no evidence either way (``gamma_b = 0``,
``w_b = 0``) and keeps its prior. :meth:`explain` gives each block's contribution to a decision.

**What is relevant a priori.** ``block_precision_scale`` (``{group: factor}``) multiplies the prior
precision, and ARD's lower bound, of every block whose name begins with ``group/``: ``{"fact": 0.1,
"goal_fact": 0.1}`` says that a perceived fact is a priori more relevant than one pose's coordinates. Why
it matters: with one sample of a class among a handful, every coordinate in which that sample happens to
lie outside the others separates the data as well as the fact that decides it, so the evidence alone
cannot tell them apart, and a pose block picked by chance makes the next state's decision confidently
wrong. The prior gives the named fact the benefit of that doubt; the data still switch it off where it
does not separate the classes (the upper bound is unchanged).

**Fewer samples than coordinates.** The Newton steps and the covariance use Woodbury's n x n form when
``n < D`` (:func:`posterior_covariance`): at the start node's 262 coordinates a refit is 5-8 times faster
(``benchmarks/selector_refit.py``), with the same weights to 1e-14.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import torch

from gtn_torch.errors import GtnInputError, ModelFormatError
from gtn_torch.selectors.base import Selector, check_shape, register_selector
from gtn_torch.selectors.logistic import backtracking_step


def _blocks_of(blocks: Any) -> list[tuple[str, int]] | None:
    if blocks is None:
        return None
    out: list[tuple[str, int]] = []
    try:
        for name, size in blocks:
            if not isinstance(name, str) or int(size) != size or int(size) < 0:
                raise ValueError
            out.append((name, int(size)))
    except (TypeError, ValueError):
        raise GtnInputError(f"blocks: expected a list of [name, size >= 0] pairs, got {blocks!r}") from None
    names = [n for n, _ in out]
    if len(set(names)) != len(names):
        raise GtnInputError(f"blocks: duplicate block names in {names}")
    return out


def _precision_scales(scales: Any) -> dict[str, float]:
    if scales is None:
        return {}
    if not isinstance(scales, Mapping):
        raise GtnInputError(f"block_precision_scale: expected a mapping {{group: factor}}, got {scales!r}")
    out: dict[str, float] = {}
    for group, factor in scales.items():
        if not (isinstance(group, str) and group and "/" not in group):
            raise GtnInputError(f"block_precision_scale: expected group names without '/', got {group!r}")
        if isinstance(factor, bool) or not (isinstance(factor, (int, float)) and math.isfinite(factor) and factor > 0):
            raise GtnInputError(f"block_precision_scale[{group!r}]: expected a finite number > 0, got {factor!r}")
        out[group] = float(factor)
    return out


COMBINE = ("odds", "ovr")


@register_selector
class BayesianLogisticSelector(Selector):
    """Laplace / probit OvR logistic selector with ARD over feature blocks (module docstring).

    Buffers: ``W`` (R, d + 1) MAP weights (last column the intercept), ``cov`` (R, d + 1, d + 1) Laplace
    covariances, ``alpha`` (n_blocks,) prior precisions, ``mean``, ``scale`` (d,). ``R`` rows: the taught
    classes (``fit_classes``) then, if any class lacks samples or ``open_set``, one row for "absent".

    Args:
        classes: initial class names.
        prior_precision: initial (and, without ARD, fixed) weight precision in standardised units, > 0.
        intercept_precision: precision of the intercept's zero-mean prior, > 0 (0.3 = std 1.8; it sets how
            fast consistent answers make a one-class node confident, see the module docstring).
        scale_floor: ``s0`` of the standardisation (feature units), > 0.
        open_set: reserve probability for an alternative not in ``classes`` (see module docstring).
        combine: ``"odds"`` (default) or ``"ovr"``: how the rows' scores become one distribution
            (module docstring).
        ard: update the block precisions by the evidence fixed point (needs >= 2 taught classes).
        ard_iters: evidence / Laplace alternations per refit.
        alpha_bounds: ``[min, max]`` of the block precisions.
        blocks: ``[[name, size], ...]`` covering the feature (or None: one block per coordinate).
        scaled_prior: state the weights' prior for the logit over the data (module docstring; the edge
            selectors' config turns it on).
        block_precision_scale: ``{group: factor > 0}``: the prior precision and ARD's lower bound of the
            blocks named ``group/...`` times ``factor`` (module docstring; None: every block alike).
        max_iter, tol: Newton iterations and gradient tolerance (max abs).
        novelty_floor, novelty_per_class: see :class:`Selector` (not needed by this selector).
    """

    _model_buffers = ("W", "cov", "alpha", "mean", "scale")

    def __init__(
        self,
        classes: Iterable[str] = (),
        prior_precision: float = 1.0,
        intercept_precision: float = 0.3,
        scale_floor: float = 0.05,
        open_set: bool = True,
        combine: str = "odds",
        ard: bool = True,
        ard_iters: int = 8,
        alpha_bounds: Sequence[float] = (0.1, 10.0),
        blocks: Sequence[Sequence[Any]] | None = None,
        scaled_prior: bool = False,
        block_precision_scale: Mapping[str, float] | None = None,
        max_iter: int = 100,
        tol: float = 1e-9,
        novelty_floor: float = 0.05,
        novelty_per_class: bool = False,
    ) -> None:
        super().__init__(classes, novelty_floor=novelty_floor, novelty_per_class=novelty_per_class)
        for name, v in (("prior_precision", prior_precision), ("intercept_precision", intercept_precision),
                        ("scale_floor", scale_floor)):
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise GtnInputError(f"{name}: expected a finite number > 0, got {v!r}")
        lo, hi = (float(a) for a in alpha_bounds)
        if not 0 < lo <= prior_precision <= hi < math.inf:
            raise GtnInputError(f"alpha_bounds: expected 0 < min <= prior_precision <= max < inf, got {alpha_bounds}")
        if combine not in COMBINE:
            raise GtnInputError(f"combine: expected one of {COMBINE}, got {combine!r}")
        if int(ard_iters) < 0 or int(max_iter) < 1:
            raise GtnInputError(f"ard_iters >= 0 and max_iter >= 1 expected, got {ard_iters}, {max_iter}")
        self.prior_precision = float(prior_precision)
        self.intercept_precision = float(intercept_precision)
        self.scale_floor = float(scale_floor)
        self.open_set = bool(open_set)
        self.combine = str(combine)
        self.ard = bool(ard)
        self.ard_iters = int(ard_iters)
        self.alpha_bounds = (lo, hi)
        self.blocks = _blocks_of(blocks)
        self.scaled_prior = bool(scaled_prior)
        self.block_precision_scale = _precision_scales(block_precision_scale)
        self.max_iter = int(max_iter)
        self.tol = float(tol)
        self.fit_classes: list[str] = []
        self.has_absent_row = False
        self.register_buffer("W", torch.zeros(0, 1, dtype=torch.float64))
        self.register_buffer("cov", torch.zeros(0, 1, 1, dtype=torch.float64))
        self.register_buffer("alpha", torch.zeros(0, dtype=torch.float64))
        self.register_buffer("mean", torch.zeros(0, dtype=torch.float64))
        self.register_buffer("scale", torch.ones(0, dtype=torch.float64))

    _adopted_hyperparameters = ("blocks",)  # set per node after construction (set_blocks)

    def _adopt_hyperparameter(self, name: str, value: Any) -> None:
        try:
            self.blocks = _blocks_of(value)
        except GtnInputError as err:
            raise ModelFormatError(f"selector state 'hyperparameters.blocks': {err}") from None

    def hyperparameters(self) -> dict:
        return {
            "prior_precision": self.prior_precision,
            "intercept_precision": self.intercept_precision,
            "scale_floor": self.scale_floor,
            "open_set": self.open_set,
            "combine": self.combine,
            "ard": self.ard,
            "ard_iters": self.ard_iters,
            "alpha_bounds": list(self.alpha_bounds),
            "blocks": None if self.blocks is None else [list(b) for b in self.blocks],
            "scaled_prior": self.scaled_prior,
            "block_precision_scale": dict(self.block_precision_scale) or None,
            "max_iter": self.max_iter,
            "tol": self.tol,
            "novelty_floor": self.novelty_floor,
            "novelty_per_class": self.novelty_per_class,
        }

    # -------------------------------------------------------------- blocks
    def set_blocks(self, blocks: Sequence[Sequence[Any]] | None) -> None:
        """Name the feature's blocks ``[[name, size], ...]`` (sizes summing to ``d``); refits if fitted."""
        old, self.blocks = self.blocks, _blocks_of(blocks)
        if self.dim is not None:
            try:
                self.block_layout(self.dim)
            except GtnInputError:
                self.blocks = old
                raise
        if self._y:
            self.refit()

    def block_layout(self, d: int) -> list[tuple[str, int]]:
        """``[(name, size)]`` covering ``d`` coordinates (one per coordinate without :meth:`set_blocks`)."""
        if self.blocks is None:
            return [(f"x[{j}]", 1) for j in range(d)]
        total = sum(s for _, s in self.blocks)
        if total != d:
            raise GtnInputError(f"blocks: sizes sum to {total}, but the feature has {d} coordinates")
        return [b for b in self.blocks if b[1] > 0]

    def _block_index(self, d: int) -> torch.Tensor:
        """(d,) block number of each coordinate."""
        sizes = [s for _, s in self.block_layout(d)]
        return torch.repeat_interleave(torch.arange(len(sizes)), torch.tensor(sizes, dtype=torch.long))

    def _block_scales(self, d: int) -> torch.Tensor:
        """(n_blocks,) factor of each block's prior precision (``block_precision_scale``; 1 elsewhere)."""
        groups = [name.split("/", 1)[0] if "/" in name else None for name, _ in self.block_layout(d)]
        return torch.tensor([self.block_precision_scale.get(g, 1.0) for g in groups], dtype=torch.float64)

    # ----------------------------------------------------------------- fit
    def _standardise(self, X: torch.Tensor) -> torch.Tensor:
        """(..., d) -> (..., d + 1) standardised features with the constant 1 appended."""
        z = (X - self.mean) / self.scale
        return torch.cat([z, torch.ones(*z.shape[:-1], 1, dtype=torch.float64)], dim=-1)

    def _rows(self) -> tuple[list[str], bool]:
        present = [c for c in self.classes if c in set(self._y)]
        absent = self.open_set or len(present) < len(self.classes)
        return present, absent

    def _refit(self) -> None:
        present, absent = self._rows()
        self.fit_classes, self.has_absent_row = present, absent and bool(present)
        d = self.dim or 0
        blk = self._block_index(d)
        X = self.X
        n = X.shape[0]
        if n == 0:
            self.W = torch.zeros(0, d + 1, dtype=torch.float64)
            self.cov = torch.zeros(0, d + 1, d + 1, dtype=torch.float64)
            self.alpha = torch.full((int(blk.max()) + 1 if d else 0,), self.prior_precision, dtype=torch.float64)
            return
        self.mean = X.mean(dim=0)
        self.scale = (X.var(dim=0, unbiased=False) + self.scale_floor**2).sqrt()
        Z = self._standardise(X)  # (n, d + 1)
        labels = torch.tensor([present.index(c) for c in self._y])
        T = (labels[None, :] == torch.arange(len(present))[:, None]).to(torch.float64)  # (K', n)
        if self.has_absent_row:
            T = torch.cat([T, torch.zeros(1, n, dtype=torch.float64)])
        n_blocks = int(blk.max()) + 1 if d else 0
        # the prior's scale D (module docstring): the mean squared norm of the standardised features
        D = float(Z[:, :d].pow(2).sum(1).mean().clamp_min(1.0)) if (self.scaled_prior and d) else 1.0
        scales = self._block_scales(d) if d else torch.ones(0, dtype=torch.float64)
        alpha0 = self.prior_precision * D * scales
        alpha = alpha0.clone()
        lo, hi = self.alpha_bounds[0] * scales, torch.full_like(scales, self.alpha_bounds[1] * D)
        W = torch.zeros(T.shape[0], d + 1, dtype=torch.float64)
        iters = self.ard_iters if (self.ard and len(present) >= 2 and d) else 0
        for it in range(iters + 1):
            prec = torch.cat([alpha[blk], torch.tensor([self.intercept_precision], dtype=torch.float64)])
            W = newton_map_logistic(Z, T, prec, self.max_iter, self.tol, W)
            cov = posterior_covariance(Z, W, prec)  # (R, D, D)
            if it == iters:
                break
            # MacKay's evidence fixed point per block, over the taught rows
            K = len(present)
            gamma = 1.0 - alpha[blk] * torch.diagonal(cov[:K], dim1=-2, dim2=-1)[:, :d]  # (K, d)
            g = torch.zeros(n_blocks, dtype=torch.float64).index_add_(0, blk, gamma.sum(0))
            w2 = torch.zeros(n_blocks, dtype=torch.float64).index_add_(0, blk, W[:K, :d].pow(2).sum(0))
            new = torch.minimum(torch.maximum(g.clamp_min(0.0) / w2.clamp_min(1e-300), lo), hi)
            # a block the data do not inform (constant over the samples: gamma = 0 and w = 0, the update 0 / 0)
            # keeps its prior; rounding would otherwise throw it to either bound
            uninformed = g <= 1e-8 * K * torch.bincount(blk, minlength=n_blocks)
            new = torch.where(uninformed, alpha0, new)
            if torch.allclose(new, alpha, rtol=1e-3):
                alpha = new
                break
            alpha = new
        self.W, self.cov, self.alpha = W, cov, alpha

    # ------------------------------------------------------------- predict
    def _scores(self, x: Any) -> tuple[torch.Tensor, torch.Tensor]:
        """(R,) probit-moderated row scores and (R,) means at ``x``."""
        x = self._check_x(x)
        if not self.fitted and self._y:
            self.refit()
        z = self._standardise(x)
        mu = self.W @ z
        var = torch.einsum("i,rij,j->r", z, self.cov, z)
        return torch.sigmoid(mu / torch.sqrt(1.0 + math.pi * var / 8.0)), mu

    def _normalised(self, x: Any) -> tuple[torch.Tensor, torch.Tensor]:
        """(n_classes,) class probabilities and the (scalar) probability of the unseen alternative."""
        K = len(self.classes)
        if K == 0:
            raise GtnInputError("predict_proba: the selector has no classes yet")
        if not self._y:
            self._check_x(x)
            m = K + int(self.open_set)
            return torch.full((K,), 1.0 / m, dtype=torch.float64), torch.tensor(float(self.open_set) / m)
        q, _ = self._scores(x)
        if self.combine == "odds":
            q = q / (1.0 - q).clamp_min(1e-300)  # odds: P(row k true, all others false), up to one factor
        q_absent = q[-1] if self.has_absent_row else torch.tensor(0.0, dtype=torch.float64)
        out = q_absent.repeat(K)
        for r, c in enumerate(self.fit_classes):
            out[self.classes.index(c)] = q[r]
        other = q_absent if self.open_set else torch.tensor(0.0, dtype=torch.float64)
        total = out.sum() + other
        return out / total, other / total

    def predict_proba(self, x: Any) -> torch.Tensor:
        return self._normalised(x)[0]

    def proba_other(self, x: Any) -> float:
        return float(self._normalised(x)[1])

    def explain(self, x: Any, label: str | None = None) -> dict[str, float]:
        """Contribution of each block to the logit of ``label`` (default: the predicted class):
        ``sum_{j in block} w_j z_j`` of its MAP weights, plus ``"intercept"``. Empty before any sample."""
        x = self._check_x(x)
        if not self._y:
            return {}
        if not self.fitted:
            self.refit()
        if label is None:
            label = self.predict(x)[0]
        if label in self.fit_classes:
            w = self.W[self.fit_classes.index(label)]
        elif self.has_absent_row and label in self.classes:
            w = self.W[-1]
        else:
            raise GtnInputError(f"explain: unknown class {label!r}; known: {self.classes}")
        d = self.dim or 0
        contrib = w[:d] * self._standardise(x)[:d]
        blk = self._block_index(d)
        sums = torch.zeros(int(blk.max()) + 1 if d else 0, dtype=torch.float64).index_add_(0, blk, contrib)
        out = {name: float(v) for (name, _), v in zip(self.block_layout(d), sums)}
        out["intercept"] = float(w[-1])
        return out

    def block_relevance(self) -> dict[str, float]:
        """Block name -> prior std ``1 / sqrt(alpha)`` (large = relevant) after the last refit."""
        if self.dim is None or self.alpha.numel() == 0:
            return {}
        return {name: float(a.rsqrt()) for (name, _), a in zip(self.block_layout(self.dim), self.alpha)}

    # --------------------------------------------------------- persistence
    def _extra_model_state(self) -> dict:
        return {"fit_classes": list(self.fit_classes), "has_absent_row": self.has_absent_row}

    def _load_extra_model_state(self, state: Mapping) -> None:
        fit_classes = list(state.get("fit_classes", []))
        unknown = [c for c in fit_classes if c not in self.classes]
        if unknown:
            raise ModelFormatError(f"selector state 'model.fit_classes': {unknown} are not in 'classes'")
        self.fit_classes = fit_classes
        self.has_absent_row = bool(state.get("has_absent_row", False))

    def _check_model(self) -> None:
        if not self.fitted or not self._y:
            return
        d = self.dim or 0
        R = len(self.fit_classes) + int(self.has_absent_row)
        W = self.W.reshape(R, d + 1) if self.W.numel() == R * (d + 1) else self.W
        self.W = check_shape("model.W", W, (R, d + 1))
        cov = self.cov.reshape(R, d + 1, d + 1) if self.cov.numel() == R * (d + 1) ** 2 else self.cov
        self.cov = check_shape("model.cov", cov, (R, d + 1, d + 1))
        check_shape("model.mean", self.mean.reshape(-1) if self.mean.numel() == d else self.mean, (d,))
        check_shape("model.scale", self.scale.reshape(-1) if self.scale.numel() == d else self.scale, (d,))
        self.mean, self.scale = self.mean.reshape(d), self.scale.reshape(d)
        if d and not bool((self.scale > 0).all()):
            raise ModelFormatError("selector state 'model.scale': expected positive scales")
        try:
            self.block_layout(d)
        except GtnInputError as err:
            raise ModelFormatError(f"selector state 'hyperparameters.blocks': {err}") from None
        if R and bool((torch.linalg.eigvalsh(self.cov) <= 0).any()):
            raise ModelFormatError("selector state 'model.cov': expected positive definite covariances")


def _objective(Z: torch.Tensor, T: torch.Tensor, W: torch.Tensor, prec: torch.Tensor) -> torch.Tensor:
    """(R,) negative log posteriors (up to constants)."""
    logits = W @ Z.T
    return torch.nn.functional.binary_cross_entropy_with_logits(logits, T, reduction="none").sum(1) + 0.5 * (
        W.pow(2) * prec
    ).sum(1)


def logistic_hessian(Z: torch.Tensor, W: torch.Tensor, prec: torch.Tensor) -> torch.Tensor:
    """(R, D, D) Hessians ``Z^T diag(p (1 - p)) Z + diag(prec)`` of the negative log posteriors."""
    p = torch.sigmoid(W @ Z.T)  # (R, n)
    return (Z.T[None] * (p * (1.0 - p))[:, None, :]) @ Z + torch.diag(prec)


def _use_dual(Z: torch.Tensor, dual: bool | None) -> bool:
    """The n x n (Woodbury) form pays when there are fewer samples than coordinates."""
    return Z.shape[0] < Z.shape[1] if dual is None else bool(dual)


def _dual_factors(Z: torch.Tensor, W: torch.Tensor, prec: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``B = S^(1/2) Z P^-1`` (R, n, D) and the Cholesky factor of ``I + S^(1/2) Z P^-1 Z^T S^(1/2)``
    (R, n, n), ``S = diag(p (1 - p))``, ``P = diag(prec)``: by Woodbury ``H^-1 = P^-1 - B^T A^-1 B``."""
    p = torch.sigmoid(W @ Z.T)  # (R, n)
    U = (p * (1.0 - p)).sqrt()[:, :, None] * Z[None]  # (R, n, D): S^(1/2) Z
    B = U / prec
    A = U @ B.transpose(1, 2) + torch.eye(Z.shape[0], dtype=Z.dtype)
    return B, torch.linalg.cholesky(A)


def posterior_covariance(
    Z: torch.Tensor, W: torch.Tensor, prec: torch.Tensor, dual: bool | None = None
) -> torch.Tensor:
    """(R, D, D) Laplace covariances ``H^-1`` (:func:`logistic_hessian`); ``dual`` (default: when
    ``n < D``) takes Woodbury's n x n form, O(n D^2) instead of O(D^3)."""
    if not _use_dual(Z, dual):
        return torch.cholesky_inverse(torch.linalg.cholesky(logistic_hessian(Z, W, prec)))
    B, L = _dual_factors(Z, W, prec)
    C = torch.linalg.solve_triangular(L, B, upper=False)  # (R, n, D): L^-1 B
    return torch.diag(1.0 / prec) - C.transpose(1, 2) @ C


def _newton_step(Z: torch.Tensor, W: torch.Tensor, prec: torch.Tensor, grad: torch.Tensor, dual: bool) -> torch.Tensor:
    """(R, D) ``H^-1 grad`` per row."""
    if not dual:
        return torch.cholesky_solve(grad.unsqueeze(-1), torch.linalg.cholesky(logistic_hessian(Z, W, prec))).squeeze(-1)
    B, L = _dual_factors(Z, W, prec)
    inner = torch.cholesky_solve((B @ grad.unsqueeze(-1)), L)  # (R, n, 1): A^-1 B g
    return grad / prec - (B.transpose(1, 2) @ inner).squeeze(-1)


def newton_map_logistic(
    Z: torch.Tensor, T: torch.Tensor, prec: torch.Tensor, max_iter: int = 100, tol: float = 1e-9,
    W0: torch.Tensor | None = None, dual: bool | None = None,
) -> torch.Tensor:
    """MAP weights of R independent logistic regressions with Gaussian priors ``N(0, diag(1 / prec))``.

    Args:
        Z: (n, D) features (the intercept's column of ones included).
        T: (R, n) 0/1 targets.
        prec: (D,) prior precisions (all > 0, so the problem is strictly convex).
        W0: (R, D) start.
        dual: solve the Newton steps in Woodbury's n x n form (default: when ``n < D``).
    Returns:
        (R, D) minimisers (damped Newton; stops when the max abs gradient < ``tol``).
    """
    R, D = T.shape[0], Z.shape[1]
    dual = _use_dual(Z, dual)
    W = torch.zeros(R, D, dtype=Z.dtype) if W0 is None or W0.shape != (R, D) else W0.clone()
    f = _objective(Z, T, W, prec)
    for _ in range(max_iter):
        p = torch.sigmoid(W @ Z.T)
        grad = (p - T) @ Z + prec * W
        if float(grad.abs().max()) < tol:
            break
        step = _newton_step(Z, W, prec, grad, dual)
        W, f = backtracking_step(lambda V: _objective(Z, T, V, prec), W, step, f)
    return W
