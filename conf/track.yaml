# The main job: the paper's §IV simulations, NMPC (N = 30) against LQR gain switching.
#   python experiments/track.py [key=value ...]
# Schema and ranges: experiments/config.py (TrackConfig); a wrong key fails at composition.
defaults:
  - track_schema
  - vehicle: delfimx
  - _self_

sample_time: 0.2
# no_current / current: the paper's two scenarios (the predictor blind to the current);
# current_aware: trims recomputed for the known current; current_told: the predictor's error
# model told the current, trims not recomputed (see the README, "Tracking under a current").
scenarios: [no_current, current, current_aware, current_told]
controller:
  horizon: 30
  integral: true
seed: 0
plots: true

hydra:
  run:
    dir: outputs/track/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: outputs/multirun/track/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
  job:
    chdir: false
