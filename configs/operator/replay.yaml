# Replays the answers of a journal (e.g. a person's earlier session): operator.path=/path/journal.jsonl
_target_: gtn_torch.pipeline.replay_operator
_partial_: true
path: ???
fallback: simulated
