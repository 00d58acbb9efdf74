# The NMPC of paper §III (with the LQR baseline alongside, same Q and R).
kind: nmpc
horizon: 30               # N
integral: true            # integral action on the position error
solver: bfgs              # bfgs | gauss_newton (its options: the solver group)
gradient: adjoint         # adjoint (the Hamiltonian sweep) | ad
tail: repeat              # last warm-start entry: repeat | trim
keep_hessian: false       # warm start the BFGS matrix too (shifted one stage)
frozen: false             # the paper's frozen current trim instead of the preview
integral_limit: 10.0      # anti-windup: clip of x_i [m s]
integral_gate: 2.0        # anti-windup: integrate only while the position error is below [m]
realtime: true            # wall-clock runner (real solve times); false: the jitted scan
budget: null              # wall-clock budget per step [s]; null: 1.25 T_s
chunk: 2                  # BFGS iterations per jitted call of the wall-clock runner
abort_policy: iterate     # command sent when the budget aborts a solve: iterate (the aborted
                          # iterate's) | keep_once (keep on the first abort in a row) | keep
                          # (the previous command, the paper's rule); docs/realtime.md
slowdown: 1.0             # the runner's measured times × slowdown: simulates a slower computer
baseline: true            # also run the baselines (the LQR; on a path the LOS and tracking runs)
recovery:                 # hand over to the LQR law while far off (nmpc_jax.control.supervisor)
  enabled: false
  enter: 3.0              # [m] position error above which the LQR law takes over
  leave: 1.0              # [m] position error below which the NMPC takes back
