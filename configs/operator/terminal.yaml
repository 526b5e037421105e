# A person at the terminal answers the queries.
_target_: gtn_torch.pipeline.terminal_operator
_partial_: true
