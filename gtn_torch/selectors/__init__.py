"""Selectors: one base (data, novelty, persistence); logistic OvR; Gaussian preconditions (TPH)."""

from gtn_torch.selectors.base import SELECTORS, Selector, register_selector, selector_from_state
from gtn_torch.selectors.logistic import LogisticSelector, newton_ovr_logistic
from gtn_torch.selectors.precondition import GaussianPreconditionSelector

__all__ = [
    "SELECTORS",
    "GaussianPreconditionSelector",
    "LogisticSelector",
    "Selector",
    "newton_ovr_logistic",
    "register_selector",
    "selector_from_state",
]
