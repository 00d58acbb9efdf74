# Real time under stress (experiments/stress.py): the wall-clock runner's abort policies
# against the budget per solve, with and without the paper's current.
#   python experiments/stress.py [key=value ...]     e.g. controller.slowdown=10
# Each run is the NMPC row of `python experiments/track.py current=<none|paper>
# controller.baseline=false controller.budget=B controller.abort_policy=P`.
defaults:
  - stress_schema
  - vehicle: delfimx
  - scenario: paper
  - controller: nmpc
  - solver: bfgs
  - weights: default
  - current: paper_pair
  - sensors: paper
  - _self_

sample_time: 0.2
controller:
  baseline: false          # the NMPC alone: the LQR has no solve to time
current:
  modes: [blind]           # no_current and the paper's current, the predictor blind to it
stress:
  budgets: [0.0005, 0.0007, 0.001, 0.002, 0.005, 0.01, 0.25]   # [s] per solve
  policies: [iterate, keep_once, keep]                          # nmpc_jax.ABORT_POLICIES
seed: 0
plots: true
compile_cache: ${jax_compile_cache:}  # compiled programs kept between runs (null: off)

hydra:
  run:
    dir: outputs/stress/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: outputs/multirun/stress/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
  job:
    chdir: false
