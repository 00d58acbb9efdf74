"""`nj.HostSolver` (a solver compiled with its problem, called with NumPy arrays) against the
jitted solves it wraps: the same U*, cost and counts for BFGS, Gauss–Newton and the real-time
iteration, a non-finite state reported by its result code, and bad input named; and
`nj.HostController` (a controller and its reference compiled in, the state kept on the
device) against the jitted controller step, step by step, for an NMPC and the LQR."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import random_case

import nmpc_jax as nj
from nmpc_jax.ocp.objective import objective

N = 8


@pytest.fixture(scope="module")
def case():
    prob, U0, x0, window = random_case(3, N, True)
    return prob, np.asarray(U0), np.asarray(x0), nj.StageReference(*(np.asarray(a) for a in window))


def device(window):
    return nj.StageReference(*(jnp.asarray(a) for a in window))


def reference_solve(solver, prob, U0, x0, window):
    fun = objective("adjoint")
    args = (prob, jnp.asarray(x0), device(window))
    return solver.solution(solver.run(fun, solver.init(fun, jnp.asarray(U0), args), args))


@pytest.mark.parametrize(
    "solver",
    [nj.BFGSOptions(), nj.GaussNewtonOptions(), nj.RealTimeIteration(nj.GaussNewtonOptions(), 2)],
    ids=["bfgs", "gauss_newton", "rti2"],
)
@pytest.mark.slow
def test_host_solve_equals_the_jitted_solve(case, solver):
    prob, U0, x0, window = case
    host = nj.HostSolver(prob, solver).compile()
    got = host(U0, x0, window)
    want = reference_solve(solver, prob, U0, x0, window)
    assert isinstance(got.U, np.ndarray) and got.U.shape == (N, 2)
    np.testing.assert_allclose(got.U, np.asarray(want.x), rtol=1e-10, atol=1e-10)
    assert got.cost == pytest.approx(float(want.cost), rel=1e-12)
    assert got.grad_norm == pytest.approx(float(jnp.max(jnp.abs(want.grad))), rel=1e-8, abs=1e-12)
    assert (got.iterations, got.evaluations, got.result) == (
        int(want.iterations), int(want.stats.evaluations), int(want.result))  # fmt: skip
    start = nj.horizon_cost(prob, jnp.asarray(U0), jnp.asarray(x0), device(window))
    assert got.iterations >= 1 and got.cost < float(start)
    # a second call, warm started from the solution, reuses the executable and keeps the cost
    again = host(got.U, x0, window)
    assert again.cost <= got.cost + 1e-12


def test_host_solver_reports_a_nonfinite_state(case):
    prob, U0, x0, window = case
    host = nj.HostSolver(prob, nj.GaussNewtonOptions())
    bad = x0.copy()
    bad[0] = np.nan
    sol = host(U0, bad, window)
    assert sol.result == int(nj.Result.NONFINITE) and sol.iterations == 0
    assert np.all(np.isfinite(sol.U))


def test_host_solver_names_bad_input(case):
    prob, U0, x0, window = case
    host = nj.HostSolver(prob, nj.GaussNewtonOptions())
    with pytest.raises(ValueError, match=r"U0: expected shape \(8, 2\)"):
        host(U0[:-1], x0, window)
    with pytest.raises(ValueError, match=r"x0: expected shape \(10,\)"):
        host(U0, x0[:-1], window)
    with pytest.raises(ValueError, match=r"window.psi: expected shape \(9,\)"):
        host(U0, x0, window._replace(psi=window.psi[:-1]))
    with pytest.raises(ValueError, match="prob: expected nmpc_jax.TrackingProblem"):
        nj.HostSolver("not a problem")
    with pytest.raises(ValueError, match="solver: expected an nmpc_jax.Solver"):
        nj.HostSolver(prob, object())
    with pytest.raises(ValueError, match="gradient: unknown option 'fd'"):
        nj.HostSolver(prob, gradient="fd")


@pytest.fixture(scope="module")
def loop_case():
    """The paper's reference at N = 8 and measurements near it (a 0.5 m cross-track offset
    and a small heading error that decays): what a control loop would hand over."""
    vehicle = nj.delfimx()
    prob = nj.TrackingProblem(vehicle=vehicle, horizon=N, sample_time=0.2, integral=True)
    ref = nj.piecewise_reference(vehicle, nj.paper_sections(), 0.2, horizon=N)
    ys = []
    for k in range(6):
        eta = np.asarray(ref.eta[k]) + np.asarray([0.0, 0.5, 0.05]) * 0.8**k
        ys.append(np.concatenate([eta, np.asarray(ref.nu[k])]))
    return prob, ref, ys


@pytest.mark.parametrize("kind", ["rti", "lqr"])
@pytest.mark.slow
def test_host_controller_steps_as_the_jitted_controller(loop_case, kind):
    prob, ref, ys = loop_case
    if kind == "rti":
        controller = nj.NMPC(prob, nj.RealTimeIteration(nj.GaussNewtonOptions(), 1))
    else:
        trims = nj.section_trims(prob.vehicle, nj.paper_sections())
        controller = nj.LQRSwitching.from_trims(prob, trims)
    host = nj.HostController(controller, ref)
    step = jax.jit(controller.step)
    state = controller.init(ref, None)
    for k, y in enumerate(ys):
        got = host(y, k)
        state, want = step(state, jnp.asarray(y), ref, jnp.asarray(k, jnp.int32))
        assert isinstance(got.command, np.ndarray) and got.command.shape == (2,)
        np.testing.assert_allclose(got.command, np.asarray(want.command), rtol=1e-10, atol=1e-9)
        np.testing.assert_allclose(got.decided, np.asarray(want.decided), rtol=1e-10, atol=1e-9)
        assert (got.iterations, got.result, got.fallback) == (
            int(want.iterations), int(want.result), int(want.fallback))  # fmt: skip
    # the state stays on the device between calls; reset starts again from init
    first = host.reset()(ys[0], 0)
    np.testing.assert_allclose(first.command, host.reset()(ys[0], 0).command, rtol=0, atol=0)


def test_host_controller_names_bad_input(loop_case):
    prob, ref, ys = loop_case
    trims = nj.section_trims(prob.vehicle, nj.paper_sections())
    host = nj.HostController(nj.LQRSwitching.from_trims(prob, trims), ref)
    last = ref.time.shape[0] - 1 - N  # the closed loop's rule: the problem's horizon
    with pytest.raises(ValueError, match=r"y: expected shape \(6,\)"):
        host(ys[0][:5], 0)
    with pytest.raises(ValueError, match=rf"k: must be in \[0, {last}\]"):
        host(ys[0], last + 1)
    with pytest.raises(ValueError, match="k: expected an integer"):
        host(ys[0], 1.5)
    with pytest.raises(ValueError, match=r"previous: expected shape \(2,\)"):
        host.reset(np.zeros(3))
    with pytest.raises(ValueError, match="controller: expected an nmpc_jax.Controller"):
        nj.HostController(object(), ref)
    with pytest.raises(ValueError, match="ref: expected nmpc_jax.Reference"):
        nj.HostController(nj.LQRSwitching.from_trims(prob, trims), "ref")
    nmpc_host = nj.HostController(nj.NMPC(prob), ref)  # reads k … k + N
    with pytest.raises(ValueError, match=rf"k: must be in \[0, {last}\]"):
        nmpc_host(ys[0], -1)
