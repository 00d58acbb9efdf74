# The paper's sea-trial comparison in simulation (§IV, Fig. 3): the NMPC (N = 50) with integral
# action against the NMPC without (error state 10 vs 8), under the paper's current, plant
# mismatch, a motor lag and measurement noise.
#   python experiments/sea_trial.py [key=value ...]
# Schema and ranges: experiments/config.py (TrackConfig, the same as conf/track.yaml).
# controller.integral is set by the job (it runs both); controller.baseline must stay false.
defaults:
  - track_schema
  - vehicle: delfimx
  - scenario: sea_trial
  - controller: nmpc
  - solver: bfgs
  - weights: default
  - current: paper
  - sensors: paper
  - waves: none
  - _self_

sample_time: 0.2
controller:
  horizon: 50
  realtime: true     # the wall-clock runner: real per-step solve times, the 1.25 T_s budget
  baseline: false
seed: 0              # explicit key of the measurement noise
plots: true
compile_cache: ${jax_compile_cache:}  # compiled programs kept between runs (null: off)

hydra:
  run:
    dir: outputs/sea_trial/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: outputs/multirun/sea_trial/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
  job:
    chdir: false
