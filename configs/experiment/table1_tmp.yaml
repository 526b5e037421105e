# @package _global_
# TMP for Table I: search over (skill, branch) sequences with rollouts in the true simulator (the planner
# restores saved simulator states, so it plans with perfect knowledge of the physics), the paper's 300 s
# budget, 3 report seeds x 10 problems per cell; a failed search counts at its budget.
defaults:
  - override /hydra/launcher: local
  - override /method: tmp
method:
  policy:
    time_budget_s: 300.0
loop:
  n_train: 0   # TMP learns nothing: its searches in a learning phase would only cost time
  n_test: 10
  progress: false
  figure_every: 0
hydra:
  mode: MULTIRUN
  sweep:
    dir: multirun/table1_tmp
    subdir: ${task.name}/${method.name}/seed${seed}
  sweeper:
    params:
      task: assembly,bin_sorting
      seed: range(10000,10003)
