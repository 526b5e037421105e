# One-vs-rest L2 logistic regression over a skill's branches (the paper's branch selector; l2 = 1 / sklearn's C).
_target_: gtn_torch.pipeline.logistic_selector_factory
_partial_: true
l2: 0.1
novelty_per_class: true    # novelty measured to the samples of the class about to be chosen
