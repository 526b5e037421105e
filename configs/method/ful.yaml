# @package _global_
# FUL: as GTN, but both selectors see the full world-frame state instead of relative frames.
defaults:
  - override /features: full
method:
  name: ful
  policy:
    _target_: gtn_torch.pipeline.gtn_policy
    _partial_: true
