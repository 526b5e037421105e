# Relative-frame features (the paper): v = chain of frame-to-frame transforms, h = (h_tG, v_G).
# canonical_symmetric (beyond the paper): poses of symmetric objects (a cube box) are canonicalised
# like the skill models' frames, so a box on another face does not scramble its relative frames.
branch:
  _target_: gtn_torch.features.factories.relative_frame_chain
  _partial_: true
  rotation: quat          # quat (3+4 per transform, w >= 0) | logmap (3+3)
  canonical_symmetric: true
  # beyond the paper (see gtn_torch/features/extractors.py): in_next = frame i in frame j (the box
  # inside the bin); fold appends |translation| and |rotation vector part|, so "near either wall"
  # is linearly separable. Measured with per-class novelty, expert skills, seeds 0-2: frozen-test
  # success 0.88 -> 0.98 (assembly), 0.97 -> 0.97 (bin sorting), confident-but-wrong 22 -> 14 / 23 -> 21.
  chain_translation: in_next
  fold: true
  # beyond the paper: with fold, also min and max of |x|, |y| of every folded translation in a square
  # fixture's frame, so "in a corner" (both walls near) and "in the centre" (no wall near) are
  # half-spaces; the task names its square fixtures
  fold_order: ${oc.select:task.square_fixtures,[]}
  fact_joint: false       # beyond the paper: append the facts' combination as one one-hot
edge:
  _target_: gtn_torch.features.factories.edge_feature
  _partial_: true
  rotation: quat
  translation: world
  canonical_symmetric: true
  chain_translation: in_next
  fold: true
  fold_order: ${oc.select:task.square_fixtures,[]}   # as for branch
  current_positions: false   # append every frame's position in every other frame (current state)
  fact_joint: false
  skill_views: all           # none | start | all: those nodes also see the current state through every skill's branch chain
