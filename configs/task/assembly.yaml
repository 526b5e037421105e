name: assembly
# Instance distribution (see docs/assembly.md); unknown keys are rejected by the application.
params:
  p_standing: 0.5
  p_boundary: 0.3
  p_inspection_ok: 0.5
  p_opening_left: 0.5
  lying_cone_deg: 40.0
  xy_jitter: 1.0
# Fixtures whose footprint is square (x and y interchangeable): their frames get ordered folds
# (features.*.fold_order).
square_fixtures: [peg, pallet]
paper_inputs_per_block: {skill: [16, 12, 5, 2], branch: [4, 2, 1, 0]}
