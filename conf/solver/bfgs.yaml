# BFGS with a strong-Wolfe line search, the paper's stop rule |ΔJ̄| < 1e-2 and a budget.
cost_tol: 1.0e-2
grad_tol: 1.0e-8
max_iterations: 100
max_evaluations: 1000
c1: 1.0e-4
c2: 0.9
max_linesearch_steps: 20
first_step: 1.0
approx_wolfe: 100.0
