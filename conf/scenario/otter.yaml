# The paper's §IV reference shape scaled to the Otter USV (vehicle=otter; docs/vehicle_otter.md):
# a line, a quarter circle to port, a full circle to starboard, at speeds and turn rates the
# Otter flies with room on both propellers (trims in docs/vehicle_otter.md). The paper's
# DELFIMx circles have radii 28.6 m and 35.8 m; the Otter, 2 m long against ~4.5 m, flies
# them at about half the radius: 11.5 m and 14.3 m. 1.2 m/s is just above the 1.19 m/s where
# its straight-line motion becomes open-loop unstable in sway–yaw.
#   python experiments/track.py vehicle=otter scenario=otter
name: otter
sections:
  - {speed: 1.0, yaw_rate_deg: 0.0, duration: 40.0, start: [0.0, 0.0, 0.0]}
  - {speed: 1.2, yaw_rate_deg: -6.0, duration: 15.0}
  - {speed: 1.0, yaw_rate_deg: 4.0, duration: 90.0}
initial:
  eta: [0.0, -1.0, -0.7853981633974483]   # η0 = [x, y, ψ]: 1 m off the line, 45° heading error
  nu: [0.6, 0.0, 0.0]                      # ν0 = [u, v, r]
plant:
  substeps: 4                   # RK4 sub-steps per sample
  motor_time_constant: null     # the craft's own: the Otter's propeller lag T_n = 0.1 s
  pose_noise: [0.0, 0.0, 0.0]
  velocity_noise: [0.0, 0.0, 0.0]
  mismatch: 0.0
duration: null                  # simulate the whole reference (145 s)
