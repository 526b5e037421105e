# @package _global_
# A tiny local parallel sweep for CI: 2 methods x 1 seed on bin sorting, scripted skills, few executions.
defaults:
  - override /hydra/launcher: local
loop: {n_train: 3, n_test: 1, figure_every: 0, progress: false}
skills: {demos_per_branch: 1, executor: expert}
hydra:
  mode: MULTIRUN
  sweep:
    dir: multirun/sweep_smoke
    subdir: ${task.name}/${method.name}/seed${seed}
  sweeper:
    params:
      method: gtn,tph
      seed: "0"
