"""Two rules of the Gauss–Newton solver that its convergence tests never exercise: the line
search's sufficient-decrease (Armijo) test deciding the step — with c1 = 0.9 the full step,
although it lowers the cost, is rejected, and the accepted step is the first of 1, ½, ¼, …
that passes the test replayed here on the horizon cost itself — and the real-time iteration
forcing its tolerances to zero (options whose tolerances would stop at once still run
exactly k iterations)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import random_case

import nmpc_jax as nj
from nmpc_jax.ocp.objective import value_objective
from nmpc_jax.solvers.gauss_newton import gauss_newton_init, gauss_newton_step
from nmpc_jax.solvers.loop import real_time_options
from nmpc_jax.solvers.riccati import riccati_direction

N = 6
C1 = 0.9  # > ½: a Newton-like full step fails the test (f(x + d) ≈ f + ½ gᵀd)


@pytest.fixture(scope="module")
def case():
    prob, U0, x0, window = random_case(5, N, False)
    return prob, 0.1 * U0, x0, window


@jax.jit
def _init(U, args, options):
    return gauss_newton_init(options.model(), U, args)


@jax.jit
def _step(state, args, options):
    """One iteration; the options are traced, so every test shares this one program."""
    return gauss_newton_step(options.model(), value_objective, state, args, options)


def one_step(U, args, options):
    return _step(_init(U, args, options), args, options)


_direction = jax.jit(riccati_direction)


_cost = jax.jit(nj.horizon_cost)


def armijo_replayed(prob, U0, x0, window, options):
    """(accepted step a, trials, J̄(U0), direction): the backtracking test on J̄ itself,
    along the Riccati direction of the model at U0."""
    start = _init(U0, (prob, x0, window), options)  # J̄, ∂J̄/∂U and the model at U0
    f0, g, d = start.f, start.g, _direction(start.model, options.damping)
    slope = float(jnp.sum(g * d))
    assert slope < 0
    allowance = options.approx_armijo * np.finfo(np.float64).eps * abs(float(f0))
    a = 1.0
    for trial in range(1, options.max_linesearch_steps + 1):
        f = float(_cost(prob, U0 + a * d, x0, window))
        if f <= float(f0) + options.c1 * a * slope + allowance:
            return a, trial, float(f0), d
        a *= options.shrink
    raise AssertionError("no step accepted")


def test_sufficient_decrease_decides_the_step(case):
    prob, U0, x0, window = case
    options = nj.GaussNewtonOptions(c1=C1, shrink=0.5)
    a, trials, f0, d = armijo_replayed(prob, U0, x0, window, options)
    # the test decides: the full step lowers the cost, yet it is rejected
    assert float(_cost(prob, U0 + d, x0, window)) < f0
    assert a < 1.0 and trials >= 2
    s = one_step(U0, (prob, x0, window), options)
    assert float(s.step) == a
    assert int(s.linesearch_evaluations) == trials
    np.testing.assert_allclose(np.asarray(s.x), np.asarray(U0 + a * d), rtol=1e-12, atol=1e-12)
    # with the default c1 (1e-4) the full step passes
    s = one_step(U0, (prob, x0, window), nj.GaussNewtonOptions(shrink=0.5))
    assert float(s.step) == 1.0 and int(s.linesearch_evaluations) == 1


def test_real_time_forces_the_tolerances_to_zero(case):
    prob, U0, x0, window = case
    loose = nj.GaussNewtonOptions(cost_tol=1e6, grad_tol=1e6, max_iterations=50)
    rt = real_time_options(loose, 3)
    assert (rt.cost_tol, rt.grad_tol, rt.max_iterations) == (0.0, 0.0, 3)
    assert nj.GaussNewtonOptions.real_time(3, cost_tol=1e6, grad_tol=1e6) == rt._replace(
        max_evaluations=1000
    )
    # the loose options alone stop before the first iteration (‖g‖ < grad_tol) ...
    args = (prob, x0, window)
    state = _init(U0, args, loose)
    stopped = _step(state, args, loose)
    assert int(stopped.iteration) == 0 and int(stopped.result) == nj.Result.CONVERGED
    # ... while the real-time options run k = 3 iterations, and stop there
    for _ in range(3):
        state = _step(state, args, rt)
    assert int(state.iteration) == 3 and int(state.result) == nj.Result.MAX_ITERATIONS
    assert int(_step(state, args, rt).iteration) == 3
    # the real-time iteration solver runs its steps with the same forced options
    assert nj.RealTimeIteration(loose, 3).real_time_options() == rt
