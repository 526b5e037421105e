# Relative-frame features (the paper): v = chain of frame-to-frame transforms, h = (h_tG, v_G).
# canonical_symmetric (beyond the paper): poses of symmetric objects (a cube box) are canonicalised
# like the skill models' frames, so a box on another face does not scramble its relative frames.
branch:
  _target_: gtn_torch.features.factories.relative_frame_chain
  _partial_: true
  rotation: quat          # quat (3+4 per transform, w >= 0) | logmap (3+3)
  canonical_symmetric: true
  # beyond the paper, off by default (see gtn_torch/features/extractors.py): in_next = frame i in
  # frame j (box inside the bin); fold appends |translation| and |rotation vector part|
  chain_translation: in_prev
  fold: false
edge:
  _target_: gtn_torch.features.factories.edge_feature
  _partial_: true
  rotation: quat
  translation: world
  canonical_symmetric: true
  chain_translation: in_prev
  fold: false
  current_positions: false   # append every frame's position in every other frame (current state)
