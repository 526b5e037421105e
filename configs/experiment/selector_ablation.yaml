# @package _global_
# The selector ablation: GTN with the paper's logistic selectors, and with the novelty rule added, on both
# cells over the report seeds of Table I (same problems, same demonstrations); Table I's GTN row is the
# default, Bayesian selectors (+variant=bayesian reruns it under its own name).
#   python experiments/run.py experiment=selector_ablation
#   python experiments/report.py multirun/selector_ablation multirun/table1/assembly/gtn multirun/table1/bin_sorting/gtn \
#       --out docs/results/selector_ablation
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
      +variant: paper,novelty
      seed: range(10000,10010)
