"""Control: finite-horizon LQR tracking of Gaussian target sequences.

``riccati`` holds the generic batched solver (:func:`lqr_track`), ``double_integrator`` the structured
fast paths (:func:`track_gaussians`, :func:`track_precisions`), ``native`` the compiled kernel behind their
no-grad CPU path (built on first use, pure-torch fallback), ``tracker`` the ``nn.Module`` wrapper.
"""

from gtn_torch.control.double_integrator import double_integrator, track_gaussians, track_precisions
from gtn_torch.control.riccati import LqrSolution, lqr_track
from gtn_torch.control.tracker import LqrTracker

__all__ = ["LqrSolution", "LqrTracker", "double_integrator", "lqr_track", "track_gaussians", "track_precisions"]
