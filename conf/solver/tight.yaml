# Solve every step to a tight gradient tolerance (to study the effect of the paper's stop rule).
cost_tol: 0.0
grad_tol: 1.0e-8
max_iterations: 500
max_evaluations: 5000
c1: 1.0e-4
c2: 0.9
max_linesearch_steps: 20
first_step: 1.0
approx_wolfe: 100.0
