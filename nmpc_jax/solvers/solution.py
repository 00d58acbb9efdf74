"""What every solver returns: the result codes (`Result`), the statistics (`SolverStats`) and
the solution (`Solution`, as optimistix returns one). No solver owns them: BFGS
(`nmpc_jax.solvers.bfgs`), Gauss–Newton (`nmpc_jax.solvers.gauss_newton`), the real-time
iteration (`nmpc_jax.solvers.rti`) and any solver plugged into the NMPC
(`nmpc_jax.solvers.protocol`) fill the same fields with the same meaning.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax

Array = jax.Array

__all__ = ["Result", "Solution", "SolverStats", "result_name"]


class Result:
    """Integer result codes of a solver state and its `Solution` (``result`` field)."""

    RUNNING = -1  #: not finished yet (only seen in intermediate states)
    CONVERGED = 0  #: |f_j - f_{j-1}| < cost_tol or ||g||_inf < grad_tol (or g == 0)
    MAX_ITERATIONS = 1  #: options.max_iterations iterations done
    LINE_SEARCH_FAILED = 2  #: no decrease found even along steepest descent
    NONFINITE = 3  #: f or g (or x) at the starting point is NaN/inf
    MAX_EVALUATIONS = 4  #: options.max_evaluations calls of the objective used
    SKIPPED = 5  #: not solved: the closed loop had stopped the run (``stop_error``)


_RESULT_NAMES = {v: k for k, v in vars(Result).items() if k.isupper()}


def result_name(code: Any) -> str:
    """Name of a result code (a Python int or a concrete scalar array), e.g. ``"CONVERGED"``."""
    code = int(code)
    return _RESULT_NAMES.get(code, f"UNKNOWN({code})")


class SolverStats(NamedTuple):
    """Counters of one solve, all ``()`` int32, the same meaning for every solver.

    evaluations: evaluations of the objective, the one at the start included (BFGS: calls of
      ``fun(x) -> (f, g)``; Gauss–Newton and the real-time iteration: linearisations
      ``(f, g, StageModel)`` and line-search costs f); the budget `max_evaluations` counts them.
    linesearch_evaluations: of those, the ones made by line searches (BFGS: the strong-Wolfe
      search's calls of ``fun``; Gauss–Newton: the Armijo backtracking's trial costs).
    safeguarded_iterations: iterations whose safeguard fired (BFGS: the step was taken but the
      curvature update skipped, yᵀs too small; Gauss–Newton: the Gauss–Newton step was not a
      finite descent direction and the iteration fell back to steepest descent).
    """

    evaluations: Array
    linesearch_evaluations: Array
    safeguarded_iterations: Array


class Solution(NamedTuple):
    """The result of a solve; ``x``, ``grad`` have the shape of ``x0``.

    x: the last iterate (finite); cost: f(x), ``()``; grad: the last gradient (the real-time
    iteration's: at the last linearisation point); iterations, result: ``()`` int32 (`Result`);
    stats: `SolverStats`; inverse_hessian: ``(n, n)``, n = x.size, the curvature the solver
    hands back for a warm start (BFGS: its inverse Hessian approximation; a solver without
    one: the identity).
    """

    x: Array
    cost: Array
    grad: Array
    iterations: Array
    result: Array
    stats: SolverStats
    inverse_hessian: Array

    @property
    def U(self) -> Array:
        """The minimiser under the tracking problem's name, U*: (N, 2) (the array ``x``)."""
        return self.x
