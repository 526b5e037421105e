# Bayesian one-vs-rest logistic edge selectors; open set: a node may have a successor not yet taught, so it
# keeps asking until the answers agree.
selector_type: BayesianLogisticSelector
params:
  prior_precision: 1.0
  intercept_precision: 0.1    # wide enough that one answer makes a one-successor node sure near its state (docs/results/tuning.md)
  scale_floor: 0.05
  open_set: true
  ard: true
  scaled_prior: true         # the logit's prior variance independent of the feature's length (gtn_torch.selectors.bayesian)
  block_precision_scale: {fact: 0.1, goal_fact: 0.1}    # facts a priori more relevant than a pose's coordinates (docs/results/tuning.md)
