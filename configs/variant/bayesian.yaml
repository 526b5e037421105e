# @package _global_
# Bayesian logistic selectors (Laplace, probit predictive, ARD, open set for edges); no novelty rule.
defaults:
  - override /selector/branch: bayesian
  - override /selector/edge: bayesian
coordinator:
  novelty_threshold: null
method:
  name: gtn-bayesian
