"""The solvers by name, each built from the fields of its options class: the one table that
the experiments' config (`controller.solver`) and the benchmarks read.

    "bfgs"          `BFGSOptions`; with k iterations per sample: those options under the
                    real-time rule (`nmpc_jax.solvers.loop.real_time_options`: max_iterations
                    = k, cost_tol = grad_tol = 0)
    "gauss_newton"  `GaussNewtonOptions`; with k: the real-time iteration `RealTimeIteration`
                    of k Gauss–Newton iterations (no linearisation after the last)
    "rti"           `RealTimeIteration` (k = 1 unless given), the fields those of
                    `GaussNewtonOptions`

Every solver built here has `fixed_iterations` (True where each solve runs a set number of
iterations, so that MAX_ITERATIONS is no budget hit: `nmpc_jax.analysis.metrics`).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

from nmpc_jax._util.checks import require
from nmpc_jax.solvers.bfgs import BFGSOptions
from nmpc_jax.solvers.checks import concrete
from nmpc_jax.solvers.gauss_newton import GaussNewtonOptions
from nmpc_jax.solvers.loop import real_time_options
from nmpc_jax.solvers.rti import RealTimeIteration

__all__ = ["SOLVERS", "SolverKind", "build_solver"]


def _real_time_iteration(options: GaussNewtonOptions, k: int) -> RealTimeIteration:
    return RealTimeIteration(real_time_options(options, k), k)


class SolverKind(NamedTuple):
    """A named solver: its options class (whose fields configure it), what it becomes with
    k iterations per sample (`real_time(options, k)`), and its k when none is given (None:
    not a real-time solver)."""

    options: type
    real_time: Callable[[Any, int], Any]
    iterations_per_sample: int | None = None

    def build(self, iterations_per_sample: int | None = None, **fields):
        """The solver from `fields`, concrete values of its options' fields (a config's: None,
        a list or an array is refused, keyed "solver.<field>"; the options check the ranges),
        with `iterations_per_sample` = k (None: this kind's default) its real-time form."""
        for key, value in fields.items():
            require(concrete(value), f"solver.{key}", "must be a number", value)
        options = self.options(**fields)
        k = self.iterations_per_sample if iterations_per_sample is None else iterations_per_sample
        return options if k is None else self.real_time(options, k)


SOLVERS: dict[str, SolverKind] = {
    "bfgs": SolverKind(BFGSOptions, real_time_options),
    "gauss_newton": SolverKind(GaussNewtonOptions, _real_time_iteration),
    "rti": SolverKind(GaussNewtonOptions, _real_time_iteration, 1),
}


def build_solver(name: str, iterations_per_sample: int | None = None, **fields):
    """`SOLVERS[name].build(iterations_per_sample, **fields)`; an unknown name raises
    ValueError keyed "controller.solver" with the allowed names."""
    if not isinstance(name, str) or name not in SOLVERS:
        raise ValueError(f"controller.solver: unknown option {name!r}, allowed: {list(SOLVERS)}")
    return SOLVERS[name].build(iterations_per_sample, **fields)
