# The main job: the paper's §IV simulations, NMPC (N = 30) against LQR gain switching.
#   python experiments/track.py [group=option ...] [key=value ...]
# Groups (conf/<group>/<option>.yaml): vehicle, scenario, controller, solver, weights, current,
# sensors, waves (the seaway, docs/waves.md), experiment (presets). Schema and ranges:
# experiments/config.py (TrackConfig); a wrong key fails at composition, a value out of range at
# start, each naming the key.
# A current of your own beside the group's: current.cases.<name>=[V_x,V_y,0.0] (docs/currents.md).
defaults:
  - track_schema
  - vehicle: delfimx
  - scenario: paper
  - controller: nmpc
  - solver: bfgs
  - weights: default
  - current: paper_pair
  - sensors: paper
  - waves: none
  - _self_
  - optional experiment: null

sample_time: 0.2
seed: 0          # explicit key of the measurement noise
plots: true
compile_cache: ${jax_compile_cache:}  # compiled programs kept between runs (null: off)

hydra:
  run:
    dir: outputs/track/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: outputs/multirun/track/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
  job:
    chdir: false
