"""Differentiable solves: the implicit (IFT) and unrolled derivatives of U* against central
finite differences, on one solve and on a short closed loop (float64)."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import closed_loop_directional, random_case

import nmpc_jax as nj
from nmpc_jax.learning.differentiable import (
    DifferentiableNMPC,
    ImplicitOptions,
    UnrolledOptions,
    implicit_solution,
    unrolled_run,
)
from nmpc_jax.learning.tuning import (
    Scenarios,
)
from nmpc_jax.ocp.objective import OBJECTIVES
from nmpc_jax.ocp.rollout import cost_unchecked
from nmpc_jax.solvers.bfgs import bfgs_init

TIGHT = nj.BFGSOptions(cost_tol=0.0, grad_tol=1e-12, max_iterations=500, max_evaluations=5000)


def value(U, args):
    prob, x0, ref = args
    return cost_unchecked(prob, U, x0, ref)


@pytest.fixture(scope="module")
def case():
    prob, U, x0, ref = random_case(0, 6, True)
    c = jax.random.normal(jax.random.PRNGKey(3), U.shape)
    return prob, 0.3 * x0, ref, c


def scaled(prob, scale):
    return prob.replace(weights=prob.weights._replace(Q=prob.weights.Q * scale))


@pytest.mark.slow
def test_implicit_gradient_matches_finite_differences(case):
    """d(c·U*)/d(Q scale), /dx0 and /d(reference) by the IFT against central differences of
    the solve to ‖g‖ < 1e-12: step 1e-5, truncation ~1e-10, solver error ~1e-12/1e-5."""
    prob, x0, ref, c = case
    U0 = jnp.zeros((prob.horizon, 2))

    @jax.jit
    def f(scale, x0, nu):
        p, r = scaled(prob, scale), ref._replace(nu=nu)
        sol = nj.bfgs_solve(*jax.lax.stop_gradient((p, U0, x0, r)), TIGHT)
        return jnp.sum(c * implicit_solution((p, x0, r), sol.x))

    grads = jax.grad(f, argnums=(0, 1, 2))(1.0, x0, ref.nu)
    h = 1e-5
    fd_scale = (f(1.0 + h, x0, ref.nu) - f(1.0 - h, x0, ref.nu)) / (2 * h)
    e = jnp.zeros_like(x0).at[3].set(1.0)
    fd_x = (f(1.0, x0 + h * e, ref.nu) - f(1.0, x0 - h * e, ref.nu)) / (2 * h)
    E = jnp.zeros_like(ref.nu).at[2, 0].set(1.0)
    fd_nu = (f(1.0, x0, ref.nu + h * E) - f(1.0, x0, ref.nu - h * E)) / (2 * h)
    np.testing.assert_allclose(grads[0], fd_scale, rtol=1e-5)
    np.testing.assert_allclose(grads[1][3], fd_x, rtol=1e-5)
    np.testing.assert_allclose(grads[2][2, 0], fd_nu, rtol=1e-5)


@pytest.mark.slow
def test_implicit_step_differentiates_through_the_trims():
    """One `DifferentiableNMPC` step: d(c·decided)/ds with the reference's trims n_c + s D,
    against central differences of `NMPC.step` solved to ‖g‖ < 1e-12 (step 1e-5). The trims
    enter twice, through U*(x0, window) and through the command n_c,1 + û_0 itself."""
    vehicle = nj.delfimx()
    n = 5
    ref = nj.piecewise_reference(vehicle, nj.paper_sections(), 0.2, horizon=n)
    nmpc = nj.NMPC(nj.TrackingProblem(vehicle=vehicle, horizon=n, sample_time=0.2), TIGHT)
    ctrl = DifferentiableNMPC(nmpc, "implicit")
    state = nmpc.init(ref)
    y = jnp.concatenate([ref.eta[0] + jnp.array([0.5, -1.0, 0.2]), ref.nu[0]])
    D = jax.random.normal(jax.random.PRNGKey(5), ref.n.shape)
    c = jnp.array([1.0, -0.5])

    def f(controller, s):
        _, out = controller.step(state, y, ref._replace(n=ref.n + s * D), 0)
        return jnp.dot(c, out.decided)

    grad = jax.jit(jax.grad(lambda s: f(ctrl, s)))(0.0)
    plain = jax.jit(lambda s: f(nmpc, s))
    h = 1e-5
    np.testing.assert_allclose(grad, (plain(h) - plain(-h)) / (2 * h), rtol=1e-5)


def run_unrolled(prob, x0, ref, options):
    args = (prob, x0, ref)
    fun = OBJECTIVES["adjoint"]
    return unrolled_run(fun, value, bfgs_init(fun, jnp.zeros((prob.horizon, 2)), args), args,
                        options)  # fmt: skip


@pytest.mark.slow
def test_unrolled_reaches_the_minimiser(case):
    """The unrolled iterations converge to the jitted solver's minimiser. The trial steps
    start at 4 a_0 (expand = 2): with the default 10 trials of pure backtracking the search
    stalls on this case (LINE_SEARCH_FAILED at iteration 38, J̄ = 88.25 against the minimum
    48.90: no step in a_0 … a_0 β⁹ gives sufficient decrease); with 20 trials it passes that
    point but needs more than 120 iterations (‖g‖∞ = 3e-4 at 120); starting the trials
    longer, it converges in 50. A fixed-trial line search is the unrolled solve's limit."""
    prob, x0, ref, _ = case
    x0 = 0.2 * x0  # a small error: one minimiser (from larger ones the two may find others)
    out = run_unrolled(prob, x0, ref, UnrolledOptions(iterations=120, trials=14, expand=2))
    sol = nj.bfgs_solve(prob, jnp.zeros((prob.horizon, 2)), x0, ref, TIGHT)
    assert float(jnp.max(jnp.abs(out.g))) < 1e-8
    np.testing.assert_allclose(out.x, sol.x, atol=1e-6)


@pytest.mark.slow
def test_unrolled_ad_is_the_derivative_of_its_iterations(case):
    """With the BFGS matrix differentiated too, reverse-mode AD through 10 iterations equals
    central differences of the same 10 iterations (step 1e-6: the trial choices do not flip)."""
    prob, x0, ref, c = case
    options = UnrolledOptions(iterations=10, grad_tol=0.0, differentiate_hessian=True)

    @jax.jit
    def f(scale):
        return jnp.sum(c * run_unrolled(scaled(prob, scale), x0, ref, options).x)

    h = 1e-6
    fd = (f(1.0 + h) - f(1.0 - h)) / (2 * h)
    np.testing.assert_allclose(jax.grad(f)(1.0), fd, rtol=1e-5)


def short_loop(horizon=4, grad_tol=1e-10):
    vehicle = nj.delfimx()
    sections = [nj.Section(1.0, 0.0, 4.0), nj.Section(1.0, math.radians(1.6), 4.0)]
    ref = nj.piecewise_reference(vehicle, sections, 0.2, horizon)
    prob = nj.TrackingProblem(vehicle, horizon=horizon, sample_time=0.2, integral=True)
    options = TIGHT._replace(grad_tol=grad_tol)
    nmpc = nj.NMPC(prob, options, integral_limit=10.0, integral_gate=2.0)
    plant = nj.Plant(vehicle)
    s0 = nj.plant_initial_state(plant, jnp.array([0.0, -1.0, -0.3]), jnp.array([0.8, 0, 0]),
                                ref.n[0])  # fmt: skip
    scenarios = Scenarios(jnp.array([[-0.1, 0.2, 0.0]]), s0[None])
    return nmpc, plant, ref, scenarios


@pytest.mark.slow
def test_implicit_forward_is_the_nmpc_closed_loop():
    nmpc, plant, ref, sc = short_loop()
    a = nj.closed_loop(nmpc, plant, ref, sc.s0[0], steps=3)
    b = nj.closed_loop(DifferentiableNMPC(nmpc, "implicit"), plant, ref, sc.s0[0], steps=3)
    np.testing.assert_array_equal(a.command, b.command)


@pytest.mark.slow
def test_closed_loop_gradients_match_finite_differences():
    """ℓ(θ) over 6 samples (N = 4), θ the 22 log-diagonals of Q, R, P, along a random direction v.
    FD: central, step 1e-4 in θ, the NMPC solved to ‖g‖ < 1e-10. Implicit: rtol 1e-4 (the
    solve is stationary to ~1e-10); unrolled (120 iterations, BFGS matrix held fixed): rtol
    5e-2 (its derivative lags the iterate; measured ~1e-2, see compare_tuning_gradients)."""
    nmpc, plant, ref, sc = short_loop()
    fd, along = closed_loop_directional(nmpc, plant, ref, sc, 6)
    g_imp = along(DifferentiableNMPC(nmpc, "implicit"))
    g_unr = along(DifferentiableNMPC(nmpc, "unrolled", UnrolledOptions(iterations=120)))
    assert abs(fd) > 1e-4  # a direction that matters
    np.testing.assert_allclose(g_imp, fd, rtol=1e-4)
    np.testing.assert_allclose(g_unr, fd, rtol=5e-2)


def test_bad_options_are_rejected():
    nmpc, *_ = short_loop()
    with pytest.raises(ValueError, match="mode"):
        DifferentiableNMPC(nmpc, "backprop")
    with pytest.raises(ValueError, match="unrolled.iterations"):
        DifferentiableNMPC(nmpc, "unrolled", UnrolledOptions(iterations=0))
    with pytest.raises(ValueError, match="unrolled.shrink"):
        DifferentiableNMPC(nmpc, "unrolled", UnrolledOptions(shrink=1.5))


@pytest.mark.parametrize(
    "options, key",
    [
        (lambda: UnrolledOptions(trials=0), "unrolled.trials"),
        (lambda: UnrolledOptions(expand=-1), "unrolled.expand"),
        (lambda: UnrolledOptions(c1=1.0), "unrolled.c1"),
        (lambda: UnrolledOptions(first_step=0.0), "unrolled.first_step"),
        (lambda: UnrolledOptions(grad_tol=-1.0), "unrolled.grad_tol"),
        (lambda: UnrolledOptions()._replace(cost_tol=float("nan")), "unrolled.cost_tol"),
        (lambda: ImplicitOptions(tol=0.0), "implicit.tol"),
        (lambda: ImplicitOptions(maxiter=0), "implicit.maxiter"),
    ],
)
def test_unrolled_and_implicit_options_check_their_fields(options, key):
    with pytest.raises(ValueError, match=f"^{key}: .*, got "):
        options()


# Fast checks of the unrolled solver on a closed-form problem, of the implicit derivative
# against a dense solve of the implicit-function theorem, and of a stopped unrolled step.

A_QUAD = jnp.array([[4.0, 1.0, 0.0], [1.0, 3.0, 0.5], [0.0, 0.5, 0.2]])  # SPD, κ ≈ 30
B_QUAD = jnp.array([1.0, -2.0, 0.5])


def quadratic(x, args):
    """f = ½ xᵀAx − bᵀx, ∇f = Ax − b: minimiser A⁻¹b."""
    A, b = args
    return 0.5 * x @ (A @ x) - b @ x, A @ x - b


def quadratic_value(x, args):
    return quadratic(x, args)[0]


def test_unrolled_run_reaches_the_minimiser_of_a_quadratic():
    """From x = 0, unrolled iterations land on A⁻¹b with ‖g‖∞ < 1e-8 (x to ‖A⁻¹‖ 1e-8 ≈ 7e-8)
    and report CONVERGED. (Tighter, f ≈ −4.8 no longer decreases in float64 before the
    gradient test is met, and the search fails, as it should.)"""
    args = (A_QUAD, B_QUAD)
    s0 = bfgs_init(quadratic, jnp.zeros(3), args)
    out = unrolled_run(quadratic, quadratic_value, s0, args, UnrolledOptions(30, grad_tol=1e-8))
    np.testing.assert_allclose(out.x, jnp.linalg.solve(A_QUAD, B_QUAD), rtol=0, atol=7e-8)
    assert float(jnp.max(jnp.abs(out.g))) < 1e-8
    assert int(out.result) == int(nj.Result.CONVERGED)
    assert bool(out.done)
    assert 0 < int(out.iteration) < 30  # frozen once converged


def test_unrolled_run_freezes_a_stationary_start():
    """At x = 0 with b = 0 the gradient is exactly 0: with the gradient test off (grad_tol = 0)
    the iteration is still frozen (g = 0), so no evaluation is spent."""
    args = (A_QUAD, jnp.zeros(3))
    s0 = bfgs_init(quadratic, jnp.zeros(3), args)
    out = unrolled_run(
        quadratic, quadratic_value, s0, args, UnrolledOptions(iterations=5, grad_tol=0.0)
    )
    assert int(out.iteration) == int(s0.iteration)
    assert int(out.evaluations) == int(s0.evaluations)
    np.testing.assert_array_equal(out.x, s0.x)


def test_implicit_solution_vjp_is_the_dense_implicit_function_theorem():
    """d(c·U*)/dx0 = −(∂²J̄/∂x0∂U)ᵀ (∇²_UU J̄)⁻¹ c at the minimiser U* (N = 3, 6 decisions),
    formed densely, against `implicit_solution`'s CG with its default options."""
    prob, _, x0, ref = random_case(1, 3, False)
    x0 = 0.3 * x0
    U = nj.bfgs_solve(prob, jnp.zeros((3, 2)), x0, ref, TIGHT).x
    c = jax.random.normal(jax.random.PRNGKey(5), U.shape)
    grad_u = jax.grad(cost_unchecked, argnums=1)
    H = jax.hessian(cost_unchecked, argnums=1)(prob, U, x0, ref).reshape(6, 6)
    assert np.min(np.linalg.eigvalsh(np.asarray(H))) > 0  # the theorem's condition
    J = jax.jacobian(lambda x: grad_u(prob, U, x, ref))(x0).reshape(6, -1)  # (6, nx)
    expected = -J.T @ jnp.linalg.solve(H, c.reshape(-1))
    got = jax.grad(lambda x: jnp.sum(c * implicit_solution((prob, x, ref), U)))(x0)
    np.testing.assert_allclose(
        got, expected, rtol=1e-7, atol=1e-9 * float(jnp.max(jnp.abs(expected)))
    )
    # U* itself gets no cotangent, and the forward value is U* as is
    np.testing.assert_array_equal(implicit_solution((prob, x0, ref), U), U)
    assert float(jnp.max(jnp.abs(jax.grad(
        lambda u: jnp.sum(c * implicit_solution((prob, x0, ref), u)))(U)))) == 0.0  # fmt: skip


def test_a_stopped_unrolled_step_keeps_the_warm_start():
    """active=False: the unrolled controller's state is the NMPC's own stopped step's (the
    solver state is not advanced)."""
    nmpc, _, ref, _ = short_loop(horizon=3)
    unrolled = DifferentiableNMPC(nmpc, "unrolled", UnrolledOptions(iterations=3))
    y = jnp.asarray([0.0, -1.0, -0.3, 0.8, 0.0, 0.0])
    state = nmpc.init(ref)
    moved, _ = unrolled.step(state, y, ref, 0)
    stopped, _ = unrolled.step(state, y, ref, 0, active=False)
    reference, _ = nmpc.step(state, y, ref, 0, active=False)
    for a, b in zip(jax.tree_util.tree_leaves(stopped), jax.tree_util.tree_leaves(reference)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert not np.array_equal(np.asarray(moved.commands), np.asarray(stopped.commands))
