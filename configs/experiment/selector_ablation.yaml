# @package _global_
# Issue 10's ablation: GTN with the paper's selectors, with the novelty rule, and with Bayesian selectors,
# on both cells over the report seeds of Table I (same problems, same demonstrations).
#   python experiments/run.py experiment=selector_ablation
defaults:
  - override /hydra/launcher: local
loop:
  n_train: 20
  n_test: 50
  progress: false
  figure_every: 0
hydra:
  mode: MULTIRUN
  sweep:
    dir: multirun/selector_ablation
    subdir: ${task.name}/${method.name}/seed${seed}
  sweeper:
    params:
      task: assembly,bin_sorting
      +variant: paper,novelty,bayesian
      seed: range(10000,10010)
