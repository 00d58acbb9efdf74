"""One stop rule and one iteration loop for the descent solvers (BFGS, Gauss–Newton and the
real-time iteration), and the gradient test that the unrolled iteration
(`nmpc_jax.learning.differentiable`) shares.

The options o give the tolerances cost_tol, grad_tol ≥ 0 (0 disables) and the budgets
max_iterations, max_evaluations (evaluations of the objective, the one at the start included).
A solver state carries at least x, f, g, iteration, evaluations, result (`Result`) and done.

- At the start (`start_result`): NONFINITE, and done, when x0, f(x0) or g(x0) is not finite.
- Before an iteration (`stop_before_step`): CONVERGED when ‖g‖_∞ < grad_tol or g = 0
  (`gradient_converged`), MAX_EVALUATIONS when evaluations ≥ max_evaluations, MAX_ITERATIONS
  when iteration ≥ max_iterations; the state is then done and nothing is evaluated.
- After an iteration (`iteration_result`): CONVERGED when it moved and |f_j − f_{j−1}| <
  cost_tol or g_j passes the gradient test; LINE_SEARCH_FAILED when it failed within the
  evaluation budget; MAX_EVALUATIONS, MAX_ITERATIONS when a budget is spent; else RUNNING.

The real-time iteration (`real_time_options`): max_iterations = k and cost_tol = grad_tol = 0,
so every solve runs exactly k iterations (fewer only where g = 0, a line search fails or the
evaluations run out); such options run a fixed number of iterations (`fixed_iterations`).

The driver (`run`): a step that is the identity on a done state (`guarded_step`), applied by a
bounded `lax.while_loop` until done or at most m more times (m may be traced), so that running
k then k more iterations gives the state of 2k at once: a real-time runner advances a solver
in jitted chunks and resumes.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
from jax import lax

from nmpc_jax._util.checks import is_int, require
from nmpc_jax.solvers.checks import integer, number
from nmpc_jax.solvers.solution import Result

Array = jax.Array

__all__ = [
    "as_floating",
    "check_stop_rule",
    "finite_iterate",
    "fixed_iterations",
    "gradient_converged",
    "guarded_step",
    "int32",
    "iteration_result",
    "real_time_options",
    "run",
    "start_result",
    "stop_before_step",
]


def check_stop_rule(o) -> None:
    """The options' tolerances and budgets, checked at their construction
    (`nmpc_jax.solvers.checks`): cost_tol, grad_tol finite ≥ 0; max_iterations ≥ 1 (a solver
    that may not iterate is none; a zero budget is max_evaluations = 1, the start's evaluation
    alone), max_evaluations ≥ 1, max_linesearch_steps ≥ 1, integers."""
    for name in ("cost_tol", "grad_tol"):
        number(f"solver.{name}", getattr(o, name), "≥ 0 (0: off)", lambda v: v >= 0)
    for name in ("max_iterations", "max_evaluations", "max_linesearch_steps"):
        integer(f"solver.{name}", getattr(o, name), 1)


def int32(v) -> Array:
    """v as a () int32 array (the solvers' counters and result codes)."""
    return jnp.asarray(v, jnp.int32)


def as_floating(x0) -> Array:
    """x0 as an array of a floating dtype (an integer one becomes the default float)."""
    x0 = jnp.asarray(x0)
    if not jnp.issubdtype(x0.dtype, jnp.floating):
        x0 = x0.astype(jnp.asarray(1.0).dtype)
    return x0


def start_result(x0, f, g) -> tuple[Array, Array]:
    """(result, done) of a state at x0 with f(x0), g(x0): RUNNING, or NONFINITE and done."""
    finite = jnp.isfinite(f) & jnp.all(jnp.isfinite(g)) & jnp.all(jnp.isfinite(x0))
    return jnp.where(finite, Result.RUNNING, Result.NONFINITE).astype(jnp.int32), ~finite


def finite_iterate(x) -> Array:
    """The iterate of a `Solution`: finite by construction, except a non-finite x0 (code
    NONFINITE), whose non-finite entries become 0."""
    return jnp.where(jnp.isfinite(x), x, 0.0)


def gradient_converged(g, grad_tol) -> Array:
    """() bool: ‖g‖_∞ < grad_tol, or g = 0 (stationary even with grad_tol = 0)."""
    gnorm = jnp.max(jnp.abs(g))
    return (gnorm < grad_tol) | (gnorm == 0)


def stop_before_step(state, o):
    """The state, marked done where it is not yet and its gradient has converged (CONVERGED)
    or a budget is spent (MAX_EVALUATIONS, else MAX_ITERATIONS); o: options cast to arrays."""
    converged = gradient_converged(state.g, o.grad_tol)
    out_eval = state.evaluations >= o.max_evaluations
    out_iter = state.iteration >= o.max_iterations
    stop = ~state.done & (converged | out_eval | out_iter)
    code = jnp.select(
        [converged, out_eval], [Result.CONVERGED, Result.MAX_EVALUATIONS], Result.MAX_ITERATIONS
    ).astype(jnp.int32)
    return state._replace(
        done=state.done | stop, result=jnp.where(stop, code, state.result).astype(jnp.int32)
    )


def iteration_result(moved, failed, f_new, f_old, g_new, evaluations, iteration, o) -> Array:
    """The result code after one iteration (module docstring): moved, failed: () bool; f_new,
    f_old: the cost after and before; g_new: the gradient after; evaluations, iteration: the
    counters after; o: options cast to arrays."""
    small = (jnp.abs(f_new - f_old) < o.cost_tol) | gradient_converged(g_new, o.grad_tol)
    out_eval = evaluations >= o.max_evaluations
    return jnp.select(
        [moved & small, failed & ~out_eval, out_eval, iteration >= o.max_iterations],
        [
            Result.CONVERGED,
            Result.LINE_SEARCH_FAILED,
            Result.MAX_EVALUATIONS,
            Result.MAX_ITERATIONS,
        ],
        Result.RUNNING,
    )


def guarded_step(iterate: Callable, state, o):
    """One step: `stop_before_step`, then `iterate(state)` (one iteration from a state that is
    not done) unless the state is done; the identity on a done state."""
    state = stop_before_step(state, o)
    return lax.cond(state.done, lambda s: s, iterate, state)


def run(step: Callable, state, max_iterations: int | Array | None = None):
    """Apply `step` (identity on a done state) until the state is done, or at most
    `max_iterations` times (None: until done); a bounded `lax.while_loop`, resumable,
    `max_iterations` may be traced."""
    limit = None if max_iterations is None else int32(max_iterations)

    def cond(c):
        s, k = c
        return ~s.done if limit is None else ~s.done & (k < limit)

    def body(c):
        s, k = c
        return step(s), k + 1

    return lax.while_loop(cond, body, (state, int32(0)))[0]


def real_time_options(options: Any, iterations_per_sample: int):
    """The real-time iteration's options (module docstring): `options` (a `BFGSOptions` or a
    `GaussNewtonOptions`) with max_iterations = k = iterations_per_sample (a Python or NumPy
    integer ≥ 1, checked) and cost_tol = grad_tol = 0."""
    k = iterations_per_sample
    require(is_int(k) and k >= 1, "solver.iterations_per_sample", "must be an integer ≥ 1", k)
    return options._replace(max_iterations=iterations_per_sample, cost_tol=0.0, grad_tol=0.0)


def fixed_iterations(options: Any) -> bool:
    """Whether options with concrete tolerances run a fixed number of iterations per solve:
    no convergence test (cost_tol = grad_tol = 0, as `real_time_options` sets them), so every
    solve ends at max_iterations by design (MAX_ITERATIONS is then no budget hit)."""
    return bool(options.cost_tol == 0 and options.grad_tol == 0)
