# Also overrides confident wrong decisions (counted as corrections).
_target_: gtn_torch.coordination.operators.CorrectiveOperator
_partial_: true
