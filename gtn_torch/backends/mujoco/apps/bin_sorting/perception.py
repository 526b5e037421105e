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
    SCAN_ZONE_HALF,
    SCAN_ZONE_LOCAL,
    SORT_HALF,
    SRC_HALF,
    TGT_HALF,
    TGT_WALL_H,
    WALL_NEAR,
)
from gtn_torch.backends.mujoco.apps.fixtures import fixture_yaw, to_local
from gtn_torch.backends.mujoco.apps.poses import axis_world, rot, to_np, wrap
from gtn_torch.state import State

#: the facts ``perceive`` reports, for feature encoders.
FACT_SCHEMA: dict[str, Any] = {
    "barcode_face": ["top", "bottom", "side"],
    "scanned": "bool",
    "product": ["A", "B", "unknown"],
}


def fixture(state: State, name: str) -> np.ndarray:
    """The (7,) world pose of fixture ``name`` in ``state`` (every state of a problem carries them)."""
    return to_np(state.object_pose(name))


def barcode_face(box_pose: np.ndarray) -> str:
    """ "top", "bottom" or "side": where the barcode (local +z face) points in the world."""
    nz = axis_world(box_pose[3:], 2)[2]
    return "top" if nz > 0.7 else ("bottom" if nz < -0.7 else "side")


def wall_distances(box_pose: np.ndarray, src: np.ndarray) -> dict[str, float]:
    """Distance (m) of the box centre to each inner wall face of the source bin ``src`` (7,), walls named
    in the bin's frame."""
    u, w, _ = to_local(src, box_pose[:3])
    return {"xp": SRC_HALF - u, "xn": SRC_HALF + u, "yp": SRC_HALF - w, "yn": SRC_HALF + w}


def in_source_bin(p: np.ndarray, src: np.ndarray) -> bool:
    """Whether the point ``p`` (3,) is inside the source bin ``src`` (7,), below 8 cm above its floor."""
    u, w, h = to_local(src, p[:3])
    return bool(abs(u) < SRC_HALF and abs(w) < SRC_HALF and 0.0 < h < 0.08)


def corner_of(box_pose: np.ndarray, src: np.ndarray) -> str | None:
    """The corner ("pp", "pn", "np", "nn", signs in the bin's frame) the box sits in, or None."""
    d = wall_distances(box_pose, src)
    sx = "p" if d["xp"] < WALL_NEAR else ("n" if d["xn"] < WALL_NEAR else None)
    sy = "p" if d["yp"] < WALL_NEAR else ("n" if d["yn"] < WALL_NEAR else None)
    return sx + sy if sx and sy else None


def pick_branch(box_pose: np.ndarray, src: np.ndarray) -> str:
    """ "centre" or "wall_<xp|xn|yp|yn>" (the nearest wall of the bin ``src`` closer than WALL_NEAR)."""
    d = wall_distances(box_pose, src)
    wall = min(d, key=d.get)
    return f"wall_{wall}" if d[wall] < WALL_NEAR else "centre"


def box_flat(box_pose: np.ndarray, tol: float = math.radians(10)) -> bool:
    """Whether a face of the box is within ``tol`` of horizontal."""
    r = rot(box_pose[3:])
    return bool(max(abs(r.apply(np.eye(3)[i])[2]) for i in range(3)) > math.cos(tol))


def box_square_yaw(box_pose: np.ndarray, frame: np.ndarray | None = None) -> float:
    """Yaw (rad) of a flat box modulo 90 deg in [-45, 45): heading of its most horizontal local axis,
    relative to the heading of ``frame`` (7,) (a fixture, e.g. the sort area: "square to the rows"), or
    to the world's x axis when None."""
    r = rot(box_pose[3:])
    axes = [r.apply(np.eye(3)[i]) for i in range(3)]
    a = min(axes, key=lambda v: abs(v[2]))
    ref = 0.0 if frame is None else fixture_yaw(frame)
    return wrap(math.atan2(a[1], a[0]) - ref, math.pi / 2)


def in_target_bin(p: np.ndarray, tgt: np.ndarray) -> bool:
    """Whether the point ``p`` (3,) is inside the target bin ``tgt`` (7,), between its floor and rim."""
    u, w, h = to_local(tgt, p[:3])
    return bool(abs(u) < TGT_HALF and abs(w) < TGT_HALF and 0.0 < h < TGT_WALL_H)


def on_sort_table(p: np.ndarray, sort: np.ndarray) -> bool:
    """Whether the box centre ``p`` (3,) rests on the sorting table ``sort`` (7,) (inside its top, within
    1 cm of resting height)."""
    q = to_local(sort, p[:3])
    return bool(np.all(np.abs(q[:2]) < SORT_HALF) and abs(q[2] - BOX_HALF) < 0.01)


def in_scan_zone(p: np.ndarray, scanner: np.ndarray) -> bool:
    """Whether the point ``p`` (3,) is inside the read zone of the scanner ``scanner`` (7,) (a cube in the
    scanner's frame, turning with it)."""
    return bool(np.all(np.abs(to_local(scanner, p[:3]) - SCAN_ZONE_LOCAL) < SCAN_ZONE_HALF))


def held(state: State) -> bool:
    """Suction on and the box centre within 5 cm of the cup."""
    box = to_np(state.object_pose("box"))
    return bool(state.gripper > 0.5 and np.linalg.norm(box[:3] - to_np(state.ee_pose)[:3]) < 0.05)


def target_of(goal: State) -> str:
    """ "target_bin" or "sort_area": where the goal puts the box."""
    box = to_np(goal.object_pose("box"))[:3] + [0, 0, 0.001]
    return "target_bin" if in_target_bin(box, fixture(goal, "target_bin")) else "sort_area"


def perceive(state: State, memory: dict, instance: TaskInstance | None) -> dict[str, Any]:
    """Facts ``barcode_face``, ``scanned`` (latched once the scanner read the barcode) and ``product``."""
    box = to_np(state.object_pose("box"))
    face = barcode_face(box)
    if held(state) and in_scan_zone(box[:3], fixture(state, "scanner")) and face != "top":
        memory["scanned"] = True
    scanned = bool(memory.get("scanned", False))
    product = "unknown"
    if scanned and instance is not None:
        product = str(instance.info.get("product", "unknown"))
    return {"barcode_face": face, "scanned": scanned, "product": product}
