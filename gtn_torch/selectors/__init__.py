"""Selectors (torch modules): one base (data, novelty, persistence); logistic OvR; Bayesian logistic
(Laplace + probit, ARD); Gaussian preconditions (TPH); calibration measures."""

from gtn_torch.selectors.base import SELECTORS, Selector, register_selector, selector_from_state
from gtn_torch.selectors.bayesian import BayesianLogisticSelector
from gtn_torch.selectors.calibration import ReliabilityBins, expected_calibration_error, reliability_bins
from gtn_torch.selectors.logistic import LogisticSelector, newton_ovr_logistic
from gtn_torch.selectors.precondition import GaussianPreconditionSelector

__all__ = [
    "SELECTORS",
    "BayesianLogisticSelector",
    "GaussianPreconditionSelector",
    "LogisticSelector",
    "ReliabilityBins",
    "Selector",
    "expected_calibration_error",
    "newton_ovr_logistic",
    "register_selector",
    "reliability_bins",
    "selector_from_state",
]
