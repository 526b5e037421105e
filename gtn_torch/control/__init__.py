"""Control: finite-horizon LQR tracking of Gaussian target sequences."""

from gtn_torch.control.lqr import LqrSolution, double_integrator, lqr_track, track_gaussians

__all__ = ["LqrSolution", "double_integrator", "lqr_track", "track_gaussians"]
