# @package _global_
# The paper's Fig. 8: human inputs per block of 5 executions and the lowest confidence, GTN only,
# both applications, 10 seeds.
defaults:
  - override /hydra/launcher: local
loop:
  progress: false
  n_test: 10
hydra:
  mode: MULTIRUN
  sweep:
    dir: multirun/fig8
    subdir: ${task.name}/${method.name}/seed${seed}
  sweeper:
    params:
      task: assembly,bin_sorting
      seed: range(0,10)
