"""Rigid poses ``(..., 7) = [x, y, z, qw, qx, qy, qz]`` (metres, unit wxyz quaternion).

A pose ``a`` maps points from its own frame to the parent frame: ``x_parent = R(q_a) x + p_a``.
Composition ``a ∘ b`` is "b expressed in a, then a in the parent"; quaternion signs are not
standardised by these functions (they stay continuous along trajectories).

These free functions are thin wrappers over :mod:`gtn_torch.geometry.se3` (the one implementation;
:class:`~gtn_torch.geometry.se3.SE3` is the typed form with frame-carrying names).
"""

from __future__ import annotations

import torch

from gtn_torch.geometry import se3
from gtn_torch.geometry.quaternion import UNIT_TOL, quat_canonical

__all__ = [
    "validate_pose",
    "pose_identity",
    "pose_compose",
    "pose_inverse",
    "relative_pose",
    "pose_in_frame",
    "relative_pose_canonical",
    "pose_apply",
    "pose_to_matrix",
    "matrix_to_pose",
]


def validate_pose(pose, name: str = "pose", tol: float = UNIT_TOL) -> torch.Tensor:
    """Check shape (..., 7), finiteness and a unit quaternion; returns a float64 copy with the
    quaternion renormalised.
    """
    return se3.SE3.from_xyz_wxyz(torch.as_tensor(pose, dtype=torch.float64), name=name, tol=tol).xyz_wxyz


def pose_identity(*batch: int, dtype=torch.float64, device=None) -> torch.Tensor:
    """Identity pose(s) of shape (*batch, 7)."""
    return se3.SE3.identity(*batch, dtype=dtype, device=device).xyz_wxyz


def pose_compose(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """``a ∘ b`` = [p_a + R(q_a) p_b, q_a ⊗ q_b]; a, b: (..., 7) broadcastable -> (..., 7)."""
    return se3.compose(a, b)


def pose_inverse(a: torch.Tensor) -> torch.Tensor:
    """``a^-1`` = [-R(q_a)^T p_a, q_a^*]; a: (..., 7) -> (..., 7)."""
    return se3.inverse(a)


def pose_in_frame(T_world_frame: torch.Tensor, T_world_pose: torch.Tensor) -> torch.Tensor:
    """``T_world_frame^-1 ∘ T_world_pose``: a world pose expressed in another frame; (..., 7) -> (..., 7)."""
    return se3.pose_in_frame(T_world_frame, T_world_pose)


def relative_pose(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """``a^-1 ∘ b``: pose ``b`` expressed in frame ``a`` (the historical name of :func:`pose_in_frame`)."""
    return se3.pose_in_frame(a, b)


def relative_pose_canonical(T_world_i: torch.Tensor, T_world_j: torch.Tensor) -> torch.Tensor:
    """:func:`pose_in_frame` with the quaternion standardised to ``w >= 0``: the relative-transform
    feature ``[R_i^T (p_j - p_i), q_i^* ⊗ q_j]`` of ``gtn_torch.features.relative_pose(..., "quat")``
    (which also normalises its quaternion inputs); (..., 7) -> (..., 7).
    """
    out = se3.pose_in_frame(T_world_i, T_world_j)
    return torch.cat([out[..., :3], quat_canonical(out[..., 3:])], -1)


def pose_apply(pose: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """Map points from the pose's frame to its parent: ``R p + t``; pose: (..., 7), points: (...,
    3) -> (..., 3).
    """
    return se3.apply(pose, points)


def pose_to_matrix(pose: torch.Tensor) -> torch.Tensor:
    """Homogeneous matrices; pose: (..., 7) -> (..., 4, 4)."""
    return se3.SE3(pose).as_matrix()


def matrix_to_pose(T: torch.Tensor) -> torch.Tensor:
    """Poses (quaternion with w >= 0); T: (..., 4, 4) -> (..., 7)."""
    return se3.SE3.from_matrix(T).xyz_wxyz
