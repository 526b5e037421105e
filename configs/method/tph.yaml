# @package _global_
# TPH: as GTN, but branches are chosen by Gaussian preconditions of the skill models.
defaults:
  - override /selector: precondition
method: tph
