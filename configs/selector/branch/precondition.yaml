# TPH: the branch whose first HSMM component explains the start best (softmax of the log-likelihoods).
# The novelty rule is the shared one (on the branch feature v), so only the branch scoring differs from GTN.
_target_: gtn_torch.pipeline.precondition_selector_factory
_partial_: true
novelty_per_class: true
