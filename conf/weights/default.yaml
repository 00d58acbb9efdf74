# The project's defaults (docs/design.md, "Default weights"): Bryson scales (Q_jj = 1/scale²) and a
# terminal P from the discrete Riccati equation at the first section's trim.
nu: [0.5, 0.5, 0.2]        # ν_e: u, v [m/s], r [rad/s]
eta: [1.0, 1.0, 0.5]       # η_e: x, y [m], ψ [rad]
integral: [10.0, 10.0]     # x_i [m s]
delay: [40.0, 40.0]        # x_n [rad/s]
input: [40.0, 40.0]        # R: n_c, n_d [rad/s]
terminal: riccati
terminal_factor: 10.0      # unused with terminal: riccati
