"""One-vs-rest L2 logistic regression, fitted by one batched Newton solve over all classes.

For every class ``k`` with at least one sample, on standardised features ``z = (x - mean) / std``
(population std, floored at ``min_std``):

    minimise_{w_k, b_k}  sum_m log(1 + exp(-t_mk (w_k . z_m + b_k))) + (l2 / 2) ||w_k||^2,

``t_mk = +1`` if ``y_m = k`` else ``-1``; the intercept is not penalised. This is scikit-learn's
``LogisticRegression(C=1/l2)`` objective, so ``OneVsRestClassifier(LogisticRegression(C=1/l2))`` on the
same standardised data gives the same probabilities. Probabilities: ``sigma(w_k . z + b_k)``
normalised over the classes (as OvR does); a class without samples gets 0; with one populated class
that class gets 1.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import torch

from gtn_torch.errors import GtnInputError, ModelFormatError
from gtn_torch.selectors.base import Selector, check_shape, register_selector


@register_selector
class LogisticSelector(Selector):
    """OvR L2 logistic regression (see module docstring). Buffers: ``W`` (K', d + 1), ``mean``,
    ``std`` (d,); ``fit_classes`` (the K' classes with samples) is extra state.

    Args:
        classes: initial class names.
        l2: ridge weight ``lambda`` on the weights (sklearn ``C = 1 / l2``), > 0.
        min_std: floor on the standardisation scale (feature units), > 0.
        max_iter, tol: Newton iterations and the gradient tolerance (max abs).
        novelty_floor, novelty_per_class: see :class:`Selector`.
    """

    def __init__(
        self,
        classes: Any = (),
        l2: float = 1.0,
        min_std: float = 1e-3,
        max_iter: int = 100,
        tol: float = 1e-10,
        novelty_floor: float = 0.05,
        novelty_per_class: bool = False,
    ) -> None:
        super().__init__(classes, novelty_floor=novelty_floor, novelty_per_class=novelty_per_class)
        if not l2 > 0:
            raise GtnInputError(f"l2: expected > 0, got {l2}")
        if not min_std > 0:
            raise GtnInputError(f"min_std: expected > 0, got {min_std}")
        self.l2 = float(l2)
        self.min_std = float(min_std)
        self.max_iter = int(max_iter)
        self.tol = float(tol)
        self.register_buffer("mean", torch.zeros(0, dtype=torch.float64))  # (d,)
        self.register_buffer("std", torch.ones(0, dtype=torch.float64))  # (d,)
        self.fit_classes: list[str] = []  # classes with samples, rows of W
        self.register_buffer("W", torch.zeros(0, 1, dtype=torch.float64))  # (K', d + 1), last column = intercept
        self.n_iter = 0

    def hyperparameters(self) -> dict:
        return {
            "l2": self.l2,
            "min_std": self.min_std,
            "max_iter": self.max_iter,
            "tol": self.tol,
            "novelty_floor": self.novelty_floor,
            "novelty_per_class": self.novelty_per_class,
        }

    def _refit(self) -> None:
        present = [c for c in self.classes if c in set(self._y)]
        if len(present) < 2:
            self.fit_classes = present
            self.W = torch.zeros(0, (self.dim or 0) + 1, dtype=torch.float64)
            return
        X = self.X  # (n, d)
        n, d = X.shape
        self.mean = X.mean(dim=0)
        # population std (as sklearn's StandardScaler); d = 0 has nothing to scale
        self.std = X.std(dim=0, unbiased=False).clamp_min(self.min_std) if d else torch.ones(0, dtype=X.dtype)
        Z = torch.cat([(X - self.mean) / self.std, torch.ones(n, 1, dtype=torch.float64)], dim=1)  # (n, d+1)
        labels = torch.tensor([present.index(c) for c in self._y])
        T = (labels[None, :] == torch.arange(len(present))[:, None]).to(torch.float64)  # (K, n)
        # warm start only when the same classes are fitted again (online refits after one sample)
        if self.fit_classes == present and self.W.shape == (len(present), d + 1):
            W = self.W.clone()
        else:
            W = torch.zeros(len(present), d + 1, dtype=torch.float64)
        self.W, self.n_iter = newton_ovr_logistic(Z, T, self.l2, self.max_iter, self.tol, W)
        self.fit_classes = present

    def decision_function(self, x: Any) -> torch.Tensor:
        """(K',) logits ``w_k . z + b_k`` for ``fit_classes``."""
        x = self._check_x(x)
        z = torch.cat([(x - self.mean) / self.std, torch.ones(1, dtype=torch.float64)])
        return self.W @ z

    def explain(self, x: Any, label: str | None = None) -> dict[str, float]:
        """``{"x[j]": w_j z_j, ..., "intercept": b}`` of the row of ``label`` (default: the predicted class);
        empty while fewer than two classes have samples (no weights)."""
        x = self._check_x(x)
        if not self.fitted and self._y:
            self.refit()
        if len(self.fit_classes) < 2:
            return {}
        label = self.predict(x)[0] if label is None else label
        if label not in self.fit_classes:
            raise GtnInputError(f"explain: class {label!r} has no weights; fitted: {self.fit_classes}")
        w = self.W[self.fit_classes.index(label)]
        contrib = w[:-1] * (x - self.mean) / self.std
        return {**{f"x[{j}]": float(v) for j, v in enumerate(contrib)}, "intercept": float(w[-1])}

    def predict_proba(self, x: Any) -> torch.Tensor:
        x = self._check_x(x)
        K = len(self.classes)
        if K == 0:
            raise GtnInputError("predict_proba: the selector has no classes yet")
        if not self.fitted and self._y:
            self.refit()
        out = torch.zeros(K, dtype=torch.float64)
        if len(self.fit_classes) == 0:
            return out + 1.0 / K
        if len(self.fit_classes) == 1:
            out[self.classes.index(self.fit_classes[0])] = 1.0
            return out
        p = torch.sigmoid(self.decision_function(x))
        p = p / p.sum()
        idx = torch.tensor([self.classes.index(c) for c in self.fit_classes])
        out[idx] = p
        return out

    _model_buffers = ("W", "mean", "std")

    def _extra_model_state(self) -> dict:
        return {"fit_classes": list(self.fit_classes), "n_iter": self.n_iter}

    def _load_extra_model_state(self, state: Any) -> None:
        fit_classes = state.get("fit_classes", [])
        unknown = [c for c in fit_classes if c not in self.classes]
        if unknown:
            raise ModelFormatError(f"selector state 'model.fit_classes': {unknown} are not in 'classes'")
        self.fit_classes = list(fit_classes)
        self.n_iter = int(state.get("n_iter", 0))
        if self.W.numel() == 0:
            self.W = torch.zeros(len(self.fit_classes) if len(self.fit_classes) > 1 else 0, (self.dim or 0) + 1,
                                 dtype=torch.float64)

    def _check_model(self) -> None:
        if len(self.fit_classes) < 2:
            return
        d = self.dim or 0
        check_shape("model.W", self.W, (len(self.fit_classes), d + 1))
        check_shape("model.mean", self.mean, (d,))
        check_shape("model.std", self.std, (d,))
        if d and not bool((self.std > 0).all()):
            raise ModelFormatError("selector state 'model.std': expected positive scales")


def _objective(Z: torch.Tensor, S: torch.Tensor, W: torch.Tensor, l2: float) -> torch.Tensor:
    """(K,) OvR objectives; ``S = 2 T - 1`` signs (K, n)."""
    logits = W @ Z.T
    return torch.nn.functional.softplus(-S * logits).sum(dim=1) + 0.5 * l2 * W[:, :-1].pow(2).sum(dim=1)


def newton_ovr_logistic(
    Z: torch.Tensor,
    T: torch.Tensor,
    l2: float,
    max_iter: int = 100,
    tol: float = 1e-10,
    W0: torch.Tensor | None = None,
) -> tuple[torch.Tensor, int]:
    """Batched damped Newton for K independent L2 logistic regressions.

    Args:
        Z: (n, d + 1) features with a last column of ones (intercept, unpenalised).
        T: (K, n) 0/1 targets, one row per class.
        l2: ridge weight on all but the last coefficient.
        W0: (K, d + 1) start.
    Returns:
        W: (K, d + 1) minimisers, and the number of Newton iterations used.
    """
    K, n = T.shape
    D = Z.shape[1]
    W = torch.zeros(K, D, dtype=Z.dtype) if W0 is None else W0.clone()
    mask = torch.ones(D, dtype=Z.dtype)
    mask[-1] = 0.0
    reg = torch.diag(l2 * mask + 1e-12)  # tiny jitter on the intercept keeps H invertible when saturated
    S = 2.0 * T - 1.0
    f = _objective(Z, S, W, l2)
    it = 0
    for it in range(1, max_iter + 1):  # noqa: B007 - the count is returned
        p = torch.sigmoid(W @ Z.T)  # (K, n)
        grad = (p - T) @ Z + l2 * W * mask  # (K, D)
        if float(grad.abs().max()) < tol:
            it -= 1
            break
        s = p * (1.0 - p)
        H = (Z.T[None] * s[:, None, :]) @ Z + reg  # (K, D, D); bmm is ~2x faster than einsum here
        step = torch.linalg.solve(H, grad.unsqueeze(-1)).squeeze(-1)
        W, f = backtracking_step(lambda V: _objective(Z, S, V, l2), W, step, f)
    return W, it


def backtracking_step(
    objective: Callable[[torch.Tensor], torch.Tensor], W: torch.Tensor, step: torch.Tensor, f: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """``W - t * step`` with ``t`` halved (up to 30 times) only in the rows where the full Newton step
    does not decrease their objective. ``W, step``: (R, D); ``f``: (R,) the objective at ``W``; returns
    the new rows and their objective values."""
    t = torch.ones(W.shape[0], 1, dtype=W.dtype)
    for _ in range(30):
        W_new = W - t * step
        f_new = objective(W_new)
        bad = f_new > f + 1e-14 * f.abs().clamp_min(1.0)
        if not bool(bad.any()):
            break
        t = torch.where(bad[:, None], 0.5 * t, t)
    return W_new, f_new
