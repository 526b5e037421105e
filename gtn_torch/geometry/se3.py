"""One batched rigid-transform type, :class:`SE3`, over the project's ``(..., 7)`` pose layout.

Layout ``xyz_wxyz = [x, y, z, qw, qx, qy, qz]`` (metres, unit wxyz quaternion), as everywhere in the
project. ``T_a_b`` is the pose of frame ``b`` in frame ``a``: it maps points from ``b`` to ``a``,
``x_a = R(q_a_b) x_b + p_a_b``, and composes as ``T_a_c = T_a_b @ T_b_c``. Quaternion signs are not
standardised (trajectories stay continuous) unless :meth:`SE3.canonical` is asked for.

The free functions :func:`compose`, :func:`inverse`, :func:`apply` and :func:`pose_in_frame` are the one
implementation; :mod:`gtn_torch.geometry.pose` wraps them, and the class adds names that carry frames.
All are differentiable and keep the inputs' dtype and device.
"""

from __future__ import annotations

import torch

from gtn_torch.errors import GtnInputError
from gtn_torch.geometry.quaternion import (
    UNIT_TOL,
    matrix_to_quat,
    quat_apply,
    quat_canonical,
    quat_conjugate,
    quat_multiply,
    quat_normalize,
    quat_to_matrix,
)

__all__ = ["SE3", "apply", "compose", "inverse", "pose_in_frame"]


def compose(T_a_b: torch.Tensor, T_b_c: torch.Tensor) -> torch.Tensor:
    """``T_a_c = T_a_b ∘ T_b_c = [p_ab + R_ab p_bc, q_ab ⊗ q_bc]``; (..., 7) broadcastable -> (..., 7)."""
    pos = T_a_b[..., :3] + quat_apply(T_a_b[..., 3:], T_b_c[..., :3])
    return torch.cat([pos, quat_multiply(T_a_b[..., 3:], T_b_c[..., 3:])], -1)


def inverse(T_a_b: torch.Tensor) -> torch.Tensor:
    """``T_b_a = T_a_b^-1 = [-R_ab^T p_ab, q_ab^*]``; (..., 7) -> (..., 7)."""
    q_b_a = quat_conjugate(T_a_b[..., 3:])
    return torch.cat([-quat_apply(q_b_a, T_a_b[..., :3]), q_b_a], -1)


def apply(T_a_b: torch.Tensor, points_b: torch.Tensor) -> torch.Tensor:
    """Points from frame ``b`` to frame ``a``: ``R_ab x_b + p_ab``; (..., 7), (..., 3) -> (..., 3)."""
    return T_a_b[..., :3] + quat_apply(T_a_b[..., 3:], points_b)


def pose_in_frame(T_world_frame: torch.Tensor, T_world_pose: torch.Tensor) -> torch.Tensor:
    """``T_frame_pose = T_world_frame^-1 ∘ T_world_pose``: a world pose expressed in another frame.

    Equals ``[R_f^T (p - p_f), q_f^* ⊗ q]``; (..., 7) broadcastable -> (..., 7), signs as they come.
    """
    q_frame_world = quat_conjugate(T_world_frame[..., 3:])
    pos = quat_apply(q_frame_world, T_world_pose[..., :3] - T_world_frame[..., :3])
    return torch.cat([pos, quat_multiply(q_frame_world, T_world_pose[..., 3:])], -1)


class SE3:
    """A batch of rigid transforms ``T_parent_child`` held as one ``(..., 7)`` tensor ``xyz_wxyz``.

    ``T_world_obj @ T_obj_grasp`` is ``T_world_grasp``; ``T_world_obj.inverse()`` is ``T_obj_world``;
    ``T_world_obj.apply(x_obj)`` is ``x_world``. Construct from a checked tensor with
    :meth:`from_xyz_wxyz`; the plain constructor trusts its input (used on the hot path).
    """

    __slots__ = ("xyz_wxyz",)

    def __init__(self, xyz_wxyz: torch.Tensor):
        if not isinstance(xyz_wxyz, torch.Tensor) or xyz_wxyz.dim() == 0 or xyz_wxyz.shape[-1] != 7:
            shape = tuple(xyz_wxyz.shape) if isinstance(xyz_wxyz, torch.Tensor) else type(xyz_wxyz).__name__
            raise GtnInputError(f"SE3: expected a tensor of shape (..., 7) [x, y, z, qw, qx, qy, qz], got {shape}")
        self.xyz_wxyz = xyz_wxyz

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_xyz_wxyz(cls, data, name: str = "pose", tol: float = UNIT_TOL) -> SE3:
        """Checked construction: shape ``(..., 7)``, finite, unit quaternion (renormalised within ``tol``).

        Tensors keep their dtype and device; other inputs become float64.
        """
        t = data if isinstance(data, torch.Tensor) else torch.as_tensor(data, dtype=torch.float64)
        if t.dim() == 0 or t.shape[-1] != 7:
            raise GtnInputError(
                f"{name}: expected poses of shape (..., 7) [x, y, z, qw, qx, qy, qz], got {tuple(t.shape)}"
            )
        if not t.is_floating_point():
            t = t.to(torch.float64)
        if not bool(torch.isfinite(t).all()):
            raise GtnInputError(f"{name}: poses have non-finite entries")
        q = quat_normalize(t[..., 3:], name=f"{name} (quaternion part)", tol=tol)
        return cls(torch.cat([t[..., :3], q], -1))

    @classmethod
    def identity(cls, *batch: int, dtype=torch.float64, device=None) -> SE3:
        """Identity transforms of batch shape ``batch``."""
        t = torch.zeros(*batch, 7, dtype=dtype, device=device)
        t[..., 3] = 1.0
        return cls(t)

    @classmethod
    def from_rotation_translation(cls, wxyz: torch.Tensor, xyz: torch.Tensor) -> SE3:
        """From unit quaternions ``(..., 4)`` and translations ``(..., 3)`` (broadcast)."""
        shape = torch.broadcast_shapes(wxyz.shape[:-1], xyz.shape[:-1])
        return cls(torch.cat([xyz.expand(*shape, 3), wxyz.expand(*shape, 4)], -1))

    @classmethod
    def from_matrix(cls, T: torch.Tensor) -> SE3:
        """From homogeneous matrices ``(..., 4, 4)`` (quaternion with ``w >= 0``)."""
        if T.dim() < 2 or tuple(T.shape[-2:]) != (4, 4):
            raise GtnInputError(f"SE3.from_matrix: expected shape (..., 4, 4), got {tuple(T.shape)}")
        return cls(torch.cat([T[..., :3, 3], matrix_to_quat(T[..., :3, :3])], -1))

    # ------------------------------------------------------------------ accessors
    @property
    def translation(self) -> torch.Tensor:
        """``(..., 3)`` position of the child frame's origin in the parent frame."""
        return self.xyz_wxyz[..., :3]

    @property
    def rotation_wxyz(self) -> torch.Tensor:
        """``(..., 4)`` unit quaternion of the child frame's orientation in the parent frame."""
        return self.xyz_wxyz[..., 3:]

    @property
    def batch_shape(self) -> torch.Size:
        return self.xyz_wxyz.shape[:-1]

    def as_matrix(self) -> torch.Tensor:
        """``(..., 4, 4)`` homogeneous matrices on the data's dtype and device."""
        x = self.xyz_wxyz
        T = torch.zeros(x.shape[:-1] + (4, 4), dtype=x.dtype, device=x.device)
        T[..., :3, :3] = quat_to_matrix(x[..., 3:])
        T[..., :3, 3] = x[..., :3]
        T[..., 3, 3] = 1.0
        return T

    # ------------------------------------------------------------------ group operations
    def compose(self, other: SE3) -> SE3:
        """``T_a_c = T_a_b.compose(T_b_c)`` (batch shapes broadcast)."""
        return SE3(compose(self.xyz_wxyz, other.xyz_wxyz))

    def __matmul__(self, other: SE3) -> SE3:
        if not isinstance(other, SE3):
            return NotImplemented
        return self.compose(other)

    def inverse(self) -> SE3:
        """``T_b_a`` from ``T_a_b``."""
        return SE3(inverse(self.xyz_wxyz))

    def apply(self, points: torch.Tensor) -> torch.Tensor:
        """Transform points ``(..., 3)`` from the child to the parent frame (``transform_child_to_parent``)."""
        return apply(self.xyz_wxyz, points)

    def pose_in_frame(self, T_world_pose: SE3) -> SE3:
        """``T_self_pose = self^-1 @ T_world_pose`` for ``self = T_world_frame``."""
        return SE3(pose_in_frame(self.xyz_wxyz, T_world_pose.xyz_wxyz))

    def canonical(self) -> SE3:
        """The same transforms with quaternions of ``w >= 0`` (``q`` and ``-q`` are one rotation)."""
        return SE3(torch.cat([self.translation, quat_canonical(self.rotation_wxyz)], -1))

    def __getitem__(self, idx) -> SE3:
        if not isinstance(idx, tuple):
            idx = (idx,)
        return SE3(self.xyz_wxyz[idx + (slice(None),)])

    def __repr__(self) -> str:
        return f"SE3(batch_shape={tuple(self.batch_shape)}, dtype={self.xyz_wxyz.dtype})"
