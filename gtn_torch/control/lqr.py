"""Batched finite-horizon LQR tracking (algorithm.md §6): the public names in one place.

The generic solver is :mod:`gtn_torch.control.riccati`, the double-integrator fast paths are
:mod:`gtn_torch.control.double_integrator`, the ``nn.Module`` wrapper is :mod:`gtn_torch.control.tracker`.
This module keeps the historical import path (``from gtn_torch.control.lqr import track_gaussians``).
"""

from gtn_torch.control.double_integrator import (
    BACKENDS,
    NUMPY_MAX_BATCH,
    TORCH_CHUNK,
    double_integrator,
    track_gaussians,
    track_precisions,
)
from gtn_torch.control.riccati import LqrSolution, lqr_track

__all__ = [
    "BACKENDS",
    "NUMPY_MAX_BATCH",
    "TORCH_CHUNK",
    "LqrSolution",
    "double_integrator",
    "lqr_track",
    "track_gaussians",
    "track_precisions",
]
