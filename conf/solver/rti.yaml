# The real-time iteration (acados's SQP-RTI): one Gauss–Newton iteration per sample, warm
# started by the shift, no convergence test. Use with controller.solver=gauss_newton.
cost_tol: 0.0
grad_tol: 0.0
max_evaluations: 1000
c1: 1.0e-4
shrink: 0.5
max_linesearch_steps: 20
damping: 0.0
first_step: 1.0
approx_armijo: 100.0
input_curvature: 1.0
iterations_per_sample: 1
