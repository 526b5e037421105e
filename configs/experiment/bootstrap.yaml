# @package _global_
# Beyond the paper: GTN bootstrapped from the TMP search's solutions of 10 simulated problems (a seed stream
# of their own, 60 s per search) before the usual 20 learning executions with the operator, then 50
# autonomous test problems, on the report seeds of Table I: the same demonstrations, learning and test
# problems as Table I's GTN row, so the two compare seed by seed.
#   python experiments/run.py experiment=bootstrap
#   python experiments/report.py multirun/bootstrap --out docs/results/bootstrap
defaults:
  - override /hydra/launcher: local
bootstrap:
  problems: 10
  time_budget_s: 60.0
method:
  name: gtn-boot
loop:
  n_train: 20
  n_test: 50
  progress: false
  figure_every: 0
hydra:
  mode: MULTIRUN
  sweep:
    dir: multirun/bootstrap
    subdir: ${task.name}/${method.name}/seed${seed}
  sweeper:
    params:
      task: assembly,bin_sorting
      seed: range(10000,10010)
