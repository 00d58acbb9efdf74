"""The solvers of a horizon problem: the interface (`protocol`), what every solver returns
(`solution`: result codes, statistics, the solution), the one stop rule and iteration loop
(`loop`), the options' checks (`checks`), the strong-Wolfe line search (`linesearch`), BFGS
(`bfgs`), the Riccati recursion (`riccati`), Gauss–Newton (`gauss_newton`), its real-time
iteration (`rti`) and the solvers by name (`registry`). They see a problem only through its
objective and stage linearisations (`nmpc_jax.ocp`), never a craft."""
