name: bin_sorting
# Instance distribution (see docs/bin_sorting.md); unknown keys are rejected by the application.
params:
  p_corner: 0.3
  p_wall: 0.35
  p_barcode_top: 0.4
  p_barcode_bottom: 0.2
  p_product_a: 0.5
# Fixtures whose footprint is square (x and y interchangeable): their frames get ordered folds
# (features.*.fold_order).
square_fixtures: [source_bin, target_bin, scanner, flip_station]
# The paper's Fig. 8 (human inputs per block of 5 executions, read off +-1).
paper_inputs_per_block: {skill: [23, 14, 3, 1], branch: [10, 6, 2, 2]}
