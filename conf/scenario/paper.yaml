# The paper's §IV trajectory and initial state, a perfect plant (the simulation scenario).
name: paper
sections:                       # a 72 m line, a quarter circle to port, a full circle to starboard
  - {speed: 1.0, yaw_rate_deg: 0.0, duration: 72.0, start: [0.0, 0.0, 0.0]}
  - {speed: 1.5, yaw_rate_deg: -3.0, duration: 30.0}
  - {speed: 1.0, yaw_rate_deg: 1.6, duration: 225.0}
initial:
  eta: [0.0, -1.0, -0.7853981633974483]   # η0 = [x, y, ψ]: 1 m off the line, 45° heading error
  nu: [0.6, 0.0, 0.0]                      # ν0 = [u, v, r]
plant:
  substeps: 4                   # RK4 sub-steps per sample
  motor_time_constant: null    # the craft's own lag (catamaran: none; the Otter: T_n = 0.1 s)
  pose_noise: [0.0, 0.0, 0.0]
  velocity_noise: [0.0, 0.0, 0.0]
  mismatch: 0.0
duration: null                  # simulate the whole reference (327 s)
