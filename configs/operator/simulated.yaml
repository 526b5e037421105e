# Noise-free simulated operator: answers with the ground-truth rules of the application.
_target_: gtn_torch.coordination.operators.SimulatedOperator
_partial_: true
