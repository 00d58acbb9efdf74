# @package _global_
# How to use a known current: blind + integral action (the paper) vs recomputed trims vs a
# predictor told the current, on the paper's current.
defaults:
  - override /current: paper
current:
  modes: [blind, aware, told]
