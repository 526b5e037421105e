# @package _global_
# TMP: no learned coordination; for every task, search (skill, branch) sequences with simulated
# rollouts from saved simulator states (the paper: > 300 s; longer than 4 skills unsolved in 10 min).
method:
  name: tmp
  policy:
    _target_: gtn_torch.pipeline.tmp_policy
    _partial_: true
    max_depth: 6
    time_budget_s: 600.0
loop:
  n_train: 0      # nothing to learn: only the test phase
