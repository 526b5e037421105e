# Local parallel sweep: jobs run in joblib worker processes on this machine.
defaults:
  - joblib
n_jobs: 2          # this machine has 2 cores; each job runs one torch thread
