"""Gaussian-precondition branch selection (the TPH baseline, Rozo et al. 2020).

The branch is the one whose **first** HSMM component explains the current situation best. The
likelihoods come from the skill model through a callable, so this module does not depend on it:
``loglik_fn(state) -> {branch: log-likelihood}``; probabilities are the softmax of the
log-likelihoods over ``classes`` (a branch the callable omits gets probability 0).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping
from typing import Any

import torch

from gtn_torch.errors import GtnInputError, ModelFormatError
from gtn_torch.selectors.base import Selector, register_selector
from gtn_torch.state import State


@register_selector
class GaussianPreconditionSelector(Selector):
    """Branch by first-component likelihood; input is a :class:`State` (``needs_state = True``).

    Online samples (``add_sample(state, branch)``) are recorded (their state dicts persist) but do not
    change the prediction: the precondition model learns only through the skill model's demos.

    Args:
        classes: branch names in output order.
        loglik_fn: ``State -> Mapping[branch, float]``, e.g.
            ``functools.partial(branch_start_loglik, skill)``.
    """

    needs_state = True

    def __init__(
        self,
        classes: Iterable[str] = (),
        loglik_fn: Callable[[State], Mapping[str, float]] | None = None,
        novelty_floor: float = 0.05,
        feature_fn: Callable[[State], torch.Tensor] | None = None,
        novelty_per_class: bool = False,
    ) -> None:
        super().__init__(classes, novelty_floor=novelty_floor, novelty_per_class=novelty_per_class)
        if loglik_fn is None or not callable(loglik_fn):
            raise GtnInputError(
                f"loglik_fn: expected a callable State -> {{branch: loglik}}, got {loglik_fn!r}"
            )
        if feature_fn is not None and not callable(feature_fn):
            raise GtnInputError(f"feature_fn: expected a callable State -> (d,) feature, got {feature_fn!r}")
        self.loglik_fn = loglik_fn
        # The novelty rule is the one every method shares (the base class's, on the branch feature v),
        # so TPH differs from GTN only in how it scores the branches.
        self.feature_fn = feature_fn
        self._states: list[dict] = []

    def _check_state(self, x: Any) -> State:
        if not isinstance(x, State):
            raise GtnInputError(f"x: GaussianPreconditionSelector expects a State, got {type(x).__name__}")
        return x

    def add_sample(self, x: Any, y: str, refit: bool = True) -> None:
        state = self._check_state(x)
        self.add_class(y)
        self._states.append(state.to_dict())
        if self.feature_fn is not None:
            feature = self._check_x(self.feature_fn(state))
            prev = self.train_X if self._y else torch.zeros(0, feature.shape[0], dtype=torch.float64)
            self.dim = feature.shape[0]
            self.train_X = torch.cat([prev, feature[None].clone()])
        self._y.append(y)
        self.fitted = True

    def fit(self, X: Any, y: Any) -> GaussianPreconditionSelector:
        self._states, self._y = [], []
        for s, label in zip(X, y, strict=True):
            self.add_sample(s, label)
        return self

    def _refit(self) -> None:
        pass

    def log_likelihoods(self, x: Any) -> torch.Tensor:
        """(n_classes,) log-likelihoods in ``classes`` order (-inf where the callable gave none)."""
        ll = self.loglik_fn(self._check_state(x))
        out = torch.full((len(self.classes),), -torch.inf, dtype=torch.float64)
        for i, c in enumerate(self.classes):
            if c in ll:
                out[i] = float(ll[c])
        if torch.isnan(out).any():
            raise GtnInputError(f"loglik_fn returned NaN log-likelihoods: {dict(ll)}")
        return out

    def predict_proba(self, x: Any) -> torch.Tensor:
        if not self.classes:
            raise GtnInputError("predict_proba: the selector has no classes yet")
        ll = self.log_likelihoods(x)
        if torch.isinf(ll).all():
            return torch.full_like(ll, 1.0 / len(ll))
        return torch.softmax(ll, dim=0)

    def novelty(self, x: Any, label: str | None = None) -> float:
        """The shared novelty rule (:meth:`Selector.novelty`) on ``feature_fn(x)``; 0 without a
        ``feature_fn`` (the likelihoods alone never force a query)."""
        if self.feature_fn is None:
            return 0.0
        return super().novelty(self.feature_fn(self._check_state(x)), label)

    def to_json_dict(self) -> dict:
        out = super().to_json_dict()
        if self.feature_fn is None:
            out["X"] = [[] for _ in self._y]
        out["model"] = {"states": list(self._states)}
        return out

    def _extra_model_state(self) -> dict:
        return {"states": list(self._states)}

    def _load_extra_model_state(self, state: Any) -> None:
        self._states = list(state.get("states", []))

    def _check_loaded(self) -> None:
        if len(self._states) != len(self._y):
            raise ModelFormatError(
                f"selector state 'model.states': {len(self._states)} states but {len(self._y)} labels"
            )
        if self.train_X.numel() == 0:
            self.train_X = torch.zeros(0, 0, dtype=torch.float64)
