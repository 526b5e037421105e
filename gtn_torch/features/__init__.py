"""Feature extractors: relative-frame chain (branch selectors), edge feature (GTN), full state (FUL)."""

from gtn_torch.features.extractors import (
    EdgeFeature,
    FactEncoder,
    FeatureExtractor,
    FullState,
    RelativeFrameChain,
    encode_rotation,
    extractor_from_config,
    relative_pose,
)

__all__ = [
    "EdgeFeature",
    "FactEncoder",
    "FeatureExtractor",
    "FullState",
    "RelativeFrameChain",
    "encode_rotation",
    "extractor_from_config",
    "relative_pose",
]
