"""The bin-sorting cell's ground-truth operator: the decision table of ``docs/bin_sorting.md``.

``next_skill`` is asked only about states that are neither solved nor failed (``CellApplication``
answers those first).
"""

from __future__ import annotations

from gtn_torch.backends.mujoco.apps.bin_sorting.perception import (
    barcode_face,
    corner_of,
    fixture,
    held,
    pick_branch,
    target_of,
)
from gtn_torch.backends.mujoco.apps.poses import to_np
from gtn_torch.state import State


def next_skill(state: State, goal: State) -> tuple[str, str]:
    """The correct next ``(skill, branch)``."""
    box = to_np(state.object_pose("box"))
    if held(state):
        if not state.facts.get("scanned", False):
            return ("flip", "default") if barcode_face(box) == "top" else ("scan", "default")
        return ("drop_bin", "default") if target_of(goal) == "target_bin" else ("sort", "default")
    src = fixture(state, "source_bin")
    corner = corner_of(box, src)
    if corner is not None:
        return ("press_shift", f"corner_{corner}")
    return ("pick_bin", pick_branch(box, src))
