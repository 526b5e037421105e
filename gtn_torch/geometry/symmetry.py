"""Poses of symmetric objects: one canonical orientation among the physically equivalent ones.

An object invariant under the rotations ``G`` of a symmetry group (in its own frame) has the
orientations ``R G_i``, all physically the same. For a cube the canonical one maximises ``trace(R G_i)``
(the smallest angle to the identity), so its frame always has its z axis nearest to world up and its
yaw in about [-45, 45) deg. For the square groups the axis is fixed (``square_prism`` picks its end
first) and the quarter turn about it is the one whose local x axis is nearest world x: for an upright
prism that is the same choice, and for one lying with its axis anywhere but along world x it keeps a
horizontal local x (nearest the identity would turn the frame by 90 deg once the axis passes 45 deg
from world y). Skill models (frames) and features (relative poses) both use this.
"""

from __future__ import annotations

import functools
import itertools

import torch

from gtn_torch.errors import GtnInputError
from gtn_torch.geometry.quaternion import (
    matrix_to_quat,
    quat_canonical,
    quat_conjugate,
    quat_multiply,
    quat_to_matrix,
)

#: Supported groups: the 24 rotations of a cube, the 4 quarter turns about the local z axis, and the 8
#: rotations of a square prism (those and the half turns that swap its ends).
SYMMETRY_GROUPS = ("cube", "square_z", "square_prism")
#: A square prism's two ends are told apart by this world direction (its canonical z axis has a positive
#: component along it): up for a standing prism, +y for one lying along y. Closest-to-identity cannot
#: choose here, since a prism lying along y is as close to the identity end-for-end.
PRISM_END_DIRECTION = (0.0, 0.9578, 0.2873)  # (0, 1, 0.3) normalised


@functools.cache
def symmetry_rotations(group: str) -> torch.Tensor:
    """(G, 3, 3) the proper rotations of ``group`` (computed once per group)."""
    if group in ("square_z", "square_prism"):
        c = [(1, 0), (0, 1), (-1, 0), (0, -1)]
        quarter = torch.tensor([[[a, -b, 0], [b, a, 0], [0, 0, 1]] for a, b in c], dtype=torch.float64)
        if group == "square_z":
            return quarter
        half_x = torch.diag(torch.tensor([1.0, -1.0, -1.0], dtype=torch.float64))
        return torch.cat([quarter, quarter @ half_x])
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


def canonical_symmetric_pose(pose: torch.Tensor, group: str, reference: torch.Tensor | None = None) -> torch.Tensor:
    """(..., 7) the same positions with the canonical orientation of ``group`` (``w >= 0``).

    Runs on every decision (features), so the group's matrices and quaternions are cached.
    ``square_prism``: first the end whose z axis points along :data:`PRISM_END_DIRECTION`, then the
    ``square_z`` canonical turn about that axis (local x nearest world x, module docstring).

    ``reference`` (..., 4), optional: a frame's orientation (wxyz) that takes the world axes' place, so the
    equivalent orientation nearest *that frame's* axes is chosen (``q_ref ⊗ canonical(q_ref^* ⊗ q)``): a
    square cap's turn relative to the peg it goes onto is then within +-45 deg, the short way round.
    """
    if reference is not None:
        q_ref = reference / reference.norm(dim=-1, keepdim=True)
        local = torch.cat([pose[..., :3], quat_multiply(quat_conjugate(q_ref), pose[..., 3:])], -1)
        q = quat_multiply(q_ref, canonical_symmetric_pose(local, group)[..., 3:])
        return torch.cat([pose[..., :3], quat_canonical(q)], -1)
    if group == "square_prism":
        z = quat_to_matrix(pose[..., 3:])[..., :, 2]
        toward = (z * torch.tensor(PRISM_END_DIRECTION, dtype=pose.dtype)).sum(-1, keepdim=True)
        half_x = torch.tensor([0.0, 1.0, 0.0, 0.0], dtype=pose.dtype).expand_as(pose[..., 3:])
        q = torch.where(toward < 0, quat_multiply(pose[..., 3:], half_x), pose[..., 3:])
        return canonical_symmetric_pose(torch.cat([pose[..., :3], q], -1), "square_z")
    Gt, qG = _group_tables(group)
    if group == "square_z":
        # world-x component of each quarter turn's local x axis: (a, b) . (R_00, R_01), (a, b) = G_i[:, 0]
        R0 = quat_to_matrix(pose[..., 3:])[..., 0, :2]  # (..., 2)
        best = (R0[..., None, :] * Gt[:, 0, :2]).sum(-1).argmax(-1)
        return torch.cat([pose[..., :3], quat_canonical(quat_multiply(pose[..., 3:], qG[best]))], -1)
    R = quat_to_matrix(pose[..., 3:])  # (..., 3, 3)
    best = (R[..., None, :, :] * Gt).sum((-1, -2)).argmax(-1)  # trace(R G_i) = sum(R * G_i^T)
    return torch.cat([pose[..., :3], quat_canonical(quat_multiply(pose[..., 3:], qG[best]))], -1)
