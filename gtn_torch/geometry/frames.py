"""Task-parameter frames ``F_p = (A_p, b_p)`` acting on a product manifold.

A frame maps a point expressed in the frame ("local") to the world:

* Euclidean coordinates: ``x_world = A_p x_local + b_p`` (general invertible ``A_p`` for Euclidean
  models; for pose frames ``A_p = R(q_p)`` on position blocks and the identity on other Euclidean dims).
* Quaternion blocks (pose frames only): ``q_world = q_p ⊗ q_local``. In the body convention the
  tangent-space map of that action is the identity, so orientation covariances are unchanged.

Covariances (tangent space) map as ``Sigma_world = A_tan Sigma_local A_tan^T`` with ``A_tan`` the
block-diagonal tangent map, stored as ``Frames.A``.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch

from gtn_torch.errors import GtnInputError
from gtn_torch.geometry.manifold import Euclidean, Manifold, Quaternion, euclidean
from gtn_torch.geometry.pose import validate_pose
from gtn_torch.geometry.quaternion import quat_conjugate, quat_multiply, quat_to_matrix

__all__ = ["Frames"]


class Frames:
    """P frames (with optional leading batch dims) for a manifold.

    Attributes:
        manifold: the manifold the frames act on.
        A: (..., P, tangent_dim, tangent_dim) tangent-space linear map (identity on quaternion blocks).
        b: (..., P, embed_dim) offsets of Euclidean coordinates (zeros in quaternion slots).
        rot: (..., P, 4) rotation applied by left multiplication to every quaternion block.
        poses: (..., P, 7) the poses the frames were built from, or None for explicit (A, b).
    """

    def __init__(self, A, b, manifold: Manifold | None = None):
        """Explicit frames for a Euclidean manifold: A: (..., P, D, D) invertible, b: (..., P, D)."""
        A = torch.as_tensor(A, dtype=torch.float64)
        b = torch.as_tensor(b, dtype=torch.float64)
        if b.ndim < 2:
            raise GtnInputError(f"Frames: b must have shape (..., P, D), got {tuple(b.shape)}")
        D = b.shape[-1]
        if A.shape != b.shape + (D,):
            raise GtnInputError(
                f"Frames: A must have shape (..., P, D, D) = {tuple(b.shape) + (D,)} to match b "
                f"{tuple(b.shape)}, "
                f"got {tuple(A.shape)}"
            )
        if manifold is None:
            manifold = euclidean(D)
        if not manifold.is_euclidean or manifold.embed_dim != D:
            raise GtnInputError(
                f"Frames: explicit (A, b) frames need a Euclidean manifold of dimension {D}; got "
                f"{manifold!r} "
                "(use Frames.from_poses for pose manifolds)"
            )
        if not (torch.isfinite(A).all() and torch.isfinite(b).all()):
            raise GtnInputError("Frames: A and b must be finite")
        rot = torch.zeros(b.shape[:-1] + (4,), dtype=b.dtype, device=b.device)
        rot[..., 0] = 1.0
        self._set(manifold, A, b, rot, None)

    def _set(self, manifold, A, b, rot, poses, A_eu_inv=None) -> None:
        self.manifold = manifold
        self.A = A
        self.b = b
        self.rot = rot
        self.poses = poses
        # Euclidean coordinates: embedding indices and the matching tangent indices.
        ei, ti = [], []
        for blk, es, ts in zip(manifold.blocks, manifold.embed_slices, manifold.tangent_slices):
            if isinstance(blk, Euclidean):
                ei += list(range(es.start, es.stop))
                ti += list(range(ts.start, ts.stop))
        self._eu_e = torch.tensor(ei, dtype=torch.long, device=b.device)
        self._eu_t = torch.tensor(ti, dtype=torch.long, device=b.device)
        self._A_eu = A[..., self._eu_t[:, None], self._eu_t]  # (..., P, ne, ne)
        if A_eu_inv is None:
            inv, info = torch.linalg.inv_ex(self._A_eu)
            if (info != 0).any() or not torch.isfinite(inv).all():
                raise GtnInputError("Frames: A is singular; every frame's linear map must be invertible")
            A_eu_inv = inv
        self._A_eu_inv = A_eu_inv

    @classmethod
    def from_poses(cls, poses, manifold: Manifold) -> Frames:
        """Frames from poses (..., P, 7): position blocks get ``R(q_p)`` and offset ``p_p``, quaternion blocks
        ``q -> q_p ⊗ q``, other Euclidean dims the identity."""
        poses = validate_pose(poses, "frame poses")
        if poses.ndim < 2:
            raise GtnInputError(f"frame poses: expected shape (..., P, 7), got {tuple(poses.shape)}")
        if not manifold.position_blocks() and not manifold.quaternion_blocks():
            raise GtnInputError(
                f"Frames.from_poses: manifold {manifold!r} has no position (Euclidean(3, position=True)) or "
                "quaternion block for a pose to act on; pass explicit (A, b) frames instead"
            )
        batch = poses.shape[:-1]
        dt, E = manifold.tangent_dim, manifold.embed_dim
        A = torch.eye(dt, dtype=poses.dtype, device=poses.device).expand(batch + (dt, dt)).clone()
        b = torch.zeros(batch + (E,), dtype=poses.dtype, device=poses.device)
        R = quat_to_matrix(poses[..., 3:])
        for blk, es, ts in zip(manifold.blocks, manifold.embed_slices, manifold.tangent_slices):
            if isinstance(blk, Euclidean) and blk.position:
                A[..., ts, ts] = R
                b[..., es] = poses[..., :3]
        self = cls.__new__(cls)
        # Rotations and identities: the inverse of the Euclidean part is its transpose.
        ei = [
            i
            for blk, ts in zip(manifold.blocks, manifold.tangent_slices)
            if isinstance(blk, Euclidean)
            for i in range(ts.start, ts.stop)
        ]
        idx = torch.tensor(ei, dtype=torch.long, device=poses.device)
        A_eu_inv = A[..., idx[:, None], idx].transpose(-1, -2)
        self._set(manifold, A, b, poses[..., 3:].clone(), poses, A_eu_inv)
        return self

    @classmethod
    def stack(cls, frames: Sequence[Frames]) -> Frames:
        """Stack frames of equal manifold and P along a new leading dim: N x (P) -> (N, P)."""
        if not frames:
            raise GtnInputError("Frames.stack: empty sequence")
        m = frames[0].manifold
        P = frames[0].n_frames
        for i, f in enumerate(frames):
            if f.manifold != m or f.n_frames != P or f.A.ndim != 3:
                raise GtnInputError(
                    f"Frames.stack: frames[{i}] has manifold {f.manifold!r} and shape "
                    f"{tuple(f.A.shape[:-2])}; "
                    f"expected {m!r} with P = {P} and no batch dims"
                )
        self = cls.__new__(cls)
        poses = None if any(f.poses is None for f in frames) else torch.stack([f.poses for f in frames])
        self._set(
            m,
            torch.stack([f.A for f in frames]),
            torch.stack([f.b for f in frames]),
            torch.stack([f.rot for f in frames]),
            poses,
        )
        return self

    @property
    def n_frames(self) -> int:
        return self.b.shape[-2]

    @property
    def batch_shape(self) -> torch.Size:
        return self.b.shape[:-2]

    def to(self, dtype=None, device=None) -> Frames:
        out = Frames.__new__(Frames)
        out._set(
            self.manifold,
            self.A.to(dtype=dtype, device=device),
            self.b.to(dtype=dtype, device=device),
            self.rot.to(dtype=dtype, device=device),
            None if self.poses is None else self.poses.to(dtype=dtype, device=device),
        )
        return out

    # ---------------------------------------------------------------------------------- the actions
    def world_to_local(self, x: torch.Tensor) -> torch.Tensor:
        """Express world points in every frame.

        Args:
            x: (..., T, E) world points; leading dims broadcast with the frames' batch shape.

        Returns:
            (..., P, T, E) local points: ``A_eu^-1 (x_eu - b_eu)`` and ``q_p^* ⊗ q``.
        """
        m = self.manifold
        xe = x[..., None, :, :]  # (..., 1, T, E)
        out = xe.expand(torch.broadcast_shapes(xe.shape[:-2], self.b.shape[:-1]) + x.shape[-2:]).clone()
        if self._eu_e.numel():
            d = xe[..., self._eu_e] - self.b[..., None, self._eu_e]  # (..., P, T, ne)
            out[..., self._eu_e] = torch.einsum("...ij,...tj->...ti", self._A_eu_inv, d)
        rc = quat_conjugate(self.rot)[..., None, :]  # (..., P, 1, 4)
        for blk, es in zip(m.blocks, m.embed_slices):
            if isinstance(blk, Quaternion):
                out[..., es] = quat_multiply(rc, xe[..., es])
        return out

    def local_to_world(
        self, mu: torch.Tensor, Sigma: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """Map local Gaussians to the world.

        Args:
            mu: (..., P, K, E) means in each frame.
            Sigma: (..., P, K, dt, dt) tangent covariances in each frame, or None.

        Returns:
            mu_world (..., P, K, E) and Sigma_world = A Sigma A^T (..., P, K, dt, dt) (None if not given).
        """
        m = self.manifold
        shape = torch.broadcast_shapes(mu.shape[:-2], self.b.shape[:-1]) + mu.shape[-2:]
        out = mu.expand(shape).clone()
        if self._eu_e.numel():
            out[..., self._eu_e] = (
                torch.einsum("...ij,...kj->...ki", self._A_eu, mu[..., self._eu_e])
                + self.b[..., None, self._eu_e]
            )
        r = self.rot[..., None, :]
        for blk, es in zip(m.blocks, m.embed_slices):
            if isinstance(blk, Quaternion):
                out[..., es] = quat_multiply(r, mu[..., es])
        if Sigma is None:
            return out, None
        A = self.A[..., None, :, :]
        return out, A @ Sigma @ A.transpose(-1, -2)
