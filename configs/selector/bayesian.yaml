# Bayesian OvR logistic selectors (gtn_torch.selectors.bayesian): Laplace posterior, probit predictive,
# ARD over the feature's blocks. Their confidence falls away from the data, so the coordinator needs no
# novelty rule: use with coordinator.novelty_threshold=null (ask iff the best choice has P <= 0.8).
branch:
  _target_: gtn_torch.selectors.factories.bayesian_selector_factory
  _partial_: true
  prior_precision: 1.0
  intercept_precision: 0.3
  scale_floor: 0.05          # feature units: the smallest spread taken as meaningful (5 cm)
  ard: true
edge_params:
  selector_type: BayesianLogisticSelector
  prior_precision: 1.0
  intercept_precision: 0.3
  scale_floor: 0.05
  open_set: true             # a node may have a successor not yet taught: keeps asking until answers agree
  ard: true
