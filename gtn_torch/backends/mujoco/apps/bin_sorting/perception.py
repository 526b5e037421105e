"""What the bin-sorting cell sees: where the box is, how the barcode lies, whether it is held, the facts.

Poses are numpy (7,) ``[x, y, z, qw, qx, qy, qz]``; functions of a ``State`` convert at the boundary.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from gtn_torch.backends.base import TaskInstance
from gtn_torch.backends.mujoco.apps.bin_sorting.scene import (
    BOX_HALF,
    SCAN_ZONE,
    SCAN_ZONE_HALF,
    SORT_HALF,
    SORT_POS,
    SRC_HALF,
    SRC_POS,
    TGT_HALF,
    TGT_POS,
    TGT_WALL_H,
    WALL_NEAR,
)
from gtn_torch.backends.mujoco.apps.poses import axis_world, rot, to_np, wrap
from gtn_torch.state import State

#: the facts ``perceive`` reports, for feature encoders.
FACT_SCHEMA: dict[str, Any] = {
    "barcode_face": ["top", "bottom", "side"],
    "scanned": "bool",
    "product": ["A", "B", "unknown"],
}


def barcode_face(box_pose: np.ndarray) -> str:
    """ "top", "bottom" or "side": where the barcode (local +z face) points in the world."""
    nz = axis_world(box_pose[3:], 2)[2]
    return "top" if nz > 0.7 else ("bottom" if nz < -0.7 else "side")


def wall_distances(box_pose: np.ndarray) -> dict[str, float]:
    """Distance (m) of the box centre to each inner wall face of the source bin."""
    u, w = box_pose[0] - SRC_POS[0], box_pose[1] - SRC_POS[1]
    return {"xp": SRC_HALF - u, "xn": SRC_HALF + u, "yp": SRC_HALF - w, "yn": SRC_HALF + w}


def in_source_bin(p: np.ndarray) -> bool:
    """Whether the point ``p`` (3,) is inside the source bin, below 8 cm above its floor."""
    return bool(
        abs(p[0] - SRC_POS[0]) < SRC_HALF
        and abs(p[1] - SRC_POS[1]) < SRC_HALF
        and SRC_POS[2] < p[2] < SRC_POS[2] + 0.08
    )


def corner_of(box_pose: np.ndarray) -> str | None:
    """The corner ("pp", "pn", "np", "nn") the box sits in, or None."""
    d = wall_distances(box_pose)
    sx = "p" if d["xp"] < WALL_NEAR else ("n" if d["xn"] < WALL_NEAR else None)
    sy = "p" if d["yp"] < WALL_NEAR else ("n" if d["yn"] < WALL_NEAR else None)
    return sx + sy if sx and sy else None


def pick_branch(box_pose: np.ndarray) -> str:
    """ "centre" or "wall_<xp|xn|yp|yn>" (the nearest wall closer than WALL_NEAR)."""
    d = wall_distances(box_pose)
    wall = min(d, key=d.get)
    return f"wall_{wall}" if d[wall] < WALL_NEAR else "centre"


def box_flat(box_pose: np.ndarray, tol: float = math.radians(10)) -> bool:
    """Whether a face of the box is within ``tol`` of horizontal."""
    r = rot(box_pose[3:])
    return bool(max(abs(r.apply(np.eye(3)[i])[2]) for i in range(3)) > math.cos(tol))


def box_square_yaw(box_pose: np.ndarray) -> float:
    """Yaw (rad) of a flat box modulo 90 deg in [-45, 45): heading of its most horizontal local axis."""
    r = rot(box_pose[3:])
    axes = [r.apply(np.eye(3)[i]) for i in range(3)]
    a = min(axes, key=lambda v: abs(v[2]))
    return wrap(math.atan2(a[1], a[0]), math.pi / 2)


def in_target_bin(p: np.ndarray) -> bool:
    """Whether the point ``p`` (3,) is inside the target bin, between its floor and rim."""
    return bool(
        abs(p[0] - TGT_POS[0]) < TGT_HALF
        and abs(p[1] - TGT_POS[1]) < TGT_HALF
        and TGT_POS[2] < p[2] < TGT_POS[2] + TGT_WALL_H
    )


def on_sort_table(p: np.ndarray) -> bool:
    """Whether the box centre ``p`` (3,) rests on the sorting table (within 1 cm of resting height)."""
    return bool(
        np.all(np.abs(p[:2] - SORT_POS[:2]) < SORT_HALF) and abs(p[2] - (SORT_POS[2] + BOX_HALF)) < 0.01
    )


def in_scan_zone(p: np.ndarray) -> bool:
    """Whether the point ``p`` (3,) is inside the scanner's read zone."""
    return bool(np.all(np.abs(p - SCAN_ZONE) < SCAN_ZONE_HALF))


def held(state: State) -> bool:
    """Suction on and the box centre within 5 cm of the cup."""
    box = to_np(state.object_pose("box"))
    return bool(state.gripper > 0.5 and np.linalg.norm(box[:3] - to_np(state.ee_pose)[:3]) < 0.05)


def target_of(goal: State) -> str:
    """ "target_bin" or "sort_area": where the goal puts the box."""
    return "target_bin" if in_target_bin(to_np(goal.object_pose("box"))[:3] + [0, 0, 0.001]) else "sort_area"


def perceive(state: State, memory: dict, instance: TaskInstance | None) -> dict[str, Any]:
    """Facts ``barcode_face``, ``scanned`` (latched once the scanner read the barcode) and ``product``."""
    box = to_np(state.object_pose("box"))
    face = barcode_face(box)
    if held(state) and in_scan_zone(box[:3]) and face != "top":
        memory["scanned"] = True
    scanned = bool(memory.get("scanned", False))
    product = "unknown"
    if scanned and instance is not None:
        product = str(instance.info.get("product", "unknown"))
    return {"barcode_face": face, "scanned": scanned, "product": product}
