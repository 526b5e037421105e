"""Batched, differentiable forward kinematics of the Panda's tool site in torch.

Built with pytorch_kinematics from the same MJCF the simulator compiles (``scene.robot_xml(tool)``),
so torch and MuJoCo agree to rounding error. pytorch_kinematics 0.10 keys its joint-type map by
MuJoCo enum members, which MuJoCo 4 no longer hashes like the ints it returns from
``m.joint(i).type[0]``; ``_patch_joint_type_map`` re-keys it with ``int(k)`` (idempotent).
"""

from __future__ import annotations

from typing import Literal

import pytorch_kinematics as pk
import pytorch_kinematics.mjcf as pk_mjcf
import torch
from pytorch_kinematics.transforms import matrix_to_quaternion

from gtn_torch.backends.mujoco.scene import ARM_JOINTS, EE_SITE, robot_xml
from gtn_torch.errors import GtnInputError


def _patch_joint_type_map() -> None:
    jmap = pk_mjcf.JOINT_TYPE_MAP
    rekeyed = {int(k): v for k, v in jmap.items()}
    jmap.clear()  # the enum keys compare equal to the ints, so they must go before the ints go in
    jmap.update(rekeyed)


class PandaKinematics:
    """Forward kinematics and Jacobian of ``EE_SITE`` as a function of the 7 arm joints.

    Args:
        tool: "suction" or "gripper" (the tool fixes the site's offset from the flange).
        dtype, device: of every returned tensor.
    """

    def __init__(
        self,
        tool: Literal["suction", "gripper"] = "suction",
        dtype: torch.dtype = torch.float64,
        device: str | torch.device = "cpu",
    ) -> None:
        _patch_joint_type_map()
        chain = pk.build_chain_from_mjcf(robot_xml(tool))
        self.chain = pk.SerialChain(chain, EE_SITE).to(dtype=dtype, device=device)
        names = tuple(self.chain.get_joint_parameter_names())
        if names != ARM_JOINTS:
            raise RuntimeError(f"PandaKinematics: unexpected joint order {names}")
        self.tool = tool
        self.dtype = dtype
        self.device = torch.device(device)

    @property
    def joint_names(self) -> tuple[str, ...]:
        return ARM_JOINTS

    def _check(self, q: torch.Tensor) -> tuple[torch.Tensor, tuple[int, ...]]:
        q = torch.as_tensor(q, dtype=self.dtype, device=self.device)
        if q.ndim == 0 or q.shape[-1] != 7:
            raise GtnInputError(
                f"PandaKinematics: expected joint angles of shape (..., 7), got {tuple(q.shape)}"
            )
        batch = tuple(q.shape[:-1])
        return q.reshape(-1, 7), batch

    def forward_matrix(self, q: torch.Tensor) -> torch.Tensor:
        """q: (..., 7) joint angles (rad) -> (..., 4, 4) world-from-site homogeneous transforms."""
        flat, batch = self._check(q)
        mat = self.chain.forward_kinematics(flat).get_matrix()
        return mat.reshape(*batch, 4, 4)

    def forward(self, q: torch.Tensor) -> torch.Tensor:
        """q: (..., 7) -> (..., 7) site pose ``[x, y, z, qw, qx, qy, qz]`` with ``qw >= 0``."""
        mat = self.forward_matrix(q)
        quat = matrix_to_quaternion(mat[..., :3, :3])
        quat = torch.where(quat[..., :1] < 0, -quat, quat)
        return torch.cat([mat[..., :3, 3], quat], dim=-1)

    def jacobian(self, q: torch.Tensor) -> torch.Tensor:
        """q: (..., 7) -> (..., 6, 7) geometric Jacobian ``[linear; angular]`` in the world frame."""
        flat, batch = self._check(q)
        jac = self.chain.jacobian(flat)
        return jac.reshape(*batch, 6, 7)
