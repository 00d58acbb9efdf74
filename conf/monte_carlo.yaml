# A Monte Carlo campaign (experiments/monte_carlo.py): the paper's trajectory under random
# currents, ±20 % model mismatch, motor lag, sensor noise and initial errors, for the NMPC
# without / with integral action, the LQR, and the NMPC with the current estimator; batched in
# chunks, resumable, replayable.
#   python experiments/monte_carlo.py [key=value ...]
#   python experiments/monte_carlo.py hydra.run.dir=<folder>                 # resume / extend
#   python experiments/monte_carlo.py hydra.run.dir=<folder> monte_carlo.replay=<run>
#   python experiments/monte_carlo.py -m hydra/launcher=joblib monte_carlo.shards=2 \
#       hydra.run.dir=<folder> hydra.sweep.dir=<folder>      # one shard job per core
#   python experiments/monte_carlo.py -m hydra/launcher=submitit_slurm monte_carlo.shards=64 \
#       hydra.run.dir=<folder> hydra.sweep.dir=<folder>      # a Slurm array (docs/campaigns.md)
#     (S shard jobs into one folder; the last to finish sums up; the same command resumes)
# The plant is drawn from monte_carlo.* (scenario.plant: only substeps is used); the current
# group is unused (the current is drawn); the predictor is nominal and blind to the current
# (the *_estimated controllers: told the EKF's estimate). sensors=gnss measures with that suite.
defaults:
  - monte_carlo_schema
  - vehicle: delfimx
  - scenario: paper
  - controller: nmpc
  - solver: bfgs
  - weights: default
  - current: none
  - sensors: paper
  - _self_

sample_time: 0.2
controller:
  realtime: false          # the jitted scan (deterministic iteration budget, no clock)
monte_carlo:
  runs: 10000              # runs per controller
  chunk_size: 64           # runs per jitted call and per chunk file
  vectorize: 1             # runs vmapped together inside a chunk (1: one at a time, fastest on a CPU)
  # NMPC w/o and with integral action, LQR (integral), blind to the current; and the NMPC with
  # integral action fed by the current EKF with online current-aware trims (mode estimated).
  # Also allowed: nmpc_estimated, lqr_estimated, and the NMPCs inside the recovery supervisor
  # (the LQR law while the error exceeds controller.recovery.enter): nmpc_integral_recovery,
  # nmpc_estimated_recovery, nmpc_integral_estimated_recovery (it loses no run of the
  # documented campaign, docs/robustness.md). sensors=gnss: only the *_estimated ones.
  controllers: [nmpc, nmpc_integral, lqr, nmpc_integral_estimated]
  estimated_terminal: riccati_split         # terminal weight of the *_estimated NMPCs (null: weights.terminal)
  current_speed: [0.0, 0.6]                 # uniform [m/s]
  current_direction_deg: [0.0, 360.0]       # uniform, from north
  mismatch: 0.2            # each of the craft's model coefficients × (1 + U(−0.2, 0.2))
  motor_time_constant: [0.1, 0.5]           # uniform [s]
  pose_noise: [0.05, 0.05, 0.01]            # std of x, y [m], ψ [rad]
  velocity_noise: [0.02, 0.02, 0.005]       # std of u, v [m/s], r [rad/s]
  initial_position_error_m: 2.0             # offset uniform in a disc of this radius
  initial_heading_error_deg: 45.0           # uniform in ± this
  divergence_m: 10.0       # diverged: max position error above this (or a non-finite value)
  lost_m: 50.0             # lost: error above this; the run is stopped there (null: never)
  worst: 10
  histogram_bins: 60
  replay: null             # a run index: simulate it alone (same numbers as in the campaign)
  shard: null              # [k, n]: compute only chunks j ≡ k (mod n), no summary (one process)
  shards: null             # S: with -m, S jobs shard=[k,S] into hydra.sweep.dir; the last sums up
  # random sea states, e.g. {Hs: [0.0, 1.0], Tp: [3.0, 6.0], direction_deg: [0.0, 360.0]} (uniform
  # per run, its own wave phases; also gamma, spreading, components); null: calm water
  waves: null
# task=path_following: controllers from nmpc_path, nmpc_path_estimated, alos, alos_estimated,
# ilos, ilos_estimated (path.* and los.* as for track.py)
seed: 0
plots: true
compile_cache: ${jax_compile_cache:}  # compiled programs kept between runs (null: off)

hydra:
  run:
    dir: outputs/monte_carlo/${now:%Y-%m-%d_%H-%M-%S}
  # a replay's or a shard's Hydra files go to replay/.hydra or shards/<k>_of_<n>/.hydra
  output_subdir: ${monte_carlo_hydra_subdir:${monte_carlo.replay},${monte_carlo.shard}}
  sweep:
    dir: outputs/multirun/monte_carlo/${now:%Y-%m-%d_%H-%M-%S}
    # a shard job of monte_carlo.shards writes into the sweep folder itself, any other into <num>
    subdir: ${monte_carlo_sweep_subdir:${monte_carlo.shards},${hydra.job.num}}
  # monte_carlo.shards=S: the sweep monte_carlo.shard=[0,S],…,[S-1,S] (none without it)
  sweeper:
    params: ${monte_carlo_shard_sweep:${monte_carlo.shards}}
  # a shard's log goes to shards/<k>_of_<n>/monte_carlo.log (the shards share the folder)
  job_logging:
    handlers:
      file:
        filename: ${monte_carlo_log:${hydra.runtime.output_dir},${monte_carlo.shard},${hydra.job.name}}
  job:
    chdir: false
