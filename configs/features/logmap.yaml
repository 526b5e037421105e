# Ablation: relative-frame features with log-map (rotation vector) orientations.
defaults:
  - relative
  - _self_
branch: {rotation: logmap}
edge: {rotation: logmap}
