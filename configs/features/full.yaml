# FUL ablation: the full world-frame state (robot + every object + facts) for both selectors.
branch:
  _target_: gtn_torch.features.factories.full_state
  _partial_: true
  with_goal: false
  fact_joint: false
edge:
  _target_: gtn_torch.features.factories.full_state
  _partial_: true
  with_goal: true
  fact_joint: false
