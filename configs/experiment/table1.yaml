# @package _global_
# The paper's Table I grid: every method on both applications over 10 seeds (the same instances
# for every method: instance seeds depend on `seed` only).
#   python experiments/run.py experiment=table1                       # local, 2 jobs in parallel
#   python experiments/run.py experiment=table1 hydra/launcher=slurm  # on a cluster
#   python experiments/report.py multirun/table1
defaults:
  - override /hydra/launcher: local
loop:
  progress: false
hydra:
  mode: MULTIRUN
  sweep:
    dir: multirun/table1
    subdir: ${task.name}/${method.name}/seed${seed}
  sweeper:
    params:
      task: assembly,bin_sorting
      method: gtn,ful,tph,man,tmp
      seed: range(0,10)
