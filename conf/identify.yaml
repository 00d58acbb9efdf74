# Recover perturbed vehicle coefficients from simulated data (experiments/identify.py).
#   python experiments/identify.py [key=value ...]
defaults:
  - identify_schema
  - vehicle: delfimx
  - _self_

sample_time: 0.2
duration: 60.0               # [s] of recorded data (300 samples)
speed: 1.0                   # trim speed of the excitation [m/s]
amplitude: [8.0, 6.0]        # sinusoid amplitudes on the craft's inputs (n_c, n_d; Otter: n_port, n_stbd) [rad/s]
periods: [17.0, 7.0]         # their periods [s]
coefficients: [N_r, Y_v]     # the craft's model_coefficients, or current_x / current_y
truth: {N_r: 0.3, Y_v: -0.2} # relative perturbation of the true plant (current: [m/s])
noise: 0.0                   # measurement noise in units of the prediction-error scales
optimizer:
  _target_: optax.adam
  learning_rate: 0.05
clip: 1.0
steps: 300
seed: 0
plots: true
compile_cache: ${jax_compile_cache:}  # compiled programs kept between runs (null: off)

hydra:
  run:
    dir: outputs/identify/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: outputs/multirun/identify/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
  job:
    chdir: false
