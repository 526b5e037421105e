# @package _global_
# TPH: as GTN, but branches are chosen by Gaussian preconditions of the skill models.
defaults:
  - override /selector: precondition
method:
  name: tph
  policy:
    _target_: gtn_torch.pipeline.gtn_policy
    _partial_: true
