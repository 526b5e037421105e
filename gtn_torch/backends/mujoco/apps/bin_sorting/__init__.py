"""The bin-sorting cell (paper Sec. VI), one concern per module; see ``docs/bin_sorting.md``.

    scene        layout constants, ``fixture_poses()`` (nominal), ``FIXTURE_RANGES``, the world MJCF, ``scene_spec()``
    perception   barcode face, regions in the fixtures' frames (walls, corners, bins, scan zone), flatness,
                 the facts reported (scan latch)
    instances    ``default_params()``, ``ood_params()``, ``validate_params``, ``sample_instance(params, seed)``
    success      ``tolerances()``, ``is_solved``, ``is_failed``, ``effect_reached``
    rules        ``next_skill``: the decision table of the ground-truth operator
    skills       ``skill_specs()`` and the scripted demonstrator's waypoints
    describe     the operator console's words
    app          ``BinSorting``, tying them together on ``CellApplication``

The names below are re-exported for ``from gtn_torch.backends.mujoco.apps.bin_sorting import ...``.
"""

from gtn_torch.backends.mujoco.apps.bin_sorting.app import BinSorting
from gtn_torch.backends.mujoco.apps.bin_sorting.perception import (
    FACT_SCHEMA,
    barcode_face,
    box_flat,
    box_square_yaw,
    corner_of,
    fixture,
    held,
    in_scan_zone,
    in_source_bin,
    in_target_bin,
    on_sort_table,
    pick_branch,
    target_of,
    wall_distances,
)
from gtn_torch.backends.mujoco.apps.bin_sorting.scene import (
    BOX_HALF,
    CORNERS,
    FIXTURE_RANGES,
    FIXTURES,
    FLIP_HALF,
    FLIP_POS,
    HOME_EE,
    HOME_QPOS,
    SCAN_ZONE,
    SCAN_ZONE_HALF,
    SCAN_ZONE_LOCAL,
    SCANNER_POS,
    SLOTS,
    SLOTS_LOCAL,
    SORT_HALF,
    SORT_POS,
    SRC_HALF,
    SRC_POS,
    SRC_WALL_H,
    TGT_HALF,
    TGT_POS,
    TGT_WALL_H,
    TILT,
    WALL_NEAR,
    WALLS,
    Z_SAFE,
    fixture_poses,
    layout_clear,
    scene_spec,
    world_xml,
)
from gtn_torch.backends.mujoco.apps.bin_sorting.skills import skill_specs

__all__ = [
    "BOX_HALF", "CORNERS", "FACT_SCHEMA", "FIXTURES", "FIXTURE_RANGES", "FLIP_HALF", "FLIP_POS", "HOME_EE",
    "HOME_QPOS", "SCANNER_POS", "SCAN_ZONE", "SCAN_ZONE_HALF", "SCAN_ZONE_LOCAL", "SLOTS", "SLOTS_LOCAL", "SORT_HALF",
    "SORT_POS", "SRC_HALF", "SRC_POS", "SRC_WALL_H", "TGT_HALF", "TGT_POS", "TGT_WALL_H", "TILT", "WALLS",
    "WALL_NEAR", "Z_SAFE", "BinSorting", "barcode_face", "box_flat", "box_square_yaw", "corner_of", "fixture",
    "fixture_poses", "held", "in_scan_zone", "in_source_bin", "in_target_bin", "layout_clear", "on_sort_table",
    "pick_branch", "scene_spec", "skill_specs", "target_of", "wall_distances", "world_xml",
]
