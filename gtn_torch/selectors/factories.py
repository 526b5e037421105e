"""Branch-selector factories for configs (``_target_`` + ``_partial_: true``), beside the pipeline's own.

The pipeline calls ``factory(library=...)`` and then ``make(spec)`` per skill (see
``gtn_torch.pipeline.logistic_selector_factory``); these have the same signature.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from gtn_torch.selectors.base import Selector
from gtn_torch.selectors.bayesian import BayesianLogisticSelector


def bayesian_selector_factory(
    library: Any = None, branch_feature: Any = None, **params: Any
) -> Callable[[Any], Selector]:
    """``spec -> BayesianLogisticSelector`` over the skill's branches.

    A skill's branches are a closed set, so ``open_set`` defaults to False here (edge selectors keep
    the class default True: a node may have a successor not yet taught). With ``branch_feature`` (an
    extractor with ``blocks(spec)``) the selector knows the feature's named blocks (ARD, explanations).
    ``library`` is unused.
    """
    params = {"open_set": False, **params}

    def make(spec: Any) -> Selector:
        selector = BayesianLogisticSelector(spec.branches, **params)
        if branch_feature is not None and hasattr(branch_feature, "blocks"):
            selector.set_blocks(branch_feature.blocks(spec))
        return selector

    return make
