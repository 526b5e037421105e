# Bayesian one-vs-rest logistic branch selector (gtn_torch.selectors.bayesian): Laplace posterior, probit
# predictive, ARD over the branch feature's blocks. Its confidence falls away from the data, so it needs no
# novelty rule (use with coordinator.novelty_threshold=null: ask iff the best branch has P <= 0.8).
_target_: gtn_torch.selectors.factories.bayesian_selector_factory
_partial_: true
prior_precision: 1.0
intercept_precision: 0.03       # wide: a one-vs-rest row of a many-branch skill needs an intercept far below zero (docs/results/tuning.md)
scale_floor: 0.05          # feature units: the smallest spread taken as meaningful (5 cm)
ard: true
scaled_prior: false        # closed sets separated by a few coordinates (docs/results/tuning.md)
block_precision_scale: null    # e.g. {fact: 0.1, goal_fact: 0.1}: facts a priori more relevant than a pose's coordinates
