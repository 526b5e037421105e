# @package _global_
# MAN: hand-written rules (position thresholds and Euler-angle bounds); rules: null takes the shipped
# gtn_torch/baselines/rules/<task>.yaml, or name your own file.
method:
  name: man
  policy:
    _target_: gtn_torch.pipeline.manual_policy
    _partial_: true
    rules: null
loop:
  n_train: 0
