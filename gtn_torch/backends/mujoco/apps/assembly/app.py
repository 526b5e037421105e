"""``Assembly`` (paper Sec. VI): a hollow cap on an inspection platform goes onto a peg or into a pallet.

The class only ties the cell's modules together on ``CellApplication``; see ``docs/assembly.md`` for
the cell and its decision table.
"""

from __future__ import annotations

from gtn_torch.backends.mujoco.apps.assembly import describe as _describe
from gtn_torch.backends.mujoco.apps.assembly import instances, perception, rules, scene, skills, success
from gtn_torch.backends.mujoco.apps.base import CellModules, ModularCell


class Assembly(ModularCell):
    """The assembly application; see ``docs/assembly.md``.

    Params (``default_params()``): ``p_standing`` (cap arrives standing, else lying), ``p_boundary``
    (a standing cap arrives at the boundary), ``p_inspection_ok`` (verdict "ok": goal = peg),
    ``p_opening_left`` (a lying cap's opening points to +y), ``lying_cone_deg`` (spread of the lying
    cap's opening heading around +-y), ``xy_jitter`` (half-range of the cap's position inside the
    interior region), ``fixture_jitter`` (scale of the fixtures' ranges ``scene.FIXTURE_RANGES``).
    ``ood_params()`` gives the out-of-distribution split's overrides.
    """

    modules = CellModules(instances, perception, rules, scene, skills, success, _describe)
    name = "assembly"
    workpiece = "cap"

    # perception of a state, also used by tests and tools
    held = staticmethod(perception.held)
    grasp_kind = staticmethod(perception.grasp_kind)
    opening_branch = staticmethod(perception.opening_side)
    target_of = staticmethod(perception.target_of)

    def _validate_params(self) -> None:
        super()._validate_params()
        instances.validate_params(self.params)
