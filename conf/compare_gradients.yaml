# AD vs the explicit adjoint sweep vs central differences for ∂J̄/∂U:
#   python experiments/compare_gradients.py [key=value ...]
# Schema (types): experiments/compare_gradients.py::CompareGradientsConfig; ranges are checked
# by run(). Outputs: gradients.{csv,md,png}, metrics.json in hydra.run.dir.
defaults:
  - compare_gradients_schema
  - vehicle: delfimx              # the craft: vehicle=delfimx | delfimx_v1 | otter | <file>
  - _self_

horizons: [10, 30, 50, 100, 200]  # N, integers ≥ 1
dtypes: [float64, float32]        # float32 cases are also checked against the float64 adjoint
integral: [true, false]           # integral action on the position error on / off
n_samples: 5                      # random (U, x0) per case; errors are the max over samples
seed: 0                           # root of the explicit jax.random keys
repeats: 50                       # timed calls per gradient function (median, p90)
warmup: 3                         # untimed calls before timing
sample_time: 0.2                  # T_s [s]
predictor_current: [-0.1, 0.2, 0.0]  # the predictor's current ν̂_f [m/s] (the paper's); [0, 0, 0]: blind
control_scale: 8.0                # U ~ control_scale · N(0, 1) [rad/s]
state_scale: 1.0                  # x0 ~ state_scale · typical magnitudes · N(0, 1)
fd_relative_step: null            # c in h_j = c · max(|U_j|, 1); null: cbrt(machine eps) per dtype
reference:                        # trim 1 for stages i < (N + 1) // 2, then trim 2
  speed_1: 1.0                    # [m/s]
  yaw_rate_1_deg: 0.0             # [deg/s]
  speed_2: 1.5
  yaw_rate_2_deg: -3.0
plot: true                        # write gradients.png
# JAX's persistent compilation cache: off, since the compile_* columns time compiles (a cached
# program would be timed loading); a folder, or ${jax_compile_cache:} for the default one
compile_cache: null

hydra:
  run:
    dir: outputs/compare_gradients/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: outputs/multirun/compare_gradients/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
  job:
    chdir: false
