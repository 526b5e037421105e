"""Calibration of decisions: reliability-diagram bins and the expected calibration error (ECE).

For decisions with confidence ``c_m`` (the probability of the chosen class) and correctness ``a_m`` (1 if
the chosen class was right), bins split ``[0, 1]`` into ``n_bins`` equal intervals (the last one closed);
``ECE = sum_b (n_b / n) |mean_b(a) - mean_b(c)|``. Pure torch; figures are drawn elsewhere.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import torch

from gtn_torch.errors import GtnInputError


@dataclasses.dataclass
class ReliabilityBins:
    """Per-bin statistics, each ``(n_bins,)``; empty bins have count 0 and NaN means.

    Attributes:
        edges: (n_bins + 1,) bin edges.
        count: samples per bin.
        confidence: mean confidence per bin.
        accuracy: fraction correct per bin.
    """

    edges: torch.Tensor
    count: torch.Tensor
    confidence: torch.Tensor
    accuracy: torch.Tensor

    @property
    def ece(self) -> float:
        n = self.count.sum()
        if n == 0:
            return float("nan")
        keep = self.count > 0
        gap = (self.accuracy[keep] - self.confidence[keep]).abs()
        return float((self.count[keep] * gap).sum() / n)


def _inputs(confidence: Any, correct: Any) -> tuple[torch.Tensor, torch.Tensor]:
    c = torch.as_tensor(confidence, dtype=torch.float64).reshape(-1)
    a = torch.as_tensor(correct, dtype=torch.float64).reshape(-1)
    if c.shape != a.shape:
        raise GtnInputError(f"confidence and correct: expected equal lengths, got {c.numel()} and {a.numel()}")
    if not bool(torch.isfinite(c).all()) or bool(((c < 0) | (c > 1)).any()):
        raise GtnInputError("confidence: expected finite values in [0, 1]")
    if not bool(((a == 0) | (a == 1)).all()):
        raise GtnInputError("correct: expected 0/1 (or bool) values")
    return c, a


def reliability_bins(confidence: Any, correct: Any, n_bins: int = 10) -> ReliabilityBins:
    """Bins of a reliability diagram.

    Args:
        confidence: (n,) confidence of each decision in [0, 1].
        correct: (n,) 1 / True where the decision was right.
        n_bins: equal-width bins over [0, 1]; bin ``b`` holds ``edges[b] < c <= edges[b + 1]`` (the first
            bin also holds 0), as ``sklearn.calibration.calibration_curve`` bins them.
    """
    if int(n_bins) < 1:
        raise GtnInputError(f"n_bins: expected >= 1, got {n_bins}")
    c, a = _inputs(confidence, correct)
    edges = torch.linspace(0.0, 1.0, int(n_bins) + 1, dtype=torch.float64)
    idx = (torch.searchsorted(edges, c, right=False) - 1).clamp(0, int(n_bins) - 1)
    count = torch.zeros(int(n_bins), dtype=torch.float64).index_add_(0, idx, torch.ones_like(c))
    sum_c = torch.zeros_like(count).index_add_(0, idx, c)
    sum_a = torch.zeros_like(count).index_add_(0, idx, a)
    nan = torch.full_like(count, float("nan"))
    conf = torch.where(count > 0, sum_c / count.clamp_min(1), nan)
    acc = torch.where(count > 0, sum_a / count.clamp_min(1), nan)
    return ReliabilityBins(edges, count, conf, acc)


def expected_calibration_error(confidence: Any, correct: Any, n_bins: int = 10) -> float:
    """ECE of decisions (module docstring); NaN for no decisions."""
    return reliability_bins(confidence, correct, n_bins).ece
