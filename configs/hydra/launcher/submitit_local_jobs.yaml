# submitit's local executor: the Slurm code path (pickled jobs, result files) without a cluster.
defaults:
  - submitit_local
timeout_min: 60
cpus_per_task: 1
