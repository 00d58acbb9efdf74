"""The solver interface that `NMPC` drives, so that a new solver plugs in without editing it.

A solver is an object (a pytree of its options: its numbers may be traced) with three methods
over an objective `fun(x, args) -> (f, ∂f/∂x)` (`nmpc_jax.ocp.objective`):

    state = solver.init(fun, x0, args, H0=None)          # evaluate at the warm start x0
    state = solver.run(fun, state, args, max_iterations=None)   # iterate, resumable
    sol = solver.solution(state)                          # a `nmpc_jax.Solution`

- `H0`: a warm-start curvature the solver may use or ignore (BFGS: its inverse Hessian, see
  `NMPC(keep_hessian=True)`); `Solution.inverse_hessian` gives it back.
- `run` advances by at most `max_iterations` more iterations (None: all its budget allows), so
  the wall-clock runner can call it in chunks; it is the identity on a done state.
- The state is a NamedTuple pytree with at least `x` (the iterate, finite), `done`: () bool and
  `result`: () int32 (`nmpc_jax.Result` codes; the NMPC marks a skipped solve done with
  SKIPPED through `_replace`).
- Everything is traceable: `jit`, `vmap` (each lane its own iteration count) and, for the
  implicit derivative, the solution must be a stationary point of `fun`.
- The solution's fields, result codes and statistics (`nmpc_jax.solvers.solution`) mean the
  same for every solver; a solver with a set number of iterations per solve says so by a
  `fixed_iterations` attribute (True), which the metrics' callers read
  (`nmpc_jax.analysis.metrics.budget_hit_codes`).

`nmpc_jax.BFGSOptions` is the BFGS of paper §III with its stop rules (the default of every
NMPC); `nmpc_jax.solvers.registry` names the built-in solvers. docs/extending.md shows how to
add another.
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

from nmpc_jax.solvers.solution import Solution


@runtime_checkable
class Solver(Protocol):
    """The solver interface (module docstring). `isinstance(s, Solver)` checks the methods."""

    def init(self, fun, x0, args, H0=None) -> Any: ...

    def run(self, fun, state, args, max_iterations=None) -> Any: ...

    def solution(self, state) -> Solution: ...
