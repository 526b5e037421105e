# @package _global_
# Logistic selectors plus the per-dimension novelty rule (a query when the state is unlike the data).
defaults:
  - override /selector/branch: logistic
  - override /selector/edge: logistic
coordinator:
  novelty_threshold: 3.0
method:
  name: gtn-novelty
