# @package _global_
# A strong current, ν_f = [0.49, −0.27, 0] m/s, in mode estimated, with the
# configuration that keeps the NMPC on the path (docs/currents.md, "The strong current"):
# the terminal weight without the integral state's Riccati price and a 16 s horizon.
#   python experiments/track.py controller.realtime=false experiment=strong_current [sensors=gnss]
defaults:
  - override /current: paper
current:
  cases: {current: [0.49, -0.27, 0.0]}
  modes: [estimated]
controller:
  horizon: 80
weights:
  terminal: riccati_split
