# @package _global_
# Fig. 8 past the paper's 20 executions: human inputs per block of 5 executions and the lowest confidence
# over 60 learning executions, GTN (default selectors), both cells, the report seeds of Table I.
#   python experiments/run.py experiment=fig8
#   python experiments/report.py multirun/fig8 --out docs/results/learning_curves
defaults:
  - override /hydra/launcher: local
loop:
  n_train: 60
  n_test: 20
  progress: false
  figure_every: 0
hydra:
  mode: MULTIRUN
  sweep:
    dir: multirun/fig8
    subdir: ${task.name}/${method.name}/seed${seed}
  sweeper:
    params:
      task: assembly,bin_sorting
      seed: range(10000,10010)
