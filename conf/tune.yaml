# Differentiable tuning of Q, R, P through the closed loop (experiments/tune.py).
#   python experiments/tune.py [key=value ...]
#   python experiments/tune.py study=short_horizon      # a preset (conf/study/)
#   python experiments/tune.py hydra.run.dir=D          # a rerun in D resumes from its checkpoint
# Schema and ranges: experiments/tune.py (TuneConfig). Short closed loops (samples × T_s = 8 s)
# from initial errors, under currents; the NMPC solved to a tight gradient tolerance so that the
# implicit gradient is accurate (see experiments/compare_tuning_gradients.py).
defaults:
  - tune_schema
  - vehicle: delfimx
  - weights: default        # the starting point: the project's default weights
  - _self_
  - optional study: null    # a preset of the whole study (conf/study/<name>.yaml)

task: tracking              # tracking | path_following (the path NMPC on its sections' paths;
                            # conf/study/path_following.yaml, docs/tuning.md)
sample_time: 0.2
horizon: 10                 # N
integral: true
integral_limit: 10.0
integral_gate: 2.0
solver:                     # tight: the IFT is exact only at a stationary point
  cost_tol: 0.0
  grad_tol: 1.0e-8
  max_iterations: 300
  max_evaluations: 3000
  c1: 1.0e-4
  c2: 0.9
  max_linesearch_steps: 20
sections:                   # a line, then the paper's gentle starboard turn
  - {speed: 1.0, yaw_rate_deg: 0.0, duration: 6.0, start: [0.0, 0.0, 0.0]}
  - {speed: 1.0, yaw_rate_deg: 1.6, duration: 10.0}
samples: 40                 # K: closed-loop samples per scenario (8 s)
gradient: implicit          # implicit (IFT at each solve) | unrolled (AD through the iterations)
unrolled:
  iterations: 150
  trials: 8
cholesky: false             # true: also tune the off-diagonal LDLᵀ factors
scaled: false               # true: factorise diag(s)⁻¹ A diag(s)⁻¹, s = √diag(A₀) (nmpc_jax.learning.tuning)
optimizer:
  _target_: optax.adam
  learning_rate: 0.05
clip: 1.0                   # optax.clip_by_global_norm
steps: 30
loss:
  heading: 1.0              # w_ψ [m²/rad²]
  effort: 1.0e-4            # w_u [m²/(rad/s)²]
  settle: 0.0               # [s] left out of the tracking terms at the start of each loop
  position: squared         # squared: ‖e‖² | norm: ‖e‖ (smoothed; the metric track.py reports)
  progress: 0.0             # w_s of the relative lag behind a path's schedule (path_following)
# Scenarios: current [m/s], initial pose [x, y, ψ] / velocity [u, v, r]; optionally their own
# `sections` (default: the ones above) and `mode` (blind | aware: the current-aware reference).
train:
  - {current: [0.0, 0.0, 0.0], eta: [0.0, -1.0, -0.3], nu: [0.8, 0.0, 0.0]}
  - {current: [-0.1, 0.2, 0.0], eta: [0.0, 0.5, 0.2], nu: [1.0, 0.0, 0.0]}
  - {current: [0.15, 0.0, 0.0], eta: [-0.5, 0.8, 0.0], nu: [0.9, 0.0, 0.0]}
  - {current: [0.0, -0.15, 0.0], eta: [0.5, -0.5, -0.2], nu: [1.1, 0.0, 0.0]}
heldout:
  - {current: [0.1, 0.1, 0.0], eta: [0.0, 1.0, 0.25], nu: [0.9, 0.0, 0.0]}
  - {current: [-0.15, -0.1, 0.0], eta: [0.3, -0.8, -0.15], nu: [1.0, 0.0, 0.0]}
  - {current: [0.0, 0.2, 0.0], eta: [-0.3, -0.3, 0.3], nu: [0.8, 0.0, 0.0]}
track_runs: []              # held-out runs of experiments/track.py: {name, args} ({weights}: the
                            # path of weights_after.json), e.g. conf/study/short_horizon.yaml
resume: true                # continue from checkpoint.npz if the run folder has one
plots: true
compile_cache: ${jax_compile_cache:}  # compiled programs kept between runs (null: off)

hydra:
  run:
    dir: outputs/tune/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: outputs/multirun/tune/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
  job:
    chdir: false
