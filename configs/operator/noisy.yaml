# A share epsilon of wrong answers (robustness).
_target_: gtn_torch.coordination.operators.NoisyOperator
_partial_: true
epsilon: 0.1
rng: ${seed}
