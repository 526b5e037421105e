"""Feature extractors built from an application's skills and fact schema, with one call signature.

Configs name these with ``_partial_: true``; the pipeline calls ``factory(skills=..., facts=...)``, so
swapping the relative-frame features for the full world state (FUL) is a config swap.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from gtn_torch.features.extractors import EdgeFeature, FeatureExtractor, FullState, RelativeFrameChain, all_objects
from gtn_torch.skills.spec import SkillSpec


def relative_frame_chain(
    skills: Mapping[str, SkillSpec], facts: Mapping[str, Any] | None = None, **kwargs: Any
) -> FeatureExtractor:
    """Branch feature ``v`` (eq. 4): relative transforms between consecutive frames of the skill."""
    return RelativeFrameChain(skills, facts=facts, **kwargs)


def edge_feature(
    skills: Mapping[str, SkillSpec], facts: Mapping[str, Any] | None = None, **kwargs: Any
) -> FeatureExtractor:
    """Edge feature ``h = (h_tG, v_G)`` (eq. 8)."""
    return EdgeFeature.for_skills(skills, facts=facts, **kwargs)


def full_state(
    skills: Mapping[str, SkillSpec], facts: Mapping[str, Any] | None = None, with_goal: bool = False, **kwargs: Any
) -> FeatureExtractor:
    """World-frame state of the robot and every object of the application (the FUL ablation)."""
    return FullState(all_objects(skills), facts=facts, with_goal=with_goal, **kwargs)
