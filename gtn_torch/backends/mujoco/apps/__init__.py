"""The paper's two applications on the MuJoCo Panda: ``Assembly`` (gripper) and ``BinSorting`` (suction).

Importing this package registers their scenes ("assembly", "bin_sorting") with the scene registry of
``gtn_torch.backends.mujoco.scene`` (used by the render tool).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from gtn_torch.backends.application import Application, TaskFailedError
from gtn_torch.backends.mujoco.apps import assembly as _assembly
from gtn_torch.backends.mujoco.apps import bin_sorting as _bin_sorting
from gtn_torch.backends.mujoco.apps.assembly import Assembly
from gtn_torch.backends.mujoco.apps.bin_sorting import BinSorting
from gtn_torch.errors import GtnInputError

APPLICATIONS: dict[str, type[Application]] = {"assembly": Assembly, "bin_sorting": BinSorting}


def make_application(name: str, params: Mapping[str, Any] | None = None) -> Application:
    """The application ``name`` ("assembly" or "bin_sorting") with instance-distribution ``params``."""
    try:
        cls = APPLICATIONS[name]
    except KeyError:
        raise GtnInputError(
            f"make_application: unknown application {name!r}; known: {sorted(APPLICATIONS)}"
        ) from None
    return cls(params)


def _register_scenes() -> None:
    try:
        from gtn_torch.backends.mujoco.scene import register_scene
    except ImportError:  # the scene module is optional for the pure logic
        return
    register_scene("assembly", _assembly.scene_spec)
    register_scene("bin_sorting", _bin_sorting.scene_spec)


_register_scenes()

__all__ = ["APPLICATIONS", "Application", "Assembly", "BinSorting", "TaskFailedError", "make_application"]
