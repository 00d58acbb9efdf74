"""The solvers of a horizon problem: the interface (`protocol`), the strong-Wolfe line search
(`linesearch`), BFGS (`bfgs`), the Riccati recursion (`riccati`), Gauss–Newton
(`gauss_newton`) and its real-time iteration (`rti`). They see a problem only through its
objective and stage linearisations (`nmpc_jax.ocp`), never a craft."""
