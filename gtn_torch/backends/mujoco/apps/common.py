"""Shared pieces of the MuJoCo cells under their former import path.

They now live in ``poses`` (pose maths, ``state_from``), ``scripting`` (waypoints, min-jerk sampling,
the demonstrator's variation), ``mjcf`` (geom snippets) and ``base`` (``CellBackend``,
``CellApplication``); this module re-exports them so existing imports keep working.
"""

from __future__ import annotations

from gtn_torch.backends.mujoco.apps.base import CellApplication, CellBackend
from gtn_torch.backends.mujoco.apps.mjcf import box_geom, open_box_geoms
from gtn_torch.backends.mujoco.apps.poses import (
    HOME_TOOL,
    axis_world,
    compose,
    inverse,
    pose,
    quat,
    relative,
    rot,
    state_from,
    to_np,
    tool_down,
    wrap,
    yaw_of,
)
from gtn_torch.backends.mujoco.apps.scripting import Variation, Waypoint, min_jerk, waypoints_to_reference

__all__ = [
    "HOME_TOOL", "CellApplication", "CellBackend", "Variation", "Waypoint", "axis_world", "box_geom", "compose",
    "inverse", "min_jerk", "open_box_geoms", "pose", "quat", "relative", "rot", "state_from", "to_np", "tool_down",
    "waypoints_to_reference", "wrap", "yaw_of",
]
