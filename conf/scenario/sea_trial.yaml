# The sea-trial analogue: the paper's trajectory and initial state, but a plant that differs from
# the model (10 % on every hydrodynamic coefficient and k_T), a propeller lag and sensor noise.
name: sea_trial
sections:
  - {speed: 1.0, yaw_rate_deg: 0.0, duration: 72.0, start: [0.0, 0.0, 0.0]}
  - {speed: 1.5, yaw_rate_deg: -3.0, duration: 30.0}
  - {speed: 1.0, yaw_rate_deg: 1.6, duration: 225.0}
initial:
  eta: [0.0, -1.0, -0.7853981633974483]
  nu: [0.6, 0.0, 0.0]
plant:
  substeps: 4
  motor_time_constant: 0.3            # first-order propeller lag τ [s]
  pose_noise: [0.1, 0.1, 0.01]        # std of x, y [m], ψ [rad]
  velocity_noise: [0.02, 0.02, 0.005] # std of u, v [m/s], r [rad/s]
  mismatch: 0.1                       # via nmpc_jax.perturb_vehicle (the pessimistic direction)
duration: null
