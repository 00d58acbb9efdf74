# @package _global_
# Horizon study: run with -m; one run folder per (horizon, current), gathered by collect.py:
#   python experiments/track.py -m experiment=horizon_study
#   python experiments/collect.py outputs/multirun/track/<date>
defaults:
  - override /current: paper
plots: false
controller:
  realtime: false
hydra:
  sweeper:
    params:
      controller.horizon: 10,20,30,50
      current: none,paper
