# TPH: branch by the likelihood of the start under each branch's first HSMM component.
branch:
  _target_: gtn_torch.pipeline.precondition_selector_factory
  _partial_: true
edge_params:
  l2: 0.3
