# @package _global_
# Learn Q, R and a full SPD terminal weight P that let a 10-stage horizon track like a
# 30-stage one. One command runs the whole study (docs/tuning.md, "A 10-stage horizon"):
#   python experiments/tune.py study=short_horizon
#   python experiments/tune.py study=short_horizon hydra.run.dir=D   # rerun: resumes in D
# Training: 8 closed loops of 60 s (K = 300 samples), each over three sections of its own —
# lines and circles at 0.8–1.4 m/s and ±1.2–2.5 deg/s, so every loop crosses two trim
# changes — four without current and four under a current with the current-aware reference
# (trims recomputed for the current, as track.py's current_aware case), from initial errors
# of up to 1.5 m and 0.6 rad or from on the path. None of them is the paper's: the held-out
# evaluation flies the paper's §IV scenario with track.py, which training never sees.
horizon: 10
cholesky: true              # P (and Q, R) full SPD matrices: LDLᵀ factors, lower entries tuned
scaled: true                # ... of the scaled matrices (a step means the same in every state)
gradient: implicit
optimizer:                  # adam, its step decayed 0.02 → 0.001 (cosine) over the 80 steps
  _target_: optax.adam
  learning_rate: {_target_: optax.cosine_decay_schedule, init_value: 0.02, decay_steps: 80,
                  alpha: 0.05}
clip: 1.0
steps: 80
samples: 300                # K: 60 s per loop
loss:
  heading: 1.0              # w_ψ [m²/rad²]
  effort: 1.0e-4            # w_u [m²/(rad/s)²]
  settle: 10.0              # the first 10 s (the run-away from the initial error) not counted
  position: norm            # the mean position error, as track.py's metric
sections:                   # only sets the starting P: the Riccati P at the 1 m/s line trim,
  - {speed: 1.0, yaw_rate_deg: 0.0, duration: 80.0, start: [0.0, 0.0, 0.0]}  # as track.py's
train:
  # no current
  - {current: [0.0, 0.0, 0.0], eta: [0.0, 1.5, 0.5], nu: [0.8, 0.0, 0.0], sections: [
      {speed: 1.2, yaw_rate_deg: 0.0, duration: 20.0, start: [0.0, 0.0, 0.0]},
      {speed: 1.2, yaw_rate_deg: 2.5, duration: 20.0}, {speed: 0.8, yaw_rate_deg: 0.0, duration: 30.0}]}
  - {current: [0.0, 0.0, 0.0], eta: [0.0, -1.5, -0.6], nu: [0.5, 0.0, 0.0], sections: [
      {speed: 0.8, yaw_rate_deg: 0.0, duration: 15.0, start: [0.0, 0.0, 0.0]},
      {speed: 1.3, yaw_rate_deg: -2.5, duration: 25.0}, {speed: 0.9, yaw_rate_deg: 2.0, duration: 30.0}]}
  - {current: [0.0, 0.0, 0.0], eta: [0.0, 0.0, 0.0], nu: [1.0, 0.0, 0.0], sections: [
      {speed: 1.0, yaw_rate_deg: 2.0, duration: 20.0, start: [0.0, 0.0, 0.0]},
      {speed: 1.4, yaw_rate_deg: 0.0, duration: 15.0}, {speed: 1.1, yaw_rate_deg: -1.2, duration: 35.0}]}
  - {current: [0.0, 0.0, 0.0], eta: [0.5, 0.8, -0.3], nu: [0.9, 0.0, 0.0], sections: [
      {speed: 0.9, yaw_rate_deg: -1.5, duration: 20.0, start: [0.0, 0.0, 0.0]},
      {speed: 0.9, yaw_rate_deg: 2.5, duration: 20.0}, {speed: 1.3, yaw_rate_deg: 1.0, duration: 30.0}]}
  # under a current, current-aware reference
  - {current: [0.1, -0.15, 0.0], mode: aware, eta: [-1.0, -0.5, -0.4], nu: [0.7, 0.0, 0.0], sections: [
      {speed: 1.2, yaw_rate_deg: 0.0, duration: 20.0, start: [0.0, 0.0, 0.0]},
      {speed: 1.2, yaw_rate_deg: 2.5, duration: 20.0}, {speed: 0.8, yaw_rate_deg: 0.0, duration: 30.0}]}
  - {current: [-0.15, 0.05, 0.0], mode: aware, eta: [0.0, 1.0, 0.3], nu: [0.9, 0.0, 0.0], sections: [
      {speed: 0.8, yaw_rate_deg: 0.0, duration: 15.0, start: [0.0, 0.0, 0.0]},
      {speed: 1.3, yaw_rate_deg: -2.5, duration: 25.0}, {speed: 0.9, yaw_rate_deg: 2.0, duration: 30.0}]}
  - {current: [0.05, 0.15, 0.0], mode: aware, eta: [0.0, 0.0, 0.0], nu: [1.0, 0.0, 0.0], sections: [
      {speed: 1.0, yaw_rate_deg: 2.0, duration: 20.0, start: [0.0, 0.0, 0.0]},
      {speed: 1.4, yaw_rate_deg: 0.0, duration: 15.0}, {speed: 1.1, yaw_rate_deg: -1.2, duration: 35.0}]}
  - {current: [-0.12, -0.08, 0.0], mode: aware, eta: [0.0, -0.5, 0.2], nu: [0.9, 0.0, 0.0], sections: [
      {speed: 0.9, yaw_rate_deg: -1.5, duration: 20.0, start: [0.0, 0.0, 0.0]},
      {speed: 0.9, yaw_rate_deg: 2.5, duration: 20.0}, {speed: 1.3, yaw_rate_deg: 1.0, duration: 30.0}]}
heldout: []                 # held out: the paper's scenario, flown by track.py (track_runs)
track_runs:                 # {weights}: this run's weights_after.json
  - {name: n30_default, args: [controller.realtime=false]}
  - {name: n10_default, args: [controller.horizon=10, controller.realtime=false]}
  - {name: n10_tuned, args: [controller.horizon=10, weights=from_file, "weights.file={weights}",
                             controller.realtime=false]}
  - {name: n10_tuned_current_study, args: [controller.horizon=10, weights=from_file,
                                           "weights.file={weights}", controller.realtime=false,
                                           experiment=current_study, plots=false], plot: false}
  # solve times under the default wall-clock runner (no current; the machine's load matters)
  - {name: n30_default_timed, args: [current=none, controller.baseline=false, plots=false], plot: false}
  - {name: n10_default_timed, args: [controller.horizon=10, current=none,
                                     controller.baseline=false, plots=false], plot: false}
  - {name: n10_tuned_timed, args: [controller.horizon=10, weights=from_file,
                                   "weights.file={weights}", current=none,
                                   controller.baseline=false, plots=false], plot: false}
hydra:
  run:
    dir: outputs/tune/short_horizon/${now:%Y-%m-%d_%H-%M-%S}
