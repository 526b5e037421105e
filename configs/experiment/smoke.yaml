# @package _global_
# A short end-to-end run for CI: few executions, no figures in between.
loop:
  n_train: 4
  n_test: 2
  figure_every: 0
  progress: false
skills:
  demos_per_branch: 1
