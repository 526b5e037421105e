"""Poses of symmetric objects: one canonical orientation among the physically equivalent ones.

An object invariant under the rotations ``G`` of a symmetry group (in its own frame) has the
orientations ``R G_i``, all physically the same. The canonical one maximises ``trace(R G_i)`` (the
smallest angle to the identity), so e.g. a cube's frame always has its z axis nearest to world up and
its yaw in about [-45, 45) deg. Skill models (frames) and features (relative poses) both use this.
"""

from __future__ import annotations

import functools
import itertools

import torch

from gtn_torch.errors import GtnInputError
from gtn_torch.geometry.quaternion import matrix_to_quat, quat_canonical, quat_multiply, quat_to_matrix

#: Supported groups: the 24 rotations of a cube, and the 4 quarter turns about the local z axis.
SYMMETRY_GROUPS = ("cube", "square_z")


@functools.cache
def symmetry_rotations(group: str) -> torch.Tensor:
    """(G, 3, 3) the proper rotations of ``group`` (computed once per group)."""
    if group == "square_z":
        c = [(1, 0), (0, 1), (-1, 0), (0, -1)]
        return torch.tensor([[[a, -b, 0], [b, a, 0], [0, 0, 1]] for a, b in c], dtype=torch.float64)
    if group != "cube":
        raise GtnInputError(f"symmetry group: expected one of {list(SYMMETRY_GROUPS)}, got {group!r}")
    mats = []  # every signed permutation matrix with determinant +1
    for perm in itertools.permutations(range(3)):
        for signs in itertools.product((1.0, -1.0), repeat=3):
            M = torch.zeros(3, 3, dtype=torch.float64)
            for i, j in enumerate(perm):
                M[i, j] = signs[i]
            if torch.linalg.det(M) > 0:
                mats.append(M)
    return torch.stack(mats)


@functools.cache
def _group_tables(group: str) -> tuple[torch.Tensor, torch.Tensor]:
    G = symmetry_rotations(group)
    return G.transpose(-1, -2).contiguous(), matrix_to_quat(G)


def canonical_symmetric_pose(pose: torch.Tensor, group: str) -> torch.Tensor:
    """(..., 7) the same positions with the canonical orientation of ``group`` (``w >= 0``).

    Runs on every decision (features), so the group's matrices and quaternions are cached.
    """
    Gt, qG = _group_tables(group)
    R = quat_to_matrix(pose[..., 3:])  # (..., 3, 3)
    best = (R[..., None, :, :] * Gt).sum((-1, -2)).argmax(-1)  # trace(R G_i) = sum(R * G_i^T)
    return torch.cat([pose[..., :3], quat_canonical(quat_multiply(pose[..., 3:], qG[best]))], -1)
