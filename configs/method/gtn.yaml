# @package _global_
# GTN: relative-frame features, logistic branch and edge selectors (the paper's method).
method:
  name: gtn
  policy:
    _target_: gtn_torch.pipeline.gtn_policy
    _partial_: true
