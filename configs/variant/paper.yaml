# @package _global_
# The paper's selectors: one-vs-rest logistic regression, ask iff the best choice is below the bound.
defaults:
  - override /selector/branch: logistic
  - override /selector/edge: logistic
coordinator:
  novelty_threshold: null
method:
  name: gtn-paper
