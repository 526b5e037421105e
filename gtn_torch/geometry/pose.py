"""Rigid poses ``(..., 7) = [x, y, z, qw, qx, qy, qz]`` (metres, unit wxyz quaternion).

A pose ``a`` maps points from its own frame to the parent frame: ``x_parent = R(q_a) x + p_a``.
Composition ``a ∘ b`` is "b expressed in a, then a in the parent"; quaternion signs are not
standardised by these functions (they stay continuous along trajectories).
"""

from __future__ import annotations

import torch

from gtn_torch.errors import GtnInputError
from gtn_torch.geometry.quaternion import (
    UNIT_TOL,
    matrix_to_quat,
    quat_apply,
    quat_conjugate,
    quat_multiply,
    quat_normalize,
    quat_to_matrix,
)

__all__ = [
    "validate_pose",
    "pose_identity",
    "pose_compose",
    "pose_inverse",
    "relative_pose",
    "pose_apply",
    "pose_to_matrix",
    "matrix_to_pose",
]


def validate_pose(pose, name: str = "pose", tol: float = UNIT_TOL) -> torch.Tensor:
    """Check shape (..., 7), finiteness and a unit quaternion; returns a float64 copy with the
    quaternion renormalised.
    """
    pose = torch.as_tensor(pose, dtype=torch.float64)
    if pose.ndim == 0 or pose.shape[-1] != 7:
        raise GtnInputError(
            f"{name}: expected poses of shape (..., 7) [x, y, z, qw, qx, qy, qz], got {tuple(pose.shape)}"
        )
    if not torch.isfinite(pose).all():
        raise GtnInputError(f"{name}: poses have non-finite entries")
    q = quat_normalize(pose[..., 3:], name=f"{name} (quaternion part)", tol=tol)
    return torch.cat([pose[..., :3], q], -1)


def pose_identity(*batch: int, dtype=torch.float64, device=None) -> torch.Tensor:
    """Identity pose(s) of shape (*batch, 7)."""
    p = torch.zeros(*batch, 7, dtype=dtype, device=device)
    p[..., 3] = 1.0
    return p


def pose_compose(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """``a ∘ b`` = [p_a + R(q_a) p_b, q_a ⊗ q_b]; a, b: (..., 7) broadcastable -> (..., 7)."""
    pos = a[..., :3] + quat_apply(a[..., 3:], b[..., :3])
    return torch.cat([pos, quat_multiply(a[..., 3:], b[..., 3:])], -1)


def pose_inverse(a: torch.Tensor) -> torch.Tensor:
    """``a^-1`` = [-R(q_a)^T p_a, q_a^*]; a: (..., 7) -> (..., 7)."""
    qi = quat_conjugate(a[..., 3:])
    return torch.cat([-quat_apply(qi, a[..., :3]), qi], -1)


def relative_pose(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """``a^-1 ∘ b``: pose ``b`` expressed in frame ``a``; a, b: (..., 7) -> (..., 7)."""
    return pose_compose(pose_inverse(a), b)


def pose_apply(pose: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """Map points from the pose's frame to its parent: ``R p + t``; pose: (..., 7), points: (...,
    3) -> (..., 3).
    """
    return pose[..., :3] + quat_apply(pose[..., 3:], points)


def pose_to_matrix(pose: torch.Tensor) -> torch.Tensor:
    """Homogeneous matrices; pose: (..., 7) -> (..., 4, 4)."""
    T = torch.zeros(pose.shape[:-1] + (4, 4), dtype=pose.dtype, device=pose.device)
    T[..., :3, :3] = quat_to_matrix(pose[..., 3:])
    T[..., :3, 3] = pose[..., :3]
    T[..., 3, 3] = 1.0
    return T


def matrix_to_pose(T: torch.Tensor) -> torch.Tensor:
    """Poses (quaternion with w >= 0); T: (..., 4, 4) -> (..., 7)."""
    return torch.cat([T[..., :3, 3], matrix_to_quat(T[..., :3, :3])], -1)
