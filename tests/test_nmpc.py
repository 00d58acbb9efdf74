"""`bfgs_solve` against an independent Newton-type optimiser, and the NMPC controller: option
checks, warm start across a change of trim, the step at a trim, keep_hessian and frozen.

Compiled functions are shared by the tests (same shapes and static arguments)
so that each compiles once.
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.optimize
from helpers import random_case

import nmpc_jax as nj
from nmpc_jax.control.controller import integrate_position_error
from nmpc_jax.solvers import bfgs
from nmpc_jax.solvers.bfgs import bfgs_minimize

N = 8
TS = 0.2
LINE_END = 360  # the paper's line ends at 72 s = sample 360
TIGHT = nj.BFGSOptions(cost_tol=0.0, grad_tol=1e-10, max_iterations=500, max_evaluations=5000)
# (integral, seed) of random_case where BFGS and trust-exact, both from U0, find the same local
# minimum (the horizon cost is not convex: other seeds have distinct nearby local minima).
CASES = [(True, 3), (False, 0)]

solve = jax.jit(nj.bfgs_solve, static_argnames="gradient")
minimize = jax.jit(bfgs_minimize, static_argnames="fun")
prepare = jax.jit(lambda c, state, y, ref, k: c.prepare(state, y, ref, k))
iterate = jax.jit(lambda c, prepared: c.iterate(prepared))
finish = jax.jit(lambda c, state, prepared: c.finish(state, prepared))


def step(ctrl, state, y, ref, k):
    """ctrl.step from three jitted pieces (prepare is also used on its own)."""
    prepared = prepare(ctrl, state, y, ref, k)
    return finish(ctrl, state, iterate(ctrl, prepared))


def reference_minimum(prob, U0, x0, ref):
    """scipy trust-exact from U0 with the exact AD gradient (`ad_value_and_gradient`) and a
    Hessian by central differences of it (cheap to compile; it only steers the Newton steps,
    the stationary point is that of the exact gradient): (J*, U*, g*, H*)."""
    shape, n = U0.shape, U0.size
    memo = {}

    def value_grad(z):
        J, g = nj.ad_value_and_gradient(prob, jnp.asarray(z).reshape(shape), x0, ref)
        return float(J), np.asarray(g, dtype=float).ravel()

    def evaluate(z):
        key = z.tobytes()
        if key not in memo:
            memo.clear()
            memo[key] = value_grad(z)
        return memo[key]

    def hessian(z, h=1e-4):
        cols = [value_grad(z + h * e)[1] - value_grad(z - h * e)[1] for e in np.eye(n)]
        H = np.stack(cols, axis=1) / (2 * h)
        return 0.5 * (H + H.T)

    res = scipy.optimize.minimize(
        lambda z: evaluate(z)[0],
        np.asarray(U0, dtype=float).ravel(),
        jac=lambda z: evaluate(z)[1],
        hess=hessian,
        method="trust-exact",
        options=dict(gtol=1e-10, maxiter=500),
    )
    J, g = value_grad(res.x)
    return J, res.x.reshape(shape), g, hessian(res.x)


@pytest.fixture(scope="module", params=CASES, ids=lambda c: f"integral={c[0]}-seed={c[1]}")
def case(request):
    integral, seed = request.param
    prob, U0, x0, ref = random_case(seed, N, integral)
    sol = solve(prob, U0, x0, ref, TIGHT, gradient="adjoint")
    return prob, U0, x0, ref, sol


def test_bfgs_solve_matches_trust_exact(case):
    prob, U0, x0, ref, sol = case
    assert int(sol.result) == nj.Result.CONVERGED, nj.result_name(sol.result)
    J_ref, U_ref, g_ref, H_ref = reference_minimum(prob, U0, x0, ref)
    # The reference optimiser really reached a strict local minimum.
    assert np.max(np.abs(g_ref)) < 1e-6
    assert np.linalg.eigvalsh(H_ref)[0] > 0.0
    assert float(sol.cost) == pytest.approx(J_ref, rel=1e-6)
    assert float(sol.cost) <= J_ref * (1 + 1e-10)  # BFGS is not worse
    np.testing.assert_allclose(sol.x, U_ref, rtol=0, atol=1e-4)
    np.testing.assert_allclose(
        float(sol.cost), float(nj.horizon_cost(prob, sol.x, x0, ref)), rtol=1e-13
    )


def test_solution_is_stationary_and_improves_on_u0(case):
    prob, U0, x0, ref, sol = case
    g = nj.adjoint_gradient(prob, sol.x, x0, ref)
    assert float(jnp.max(jnp.abs(g))) < 1e-9
    np.testing.assert_allclose(g, sol.grad, rtol=0, atol=1e-12)
    assert float(sol.cost) < float(nj.horizon_cost(prob, U0, x0, ref))
    assert sol.x.shape == (N, 2) and sol.inverse_hessian.shape == (2 * N, 2 * N)


def test_direct_bfgs_solve_compiles_once(prob, monkeypatch):
    """`bfgs_solve` is jitted inside: a second direct call with new values (same shapes)
    reuses the executable — its Python body, which checks the shapes, is not run again —
    and `U` is the solution."""
    calls = []
    check = bfgs.check_shapes
    monkeypatch.setattr(bfgs, "check_shapes", lambda *a: calls.append(1) or check(*a))
    prob = prob.replace(horizon=3)  # a problem no other test compiled
    ref = nj.constant_reference(prob, nj.trim(prob.vehicle, 1.2, 0.0))
    x0 = jnp.zeros(prob.state_dim).at[4].set(1.0)
    first = nj.bfgs_solve(prob, jnp.zeros((3, 2)), x0, ref)
    second = nj.bfgs_solve(prob, jnp.ones((3, 2)), 0.5 * x0, ref)
    assert len(calls) == 1
    assert second.U is second.x and second.U.shape == (3, 2)
    assert float(jnp.max(jnp.abs(first.U - second.U))) > 0


def test_ad_and_adjoint_gradients_give_the_same_solution():
    prob, U0, x0, ref = random_case(CASES[0][1], N, CASES[0][0])
    a = solve(prob, U0, x0, ref, TIGHT, gradient="adjoint")
    b = solve(prob, U0, x0, ref, TIGHT, gradient="ad")
    assert int(b.result) == nj.Result.CONVERGED, nj.result_name(b.result)
    assert float(b.cost) == pytest.approx(float(a.cost), rel=1e-12)
    np.testing.assert_allclose(b.x, a.x, rtol=0, atol=1e-7)


def nan_beyond(U, args):
    """The horizon cost, NaN (value and gradient) outside the box max|U| ≤ bound."""
    prob, x0, ref, bound = args
    J, g = nj.adjoint_value_and_gradient(prob, U, x0, ref)
    outside = jnp.max(jnp.abs(U)) > bound
    return jnp.where(outside, jnp.nan, J), jnp.where(outside, jnp.nan, g)


@pytest.mark.parametrize("bound", [3.0, 8.0])
def test_nan_region_does_not_break_the_solver(bound):
    prob, _, x0, ref = random_case(CASES[0][1], N, CASES[0][0])
    U0 = jnp.zeros((N, 2))  # inside; the unconstrained minimiser is far outside (|U| ≫ 8)
    sol = minimize(nan_beyond, U0, (prob, x0, ref, jnp.asarray(bound)), TIGHT)
    assert bool(jnp.all(jnp.isfinite(sol.x))) and np.isfinite(float(sol.cost))
    assert bool(jnp.all(jnp.isfinite(sol.grad)))
    assert float(jnp.max(jnp.abs(sol.x))) <= bound
    J0 = float(nj.horizon_cost(prob, U0, x0, ref))
    assert float(sol.cost) < J0
    np.testing.assert_allclose(
        float(sol.cost), float(nj.horizon_cost(prob, sol.x, x0, ref)), rtol=1e-13
    )
    assert int(sol.result) != nj.Result.NONFINITE


# ----------------------------------------------------------------------------- invalid input


@pytest.fixture(scope="module")
def prob():
    return nj.TrackingProblem(vehicle=nj.delfimx(), horizon=N, sample_time=TS)


def test_unknown_gradient_raises(prob):
    ref = nj.constant_reference(prob, nj.trim(prob.vehicle, 1.0, 0.0))
    x0 = jnp.zeros(prob.state_dim)
    with pytest.raises(ValueError, match=r"^gradient: .*'fd'"):
        nj.bfgs_solve(prob, jnp.zeros((N, 2)), x0, ref, gradient="fd")


@pytest.mark.parametrize(
    "kwargs, match",
    [  # built inside the test: the options check themselves at construction
        (lambda: dict(options=nj.BFGSOptions(max_iterations=0)), r"max_iterations"),
        (lambda: dict(tail="zero"), r"^controller\.tail: .*'zero'"),
        (lambda: dict(gradient="fd"), r"^controller\.gradient: "),
        (lambda: dict(integral_limit=-1.0), r"^controller\.integral_limit: "),
        (lambda: dict(integral_limit=0.0), r"^controller\.integral_limit: "),
        (lambda: dict(integral_gate=-2.0), r"^controller\.integral_gate: "),
    ],
)
def test_bad_controller_options_raise(prob, kwargs, match):
    with pytest.raises(ValueError, match=match):
        nj.NMPC(prob, **kwargs())


# ----------------------------------------------------------------------------- the controller


@pytest.fixture(scope="module")
def ref():
    return nj.piecewise_reference(nj.delfimx(), nj.paper_sections(), TS, N)


@pytest.fixture(scope="module")
def ctrl(prob):
    return nj.NMPC(prob)


def perturbed(ref, k, d_eta=(0.3, -0.2, 0.05), d_nu=(0.05, 0.01, 0.0)):
    """A measurement y = [η, ν_r] near the reference at sample k."""
    return jnp.concatenate([ref.eta[k] + jnp.asarray(d_eta), ref.nu[k] + jnp.asarray(d_nu)])


def test_init_starts_at_the_trims(ctrl, ref):
    state = ctrl.init(ref)
    np.testing.assert_array_equal(state.commands, ref.n[1 : N + 1])
    np.testing.assert_array_equal(state.previous, ref.n[0])
    np.testing.assert_array_equal(state.integral, [0.0, 0.0])
    np.testing.assert_array_equal(state.H, np.eye(2 * N))
    other = ctrl.init(ref, previous=jnp.array([40.0, 1.0]))
    np.testing.assert_array_equal(other.previous, [40.0, 1.0])


@pytest.mark.parametrize("k", [LINE_END - 3, LINE_END - N])
def test_warm_start_shifts_absolute_commands_across_a_trim_change(ctrl, ref, k):
    """k = 357: the change of trim is inside the window; k = 352: it is at the last stage,
    where repeating the last *absolute* command differs from repeating the last û."""
    rng = np.random.default_rng(k)
    commands = ref.n[k : k + N] + jnp.asarray(5.0 * rng.normal(size=(N, 2)))  # decided at k − 1
    state = ctrl.init(ref)._replace(commands=commands, previous=ref.n[k] + jnp.array([1.0, -0.5]))
    y = perturbed(ref, k)
    prepared = prepare(ctrl, state, y, ref, k)
    U0 = prepared.solver.x
    window = nj.horizon_window(ref, k, N, TS)
    assert bool(jnp.any(window.n[1:] != window.n[1])), "the window should span a trim change"
    shifted = jnp.concatenate([commands[1:], commands[-1:]])
    np.testing.assert_allclose(U0 + window.n[1:], shifted, rtol=0, atol=1e-12)
    # In relative terms, û_i ← û_{i+1} of the previous window (same sample, same trim).
    prev_rel = commands - ref.n[k : k + N]
    np.testing.assert_allclose(U0[:-1], prev_rel[1:], rtol=0, atol=1e-12)
    if k == LINE_END - N:
        assert float(jnp.max(jnp.abs(U0[-1] - prev_rel[-1]))) > 1.0
    # The error state of sample k, and the solver starts from U0 with J̄(U0).
    _, x0, win = prepared.args
    nu_e, eta_e = nj.tracking_error(y[:3], y[3:], ref.eta[k], ref.nu[k])
    x_n = jnp.array([1.0, -0.5])
    np.testing.assert_allclose(
        x0, jnp.concatenate([nu_e, eta_e, state.integral, x_n]), rtol=0, atol=1e-12
    )
    np.testing.assert_array_equal(win.n, window.n)
    np.testing.assert_allclose(
        prepared.solver.f, nj.horizon_cost(ctrl.problem, U0, x0, window), rtol=1e-13
    )
    # tail="trim": the new last stage starts at its trim input.
    trim_tail = prepare(dataclasses.replace(ctrl, tail="trim"), state, y, ref, k).solver.x
    np.testing.assert_array_equal(trim_tail[-1], [0.0, 0.0])
    np.testing.assert_array_equal(trim_tail[:-1], U0[:-1])


@pytest.mark.parametrize("k", [100, 600])  # the line; the full circle (n_d ≠ 0)
def test_step_at_the_trim_commands_the_next_trim_input(ctrl, ref, k):
    state = ctrl.init(ref)._replace(commands=ref.n[k + 1 : k + N + 1], previous=ref.n[k])
    y = jnp.concatenate([ref.eta[k], ref.nu[k]])
    new, out = step(ctrl, state, y, ref, k)
    np.testing.assert_allclose(out.decided, ref.n[k + 1], rtol=0, atol=1e-6)
    np.testing.assert_allclose(out.command, ref.n[k + 1], rtol=0, atol=1e-6)
    assert abs(float(out.command[1])) <= float(out.command[0])
    assert int(out.result) == nj.Result.CONVERGED
    assert float(out.cost) < 1e-20
    np.testing.assert_allclose(new.commands, ref.n[k + 1 : k + N + 1], rtol=0, atol=1e-6)
    np.testing.assert_array_equal(new.previous, out.decided)
    np.testing.assert_array_equal(new.integral, [0.0, 0.0])  # zero position error


def test_step_from_an_error_saturates_and_integrates(ctrl, ref):
    k = LINE_END - 3
    state = ctrl.init(ref)._replace(previous=ref.n[k])
    y = perturbed(ref, k, d_eta=(0.5, -1.5, -0.4))
    new, out = step(ctrl, state, y, ref, k)
    assert int(out.result) == nj.Result.CONVERGED, nj.result_name(out.result)
    np.testing.assert_allclose(
        out.command, nj.saturate(ctrl.problem.vehicle, out.decided), rtol=0, atol=1e-12
    )
    assert abs(float(out.command[1])) <= float(out.command[0])
    assert 0.0 <= float(out.command[0]) <= 120.0
    np.testing.assert_array_equal(new.commands[0], out.decided)
    np.testing.assert_array_equal(new.previous, out.decided)
    # The solve improved on the warm start.
    assert float(out.cost) < float(prepare(ctrl, state, y, ref, k).solver.f)
    # Integral: x_i ← x_i + T_s Π η_e (no clip, no gate by default).
    _, eta_e = nj.tracking_error(y[:3], y[3:], ref.eta[k], ref.nu[k])
    np.testing.assert_allclose(new.integral, TS * eta_e[:2], rtol=1e-13)


def test_integral_update_gate_and_clip():
    """x_i + T_s Π η_e while ‖Π η_e‖ < gate, clipped to ±limit (under strict promotion: the
    gate is a bool, which must not be multiplied into a float)."""
    pos = jnp.array([0.5, -2.0, 0.1])
    x_i = integrate_position_error(jnp.zeros(2), pos, 0.2, float("inf"), float("inf"))
    np.testing.assert_allclose(x_i, [0.1, -0.4], rtol=1e-14)
    gated = integrate_position_error(jnp.array([0.1, 0.2]), pos, 0.2, float("inf"), 1.0)
    np.testing.assert_array_equal(gated, [0.1, 0.2])
    clipped = integrate_position_error(jnp.array([0.3, 0.0]), pos, 0.2, 0.35, float("inf"))
    np.testing.assert_allclose(clipped, [0.35, -0.35], rtol=1e-14)


def test_keep_hessian_warm_starts_with_the_shifted_inverse_hessian(ctrl, ref):
    keep = dataclasses.replace(ctrl, keep_hessian=True)
    # Only `prepare` reads keep_hessian (a static field); `iterate` and `finish` of `ctrl`
    # run the same code, and their compiled versions are reused.
    k = LINE_END - 3
    state = keep.init(ref)
    for j in range(3):
        y = perturbed(ref, k + j)
        prepared = prepare(keep, state, y, ref, k + j)
        H0 = prepared.solver.H
        n = 2 * N
        np.testing.assert_array_equal(H0[: n - 2, : n - 2], state.H[2:, 2:])
        np.testing.assert_array_equal(H0[: n - 2, n - 2 :], 0.0)
        np.testing.assert_allclose(
            H0[n - 2 :, n - 2 :], jnp.mean(jnp.diag(state.H)) * jnp.eye(2), rtol=1e-14
        )
        state, out = finish(ctrl, state, iterate(ctrl, prepared))
        assert bool(jnp.all(jnp.isfinite(state.commands))) and bool(jnp.all(jnp.isfinite(state.H)))
        assert np.isfinite(float(out.cost)) and int(out.result) == nj.Result.CONVERGED
        assert abs(float(out.command[1])) <= float(out.command[0])
        # Symmetric up to roundoff (XLA's FMA contraction makes it inexact by an ulp or so).
        scale = float(jnp.max(jnp.abs(state.H)))
        np.testing.assert_allclose(state.H, state.H.T, rtol=0, atol=1e-14 * scale)
    assert float(jnp.max(jnp.abs(state.H - jnp.eye(2 * N)))) > 0.1  # a real BFGS matrix


def test_frozen_controller_uses_the_trim_of_k(ctrl, ref):
    frozen = dataclasses.replace(ctrl, frozen=True)
    k = LINE_END - 3
    state = frozen.init(ref)
    _, _, window = prepare(frozen, state, perturbed(ref, k), ref, k).args
    expected = nj.horizon_window(ref, k, N, TS, frozen=True)
    for a, b in zip(window, expected):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(window.n, np.broadcast_to(ref.n[k], (N + 1, 2)))
    np.testing.assert_array_equal(window.nu, np.broadcast_to(ref.nu[k], (N + 1, 3)))
    # The preview window would see the quarter circle from stage 3 on.
    preview = nj.horizon_window(ref, k, N, TS)
    assert bool(jnp.any(preview.n != window.n))
    np.testing.assert_array_equal(state.commands, np.broadcast_to(ref.n[0], (N, 2)))
