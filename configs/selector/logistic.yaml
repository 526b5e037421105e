# One-vs-rest L2 logistic regression for branch and edge selectors (l2 = 1 / sklearn's C).
branch:
  _target_: gtn_torch.pipeline.logistic_selector_factory
  _partial_: true
  l2: 0.3
edge_params:
  l2: 0.3
