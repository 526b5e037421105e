# Development and report seeds are disjoint (docs/evaluation.md): defaults are chosen on the tuning range
# only; every committed result comes from the report range.
tuning_seeds: [0, 9999]       # inclusive
report_seed_min: 10000
