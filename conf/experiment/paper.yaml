# @package _global_
# Exactly the paper's §IV simulations: N = 30, no current and the current (blind predictor).
defaults:
  - override /scenario: paper
  - override /current: paper_pair
  - override /controller: nmpc
current:
  modes: [blind]
