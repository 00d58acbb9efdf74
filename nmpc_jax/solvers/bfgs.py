"""Generic, fully jitted quasi-Newton BFGS minimiser (Nocedal & Wright, Algorithm 6.1).

The objective is a static Python callable ``fun(x, args) -> (f, g)`` returning the scalar value
and its gradient (same shape as ``x``).  ``x`` may have any shape (the MPC uses ``U`` of shape
``(N, 2)``); internally it is flattened to ``n = x.size`` and the inverse Hessian approximation
``H`` is ``(n, n)``.  ``args`` is an arbitrary pytree passed through unchanged: new numbers in it
never recompile.

Iteration ``k``: direction ``d = -H g``; strong-Wolfe line search
(:mod:`nmpc_jax.solvers.linesearch`) gives ``x+ = x + a d``; with ``s = x+ - x``, ``y = g+ - g``
and ``rho = 1 / (y.s)`` the inverse BFGS update (N&W eq. 6.17) is::

    H+ = (I - rho s y^T) H (I - rho y s^T) + rho s s^T
       = H - rho (s (H y)^T + (H y) s^T) + (rho^2 y^T H y + rho) s s^T      (O(n^2)).

How to jit: ``fun`` must be static and the same Python object between calls (define it once;
a fresh ``lambda``/``functools.partial`` per call recompiles), e.g.
``solve = jax.jit(bfgs_minimize, static_argnames="fun")`` then ``solve(fun, x0, args)``, or
``jax.jit(functools.partial(bfgs_minimize, fun))``.  :class:`BFGSOptions` works both ways:
pass it as an ordinary (traced) argument -- it is a pytree, and every field, the loop bounds
included, may be a traced scalar, so changing options does not recompile -- or as a static
argument (a NamedTuple of Python numbers is hashable; each distinct value compiles once).
For ``vmap``, close over ``fun`` (``jax.vmap(functools.partial(bfgs_minimize, fun))``).

The stop rule, the result codes and the bounded loop are those of every solver
(`nmpc_jax.solvers.loop`, `nmpc_jax.solvers.solution`); `bfgs_solve` minimises the horizon
cost J̄(U) of a tracking problem.
"""

from __future__ import annotations

import functools
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from nmpc_jax.ocp.objective import objective
from nmpc_jax.ocp.problem import TrackingProblem
from nmpc_jax.ocp.rollout import check_shapes
from nmpc_jax.solvers import loop
from nmpc_jax.solvers.checks import CheckedOptions, concrete, number
from nmpc_jax.solvers.linesearch import ObjectiveFn, wolfe_line_search
from nmpc_jax.solvers.solution import Result, Solution, SolverStats

Array = jax.Array

__all__ = [
    "BFGSOptions",
    "BFGSState",
    "bfgs_init",
    "bfgs_minimize",
    "bfgs_run",
    "bfgs_solution",
    "bfgs_solve",
    "bfgs_step",
    "inverse_update",
]


class _BFGSFields(NamedTuple):
    cost_tol: float = 1e-2
    grad_tol: float = 1e-8
    max_iterations: int = 100
    max_evaluations: int = 1000
    c1: float = 1e-4
    c2: float = 0.9
    max_linesearch_steps: int = 20
    first_step: float = 1.0
    approx_wolfe: float = 100.0


class BFGSOptions(CheckedOptions, _BFGSFields):
    """Solver options: a hashable NamedTuple (static use) and a pytree (traced use).

    cost_tol ≥ 0: stop when ``|f_j - f_{j-1}| < cost_tol`` after a step (absolute; 0 disables).
    grad_tol ≥ 0: stop when ``||g||_inf < grad_tol`` (or g = 0).
    max_iterations ≥ 1: maximum number of BFGS iterations.
    max_evaluations ≥ 1: budget of calls of ``fun`` (initial evaluation and line search
      included; 1: the start's evaluation is the whole budget, no iteration runs).
    c1, c2: strong-Wolfe constants, 0 < c1 < c2 < 1.  max_linesearch_steps ≥ 1: evaluations
      per line search.
    first_step > 0: length ``||a d||`` of the first trial step while ``H`` is the unscaled
      identity (start without ``H0``, or after a reset): trial ``a = min(1, first_step /
      ||g||_2)``.  Afterwards the unit quasi-Newton step ``a = 1`` is tried first.
    approx_wolfe ≥ 0: roundoff allowance of the line search's approximate-Wolfe fallback, in
      units of ``eps(dtype) |f|`` (``approx_tol = approx_wolfe * eps``); it lets the solver
      converge to gradient accuracy when f differences drown in rounding error.  0: pure
      strong Wolfe.

    The fields are checked at construction (`nmpc_jax.solvers.checks`: concrete values only),
    a bad one raising ValueError "solver.<field>: <rule>, got <value>".
    """

    __slots__ = ()

    def _check(self) -> None:
        loop.check_stop_rule(self)
        wolfe = "(strong Wolfe: 0 < c1 < c2 < 1)"
        number("solver.c1", self.c1, f"in (0, 1) {wolfe}", lambda v: 0 < v < 1)
        c1 = self.c1 if concrete(self.c1) else 0
        number("solver.c2", self.c2, f"in (c1 = {c1}, 1) {wolfe}", lambda v: c1 < v < 1)
        number("solver.first_step", self.first_step, "> 0", lambda v: v > 0)
        number("solver.approx_wolfe", self.approx_wolfe, "≥ 0 (0: pure strong Wolfe)",
               lambda v: v >= 0)  # fmt: skip

    @property
    def fixed_iterations(self) -> bool:
        """No convergence test: every solve runs max_iterations iterations
        (`nmpc_jax.solvers.loop.fixed_iterations`)."""
        return loop.fixed_iterations(self)

    # The solver interface (`nmpc_jax.solvers.protocol.Solver`): these options are the BFGS solver.
    def init(self, fun: ObjectiveFn, x0: Array, args: Any, H0: Array | None = None) -> BFGSState:
        """`bfgs_init`: evaluate ``fun`` at ``x0``."""
        return bfgs_init(fun, x0, args, H0)

    def run(self, fun: ObjectiveFn, state: BFGSState, args: Any, max_iterations=None) -> BFGSState:
        """`bfgs_run` with these options: up to ``max_iterations`` more iterations."""
        return bfgs_run(fun, state, args, self, max_iterations)

    def solution(self, state: BFGSState) -> Solution:
        """`bfgs_solution`: the state as a `Solution`."""
        return bfgs_solution(state)


class BFGSState(NamedTuple):
    """Solver state (a pytree; under ``vmap`` every leaf gets a leading batch axis).

    x, g: shape of ``x0``; f, f_prev, step: ``()`` in the dtype of ``x0``; H: ``(n, n)``;
    iteration, evaluations, linesearch_evaluations (calls of ``fun`` by line searches),
    skipped_updates (steps whose curvature ``y.s`` was too small for an update), result: ``()``
    int32 (`nmpc_jax.Result`); done: ``()`` bool;
    step: last accepted line-search step; scale_pending: ``H`` is the unscaled identity and
    will be scaled by ``y.s / y.y`` (N&W eq. 6.20) before the next update.
    """

    x: Array
    f: Array
    g: Array
    H: Array
    iteration: Array
    evaluations: Array
    linesearch_evaluations: Array
    skipped_updates: Array
    f_prev: Array
    result: Array
    done: Array
    step: Array
    scale_pending: Array


def _evaluate(fun, x, args):
    f, g = fun(x, args)
    return jnp.asarray(f, x.dtype).reshape(()), jnp.asarray(g, x.dtype).reshape(x.shape)


def bfgs_init(fun: ObjectiveFn, x0: Array, args: Any, H0: Array | None = None) -> BFGSState:
    """Evaluate ``fun`` at ``x0`` and build the initial state.

    ``H0=None``: ``H = I``, scaled by ``y.s / y.y`` at the first update (N&W eq. 6.20).  Otherwise
    ``H0`` (``(n, n)``, symmetric positive definite, e.g. the ``inverse_hessian`` of a previous
    solve for a warm start) is used as is.  A non-finite ``x0``, ``f`` or ``g`` gives a done state
    with code ``NONFINITE``.
    """
    x0 = loop.as_floating(x0)
    dtype, n = x0.dtype, x0.size
    f, g = _evaluate(fun, x0, args)
    result, done = loop.start_result(x0, f, g)
    if H0 is None:
        H, pending = jnp.eye(n, dtype=dtype), True
    else:
        H, pending = jnp.asarray(H0, dtype).reshape(n, n), False
    zero = loop.int32(0)
    return BFGSState(
        x=x0,
        f=f,
        g=g,
        H=H,
        iteration=zero,
        evaluations=loop.int32(1),
        linesearch_evaluations=zero,
        skipped_updates=zero,
        f_prev=jnp.asarray(jnp.inf, dtype),
        result=result,
        done=done,
        step=jnp.zeros((), dtype),
        scale_pending=jnp.asarray(pending),
    )


def inverse_update(H, s, y, moved, pending, y_norm, s_norm):
    """The guarded inverse BFGS update of one iteration: (H+, curv_ok, pending+).

    s = x+ − x, y = g+ − g: (n,); H: (n, n); moved: () a step was taken; pending: () H is the
    unscaled identity, to be scaled by yᵀs / yᵀy (N&W eq. 6.20) first; y_norm, s_norm: ‖y‖,
    ‖s‖ (passed in, so that a differentiated caller can use a norm safe at 0). The update
    (module docstring) is applied only when yᵀs > sqrt(eps) ‖y‖ ‖s‖ (curv_ok), else H stays.
    """
    eye = jnp.eye(H.shape[0], dtype=H.dtype)
    ys, yy = jnp.dot(y, s), jnp.dot(y, y)
    curv_ok = moved & (ys > jnp.sqrt(jnp.finfo(H.dtype).eps) * y_norm * s_norm)
    H = jnp.where(pending & curv_ok, (ys / jnp.where(curv_ok, yy, 1.0)) * eye, H)
    rho = 1.0 / jnp.where(curv_ok, ys, 1.0)
    Hy = H @ y
    H_upd = (
        H
        - rho * (jnp.outer(s, Hy) + jnp.outer(Hy, s))
        + (rho * rho * jnp.dot(y, Hy) + rho) * jnp.outer(s, s)
    )
    H = jnp.where(curv_ok, 0.5 * (H_upd + H_upd.T), H)  # exact symmetry despite fused FMAs
    return H, curv_ok, pending & ~curv_ok


def _iterate(fun, s: BFGSState, args, o: BFGSOptions) -> BFGSState:
    """One BFGS iteration from a state that is not done."""
    dtype, shape, n = s.x.dtype, s.x.shape, s.x.size
    xf, gf = s.x.reshape(-1), s.g.reshape(-1)
    eye = jnp.eye(n, dtype=dtype)

    # Direction; a non-descent d = -H g (H lost positive definiteness) resets H to I.
    d = -(s.H @ gf)
    dp = jnp.dot(d, gf)
    descent = jnp.isfinite(dp) & (dp < 0)
    H = jnp.where(descent, s.H, eye)
    pending = s.scale_pending | ~descent
    d = jnp.where(descent, d, -gf)
    init_step = jnp.where(pending, jnp.minimum(1.0, o.first_step / jnp.linalg.norm(d)), 1.0)

    def flat_fun(z, a):
        f, g = fun(z.reshape(shape), a)
        return f, jnp.asarray(g).reshape(-1)

    budget = jnp.minimum(o.max_linesearch_steps, o.max_evaluations - s.evaluations)
    ls = wolfe_line_search(
        flat_fun,
        xf,
        s.f,
        gf,
        d,
        args,
        c1=o.c1,
        c2=o.c2,
        init_step=init_step,
        max_steps=budget,
        approx_tol=o.approx_wolfe * jnp.finfo(dtype).eps,
    )
    moved = ls.step > 0

    sv, yv = ls.x - xf, ls.g - gf
    H, curv_ok, pending = inverse_update(
        H, sv, yv, moved, pending, jnp.sqrt(jnp.dot(yv, yv)), jnp.linalg.norm(sv)
    )

    # A failed search with a BFGS matrix is retried once along steepest descent (H reset).
    retry = ~moved & ~pending
    failed = ~moved & pending
    H = jnp.where(retry, eye, H)
    pending = pending | retry

    evaluations = s.evaluations + ls.evaluations
    iteration = s.iteration + 1
    code = loop.iteration_result(moved, failed, ls.f, s.f, ls.g, evaluations, iteration, o)
    return BFGSState(
        x=ls.x.reshape(shape),
        f=ls.f,
        g=ls.g.reshape(shape),
        H=H,
        iteration=iteration,
        evaluations=evaluations,
        linesearch_evaluations=s.linesearch_evaluations + ls.evaluations,
        skipped_updates=s.skipped_updates + (moved & ~curv_ok).astype(jnp.int32),
        f_prev=s.f,
        result=code.astype(jnp.int32),
        done=code != Result.RUNNING,  # one of the four stop rules fired
        step=ls.step,
        scale_pending=pending,
    )


def _cast_options(options: BFGSOptions, dtype) -> BFGSOptions:
    fl = lambda v: jnp.asarray(v, dtype)  # noqa: E731
    return BFGSOptions(
        cost_tol=fl(options.cost_tol),
        grad_tol=fl(options.grad_tol),
        max_iterations=loop.int32(options.max_iterations),
        max_evaluations=loop.int32(options.max_evaluations),
        c1=fl(options.c1),
        c2=fl(options.c2),
        max_linesearch_steps=loop.int32(options.max_linesearch_steps),
        first_step=fl(options.first_step),
        approx_wolfe=fl(options.approx_wolfe),
    )


def bfgs_step(
    fun: ObjectiveFn, state: BFGSState, args: Any, options: BFGSOptions = BFGSOptions()
) -> BFGSState:
    """Advance by one iteration (identity on a done state), with the stop rule of
    `nmpc_jax.solvers.loop`: before stepping, a converged gradient or a spent budget marks the
    state done without calling ``fun``; after it, CONVERGED if ``|f+ - f| < cost_tol`` or
    ``||g+||_inf < grad_tol``, LINE_SEARCH_FAILED if no decrease was found along steepest
    descent (a failure with a BFGS matrix first resets ``H`` to the identity and tries again
    next iteration), MAX_EVALUATIONS / MAX_ITERATIONS when a budget runs out.  The returned
    iterate is always finite.
    """
    o = _cast_options(options, state.x.dtype)
    return loop.guarded_step(lambda s: _iterate(fun, s, args, o), state, o)


def bfgs_run(
    fun: ObjectiveFn,
    state: BFGSState,
    args: Any,
    options: BFGSOptions = BFGSOptions(),
    max_iterations: int | Array | None = None,
) -> BFGSState:
    """Apply :func:`bfgs_step` until done, or at most ``max_iterations`` times (the bounded,
    resumable loop of `nmpc_jax.solvers.loop.run`; ``max_iterations`` may be traced)."""
    return loop.run(lambda s: bfgs_step(fun, s, args, options), state, max_iterations)


def bfgs_solution(state: BFGSState) -> Solution:
    """Package a state as a :class:`Solution`.  Iterates are finite by construction; a
    non-finite ``x0`` (code NONFINITE) has its non-finite entries replaced by 0.
    ``stats.safeguarded_iterations`` counts the skipped curvature updates."""
    x = loop.finite_iterate(state.x)
    stats = SolverStats(state.evaluations, state.linesearch_evaluations, state.skipped_updates)
    return Solution(x, state.f, state.g, state.iteration, state.result, stats, state.H)


def bfgs_minimize(
    fun: ObjectiveFn,
    x0: Array,
    args: Any,
    options: BFGSOptions = BFGSOptions(),
    H0: Array | None = None,
) -> Solution:
    """Minimise ``fun(., args)`` from ``x0`` (any shape, floating dtype; float32 or float64).

    ``H0``: optional ``(n, n)`` inverse Hessian for a warm start (default: scaled identity).
    Jit with ``fun`` static (see the module docstring); vmap over ``x0``/``args``/``H0``.
    """
    state = bfgs_init(fun, x0, args, H0)
    return bfgs_solution(bfgs_run(fun, state, args, options))


@functools.partial(jax.jit, static_argnames="gradient")
def bfgs_solve(
    prob: TrackingProblem, U0, x0, ref, options=BFGSOptions(), *, gradient="adjoint", H0=None
):
    """Minimise the horizon cost J̄(U) from U0: (N, 2) with BFGS and a strong-Wolfe line search.

    gradient: "adjoint" (the Hamiltonian sweep, default) or "ad" (reverse-mode AD).
    Returns `nmpc_jax.Solution` with U = x = U*: (N, 2). Jitted (`gradient` is static, the
    problem's static fields are part of its pytree structure): the first call with new shapes
    compiles, later calls reuse the executable; it composes with an outer `jit`/`vmap`.
    """
    fun = objective(gradient)
    check_shapes(prob, U0, x0, ref)
    state = bfgs_init(fun, U0, (prob, x0, ref), H0)
    return bfgs_solution(bfgs_run(fun, state, (prob, x0, ref), options))
