"""The real-time iteration (acados's SQP-RTI) as a solver of its own: exactly k Gauss–Newton
iterations per sample, warm started by the NMPC's shift, with no convergence test and no
linearisation after the last step.

`GaussNewtonOptions.real_time(k)` run by `gauss_newton_run` gives the same iterates, but
linearises again at the last one (the model, gradient and stop tests of an iteration that
will never be taken): of the k linearisations, k Riccati sweeps and ≥ k line-search rollouts
of a sample, that is one linearisation in k + 1, about a third of the work at k = 1. Here
the k steps are unrolled (k is static), the last with `linearise=False`, so a sample costs

    k linearisations + k Riccati recursions + (line-search trials) rollouts,

and no `lax.while_loop` over iterations (under `vmap` every lane does the same work; only
the line search's backtracking loop runs to the slowest lane). The returned `Solution` has
U and J̄(U) at the last iterate; its gradient is the one at the iterate before (the last
linearisation point), and `iterations` = k with result MAX_ITERATIONS (LINE_SEARCH_FAILED
where no trial was accepted: U is then the last accepted iterate). Numbers: the same U as
`GaussNewtonOptions.real_time(k)` to rounding (tests/test_gauss_newton.py).

`run(..., max_iterations=m)` (the wall-clock runner's chunks) falls back to `gauss_newton_run`
with the real-time options: resumable, with the linearisation after every step.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax

from nmpc_jax._util.checks import require
from nmpc_jax._util.pytree import frozen_pytree, static
from nmpc_jax.ocp.objective import value_objective
from nmpc_jax.solvers.gauss_newton import (
    GaussNewtonOptions,
    GaussNewtonState,
    gauss_newton_init,
    gauss_newton_run,
    gauss_newton_solution,
    gauss_newton_step,
)
from nmpc_jax.solvers.loop import real_time_options
from nmpc_jax.solvers.solution import Solution

__all__ = ["RealTimeIteration"]


@frozen_pytree
@dataclasses.dataclass(frozen=True)
class RealTimeIteration:
    """The real-time iteration (module docstring), a `nmpc_jax.solvers.protocol.Solver`.

    options: the Gauss–Newton line search, damping and curvature weight (its stop rules and
    budgets are replaced by the real-time rule, `nmpc_jax.solvers.loop.real_time_options`:
    max_iterations = k, cost_tol = grad_tol = 0); iterations_per_sample: k, an integer ≥ 1
    (static: the steps are unrolled)."""

    options: GaussNewtonOptions = GaussNewtonOptions()
    iterations_per_sample: int = static(1)

    def __post_init__(self):
        require(
            isinstance(self.options, GaussNewtonOptions),
            "options",
            "expected nmpc_jax.GaussNewtonOptions",
            type(self.options),
        )
        self.real_time_options()  # checks k (the real-time rule's check)
        object.__setattr__(self, "iterations_per_sample", int(self.iterations_per_sample))

    @property
    def max_iterations(self) -> int:
        """k, the iterations of every solve (the NMPC's budget check reads it)."""
        return self.iterations_per_sample

    @property
    def fixed_iterations(self) -> bool:
        """True: every solve runs k iterations (its MAX_ITERATIONS is no budget hit)."""
        return True

    def real_time_options(self) -> GaussNewtonOptions:
        """The Gauss–Newton options of k iterations without a convergence test."""
        return real_time_options(GaussNewtonOptions(*self.options), self.iterations_per_sample)

    def init(self, fun, x0: jax.Array, args: Any, H0=None) -> GaussNewtonState:
        """`gauss_newton_init` (one linearisation at the warm start ``x0``)."""
        return gauss_newton_init(self.options.model(), x0, args)

    def run(self, fun, state: GaussNewtonState, args: Any, max_iterations=None):
        """The k steps (identity on a done state); with ``max_iterations``, `gauss_newton_run`."""
        o = self.real_time_options()
        model = self.options.model()
        if max_iterations is not None:
            return gauss_newton_run(model, value_objective, state, args, o, max_iterations)
        k = self.iterations_per_sample
        for j in range(k):
            state = gauss_newton_step(model, value_objective, state, args, o, j < k - 1)
        return state

    def solution(self, state: GaussNewtonState) -> Solution:
        """`gauss_newton_solution`."""
        return gauss_newton_solution(state)
