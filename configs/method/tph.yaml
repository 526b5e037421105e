# @package _global_
# TPH: as GTN, but branches are chosen by Gaussian preconditions of the skill models; everything else
# (edge selectors, bounds, novelty rule) is GTN's.
defaults:
  - override /selector/branch: precondition
method:
  name: tph
  policy:
    _target_: gtn_torch.pipeline.gtn_policy
    _partial_: true
