# Gauss–Newton with a Riccati step and an Armijo line search (controller.solver=gauss_newton),
# the paper's stop rule |ΔJ̄| < 1e-2 and the budget of bfgs.yaml; docs/design.md.
cost_tol: 1.0e-2
grad_tol: 1.0e-8
max_iterations: 100
max_evaluations: 1000
c1: 1.0e-4
shrink: 0.5               # backtracking ratio of the line search
max_linesearch_steps: 20
damping: 0.0              # Levenberg–Marquardt μ on the input block
first_step: 1.0           # first step of a steepest-descent fallback
approx_armijo: 100.0      # rounding allowance, in eps · |J̄|
input_curvature: 1.0      # weight of the saturation/thrust curvature (0: plain Gauss–Newton)
iterations_per_sample: null
