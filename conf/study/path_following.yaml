# @package _global_
# Tune Q, R, P of the path-following NMPC (nj.PathNMPC) through its closed loop on paths
# (docs/tuning.md, "Tuning the path-following NMPC"):
#   python experiments/tune.py study=path_following
#   python experiments/tune.py study=path_following hydra.run.dir=D   # rerun: resumes in D
# Training: 6 closed loops of 40 s (K = 200 samples, T_s = 0.2 s) on paths of three
# sections each (lines and arcs at 0.8–1.3 m/s, ±1.5–2.5 deg/s: every loop crosses a join),
# three without current and three under a current the controller is told (`mode: aware`:
# the window's trims through the water recomputed for it), from initial errors of up to 1.5 m
# and 0.8 rad: two loops start 45° off the path's course, as the paper's run does (weights
# tuned without such starts need not join a path from one: docs/tuning.md). Held out: 3 other
# loops in-process (path NMPC and ALOS, spec §11's metrics), and the paper's path flown by
# track.py with the default and the tuned weights.
task: path_following
horizon: 10
gradient: implicit
optimizer:
  _target_: optax.adam
  learning_rate: 0.02
clip: 1.0
steps: 10
samples: 200                # K: 40 s per loop
loss:
  heading: 1.0              # w_ψ [m²/rad²], against the path's tangent less the trim's crab
  effort: 1.0e-4            # w_u [m²/(rad/s)²]
  settle: 10.0              # the first 10 s (joining the path) not counted
  position: norm            # the cross-track error (smoothed norm), as path_metrics reports it
  progress: 10.0            # w_s: the squared lag behind the schedule, a fraction of the run
sections:                   # the starting weights' path (the Riccati P is at the 1 m/s line)
  - {speed: 1.0, yaw_rate_deg: 0.0, duration: 80.0, start: [0.0, 0.0, 0.0]}
train:
  - {current: [0.0, 0.0, 0.0], eta: [0.0, 1.5, 0.5], nu: [0.8, 0.0, 0.0], sections: [
      {speed: 1.2, yaw_rate_deg: 0.0, duration: 15.0, start: [0.0, 0.0, 0.0]},
      {speed: 1.2, yaw_rate_deg: 2.5, duration: 20.0}, {speed: 0.8, yaw_rate_deg: 0.0, duration: 30.0}]}
  - {current: [0.0, 0.0, 0.0], eta: [0.0, -1.0, -0.8], nu: [0.6, 0.0, 0.0], sections: [
      {speed: 0.8, yaw_rate_deg: 0.0, duration: 12.0, start: [0.0, 0.0, 0.0]},
      {speed: 1.3, yaw_rate_deg: -2.5, duration: 20.0}, {speed: 0.9, yaw_rate_deg: 2.0, duration: 30.0}]}
  - {current: [0.0, 0.0, 0.0], eta: [0.5, 0.8, -0.3], nu: [0.9, 0.0, 0.0], sections: [
      {speed: 1.0, yaw_rate_deg: 2.0, duration: 15.0, start: [0.0, 0.0, 0.0]},
      {speed: 1.3, yaw_rate_deg: 0.0, duration: 15.0}, {speed: 1.0, yaw_rate_deg: -1.5, duration: 30.0}]}
  - {current: [0.1, -0.15, 0.0], mode: aware, eta: [-1.0, -0.5, -0.4], nu: [0.7, 0.0, 0.0], sections: [
      {speed: 1.2, yaw_rate_deg: 0.0, duration: 15.0, start: [0.0, 0.0, 0.0]},
      {speed: 1.2, yaw_rate_deg: 2.5, duration: 20.0}, {speed: 0.8, yaw_rate_deg: 0.0, duration: 30.0}]}
  - {current: [-0.15, 0.05, 0.0], mode: aware, eta: [0.0, 1.0, 0.8], nu: [0.6, 0.0, 0.0], sections: [
      {speed: 0.8, yaw_rate_deg: 0.0, duration: 12.0, start: [0.0, 0.0, 0.0]},
      {speed: 1.3, yaw_rate_deg: -2.5, duration: 20.0}, {speed: 0.9, yaw_rate_deg: 2.0, duration: 30.0}]}
  - {current: [0.05, 0.15, 0.0], mode: aware, eta: [0.0, -0.5, 0.2], nu: [1.0, 0.0, 0.0], sections: [
      {speed: 1.0, yaw_rate_deg: 2.0, duration: 15.0, start: [0.0, 0.0, 0.0]},
      {speed: 1.3, yaw_rate_deg: 0.0, duration: 15.0}, {speed: 1.0, yaw_rate_deg: -1.5, duration: 30.0}]}
heldout:
  - {current: [0.0, 0.0, 0.0], eta: [0.0, 1.0, 0.3], nu: [0.9, 0.0, 0.0], sections: [
      {speed: 1.1, yaw_rate_deg: 0.0, duration: 10.0, start: [0.0, 0.0, 0.0]},
      {speed: 1.1, yaw_rate_deg: -2.0, duration: 20.0}, {speed: 1.0, yaw_rate_deg: 1.5, duration: 30.0}]}
  - {current: [0.12, 0.1, 0.0], mode: aware, eta: [0.3, -0.8, -0.2], nu: [0.8, 0.0, 0.0], sections: [
      {speed: 0.9, yaw_rate_deg: 1.5, duration: 15.0, start: [0.0, 0.0, 0.0]},
      {speed: 1.2, yaw_rate_deg: 0.0, duration: 15.0}, {speed: 1.2, yaw_rate_deg: 2.5, duration: 30.0}]}
  - {current: [-0.1, -0.12, 0.0], mode: aware, eta: [-0.3, 0.5, 0.4], nu: [1.0, 0.0, 0.0], sections: [
      {speed: 1.0, yaw_rate_deg: -1.5, duration: 15.0, start: [0.0, 0.0, 0.0]},
      {speed: 0.9, yaw_rate_deg: 0.0, duration: 15.0}, {speed: 1.3, yaw_rate_deg: -2.0, duration: 30.0}]}
track_runs:                 # the paper's path, no current ({weights}: this run's weights_after.json)
  - {name: n10_default, args: [task=path_following, controller.horizon=10, current=none,
                               controller.realtime=false, plots=false]}
  - {name: n10_tuned, args: [task=path_following, controller.horizon=10, current=none,
                             weights=from_file, "weights.file={weights}",
                             controller.realtime=false, plots=false]}
hydra:
  run:
    dir: outputs/tune/path_following/${now:%Y-%m-%d_%H-%M-%S}
