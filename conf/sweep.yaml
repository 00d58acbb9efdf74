# Batched sweeps in one process (experiments/sweep.py): the closed loop for a whole grid as one
# jitted vmap, chunked. The grid: the current group's cases × sweep.weight_scales ×
# sweep.initial_poses × sweep.horizons (padded to the largest and masked: one compile).
#   python experiments/sweep.py [key=value ...]
defaults:
  - sweep_schema
  - vehicle: delfimx
  - scenario: paper
  - controller: nmpc
  - solver: bfgs
  - weights: default
  - current: grid
  - sensors: paper
  - _self_

sample_time: 0.2
controller:
  realtime: false          # the jitted scan (a sweep is not timed step by step)
sweep:
  weight_scales: [1.0]     # Q × s (R fixed, P the Riccati solution for the scaled Q)
  initial_poses: [[0.0, -1.0, -45.0]]   # [x, y [m], ψ [deg]] start poses
  horizons: []             # empty: controller.horizon; several: padded to the largest, masked
  chunk_size: 64           # runs per jitted call (memory is bounded by one chunk)
  devices: null            # null: the default device; all: shard each chunk over jax.devices()
  lqr: true
seed: 0
plots: true
compile_cache: ${jax_compile_cache:}  # compiled programs kept between runs (null: off)

hydra:
  run:
    dir: outputs/sweep/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: outputs/multirun/sweep/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
  job:
    chdir: false
