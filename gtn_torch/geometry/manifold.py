"""Product manifolds of Euclidean and unit-quaternion blocks, as used by the skill models.

A point lives in the *embedding* (``(..., embed_dim)``, quaternions as 4 numbers); a tangent vector
in the *tangent space* (``(..., tangent_dim)``, 3 numbers per quaternion). Block order is the same
in both. Quaternion blocks use the body convention ``Log_mu(q) = log(mu^* ⊗ q)``; Euclidean blocks
``Log_mu(x) = x - mu``.

``robot_pose_manifold()`` is the layout of ``State.robot_vector()``:
embedding ``[x, y, z, qw, qx, qy, qz, gripper]`` (8), tangent ``[px, py, pz, rx, ry, rz, gripper]`` (7).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import torch

from gtn_torch.errors import GtnInputError
from gtn_torch.geometry.quaternion import (
    UNIT_TOL,
    quat_canonical,
    quat_exp_map,
    quat_karcher_mean,
    quat_log_map,
    quat_normalize,
    so3_right_jacobian_inv,
)

__all__ = ["Euclidean", "Quaternion", "Manifold", "robot_pose_manifold", "euclidean"]


@dataclasses.dataclass(frozen=True)
class Euclidean:
    """R^n block. ``position=True`` (n must be 3) marks a position that pose frames rotate and translate."""

    n: int
    position: bool = False
    name: str = ""

    def __post_init__(self) -> None:
        if int(self.n) < 1:
            raise GtnInputError(f"Euclidean block: n must be >= 1, got {self.n}")
        if self.position and self.n != 3:
            raise GtnInputError(f"Euclidean block: a position block must have n = 3, got {self.n}")

    @property
    def embed_dim(self) -> int:
        return int(self.n)

    @property
    def tangent_dim(self) -> int:
        return int(self.n)

    def describe(self) -> dict:
        return {"type": "euclidean", "n": int(self.n), "position": bool(self.position), "name": self.name}


@dataclasses.dataclass(frozen=True)
class Quaternion:
    """Unit quaternion block (S^3 as rotations): embedding 4 (wxyz), tangent 3 (rotation vector)."""

    name: str = ""

    @property
    def embed_dim(self) -> int:
        return 4

    @property
    def tangent_dim(self) -> int:
        return 3

    def describe(self) -> dict:
        return {"type": "quaternion", "name": self.name}


Block = Euclidean | Quaternion


class Manifold:
    """An ordered product of blocks.

    Attributes:
        blocks: the blocks in order.
        embed_dim / tangent_dim: total sizes.
        embed_slices / tangent_slices: per-block slices into the embedding / tangent vectors.
    """

    def __init__(self, blocks: Sequence[Block]):
        blocks = tuple(blocks)
        if not blocks:
            raise GtnInputError("Manifold: needs at least one block")
        for b in blocks:
            if not isinstance(b, Euclidean | Quaternion):
                raise GtnInputError(f"Manifold: blocks must be Euclidean or Quaternion, got {b!r}")
        self.blocks = blocks
        self.embed_slices: list[slice] = []
        self.tangent_slices: list[slice] = []
        e = t = 0
        for b in blocks:
            self.embed_slices.append(slice(e, e + b.embed_dim))
            self.tangent_slices.append(slice(t, t + b.tangent_dim))
            e += b.embed_dim
            t += b.tangent_dim
        self.embed_dim = e
        self.tangent_dim = t
        self.is_euclidean = all(isinstance(b, Euclidean) for b in blocks)

    # ----------------------------------------------------------------------------------------- basics
    def __eq__(self, other) -> bool:
        return isinstance(other, Manifold) and self.blocks == other.blocks

    def __hash__(self) -> int:
        return hash(self.blocks)

    def __repr__(self) -> str:
        return f"Manifold({list(self.blocks)!r})"

    def describe(self) -> list[dict]:
        """JSON-serialisable description (inverse of :meth:`from_description`)."""
        return [b.describe() for b in self.blocks]

    @classmethod
    def from_description(cls, desc) -> Manifold:
        """Rebuild from :meth:`describe` output; raises GtnInputError on anything malformed."""
        if not isinstance(desc, list | tuple) or not desc:
            raise GtnInputError(f"manifold description must be a non-empty list of blocks, got {desc!r}")
        blocks: list[Block] = []
        for i, d in enumerate(desc):
            if not isinstance(d, dict) or "type" not in d:
                raise GtnInputError(f"manifold block {i}: expected a dict with a 'type', got {d!r}")
            if d["type"] == "euclidean":
                if not isinstance(d.get("n"), int):
                    raise GtnInputError(
                        f"manifold block {i}: euclidean block needs an integer 'n', got {d!r}"
                    )
                blocks.append(Euclidean(d["n"], bool(d.get("position", False)), str(d.get("name", ""))))
            elif d["type"] == "quaternion":
                blocks.append(Quaternion(str(d.get("name", ""))))
            else:
                raise GtnInputError(f"manifold block {i}: unknown type {d['type']!r}")
        return cls(blocks)

    def quaternion_blocks(self) -> list[int]:
        return [i for i, b in enumerate(self.blocks) if isinstance(b, Quaternion)]

    def position_blocks(self) -> list[int]:
        return [i for i, b in enumerate(self.blocks) if isinstance(b, Euclidean) and b.position]

    # ------------------------------------------------------------------------------------ validation
    def validate(self, x, name: str = "x", tol: float = UNIT_TOL) -> torch.Tensor:
        """Check (..., embed_dim), finite, unit quaternion blocks; returns float64 with quaternions
        renormalised.
        """
        x = torch.as_tensor(x, dtype=torch.float64)
        if x.ndim == 0 or x.shape[-1] != self.embed_dim:
            raise GtnInputError(
                f"{name}: expected shape (..., {self.embed_dim}) for manifold {self.describe()}, "
                f"got {tuple(x.shape)}"
            )
        if not torch.isfinite(x).all():
            raise GtnInputError(f"{name}: has non-finite entries (NaN or inf)")
        if self.is_euclidean:
            return x
        parts = []
        for i, (b, s) in enumerate(zip(self.blocks, self.embed_slices)):
            if isinstance(b, Quaternion):
                parts.append(quat_normalize(x[..., s], name=f"{name} (quaternion block {i})", tol=tol))
            else:
                parts.append(x[..., s])
        return torch.cat(parts, -1)

    def canonical(self, x: torch.Tensor) -> torch.Tensor:
        """Quaternion blocks with w >= 0; x: (..., embed_dim) -> (..., embed_dim)."""
        if self.is_euclidean:
            return x
        return self._per_block(
            x, lambda b, s: quat_canonical(x[..., s]) if isinstance(b, Quaternion) else x[..., s]
        )

    def _per_block(self, x, fn) -> torch.Tensor:
        return torch.cat([fn(b, s) for b, s in zip(self.blocks, self.embed_slices)], -1)

    # ---------------------------------------------------------------------------------------- maps
    def log(self, base: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
        """``Log_base(x)``; base, x: (..., embed_dim) broadcastable -> (..., tangent_dim)."""
        if self.is_euclidean:
            return x - base
        parts = []
        for b, s in zip(self.blocks, self.embed_slices):
            if isinstance(b, Quaternion):
                parts.append(quat_log_map(base[..., s], x[..., s]))
            else:
                parts.append(x[..., s] - base[..., s])
        return torch.cat(parts, -1)

    def exp(self, base: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
        """``Exp_base(v)``; base: (..., embed_dim), v: (..., tangent_dim) -> (..., embed_dim)."""
        if self.is_euclidean:
            return base + v
        parts = []
        for b, s, t in zip(self.blocks, self.embed_slices, self.tangent_slices):
            if isinstance(b, Quaternion):
                q = quat_exp_map(base[..., s], v[..., t])
                parts.append(q / q.norm(dim=-1, keepdim=True))
            else:
                parts.append(base[..., s] + v[..., t])
        return torch.cat(parts, -1)

    def log_with_jacobian(self, base: torch.Tensor, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``u = Log_base(x)`` and ``J = d Log_base(x ⊕ d) / d d`` at d = 0 (body perturbation of x).

        A Gaussian with covariance ``S`` in the tangent space at ``x`` is, to first order, a Gaussian
        with mean ``u`` and covariance ``J S J^T`` in the tangent space at ``base``. ``J`` is the
        identity on Euclidean blocks and the inverse right Jacobian ``J_r^-1(u)`` on quaternion blocks.

        Returns:
            u: (..., tangent_dim); J: (..., tangent_dim, tangent_dim) block diagonal.
        """
        u = self.log(base, x)
        eye = torch.eye(self.tangent_dim, dtype=u.dtype, device=u.device)
        J = eye.expand(u.shape[:-1] + (self.tangent_dim, self.tangent_dim)).clone()
        for b, t in zip(self.blocks, self.tangent_slices):
            if isinstance(b, Quaternion):
                J[..., t, t] = so3_right_jacobian_inv(u[..., t])
        return u, J

    def mean(
        self,
        x: torch.Tensor,
        weights: torch.Tensor | None = None,
        init: torch.Tensor | None = None,
        max_iter: int = 50,
        tol: float = 1e-12,
    ) -> torch.Tensor:
        """Weighted Fréchet mean: weighted average per Euclidean block, Karcher mean per quaternion block.

        Args:
            x: (..., N, embed_dim) points.
            weights: (..., N) non-negative, or None for uniform.
            init: (..., embed_dim) warm start for the quaternion blocks (e.g. the previous mean), or None.
            max_iter / tol: Karcher iteration controls.

        Returns:
            (..., embed_dim).
        """
        if weights is None:
            weights = torch.ones(x.shape[:-1], dtype=x.dtype, device=x.device)
        wn = weights / weights.sum(-1, keepdim=True).clamp_min(torch.finfo(x.dtype).tiny)
        parts = []
        for b, s in zip(self.blocks, self.embed_slices):
            if isinstance(b, Quaternion):
                parts.append(
                    quat_karcher_mean(
                        x[..., s], wn, init=None if init is None else init[..., s], max_iter=max_iter, tol=tol
                    )
                )
            else:
                parts.append((wn[..., None] * x[..., s]).sum(-2))
        return torch.cat(parts, -1)


def robot_pose_manifold() -> Manifold:
    """[Euclidean(3) position, Quaternion orientation, Euclidean(1) gripper]:
    ``State.robot_vector()`` layout.
    """
    return Manifold(
        [
            Euclidean(3, position=True, name="position"),
            Quaternion(name="orientation"),
            Euclidean(1, name="gripper"),
        ]
    )


def euclidean(n: int, position: bool = False) -> Manifold:
    """R^n as a one-block manifold (``position=True`` for a 3-D position that pose frames act on)."""
    return Manifold([Euclidean(int(n), position=position)])
