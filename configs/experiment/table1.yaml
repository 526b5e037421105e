# @package _global_
# Table I at protocol scale (docs/evaluation.md): GTN, FUL, TPH and MAN on both cells over 10 report seeds,
# 20 learning executions, 50 held-out autonomous test problems and 20 out-of-distribution ones (the cell's
# ood_params) each (the same problems for every method:
# instance seeds depend on `seed` only; each seed records its own demonstrations). TMP: experiment=table1_tmp.
#   python experiments/run.py experiment=table1                       # local, 2 jobs in parallel
#   python experiments/run.py experiment=table1 hydra/launcher=slurm  # on a cluster
#   python experiments/report.py multirun/table1 multirun/table1_tmp --out docs/results --readme README.md
defaults:
  - override /hydra/launcher: local
loop:
  n_train: 20
  n_test: 50
  n_ood: 20
  progress: false
  figure_every: 0
hydra:
  mode: MULTIRUN
  sweep:
    dir: multirun/table1
    subdir: ${task.name}/${method.name}/seed${seed}
  sweeper:
    params:
      task: assembly,bin_sorting
      method: gtn,ful,tph,man
      seed: range(10000,10010)
