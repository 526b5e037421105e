# One-vs-rest L2 logistic regression for branch and edge selectors (l2 = 1 / sklearn's C).
# l2 0.1 (was 0.3): with ~10-25 standardised samples a weaker ridge lets well-separated cases clear
# the 0.8 bound sooner (bin sorting, expert executor, seeds 0-2: fewer late queries).
branch:
  _target_: gtn_torch.pipeline.logistic_selector_factory
  _partial_: true
  l2: 0.1
  novelty_per_class: true    # novelty measured to the samples of the class about to be chosen
edge_params:
  l2: 0.1
  novelty_per_class: true
