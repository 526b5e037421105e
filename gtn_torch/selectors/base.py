"""One small base for all selectors (branch selectors and GTN edge selectors).

A selector keeps its training data ``{(x_m, y_m)}`` (features ``x: (d,)`` float64, labels = class
names), can grow online (``add_sample``, new classes appear on first use) and maps a feature to
normalised class probabilities ``(n_classes,)`` in ``classes`` order. Persistence is a JSON-able
``state_dict()`` (floats round-trip exactly through Python's JSON), never pickle.
"""

from __future__ import annotations

import abc
import math
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import torch

from gtn_torch.errors import GtnInputError, ModelFormatError

FORMAT_VERSION = 1


def as_feature(x: Any, name: str = "x", dim: int | None = None) -> torch.Tensor:
    """Validate a feature: (d,) finite float64."""
    t = torch.as_tensor(x, dtype=torch.float64)
    if t.ndim != 1 or (dim is not None and t.shape[0] != dim):
        want = f"({dim},)" if dim is not None else "(d,)"
        raise GtnInputError(f"{name}: expected a feature of shape {want}, got {tuple(t.shape)}")
    if not torch.isfinite(t).all():
        raise GtnInputError(f"{name}: feature has non-finite values: {t.tolist()}")
    return t


class Selector(abc.ABC):
    """Base: training data, classes, novelty, persistence; subclasses implement ``_refit`` and
    ``predict_proba``.

    Args:
        classes: initial class names (more are added by ``add_sample`` / ``add_class``).
        novelty_floor: lower bound on the per-dimension scale used by :meth:`novelty` (feature units;
            with few samples the empirical spread is ~0 and every new point would look novel).
        novelty_per_class: measure :meth:`novelty` to the training features of the class about to be
            chosen (when given) instead of to all of them: a combination of fact values never seen with
            that answer (e.g. "lying" and "ok" when only "standing and ok" led to it) is novel even
            though each value was seen with some other answer. Default False (the previous behaviour).
    """

    needs_state: bool = False  # True: predict_proba / add_sample take a State instead of a feature

    def __init__(
        self, classes: Iterable[str] = (), novelty_floor: float = 0.05, novelty_per_class: bool = False
    ) -> None:
        self.classes: list[str] = []
        for c in classes:
            self.add_class(c)
        self.novelty_floor = float(novelty_floor)
        self.novelty_per_class = bool(novelty_per_class)
        self._X: list[torch.Tensor] = []
        self._y: list[str] = []
        self.dim: int | None = None
        self.fitted = False

    # ----------------------------------------------------------------- data
    @property
    def n_samples(self) -> int:
        return len(self._y)

    @property
    def n_classes(self) -> int:
        return len(self.classes)

    @property
    def X(self) -> torch.Tensor:
        """(n, d) training features."""
        if not self._X:
            return torch.zeros(0, self.dim or 0, dtype=torch.float64)
        return torch.stack(self._X)

    @property
    def y(self) -> list[str]:
        return list(self._y)

    def class_counts(self) -> dict[str, int]:
        return {c: self._y.count(c) for c in self.classes}

    def add_class(self, name: str) -> None:
        if not isinstance(name, str) or not name:
            raise GtnInputError(f"class name: expected a non-empty str, got {name!r}")
        if name not in self.classes:
            self.classes.append(name)

    def _check_x(self, x: Any, name: str = "x") -> torch.Tensor:
        return as_feature(x, name, self.dim)

    def fit(self, X: Any, y: Sequence[str]) -> Selector:
        """Replace the training data with ``X: (n, d)``, ``y: (n,)`` class names and refit."""
        X = torch.as_tensor(X, dtype=torch.float64)
        if X.ndim != 2 or X.shape[0] != len(y):
            raise GtnInputError(f"X: expected shape (n, d) with n = len(y) = {len(y)}, got {tuple(X.shape)}")
        self._X, self._y, self.dim = [], [], None
        for i in range(X.shape[0]):
            self.add_sample(X[i], y[i], refit=False)
        self.refit()
        return self

    def add_sample(self, x: Any, y: str, refit: bool = True) -> None:
        """Append one sample ``(x: (d,), y)``; ``y`` becomes a class if new; refit unless told not to."""
        x = self._check_x(x)
        self.add_class(y)
        self.dim = x.shape[0]
        self._X.append(x.clone())
        self._y.append(y)
        self.fitted = False
        if refit:
            self.refit()

    def refit(self) -> None:
        self._refit()
        self.fitted = True

    @abc.abstractmethod
    def _refit(self) -> None:
        """Fit the model to the current data."""

    @abc.abstractmethod
    def predict_proba(self, x: Any) -> torch.Tensor:
        """(n_classes,) probabilities in ``classes`` order, summing to 1 (uniform with no data)."""

    def predict(self, x: Any) -> tuple[str | None, float]:
        """Most probable class and its probability; ``(None, 0.0)`` with no classes."""
        if not self.classes:
            return None, 0.0
        p = self.predict_proba(x)
        k = int(torch.argmax(p))
        return self.classes[k], float(p[k])

    def proba_dict(self, x: Any) -> dict[str, float]:
        if not self.classes:
            return {}
        return dict(zip(self.classes, self.predict_proba(x).tolist()))

    def novelty(self, x: Any, label: str | None = None) -> float:
        """Distance of ``x`` to the nearest training feature, in per-dimension scale units.

        ``min_m max_j |x_j - x_mj| / s_j`` with ``s_j = max(std_j, novelty_floor)`` over all training
        features (a diagonal, Chebyshev form of a Mahalanobis distance: with few samples a full
        covariance is singular, and a root-mean over many dimensions would dilute one coordinate far
        outside the data); ``inf`` without data; 0 for a 0-dimensional feature. With
        ``novelty_per_class`` and a ``label``, the minimum runs over that class's samples only (the
        scale still over all samples); ``inf`` if the class has none.
        """
        if not self._X:
            return math.inf
        x = self._check_x(x)
        if x.shape[0] == 0 or len(self._X) == 0:
            return 0.0 if self._X else math.inf
        X = self.X
        scale = X.std(dim=0, unbiased=False).clamp_min(self.novelty_floor)
        if self.novelty_per_class and label is not None:
            rows = [m for m, y in enumerate(self._y) if y == label]
            if not rows:
                return math.inf
            X = X[rows]
        d = ((x - X) / scale).abs().amax(dim=1)
        return float(d.min())

    # ----------------------------------------------------------- persistence
    def hyperparameters(self) -> dict:
        return {"novelty_floor": self.novelty_floor}

    def state_dict(self) -> dict:
        """JSON-serialisable state: type, format_version, hyperparameters, classes, data, fit."""
        return {
            "type": type(self).__name__,
            "format_version": FORMAT_VERSION,
            "hyperparameters": self.hyperparameters(),
            "classes": list(self.classes),
            "dim": self.dim,
            "X": [x.tolist() for x in self._X],
            "y": list(self._y),
            "fitted": self.fitted,
            "model": self._model_state(),
        }

    def _model_state(self) -> dict:
        return {}

    def _load_model_state(self, state: Mapping) -> None:  # noqa: B027 - models without state
        """Restore what :meth:`_model_state` saved."""

    def load_state_dict(self, state: Mapping) -> None:
        if state.get("type") != type(self).__name__:
            raise ModelFormatError(
                f"selector state 'type': expected {type(self).__name__!r}, got {state.get('type')!r}"
            )
        if state.get("format_version") != FORMAT_VERSION:
            raise ModelFormatError(
                f"selector state 'format_version': expected {FORMAT_VERSION}, "
                f"got {state.get('format_version')!r}"
            )
        try:
            self.classes = list(state["classes"])
            self.dim = state["dim"]
            self._X = [torch.tensor(x, dtype=torch.float64).reshape(-1) for x in state["X"]]
            self._y = list(state["y"])
            if len(self._X) != len(self._y):
                raise ModelFormatError(f"selector state: {len(self._X)} features but {len(self._y)} labels")
            self._load_model_state(state.get("model", {}))
            self.fitted = bool(state["fitted"])
        except KeyError as err:
            raise ModelFormatError(f"selector state is missing field {err.args[0]!r}") from None


SELECTORS: dict[str, type[Selector]] = {}


def register_selector(cls: type[Selector]) -> type[Selector]:
    SELECTORS[cls.__name__] = cls
    return cls


def selector_from_state(state: Mapping, **kwargs: Any) -> Selector:
    """Rebuild a selector from :meth:`Selector.state_dict` (``kwargs`` supply what JSON cannot hold,
    e.g. the likelihood callable of :class:`GaussianPreconditionSelector`)."""
    kind = state.get("type")
    if kind not in SELECTORS:
        raise ModelFormatError(f"selector state 'type': expected one of {sorted(SELECTORS)}, got {kind!r}")
    sel = SELECTORS[kind](**dict(state.get("hyperparameters", {})), **kwargs)
    sel.load_state_dict(state)
    return sel
