"""``LqrTracker``: the double-integrator LQR tracker as a ``torch.nn.Module`` (settings as buffers).

The settings are buffers, not parameters: the Riccati fast paths take them as Python floats, and the
quantity fine-tuned through control is the tracked Gaussian sequence (gradients flow to ``mu`` and
``Sigma`` through the ``"autograd"`` backend). The positive settings are stored raw as logs, so a
``state_dict`` always loads back to valid values; ``.to(device)`` moves them with the module.
"""

from __future__ import annotations

import math

import torch

from gtn_torch.control.double_integrator import BACKENDS, track_gaussians, track_precisions
from gtn_torch.control.riccati import LqrSolution, check_positive_scalar
from gtn_torch.errors import GtnInputError

__all__ = ["LqrTracker"]


class LqrTracker(torch.nn.Module):
    """Track Gaussian sequences with ``d`` double integrators (``R = r I``, step ``dt``).

    Args:
        dt: time step in seconds (finite, > 0).
        r: control (acceleration) weight (finite, > 0).
        vel_weight: weight on velocity added to ``Q`` (finite, >= 0).
        backend: one of ``BACKENDS`` (see :func:`gtn_torch.control.track_gaussians`).

    Buffers: ``log_dt``, ``log_r`` (scalars), ``vel_weight`` (scalar), float64.
    """

    def __init__(self, dt: float = 0.01, r: float = 1e-4, vel_weight: float = 0.0, backend: str = "auto"):
        super().__init__()
        dt = check_positive_scalar("dt", dt)
        r = check_positive_scalar("r", r)
        vel_weight = check_positive_scalar("vel_weight", vel_weight, allow_zero=True)
        if backend not in BACKENDS:
            raise GtnInputError(f"backend: expected one of {BACKENDS}, got {backend!r}")
        self.backend = backend
        self.register_buffer("log_dt", torch.tensor(math.log(dt), dtype=torch.float64))
        self.register_buffer("log_r", torch.tensor(math.log(r), dtype=torch.float64))
        self.register_buffer("vel_weight", torch.tensor(vel_weight, dtype=torch.float64))

    @property
    def dt(self) -> float:
        return float(self.log_dt.exp())

    @property
    def r(self) -> float:
        return float(self.log_r.exp())

    def forward(
        self,
        mu: torch.Tensor,
        Sigma: torch.Tensor | None = None,
        x0: torch.Tensor | None = None,
        *,
        precision: torch.Tensor | None = None,
        full_state: bool = False,
    ) -> LqrSolution:
        """Track ``mu (..., T, k)`` weighted by ``Sigma (..., T, k, k)`` or by ``precision`` (its inverse).

        ``k = d`` (position targets) or, with ``full_state``, ``k = 2 d`` (position and velocity).
        ``x0``: ``(..., d)`` start position at rest or ``(..., 2 d)`` state. Returns :class:`LqrSolution`
        with ``x (..., T, 2d)``, ``u (..., T-1, d)`` on the inputs' device.
        """
        if x0 is None:
            raise GtnInputError("x0: the start state (..., d) or (..., 2d) is required")
        if (Sigma is None) == (precision is None):
            raise GtnInputError("LqrTracker: give exactly one of Sigma (covariances) or precision")
        vw = float(self.vel_weight)
        if precision is not None:
            return track_precisions(mu, precision, x0, self.dt, self.r, vw, self.backend, full_state=full_state)
        return track_gaussians(mu, Sigma, x0, self.dt, self.r, vw, self.backend, full_state=full_state)

    def extra_repr(self) -> str:
        return f"dt={self.dt:g}, r={self.r:g}, vel_weight={float(self.vel_weight):g}, backend={self.backend!r}"
