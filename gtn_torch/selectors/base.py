"""One small base for all selectors (branch selectors and GTN edge selectors).

A selector keeps its training data ``{(x_m, y_m)}`` (features ``x: (d,)`` float64, labels = class
names), can grow online (``add_sample``, new classes appear on first use) and maps a feature to class
probabilities ``(n_classes,)`` in ``classes`` order (summing to ``1 - proba_other(x)``; ``proba_other``
is 0 except for selectors that reserve mass for a not yet seen alternative).

Selectors are ``torch.nn.Module`` s. Two persistence paths:

* tensors: ``state_dict()`` / ``load_state_dict()`` (nn.Module's): the training features and learned
  weights are buffers (resized on load, so a fresh selector loads any state of its type); names,
  labels and hyperparameters travel as the module's extra state (plain Python values).
* JSON: ``to_json_dict()`` / ``load_json_dict()`` / :func:`selector_from_state` (floats round-trip
  exactly through Python's JSON), used by GTN files and journal checkpoints. Never pickle.

Both paths check what they load (finite values, known classes, shapes, format version) and raise
:class:`~gtn_torch.errors.ModelFormatError` naming the field.

Selectors compute in float64 on the CPU: the matrices are tiny (at most a few dozen samples), Newton /
Laplace steps need float64, and the JSON path must round-trip exactly. ``.to()`` / ``.float()`` /
``.cuda()`` that would change that are refused with a :class:`~gtn_torch.errors.GtnInputError`.
"""

from __future__ import annotations

import abc
import math
import warnings
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import torch

from gtn_torch.errors import GtnInputError, ModelFormatError

FORMAT_VERSION = 1  # JSON layout (unchanged from the plain-object selectors)


def as_feature(x: Any, name: str = "x", dim: int | None = None) -> torch.Tensor:
    """Validate a feature: (d,) finite float64."""
    t = torch.as_tensor(x, dtype=torch.float64)
    if t.device.type != "cpu":
        t = t.cpu()
    if t.ndim != 1 or (dim is not None and t.shape[0] != dim):
        want = f"({dim},)" if dim is not None else "(d,)"
        raise GtnInputError(f"{name}: expected a feature of shape {want}, got {tuple(t.shape)}")
    if not torch.isfinite(t).all():
        raise GtnInputError(f"{name}: feature has non-finite values: {t.tolist()}")
    return t


def check_finite(name: str, t: torch.Tensor) -> torch.Tensor:
    """Raise :class:`ModelFormatError` naming ``name`` if ``t`` holds NaN / inf."""
    if t.is_floating_point() and not bool(torch.isfinite(t).all()):
        raise ModelFormatError(f"selector state {name!r}: non-finite values")
    return t


def check_shape(name: str, t: torch.Tensor, shape: tuple[int, ...]) -> torch.Tensor:
    if tuple(t.shape) != tuple(shape):
        raise ModelFormatError(f"selector state {name!r}: expected shape {tuple(shape)}, got {tuple(t.shape)}")
    return t


def _json_tensor(value: Any, name: str) -> torch.Tensor:
    try:
        return torch.tensor(value, dtype=torch.float64)
    except (TypeError, ValueError) as err:
        raise ModelFormatError(f"selector state {name!r}: expected a (nested) list of numbers ({err})") from None


class Selector(torch.nn.Module, abc.ABC):
    """Base: training data, classes, novelty, persistence; subclasses implement ``_refit`` and
    ``predict_proba``.

    Buffers: ``train_X`` (n, d) training features. Subclasses register their learned tensors as buffers
    too (see :meth:`register_model_buffer`) and list them in ``_model_buffers`` for the JSON path.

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
    _model_buffers: tuple[str, ...] = ()  # learned tensors, saved by both persistence paths

    def __init__(
        self, classes: Iterable[str] = (), novelty_floor: float = 0.05, novelty_per_class: bool = False
    ) -> None:
        super().__init__()
        self.classes: list[str] = []
        for c in classes:
            self.add_class(c)
        self.novelty_floor = float(novelty_floor)
        self.novelty_per_class = bool(novelty_per_class)
        self.register_buffer("train_X", torch.zeros(0, 0, dtype=torch.float64))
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
        if not self._y:
            return torch.zeros(0, self.dim or 0, dtype=torch.float64)
        return self.train_X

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
        self.train_X, self._y, self.dim = torch.zeros(0, 0, dtype=torch.float64), [], None
        for i in range(X.shape[0]):
            self.add_sample(X[i], y[i], refit=False)
        self.refit()
        return self

    def add_sample(self, x: Any, y: str, refit: bool = True) -> None:
        """Append one sample ``(x: (d,), y)``; ``y`` becomes a class if new; refit unless told not to."""
        x = self._check_x(x)
        self.add_class(y)
        prev = self.train_X if self._y else torch.zeros(0, x.shape[0], dtype=torch.float64)
        self.dim = x.shape[0]
        self.train_X = torch.cat([prev, x[None].clone()])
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
        """(n_classes,) probabilities in ``classes`` order, summing to ``1 - proba_other(x)``
        (uniform-ish with no data)."""

    def proba_other(self, x: Any) -> float:
        """Probability that the answer is none of ``classes`` (0 unless a selector reserves it)."""
        return 0.0

    def forward(self, x: Any) -> torch.Tensor:
        """``predict_proba`` for a feature (d,) or a batch (n, d) -> (n, n_classes)."""
        t = torch.as_tensor(x, dtype=torch.float64)
        if t.ndim == 2:
            return torch.stack([self.predict_proba(r) for r in t]) if len(t) else torch.zeros(0, self.n_classes)
        return self.predict_proba(t)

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

    def explain(self, x: Any, label: str | None = None) -> dict[str, float]:
        """Feature block (or coordinate) -> its contribution to the decision for ``label`` (default:
        the predicted class); empty for selectors without a linear model or without data."""
        return {}

    def novelty(self, x: Any, label: str | None = None) -> float:
        """Distance of ``x`` to the nearest training feature, in per-dimension scale units.

        ``min_m max_j |x_j - x_mj| / s_j`` with ``s_j = max(std_j, novelty_floor)`` over all training
        features (a diagonal, Chebyshev form of a Mahalanobis distance: with few samples a full
        covariance is singular, and a root-mean over many dimensions would dilute one coordinate far
        outside the data); ``inf`` without data; 0 for a 0-dimensional feature. With
        ``novelty_per_class`` and a ``label``, the minimum runs over that class's samples only (the
        scale still over all samples); ``inf`` if the class has none.
        """
        if not self._y:
            return math.inf
        x = self._check_x(x)
        if x.shape[0] == 0:
            return 0.0
        X = self.X
        scale = X.std(dim=0, unbiased=False).clamp_min(self.novelty_floor)
        if self.novelty_per_class and label is not None:
            rows = [m for m, y in enumerate(self._y) if y == label]
            if not rows:
                return math.inf
            X = X[rows]
        d = ((x - X) / scale).abs().amax(dim=1)
        return float(d.min())

    # ------------------------------------------------------------- devices
    def _apply(self, fn: Any, recurse: bool = True) -> Selector:
        probe = fn(torch.zeros(1, dtype=torch.float64))
        if probe.dtype != torch.float64 or probe.device.type != "cpu":
            raise GtnInputError(
                f"{type(self).__name__}.to(...): selectors compute in float64 on the CPU (tiny matrices, "
                f"Newton / Laplace steps, exact JSON round trip); got dtype {probe.dtype}, device {probe.device}"
            )
        return super()._apply(fn, recurse)

    # ----------------------------------------------------------- persistence
    def hyperparameters(self) -> dict:
        return {"novelty_floor": self.novelty_floor}

    def _extra_model_state(self) -> dict:
        """JSON-able non-tensor model state (e.g. the classes the weights' rows belong to)."""
        return {}

    def _load_extra_model_state(self, state: Mapping) -> None:  # noqa: B027 - models without extra state
        """Restore what :meth:`_extra_model_state` saved."""

    def to_json_dict(self) -> dict:
        """JSON-serialisable state: type, format_version, hyperparameters, classes, data, fit."""
        model = {name: getattr(self, name).tolist() for name in self._model_buffers}
        model.update(self._extra_model_state())
        return {
            "type": type(self).__name__,
            "format_version": FORMAT_VERSION,
            "hyperparameters": self.hyperparameters(),
            "classes": list(self.classes),
            "dim": self.dim,
            "X": self.X.tolist(),
            "y": list(self._y),
            "fitted": self.fitted,
            "model": model,
        }

    def _check_header(self, state: Mapping) -> None:
        if not isinstance(state, Mapping):
            raise ModelFormatError(f"selector state: expected a mapping, got {type(state).__name__}")
        if state.get("type") != type(self).__name__:
            raise ModelFormatError(
                f"selector state 'type': expected {type(self).__name__!r}, got {state.get('type')!r}"
            )
        if state.get("format_version") != FORMAT_VERSION:
            raise ModelFormatError(
                f"selector state 'format_version': expected {FORMAT_VERSION}, "
                f"got {state.get('format_version')!r}"
            )

    _adopted_hyperparameters: tuple[str, ...] = ()  # taken from a loaded state (model structure)

    def _adopt_hyperparameter(self, name: str, value: Any) -> None:
        setattr(self, name, value)

    def _check_hyperparameters(self, state: Mapping) -> None:
        """A loaded state must come from a selector built the same way (a later refit uses these)."""
        hyper = state.get("hyperparameters", {})
        if not isinstance(hyper, Mapping):
            raise ModelFormatError(f"selector state 'hyperparameters': expected a mapping, got {hyper!r}")
        mine = self.hyperparameters()
        for name, value in hyper.items():
            if name in self._adopted_hyperparameters:
                self._adopt_hyperparameter(name, value)
            elif name not in mine or mine[name] != value:
                raise ModelFormatError(
                    f"selector state 'hyperparameters.{name}': the state has {value!r}, this selector "
                    f"{mine.get(name, '<no such hyperparameter>')!r} (build it with the state's, e.g. "
                    "selector_from_state)"
                )

    def _set_meta(self, state: Mapping) -> None:
        self._check_hyperparameters(state)
        classes, y, dim = state["classes"], state["y"], state["dim"]
        if not isinstance(classes, list) or not all(isinstance(c, str) and c for c in classes):
            raise ModelFormatError(f"selector state 'classes': expected a list of non-empty str, got {classes!r}")
        if len(set(classes)) != len(classes):
            raise ModelFormatError(f"selector state 'classes': duplicate names in {classes}")
        if not isinstance(y, list):
            raise ModelFormatError(f"selector state 'y': expected a list of class names, got {type(y).__name__}")
        unknown = sorted({str(c) for c in y} - set(classes))
        if unknown:
            raise ModelFormatError(f"selector state 'y': labels {unknown} are not in 'classes' {classes}")
        if dim is not None and (not isinstance(dim, int) or isinstance(dim, bool) or dim < 0):
            raise ModelFormatError(f"selector state 'dim': expected a non-negative int or null, got {dim!r}")
        self.classes, self._y, self.dim = list(classes), list(y), dim
        self.fitted = bool(state["fitted"])

    def _check_loaded(self) -> None:
        """Shapes and finiteness of the data and the model after a load."""
        n = len(self._y)
        if n and self.dim is None:
            raise ModelFormatError("selector state 'dim': null but there are training samples")
        check_finite("X", self.train_X)
        if n:
            check_shape("X", self.train_X, (n, self.dim))
        for name in self._model_buffers:
            check_finite(f"model.{name}", getattr(self, name))
        self._check_model()

    def _check_model(self) -> None:  # noqa: B027 - models without tensors
        """Subclass checks of the learned tensors (shapes against classes and ``dim``)."""

    def load_json_dict(self, state: Mapping) -> None:
        """Restore :meth:`to_json_dict` output (checked; :class:`ModelFormatError` names the field)."""
        self._check_header(state)
        try:
            self._set_meta(state)
            n = len(self._y)
            X = _json_tensor(state["X"], "X")
            if not n:
                X = torch.zeros(0, 0, dtype=torch.float64)
            elif self.dim is not None and X.numel() == n * self.dim:
                X = X.reshape(n, self.dim)  # (n, 0) features arrive as a list of empty lists
            self.train_X = X
            model = state.get("model", {}) or {}
            if not isinstance(model, Mapping):
                raise ModelFormatError(f"selector state 'model': expected a mapping, got {type(model).__name__}")
            for name in self._model_buffers:
                if name in model:
                    setattr(self, name, _json_tensor(model[name], f"model.{name}"))
            self._load_extra_model_state(model)
        except KeyError as err:
            raise ModelFormatError(f"selector state is missing field {err.args[0]!r}") from None
        self._check_loaded()

    # nn.Module's tensor state: buffers + extra state (names, labels, hyperparameters)
    def get_extra_state(self) -> dict:
        out = self.to_json_dict()
        for key in ("X",):
            out.pop(key)
        out["model"] = self._extra_model_state()
        return out

    def set_extra_state(self, state: Any) -> None:
        self._pending_extra = state

    def _load_from_state_dict(
        self, state_dict, prefix, local_metadata, strict, missing_keys, unexpected_keys, error_msgs
    ) -> None:
        # buffers change size as data arrive: take the incoming sizes so a fresh selector can load
        for name, buf in self._buffers.items():
            incoming = state_dict.get(prefix + name)
            if buf is not None and isinstance(incoming, torch.Tensor) and incoming.shape != buf.shape:
                self._buffers[name] = torch.empty(incoming.shape, dtype=buf.dtype)
        self._pending_extra = None
        super()._load_from_state_dict(
            state_dict, prefix, local_metadata, strict, missing_keys, unexpected_keys, error_msgs
        )
        extra, self._pending_extra = self._pending_extra, None
        if extra is None:
            return
        self._check_header(extra)
        try:
            self._set_meta(extra)
            self._load_extra_model_state(extra.get("model", {}) or {})
        except KeyError as err:
            raise ModelFormatError(f"selector state is missing field {err.args[0]!r}") from None
        self._check_loaded()

    def load_state_dict(self, state_dict: Mapping[str, Any], strict: bool = True, assign: bool = False):
        """nn.Module's tensor state; a JSON state (:meth:`to_json_dict`) is still accepted, with a
        ``DeprecationWarning`` (use :meth:`load_json_dict`)."""
        if isinstance(state_dict, Mapping) and "format_version" in state_dict and "type" in state_dict:
            warnings.warn(
                "Selector.load_state_dict(json_dict) is deprecated: the JSON state is to_json_dict() / "
                "load_json_dict(); load_state_dict takes nn.Module's tensor state",
                DeprecationWarning,
                stacklevel=2,
            )
            self.load_json_dict(state_dict)
            return None
        return super().load_state_dict(state_dict, strict=strict, assign=assign)


SELECTORS: dict[str, type[Selector]] = {}


def register_selector(cls: type[Selector]) -> type[Selector]:
    SELECTORS[cls.__name__] = cls
    return cls


def selector_from_state(state: Mapping, **kwargs: Any) -> Selector:
    """Rebuild a selector from :meth:`Selector.to_json_dict` (``kwargs`` supply what JSON cannot hold,
    e.g. the likelihood callable of :class:`GaussianPreconditionSelector`)."""
    if not isinstance(state, Mapping):
        raise ModelFormatError(f"selector state: expected a mapping, got {type(state).__name__}")
    kind = state.get("type")
    if kind not in SELECTORS:
        raise ModelFormatError(f"selector state 'type': expected one of {sorted(SELECTORS)}, got {kind!r}")
    hyper = state.get("hyperparameters", {})
    if not isinstance(hyper, Mapping):
        raise ModelFormatError(f"selector state 'hyperparameters': expected a mapping, got {hyper!r}")
    try:
        sel = SELECTORS[kind](**dict(hyper), **kwargs)
    except (TypeError, GtnInputError) as err:
        raise ModelFormatError(f"selector state 'hyperparameters' of {kind}: {err}") from None
    sel.load_json_dict(state)
    return sel
