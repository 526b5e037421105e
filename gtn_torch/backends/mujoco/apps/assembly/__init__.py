"""The assembly cell (paper Sec. VI), one concern per module; see ``docs/assembly.md``.

    scene        layout constants, ``fixture_poses()`` (nominal), ``FIXTURE_RANGES``, the MJCF, ``scene_spec()``
    perception   cap orientation, platform / boundary tests, grasp kinds, the facts reported
    instances    ``default_params()``, ``ood_params()``, ``validate_params``, ``sample_instance(params, seed)``
    success      ``tolerances()``, ``is_solved``, ``is_failed``, ``effect_reached``
    rules        ``next_skill``: the decision table of the ground-truth operator
    skills       ``skill_specs()`` and the scripted demonstrator's waypoints
    describe     the operator console's words
    app          ``Assembly``, tying them together on ``CellApplication``

The names below are re-exported for ``from gtn_torch.backends.mujoco.apps.assembly import ...``.
"""

from gtn_torch.backends.mujoco.apps.assembly.app import Assembly
from gtn_torch.backends.mujoco.apps.assembly.perception import (
    FACT_SCHEMA,
    at_boundary,
    cap_axis,
    cap_orientation,
    fixture,
    grasp_kind,
    held,
    on_platform,
    opening_side,
    square_yaw,
    square_yaw_on,
    target_of,
)
from gtn_torch.backends.mujoco.apps.assembly.scene import (
    BOUNDARY_LOCAL_Y,
    BOUNDARY_Y,
    CAP_HALF,
    CAP_WALL,
    EDGE_LOCAL_Y,
    EDGE_Y,
    FIXTURE_RANGES,
    FIXTURES,
    HOME_EE,
    HOME_QPOS,
    PALLET_INNER,
    PALLET_POS,
    PALLET_WALL_H,
    PEG_HALF,
    PEG_HEIGHT,
    PEG_POS,
    PLATFORM_CENTER,
    PLATFORM_HALF,
    PLATFORM_TOP,
    Z_SAFE,
    fixture_poses,
    scene_spec,
    world_xml,
)
from gtn_torch.backends.mujoco.apps.assembly.skills import R_SIDE, skill_specs

__all__ = [
    "BOUNDARY_LOCAL_Y", "BOUNDARY_Y", "CAP_HALF", "CAP_WALL", "EDGE_LOCAL_Y", "EDGE_Y", "FACT_SCHEMA",
    "FIXTURE_RANGES", "FIXTURES", "HOME_EE", "HOME_QPOS",
    "PALLET_INNER", "PALLET_POS", "PALLET_WALL_H", "PEG_HALF", "PEG_HEIGHT", "PEG_POS", "PLATFORM_CENTER",
    "PLATFORM_HALF", "PLATFORM_TOP", "R_SIDE", "Z_SAFE", "Assembly", "at_boundary", "cap_axis", "cap_orientation",
    "fixture", "fixture_poses", "grasp_kind", "held", "on_platform", "opening_side", "scene_spec", "skill_specs",
    "square_yaw", "square_yaw_on", "target_of", "world_xml",
]
