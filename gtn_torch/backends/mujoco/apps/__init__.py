"""The paper's two applications on the MuJoCo Panda: ``Assembly`` (gripper) and ``BinSorting`` (suction).

Each cell is a package (``assembly/``, ``bin_sorting/``) with one concern per module on the shared
base of ``base.py`` (``CellApplication``, ``CellBackend``); ``poses``, ``scripting`` and ``mjcf`` hold
the maths, waypoint sampling and MJCF snippets both use. ``docs/applications.md`` says how to add a
cell: write its package and list it in ``APPLICATIONS`` below.

Importing this package registers the cells' scenes ("assembly", "bin_sorting") with the scene
registry of ``gtn_torch.backends.mujoco.scene`` (used by the render tool).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from gtn_torch.backends.application import Application, TaskFailedError
from gtn_torch.backends.mujoco.apps.assembly import Assembly
from gtn_torch.backends.mujoco.apps.base import CellApplication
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
    for name, cls in APPLICATIONS.items():
        if issubclass(cls, CellApplication):
            register_scene(name, cls.scene_spec)


_register_scenes()

__all__ = [
    "APPLICATIONS", "Application", "Assembly", "BinSorting", "CellApplication", "TaskFailedError", "make_application",
]
