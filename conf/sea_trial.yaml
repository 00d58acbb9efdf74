# The paper's sea-trial comparison in simulation (§IV, Fig. 3): the NMPC (N = 50) with integral
# action against the NMPC without (error state 10 vs 8), under the paper's current, plant
# mismatch, a motor lag and measurement noise.
#   python experiments/sea_trial.py [key=value ...]
# Schema and ranges: experiments/config.py (TrackConfig, the same as conf/track.yaml); a wrong key
# fails at composition. controller.integral is set by the job (it runs both); controller.lqr
# must stay false.
defaults:
  - track_schema
  - vehicle: delfimx
  - _self_

sample_time: 0.2
controller:
  horizon: 50
  integral: true    # ignored: the job runs integral = true and integral = false
  realtime: true    # the wall-clock runner: real per-step solve times, the 1.25 T_s budget
  lqr: false
plant:
  substeps: 4
  motor_time_constant: 0.3           # first-order propeller lag τ [s]
  pose_noise: [0.1, 0.1, 0.01]       # std of x, y [m], ψ [rad]
  velocity_noise: [0.02, 0.02, 0.005]  # std of u, v [m/s], r [rad/s]
  mismatch: 0.1                      # 10 % on every hydrodynamic coefficient and k_T
scenario_list:
  - name: sea_trial
    current: [-0.1, 0.2, 0.0]        # ν_f [m/s], the predictor blind to it as in the paper
scenarios: [sea_trial]
seed: 0                              # explicit key of the measurement noise
plots: true

hydra:
  run:
    dir: outputs/sea_trial/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: outputs/multirun/sea_trial/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
  job:
    chdir: false
