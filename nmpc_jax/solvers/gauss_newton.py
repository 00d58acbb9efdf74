"""Generalised Gauss–Newton on the horizon cost's least-squares structure, solved stage-wise.

Iteration j at U (N, 2), with the local model of `nmpc_jax.solvers.riccati` (the stage
linearisations A_i, B_i and the Hessians of the convex outer terms: Q, R, P and the F_S penalties,
quadratic in the violation):

    δU = argmin gᵀδU + ½ δUᵀ (Jᵀ𝓗J + H^uu + μ I) δU    (Riccati recursion, O(N (n_x + n_u)³))

then a backtracking (Armijo) line search on the true cost J̄: the first trial a = 1, then
a ← `shrink` · a, accepting the first a with J̄(U + a δU) ≤ J̄(U) + c1 a gᵀδU + τ |J̄(U)|
(τ = `approx_armijo` · eps: a rounding allowance, so that the solver can reach gradient
accuracy where differences of J̄ drown in rounding). The Gauss–Newton matrix is positive
definite (R ≻ 0), so gᵀδU < 0; should δU still not be a finite descent direction (rounding,
overflow) the iteration falls back to steepest descent with a first step of length
`first_step` (counted in `stats.safeguarded_iterations`). μ = `damping` ≥ 0 is a fixed
Levenberg–Marquardt term on the input block (0: plain Gauss–Newton).

The inputs stay unconstrained (the intrinsic saturation n̄(n) is part of the dynamics).

The stop rule, result codes and loop of every solver (`nmpc_jax.solvers.loop`): CONVERGED
when ‖g‖∞ < grad_tol (or g = 0), or after a step with |J̄_j − J̄_{j−1}| < cost_tol;
LINE_SEARCH_FAILED when no trial is accepted (or the model at the accepted point is not
finite: the iterate is then the last accepted one); MAX_ITERATIONS / MAX_EVALUATIONS (one
evaluation: a linearisation, or a cost of a trial); NONFINITE when the cost or gradient at the
start is not finite.

Real-time iteration (acados's SQP-RTI): `GaussNewtonOptions.real_time(k)` (max_iterations = k,
cost_tol = grad_tol = 0: `nmpc_jax.solvers.loop.real_time_options`) runs exactly k iterations
per sample (fewer only where g = 0 or a line search fails), warm-started by the NMPC's shift;
`nmpc_jax.RealTimeIteration` runs the same iterations without the last linearisation.

The state carries the model at its iterate (`StageModel`, a few N n_x² numbers): each
iteration costs one linearisation and (usually) one cost evaluation. The solver is generic in
the model: `model(x, args) -> (f, g, StageModel)` and `value(x, args) -> f` are static
callables; `GaussNewtonOptions` (the `nmpc_jax.Solver` the NMPC drives) uses the horizon
problem's (`objective.model_objective`, `objective.value_objective`: the tracking or the
path-following problem) and does not call the objective `fun` it is handed (its gradient is
the adjoint sweep of the same model).
"""

from __future__ import annotations

import functools
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
from jax import lax

from nmpc_jax.ocp.objective import model_objective, value_objective
from nmpc_jax.ocp.rollout import check_shapes
from nmpc_jax.ocp.stage_model import StageModel
from nmpc_jax.solvers import loop
from nmpc_jax.solvers.checks import CheckedOptions, number
from nmpc_jax.solvers.riccati import riccati_direction
from nmpc_jax.solvers.solution import Result, Solution, SolverStats

Array = jax.Array

__all__ = [
    "GaussNewtonOptions",
    "GaussNewtonState",
    "gauss_newton_init",
    "gauss_newton_run",
    "gauss_newton_solution",
    "gauss_newton_solve",
    "gauss_newton_step",
]


class _GaussNewtonFields(NamedTuple):
    cost_tol: float = 1e-2
    grad_tol: float = 1e-8
    max_iterations: int = 100
    max_evaluations: int = 1000
    c1: float = 1e-4
    shrink: float = 0.5
    max_linesearch_steps: int = 20
    damping: float = 0.0
    first_step: float = 1.0
    approx_armijo: float = 100.0
    input_curvature: float = 1.0


class GaussNewtonOptions(CheckedOptions, _GaussNewtonFields):
    """Options of the Gauss–Newton solver: a hashable NamedTuple (static use) and a pytree
    (traced use: new numbers never recompile).

    cost_tol, grad_tol, max_iterations, max_evaluations: the stop rules and budgets of
    `BFGSOptions` (the paper's |ΔJ̄| < 1e-2 by default). c1 in (0, 1): the Armijo constant;
    shrink: the backtracking ratio in (0, 1); max_linesearch_steps ≥ 1: cost evaluations per
    line search; damping: μ ≥ 0 on the input block; first_step > 0: ‖a d‖ of the first trial
    of a steepest-descent fallback; approx_armijo ≥ 0: the rounding allowance in units of
    eps · |J̄|; input_curvature: κ ≥ 0, the weight of the saturation/thrust curvature on the
    x_n block (`nmpc_jax.ocp.linearisation`; 0: the plain generalised Gauss–Newton matrix).

    The fields are checked at construction (`nmpc_jax.solvers.checks`: concrete values only),
    a bad one raising ValueError "solver.<field>: <rule>, got <value>".
    """

    __slots__ = ()

    def _check(self) -> None:
        loop.check_stop_rule(self)
        for name, rule, ok in (
            ("c1", "in (0, 1)", lambda v: 0 < v < 1),
            ("shrink", "in (0, 1)", lambda v: 0 < v < 1),
            ("damping", "≥ 0", lambda v: v >= 0),
            ("first_step", "> 0", lambda v: v > 0),
            ("approx_armijo", "≥ 0 (0: plain Armijo)", lambda v: v >= 0),
            ("input_curvature", "≥ 0 (0: plain Gauss–Newton)", lambda v: v >= 0),
        ):
            number(f"solver.{name}", getattr(self, name), rule, ok)

    @classmethod
    def real_time(cls, iterations_per_sample: int = 1, **kwargs) -> GaussNewtonOptions:
        """The real-time iteration: exactly `iterations_per_sample` iterations per solve, no
        convergence test (`nmpc_jax.solvers.loop.real_time_options`); kwargs: the other
        fields."""
        return loop.real_time_options(cls(**kwargs), iterations_per_sample)

    @property
    def fixed_iterations(self) -> bool:
        """No convergence test: every solve runs max_iterations iterations
        (`nmpc_jax.solvers.loop.fixed_iterations`)."""
        return loop.fixed_iterations(self)

    def model(self):
        """The tracking model `model(U, args) -> (J̄, ∂J̄/∂U, StageModel)` with these options' κ."""
        return functools.partial(model_objective, input_curvature=self.input_curvature)

    # The solver interface (`nmpc_jax.solvers.protocol.Solver`); `fun` and `H0` are not used.
    def init(self, fun, x0: Array, args: Any, H0: Array | None = None) -> GaussNewtonState:
        """`gauss_newton_init` on the tracking model at ``x0``."""
        return gauss_newton_init(self.model(), x0, args)

    def run(self, fun, state: GaussNewtonState, args: Any, max_iterations=None):
        """`gauss_newton_run` with these options: up to ``max_iterations`` more iterations."""
        return gauss_newton_run(self.model(), value_objective, state, args, self, max_iterations)

    def solution(self, state: GaussNewtonState) -> Solution:
        """`gauss_newton_solution`: the state as a `Solution`."""
        return gauss_newton_solution(state)


class GaussNewtonState(NamedTuple):
    """Solver state (a pytree; under ``vmap`` every leaf gets a leading batch axis).

    x, g: shape of ``x0``; f, f_prev, step: ``()``; model: the `StageModel` at x;
    iteration, evaluations, linesearch_evaluations (cost evaluations by line searches),
    fallbacks (steepest-descent iterations), result: ``()`` int32; done: ``()`` bool.
    """

    x: Array
    f: Array
    g: Array
    model: StageModel
    iteration: Array
    evaluations: Array
    linesearch_evaluations: Array
    fallbacks: Array
    f_prev: Array
    result: Array
    done: Array
    step: Array


def _evaluate(model, x, args):
    f, g, m = model(x, args)
    return jnp.asarray(f, x.dtype).reshape(()), jnp.asarray(g, x.dtype).reshape(x.shape), m


def _cast(o: GaussNewtonOptions, dtype) -> GaussNewtonOptions:
    fl = lambda v: jnp.asarray(v, dtype)  # noqa: E731
    return GaussNewtonOptions(
        cost_tol=fl(o.cost_tol),
        grad_tol=fl(o.grad_tol),
        max_iterations=loop.int32(o.max_iterations),
        max_evaluations=loop.int32(o.max_evaluations),
        c1=fl(o.c1),
        shrink=fl(o.shrink),
        max_linesearch_steps=loop.int32(o.max_linesearch_steps),
        damping=fl(o.damping),
        first_step=fl(o.first_step),
        approx_armijo=fl(o.approx_armijo),
        input_curvature=fl(o.input_curvature),
    )


def gauss_newton_init(model, x0: Array, args: Any) -> GaussNewtonState:
    """Linearise at ``x0`` and build the initial state (a non-finite ``x0``, cost or gradient
    gives a done state with code NONFINITE)."""
    x0 = loop.as_floating(x0)
    f, g, m = _evaluate(model, x0, args)
    result, done = loop.start_result(x0, f, g)
    zero = loop.int32(0)
    return GaussNewtonState(
        x=x0,
        f=f,
        g=g,
        model=m,
        iteration=zero,
        evaluations=loop.int32(1),
        linesearch_evaluations=zero,
        fallbacks=zero,
        f_prev=jnp.asarray(jnp.inf, x0.dtype),
        result=result,
        done=done,
        step=jnp.zeros((), x0.dtype),
    )


def _iterate(model, value, s: GaussNewtonState, args, o: GaussNewtonOptions, linearise=True):
    """One Gauss–Newton iteration from a state that is not done. linearise=False (static)
    skips the linearisation at the accepted point: f is the line search's cost there, and g
    and the model stay those of the iterate the step was taken from (the real-time
    iteration's last step, `nmpc_jax.solvers.rti`)."""
    dtype = s.x.dtype
    d = riccati_direction(s.model, o.damping).reshape(s.x.shape)
    dp = jnp.sum(d * s.g)
    descent = jnp.isfinite(dp) & (dp < 0) & jnp.all(jnp.isfinite(d))
    d = jnp.where(descent, d, -s.g)
    dp = jnp.where(descent, dp, -jnp.sum(s.g * s.g))
    gnorm2 = jnp.sqrt(jnp.sum(s.g * s.g))
    a0 = jnp.where(descent, 1.0, jnp.minimum(1.0, o.first_step / gnorm2)).astype(dtype)
    allowance = o.approx_armijo * jnp.finfo(dtype).eps * jnp.abs(s.f)
    # one evaluation is kept for the linearisation at the accepted point
    budget = jnp.minimum(o.max_linesearch_steps, o.max_evaluations - s.evaluations - 1)

    def cond(c):
        _, t, found, _ = c
        return ~found & (t < budget)

    def body(c):
        a, t, _, _ = c
        f_t = value(s.x + a * d, args)
        ok = jnp.isfinite(f_t) & (f_t <= s.f + o.c1 * a * dp + allowance)
        return jnp.where(ok, a, o.shrink * a), t + 1, ok, f_t

    start = (a0, loop.int32(0), jnp.asarray(False), s.f)
    a, trials, found, f_trial = lax.while_loop(cond, body, start)
    x_new = jnp.where(found, s.x + a * d, s.x)
    if linearise:
        f_new, g_new, m_new = _evaluate(model, x_new, args)
        evaluations = s.evaluations + trials + 1
    else:
        f_new, g_new, m_new = jnp.where(found, f_trial, s.f), s.g, s.model
        evaluations = s.evaluations + trials
    moved = found & jnp.isfinite(f_new) & jnp.all(jnp.isfinite(g_new))

    iteration = s.iteration + 1
    code = loop.iteration_result(moved, ~moved, f_new, s.f, g_new, evaluations, iteration, o)
    if not linearise:  # a stale model cannot be stepped from: the state is done
        code = jnp.where(code == Result.RUNNING, Result.MAX_ITERATIONS, code)
    keep = lambda new, old: jnp.where(moved, new, old)  # noqa: E731
    return GaussNewtonState(
        x=keep(x_new, s.x),
        f=keep(f_new, s.f),
        g=keep(g_new, s.g),
        # not moved: x_new = x, so m_new is the model at x again (or the state is done)
        model=m_new,
        iteration=iteration,
        evaluations=evaluations,
        linesearch_evaluations=s.linesearch_evaluations + trials,
        fallbacks=s.fallbacks + (~descent).astype(jnp.int32),
        f_prev=s.f,
        result=code.astype(jnp.int32),
        done=code != Result.RUNNING,  # one of the four stop rules fired
        step=jnp.where(moved, a, jnp.zeros_like(a)),
    )


def gauss_newton_step(
    model,
    value,
    state: GaussNewtonState,
    args,
    options: GaussNewtonOptions = GaussNewtonOptions(),
    linearise: bool = True,
) -> GaussNewtonState:
    """Advance by one iteration (identity on a done state), with the stop rule of
    `nmpc_jax.solvers.loop`: before stepping, a converged gradient or a spent budget marks the
    state done without evaluating anything. linearise=False (static): no linearisation at the
    new iterate (`_iterate`); only for a step after which the state is done (its g and model
    are then stale)."""
    o = _cast(options, state.x.dtype)
    return loop.guarded_step(lambda s: _iterate(model, value, s, args, o, linearise), state, o)


def gauss_newton_run(
    model,
    value,
    state: GaussNewtonState,
    args,
    options: GaussNewtonOptions = GaussNewtonOptions(),
    max_iterations=None,
) -> GaussNewtonState:
    """Apply `gauss_newton_step` until done, or at most ``max_iterations`` times (the bounded,
    resumable loop of `nmpc_jax.solvers.loop.run`; ``max_iterations`` may be traced)."""
    step = lambda s: gauss_newton_step(model, value, s, args, options)  # noqa: E731
    return loop.run(step, state, max_iterations)


def gauss_newton_solution(state: GaussNewtonState) -> Solution:
    """The state as a `Solution`. Gauss–Newton keeps no quasi-Newton matrix: its
    ``inverse_hessian`` is the identity (n, n); ``stats.safeguarded_iterations`` counts the
    steepest-descent fallbacks. A non-finite ``x0`` has its non-finite entries replaced by 0."""
    x = loop.finite_iterate(state.x)
    stats = SolverStats(state.evaluations, state.linesearch_evaluations, state.fallbacks)
    eye = jnp.eye(x.size, dtype=x.dtype)
    return Solution(x, state.f, state.g, state.iteration, state.result, stats, eye)


@jax.jit
def gauss_newton_solve(prob, U0, x0, ref, options: GaussNewtonOptions = GaussNewtonOptions()):
    """Minimise the horizon cost J̄(U) of any horizon problem from U0: (N, n_u) by
    Gauss–Newton with a Riccati step and an Armijo line search. Returns
    `nmpc_jax.Solution` with U = x = U*: (N, n_u), the same fields and result
    codes as `bfgs_solve`. Jitted; composes with an outer `jit`/`vmap`."""
    check_shapes(prob, U0, x0, ref)
    args = (prob, x0, ref)
    options = GaussNewtonOptions(*options)
    model = options.model()
    state = gauss_newton_init(model, U0, args)
    return gauss_newton_solution(gauss_newton_run(model, value_objective, state, args, options))
