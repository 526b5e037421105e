"""MJCF snippets the cells' scenes are built from (plain strings, merged by ``backends.mujoco.scene``)."""

from __future__ import annotations

from collections.abc import Sequence


def box_geom(name: str, pos: Sequence[float], size: Sequence[float], rgba: str, extra: str = "") -> str:
    """One MJCF box geom."""
    p = " ".join(f"{v:.5g}" for v in pos)
    s = " ".join(f"{v:.5g}" for v in size)
    return f'<geom name="{name}" type="box" pos="{p}" size="{s}" rgba="{rgba}" {extra}/>'


def open_box_geoms(
    prefix: str,
    inner_half: tuple[float, float],
    wall: float,
    height: float,
    floor: float,
    rgba: str,
    extra: str = "",
) -> str:
    """Geoms of an open box (bin, pallet) in its body frame: a floor plate whose top is at z = 0 and four
    walls of ``height`` above it; ``inner_half`` = (hx, hy) of the inside."""
    hx, hy = inner_half
    parts = [box_geom(f"{prefix}_floor", (0, 0, -floor / 2), (hx + wall, hy + wall, floor / 2), rgba, extra)]
    zc = height / 2
    parts.append(
        box_geom(f"{prefix}_wall_xp", (hx + wall / 2, 0, zc), (wall / 2, hy + wall, height / 2), rgba, extra)
    )
    parts.append(
        box_geom(f"{prefix}_wall_xn", (-hx - wall / 2, 0, zc), (wall / 2, hy + wall, height / 2), rgba, extra)
    )
    parts.append(
        box_geom(f"{prefix}_wall_yp", (0, hy + wall / 2, zc), (hx, wall / 2, height / 2), rgba, extra)
    )
    parts.append(
        box_geom(f"{prefix}_wall_yn", (0, -hy - wall / 2, zc), (hx, wall / 2, height / 2), rgba, extra)
    )
    return "\n".join(parts)
