"""Tests of the jitted BFGS minimiser (float64, strict dtype promotion via conftest)."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.optimize
from helpers import compile_count

from nmpc_jax.solvers.bfgs import (
    BFGSOptions,
    BFGSState,
    bfgs_init,
    bfgs_minimize,
    bfgs_run,
    bfgs_step,
)
from nmpc_jax.solvers.solution import Result, Solution, result_name

solve = jax.jit(bfgs_minimize, static_argnames="fun")
TIGHT = BFGSOptions(cost_tol=0.0, grad_tol=1e-11, max_iterations=200)


def quadratic(x, args):
    """0.5 x^T A x - b^T x."""
    A, b = args
    return 0.5 * x @ (A @ x) - b @ x, A @ x - b


def rosen(x, args):
    def f(x):
        return jnp.sum(100.0 * (x[1:] - x[:-1] ** 2) ** 2 + (1.0 - x[:-1]) ** 2)

    return jax.value_and_grad(f)(x)


def spd_problem(n=6, seed=0):
    rng = np.random.default_rng(seed)
    Qm, _ = np.linalg.qr(rng.normal(size=(n, n)))
    A = Qm @ np.diag(np.logspace(0.0, 2.0, n)) @ Qm.T
    return jnp.asarray(A), jnp.asarray(rng.normal(size=n))


def test_quadratic_known_minimiser():
    A, b = spd_problem()
    sol = solve(quadratic, jnp.zeros(6), (A, b), TIGHT)
    x_star = np.linalg.solve(A, b)
    assert int(sol.result) == Result.CONVERGED, result_name(sol.result)
    np.testing.assert_allclose(sol.x, x_star, rtol=1e-8, atol=0.0)
    np.testing.assert_allclose(sol.cost, -0.5 * b @ x_star, rtol=1e-12, atol=0.0)
    assert sol.x.shape == (6,) and sol.inverse_hessian.shape == (6, 6)
    # Warm start with the exact inverse Hessian: one Newton step, accepted at a = 1.
    warm = solve(quadratic, jnp.zeros(6), (A, b), TIGHT, H0=jnp.linalg.inv(A))
    np.testing.assert_allclose(warm.x, x_star, rtol=1e-10, atol=0.0)
    assert int(warm.iterations) == 1 and int(warm.stats.evaluations) == 2
    # An indefinite H0 gives an ascent direction: H is reset to the identity, still converges.
    reset = solve(quadratic, jnp.zeros(6), (A, b), TIGHT, H0=-jnp.eye(6))
    assert int(reset.result) == Result.CONVERGED, result_name(reset.result)
    np.testing.assert_allclose(reset.x, x_star, rtol=1e-8, atol=0.0)


# ---- Linear-quadratic horizon problem: U of shape (N, nu), as in the MPC. ----
N_STAGES, NX, NU = 10, 3, 2


def lq_cost(U, args):
    x0, A, B, Q, R, P = args

    def cost(U):
        def stage(x, u):
            return A @ x + B @ u, 0.5 * (x @ Q @ x + u @ R @ u)

        xN, costs = jax.lax.scan(stage, x0, U)
        return jnp.sum(costs) + 0.5 * xN @ P @ xN

    return jax.value_and_grad(cost)(U)


def lq_problem(seed=0):
    rng = np.random.default_rng(seed)
    dt = 0.2
    A = np.array([[1.0, dt, 0.0], [0.0, 1.0, dt], [0.0, -0.3, 0.9]])
    B = rng.normal(size=(NX, NU)) * 0.5
    Q, R, P = np.diag([1.0, 0.5, 0.2]), np.diag([0.1, 0.2]), 5.0 * np.eye(NX)
    x0 = rng.normal(size=NX) * 2.0
    return tuple(jnp.asarray(a) for a in (x0, A, B, Q, R, P))


def lq_reference(args):
    """Direct solve of the stacked normal equations.

    X = Phi x0 + Gamma U (X = x_1..x_N), (Gamma^T Qb Gamma + Rb) U = -Gamma^T Qb Phi x0.
    """
    x0, A, B, Q, R, P = (np.asarray(a) for a in args)
    Phi = np.vstack([np.linalg.matrix_power(A, k + 1) for k in range(N_STAGES)])
    Gamma = np.zeros((N_STAGES * NX, N_STAGES * NU))
    for k in range(N_STAGES):  # x_{k+1} = sum_j A^{k-j} B u_j
        for j in range(k + 1):
            Gamma[k * NX : (k + 1) * NX, j * NU : (j + 1) * NU] = (
                np.linalg.matrix_power(A, k - j) @ B
            )
    Qb = np.kron(np.eye(N_STAGES), Q)
    Qb[-NX:, -NX:] = P  # x_N is weighted by P, x_0 is fixed
    Rb = np.kron(np.eye(N_STAGES), R)
    U = np.linalg.solve(Gamma.T @ Qb @ Gamma + Rb, -Gamma.T @ Qb @ Phi @ x0)
    X = Phi @ x0 + Gamma @ U
    cost = 0.5 * (x0 @ Q @ x0 + X @ Qb @ X + U @ Rb @ U)
    return U.reshape(N_STAGES, NU), cost


def test_linear_quadratic_horizon():
    args = lq_problem()
    U_star, cost_star = lq_reference(args)
    sol = solve(lq_cost, jnp.zeros((N_STAGES, NU)), args, TIGHT)
    assert int(sol.result) == Result.CONVERGED, result_name(sol.result)
    assert sol.x.shape == (N_STAGES, NU) and sol.grad.shape == (N_STAGES, NU)
    assert sol.inverse_hessian.shape == (N_STAGES * NU, N_STAGES * NU)
    rel = np.linalg.norm(np.asarray(sol.x) - U_star) / np.linalg.norm(U_star)
    assert rel < 1e-8
    np.testing.assert_allclose(sol.cost, cost_star, rtol=1e-12, atol=0.0)


def test_rosenbrock_matches_scipy():
    x0 = np.array([-1.2, 1.0])
    sol = solve(rosen, jnp.asarray(x0), None, TIGHT)
    ref = scipy.optimize.minimize(
        lambda x: float(rosen(jnp.asarray(x), None)[0]),
        x0,
        jac=lambda x: np.asarray(rosen(jnp.asarray(x), None)[1]),
        method="BFGS",
        options={"gtol": 1e-10},
    )
    assert int(sol.result) == Result.CONVERGED, result_name(sol.result)
    np.testing.assert_allclose(sol.x, ref.x, rtol=1e-8, atol=1e-8)
    np.testing.assert_allclose(sol.x, [1.0, 1.0], rtol=1e-9, atol=0.0)
    np.testing.assert_allclose(sol.cost, ref.fun, rtol=0.0, atol=1e-15)


def test_strong_wolfe_at_every_accepted_step():
    opts = BFGSOptions(cost_tol=0.0, grad_tol=1e-9)
    step = jax.jit(bfgs_step, static_argnames="fun")
    state = bfgs_init(rosen, jnp.array([-1.2, 1.0, 0.5, 0.8]), None)
    accepted = 0
    for _ in range(opts.max_iterations + 1):
        if bool(state.done):
            break
        new = step(rosen, state, None, opts)
        s = np.asarray(new.x - state.x)
        if np.any(s != 0.0):
            accepted += 1
            gs0, gs1 = float(state.g @ s), float(new.g @ s)
            assert gs0 < 0.0
            # Sufficient decrease, up to the roundoff allowance of the approximate-Wolfe fallback.
            slack = opts.approx_wolfe * np.finfo(np.float64).eps * abs(float(state.f))
            assert float(new.f) <= float(state.f) + opts.c1 * gs0 + slack
            assert abs(gs1) <= opts.c2 * abs(gs0) * (1.0 + 1e-10)
            # The inverse Hessian stays symmetric positive definite.
            np.testing.assert_allclose(new.H, new.H.T, rtol=1e-14, atol=0.0)
            assert np.min(np.linalg.eigvalsh(np.asarray(new.H))) > 0.0
        state = new
    assert bool(state.done) and accepted >= 10
    assert int(state.result) in (Result.CONVERGED, Result.LINE_SEARCH_FAILED)
    assert float(jnp.max(jnp.abs(state.g))) < 1e-6


def ball_cost(x, args):
    """Quadratic with minimiser c inside the unit ball; `bad` (NaN or inf) outside it."""
    c, w, bad = args
    val, grad = jnp.sum(w * (x - c) ** 2), 2.0 * w * (x - c)
    outside = jnp.sum(x**2) > 1.0
    return jnp.where(outside, bad, val), jnp.where(outside, bad, grad)


@pytest.mark.parametrize("bad", [jnp.inf, jnp.nan])
def test_nonfinite_outside_ball_still_converges(bad):
    c = jnp.array([0.5, -0.3, 0.2])
    args = (c, jnp.array([1.0, 10.0, 100.0]), jnp.asarray(bad))
    opts = TIGHT._replace(first_step=50.0)  # the first trial step lands far outside the ball
    sol = solve(ball_cost, jnp.array([-0.5, 0.5, -0.5]), args, opts)
    assert int(sol.result) == Result.CONVERGED, result_name(sol.result)
    assert np.all(np.isfinite(np.asarray(sol.x)))
    np.testing.assert_allclose(sol.x, c, rtol=1e-9, atol=0.0)


def test_nonfinite_start():
    def log_cost(x, args):
        return jnp.sum(jnp.log(x)), 1.0 / x

    sol = solve(log_cost, jnp.array([1.0, -1.0]), None, TIGHT)
    assert int(sol.result) == Result.NONFINITE and result_name(sol.result) == "NONFINITE"
    np.testing.assert_array_equal(sol.x, [1.0, -1.0])
    assert int(sol.iterations) == 0 and int(sol.stats.evaluations) == 1
    x0 = jnp.zeros(6).at[2].set(jnp.nan)
    sol = solve(quadratic, x0, spd_problem(), TIGHT)
    assert int(sol.result) == Result.NONFINITE
    np.testing.assert_array_equal(sol.x, np.zeros(6))  # non-finite entries replaced by 0


def test_resume_in_chunks_equals_one_run():
    run = jax.jit(bfgs_run, static_argnames="fun")
    opts = BFGSOptions(cost_tol=0.0, grad_tol=1e-10)
    state0 = bfgs_init(rosen, jnp.array([-1.2, 1.0, 0.5, 0.8]), None)
    k = 7
    once = run(rosen, state0, None, opts, 2 * k)
    half = run(rosen, state0, None, opts, k)
    twice = run(rosen, half, None, opts, k)
    assert int(half.iteration) == k and int(once.iteration) == 2 * k
    for a, b in zip(jax.tree.leaves(once), jax.tree.leaves(twice)):
        np.testing.assert_array_equal(a, b)
    # Chunks of k until done reproduce the full solve.
    state = state0
    while not bool(state.done):
        state = run(rosen, state, None, opts, k)
    full = solve(rosen, state0.x, None, opts)  # another program: rounding may differ
    np.testing.assert_allclose(state.x, full.x, rtol=1e-12, atol=1e-14)
    assert int(state.iteration) == int(full.iterations)


def test_new_args_and_options_do_not_recompile():
    traces = {"n": 0}

    def counted(x, args):
        traces["n"] += 1
        return quadratic(x, args)

    jitted = jax.jit(bfgs_minimize, static_argnames="fun")
    A, b = spd_problem(seed=1)
    sol1 = jitted(counted, jnp.zeros(6), (A, b), TIGHT)
    n_traced = traces["n"]
    assert n_traced > 0
    A2, b2 = spd_problem(seed=2)
    x0, options = jnp.ones(6), TIGHT._replace(grad_tol=1e-10)
    compiled = compile_count()
    sol2 = jitted(counted, x0, (A2, b2), options)
    assert traces["n"] == n_traced and compile_count() == compiled
    np.testing.assert_allclose(sol1.x, np.linalg.solve(A, b), rtol=1e-8, atol=0.0)
    np.testing.assert_allclose(sol2.x, np.linalg.solve(A2, b2), rtol=1e-8, atol=0.0)


def test_vmap_matches_loop():
    rng = np.random.default_rng(4)
    x0s = jnp.asarray(rng.uniform(-1.5, 1.5, size=(4, 2)))
    opts = BFGSOptions(cost_tol=0.0, grad_tol=1e-9)
    batched = jax.jit(jax.vmap(functools.partial(bfgs_minimize, rosen), in_axes=(0, None, None)))
    out = batched(x0s, None, opts)
    assert isinstance(out, Solution) and out.x.shape == (4, 2)
    assert out.inverse_hessian.shape == (4, 2, 2)
    for i in range(x0s.shape[0]):
        ref = solve(rosen, x0s[i], None, opts)
        np.testing.assert_allclose(out.x[i], ref.x, rtol=1e-9, atol=1e-12)
        assert abs(int(out.iterations[i]) - int(ref.iterations)) <= 1  # rounding may differ
        assert int(out.result[i]) == int(ref.result)
    # Batch over args: several right-hand sides b of the quadratic.
    A, _ = spd_problem()
    bs = jnp.asarray(rng.normal(size=(3, 6)))
    sols = jax.jit(jax.vmap(lambda b: bfgs_minimize(quadratic, jnp.zeros(6), (A, b), TIGHT)))(bs)
    np.testing.assert_allclose(sols.x, np.linalg.solve(A, bs.T).T, rtol=1e-8, atol=1e-10)
    assert np.all(np.asarray(sols.result) == Result.CONVERGED)


def test_float32():
    args = tuple(a.astype(jnp.float32) for a in lq_problem())
    opts = BFGSOptions(cost_tol=0.0, grad_tol=1e-4)
    sol = solve(lq_cost, jnp.zeros((N_STAGES, NU), jnp.float32), args, opts)
    for leaf in (sol.x, sol.cost, sol.grad, sol.inverse_hessian):
        assert leaf.dtype == jnp.float32
    U_star, _ = lq_reference(args)
    assert int(sol.result) in (Result.CONVERGED, Result.LINE_SEARCH_FAILED)
    np.testing.assert_allclose(sol.x, U_star, rtol=1e-3, atol=1e-3)


def test_budgets_and_codes():
    x0 = jnp.array([-1.2, 1.0])
    sol = solve(rosen, x0, None, BFGSOptions(cost_tol=0.0, max_iterations=3))
    assert int(sol.result) == Result.MAX_ITERATIONS and int(sol.iterations) == 3
    sol = solve(rosen, x0, None, BFGSOptions(cost_tol=0.0, max_evaluations=5))
    assert int(sol.result) == Result.MAX_EVALUATIONS and int(sol.stats.evaluations) == 5
    assert int(sol.stats.linesearch_evaluations) == 4
    # Default cost_tol = 1e-2 (absolute): stops early, with a finite iterate of lower cost.
    sol = solve(rosen, x0, None, BFGSOptions())
    assert int(sol.result) == Result.CONVERGED and float(sol.cost) < 24.2
    # Already at the minimiser: converged without any iteration.
    sol = solve(rosen, jnp.ones(2), None, TIGHT)
    assert int(sol.result) == Result.CONVERGED and int(sol.iterations) == 0
    assert isinstance(bfgs_init(rosen, x0, None), BFGSState)
    # Options as a static (hashable) argument instead of a pytree.
    static = jax.jit(bfgs_minimize, static_argnames=("fun", "options"))
    sol = static(rosen, x0, None, options=TIGHT)
    assert int(sol.result) == Result.CONVERGED
    np.testing.assert_allclose(sol.x, [1.0, 1.0], rtol=1e-9, atol=0.0)
    assert result_name(Result.LINE_SEARCH_FAILED) == "LINE_SEARCH_FAILED"
    assert result_name(99) == "UNKNOWN(99)"


@pytest.mark.parametrize(
    "fields, key",
    [
        (dict(c2=2.0), "solver.c2"),
        (dict(c1=0.95), "solver.c2"),  # c2 = 0.9 ≤ c1
        (dict(c1=0.0), "solver.c1"),
        (dict(c1=True), "solver.c1"),
        (dict(cost_tol=-1e-3), "solver.cost_tol"),
        (dict(grad_tol=float("nan")), "solver.grad_tol"),
        (dict(max_iterations=0), "solver.max_iterations"),
        (dict(max_evaluations=2.5), "solver.max_evaluations"),
        (dict(max_linesearch_steps="5"), "solver.max_linesearch_steps"),
        (dict(first_step=0.0), "solver.first_step"),
        (dict(approx_wolfe=-1.0), "solver.approx_wolfe"),
    ],
)
def test_options_check_their_fields(fields, key):
    with pytest.raises(ValueError, match=f"^{key}: .*, got "):
        BFGSOptions(**fields)
    with pytest.raises(ValueError, match=f"^{key}: "):
        BFGSOptions()._replace(**fields)


def test_checked_options_still_trace():
    """JAX rebuilds the options with tracers, arrays, None and placeholders: those pass
    unchecked, so jit, vmap (its axis trees too) and tree_map keep working."""
    A, b = spd_problem()
    minimize = functools.partial(bfgs_minimize, quadratic)
    direct = minimize(jnp.zeros(6), (A, b), TIGHT)
    traced = jax.jit(lambda o: minimize(jnp.zeros(6), (A, b), o))(TIGHT)
    np.testing.assert_array_equal(traced.x, direct.x)
    batch = jax.tree_util.tree_map(lambda v: jnp.stack([jnp.asarray(v)] * 2), TIGHT)
    lanes = jax.vmap(lambda o: minimize(jnp.zeros(6), (A, b), o))(batch)
    np.testing.assert_allclose(lanes.x[1], direct.x, rtol=1e-12, atol=0.0)
    # an axis tree of the options' own type: only cost_tol batched (0), the rest broadcast
    axes = BFGSOptions(*[None] * len(BFGSOptions._fields))._replace(cost_tol=0)
    tols = TIGHT._replace(cost_tol=jnp.array([0.0, 0.0]))
    lanes = jax.vmap(lambda o: minimize(jnp.zeros(6), (A, b), o), in_axes=(axes,))(tols)
    np.testing.assert_allclose(lanes.x[0], direct.x, rtol=1e-12, atol=0.0)
    assert jax.tree_util.tree_map(lambda v: None, TIGHT) == (None,) * len(TIGHT)
