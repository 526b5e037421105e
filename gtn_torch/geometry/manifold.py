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
        self._lin = None  # gather table of _log_linear, built on first use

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

    def log_points_t(self, base: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
        """``Log_{base_k}(x_t)`` of T points under K bases, tangent-major: base (..., K, E), x (..., T, E)
        (batch dims broadcastable) -> (..., K, tangent_dim, T), i.e. ``log(base[..., :, None, :],
        x[..., None, :, :]).transpose(-1, -2)``.

        The layout EM wants: per (base, tangent coordinate) a contiguous row over time, so weighted sums
        over time, ``L^-1 u`` and ``u w u^T`` are plain batched matmuls. Every block's map is linear in ``x``
        (``x - b`` on Euclidean blocks, ``L(b^*) q`` on quaternion blocks), so one matmul with the K bases'
        maps stacked does all blocks; only the quaternion log of the relative rotations remains, in place.
        """
        if self.is_euclidean:
            return x.transpose(-1, -2)[..., None, :, :] - base[..., :, :, None]
        M, c, quats = self._log_linear(base)  # (..., K, D', E), (..., K, D')
        K, Dq = base.shape[-2], M.shape[-2]
        rel = torch.matmul(M.flatten(-3, -2), x.transpose(-1, -2))  # (..., K * D', T)
        rel = rel.view(rel.shape[:-2] + (K, Dq, rel.shape[-1])).add_(c[..., None])
        for t, w_col in quats:
            v = rel[..., t, :]  # (..., K, 3, T)
            w = rel[..., w_col, :]
            n = (v * v).sum(-2).sqrt_()
            scale = torch.atan2(n, w.abs()).div_(n.clamp_min_(1e-300)).mul_(2.0)
            v.mul_(torch.copysign(scale, w)[..., None, :])
        return rel[..., : self.tangent_dim, :]

    def _log_linear(self, base: torch.Tensor):
        """(M (..., D', E), c (..., D'), [(tangent slice, w column)]), D' = tangent_dim + n_quat, with
        ``M x + c`` holding the Euclidean differences ``x - b`` and, per quaternion block, the vector part
        of ``b^* ⊗ q`` in its tangent slice and its scalar part in an extra column after the D tangent
        columns. Built by one gather from ``[b, 1]`` with a fixed index and sign table (3 ops)."""
        if self._lin is None:
            self._lin = self._log_linear_table()
        idx, sign, quats = self._lin
        aug = torch.cat([base, base.new_ones(base.shape[:-1] + (1,))], -1)
        flat = aug[..., idx.to(base.device)] * sign.to(base.device, base.dtype)
        Dq, E = self.tangent_dim + len(quats), self.embed_dim
        return flat[..., : Dq * E].unflatten(-1, (Dq, E)), flat[..., Dq * E :], quats

    def _log_linear_table(self):
        D, E = self.tangent_dim, self.embed_dim
        quats = []
        Dq = D + len(self.quaternion_blocks())
        idx = torch.zeros(Dq * E + Dq, dtype=torch.long)
        sign = torch.zeros(Dq * E + Dq, dtype=torch.float64)
        one = E  # index of the constant 1 in [b, 1]
        j = D
        for b, s, t in zip(self.blocks, self.embed_slices, self.tangent_slices):
            if isinstance(b, Quaternion):
                # Rows (r_x, r_y, r_z, r_w) of L(b^*) over inputs (qw, qx, qy, qz), as (index, sign) of b.
                rows = [((1, 0, 3, 2), (-1, 1, 1, -1)), ((2, 3, 0, 1), (-1, -1, 1, 1)),
                        ((3, 2, 1, 0), (-1, 1, -1, 1)), ((0, 1, 2, 3), (1, 1, 1, 1))]
                outs = [t.start, t.start + 1, t.start + 2, j]
                for out, (ii, ss) in zip(outs, rows):
                    for col in range(4):
                        idx[out * E + s.start + col] = s.start + ii[col]
                        sign[out * E + s.start + col] = ss[col]
                quats.append((t, j))
                j += 1
            else:
                for i in range(b.embed_dim):
                    idx[(t.start + i) * E + s.start + i] = one
                    sign[(t.start + i) * E + s.start + i] = 1.0
                    idx[Dq * E + t.start + i] = s.start + i
                    sign[Dq * E + t.start + i] = -1.0
        return idx, sign, quats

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
