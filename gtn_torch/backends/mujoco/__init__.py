"""MuJoCo Franka Panda backend: robot + tools (``scene``), operational-space control (``controller``),
the ``Backend`` implementation (``backend``), torch kinematics (``kinematics``) and rendering (``render``).

Import the submodules directly, e.g. ``from gtn_torch.backends.mujoco.scene import (  # noqa: E402
    SceneSpec, build_model``
and ``from gtn_torch.backends.mujoco.backend import MujocoBackend``.

MuJoCo chooses its OpenGL backend when it is first imported: without a display, and unless
``MUJOCO_GL`` is already set, this package sets ``MUJOCO_GL=egl`` (headless, works on the CPU via Mesa)
before importing mujoco, so offscreen rendering works wherever the package was imported first.
"""

import os

if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
    os.environ.setdefault("MUJOCO_GL", "egl")

from gtn_torch.backends.mujoco.scene import EE_SITE, HOME_QPOS, SceneSpec, build_model, ee_site_name  # noqa: E402

__all__ = ["EE_SITE", "HOME_QPOS", "SceneSpec", "build_model", "ee_site_name", "MujocoBackend"]


def __getattr__(name: str):
    # Lazy so that importing the scene API does not import torch-dependent modules.
    if name == "MujocoBackend":
        from gtn_torch.backends.mujoco.backend import MujocoBackend

        return MujocoBackend
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
