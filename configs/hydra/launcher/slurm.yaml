# Slurm cluster sweep through submitit: one job per (task, method, seed).
defaults:
  - submitit_slurm
timeout_min: 60
cpus_per_task: 2
mem_gb: 8
nodes: 1
tasks_per_node: 1
partition: null    # set to your cluster's partition: hydra.launcher.partition=cpu
array_parallelism: 64
