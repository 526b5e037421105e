"""``BinSorting`` (paper Sec. VI): a box with a barcode is picked from a bin, scanned and sorted.

The class only ties the cell's modules together on ``CellApplication``; see ``docs/bin_sorting.md``
for the cell and its decision table.
"""

from __future__ import annotations

from gtn_torch.backends.mujoco.apps.base import CellModules, ModularCell
from gtn_torch.backends.mujoco.apps.bin_sorting import describe as _describe
from gtn_torch.backends.mujoco.apps.bin_sorting import instances, perception, rules, scene, skills, success


class BinSorting(ModularCell):
    """The bin-sorting application; see ``docs/bin_sorting.md``.

    Params: ``p_corner`` / ``p_wall`` (box starts in a corner / next to one wall, else in the centre
    region), ``p_barcode_top`` / ``p_barcode_bottom`` (barcode face up / down, else on a side),
    ``p_product_a`` (product "A" goes into the target bin, "B" into a sorting slot).
    """

    modules = CellModules(instances, perception, rules, scene, skills, success, _describe)
    name = "bin_sorting"
    workpiece = "box"

    # perception of a state, also used by tests and tools
    held = staticmethod(perception.held)
    target_of = staticmethod(perception.target_of)

    def _validate_params(self) -> None:
        super()._validate_params()
        instances.validate_params(self.params)
