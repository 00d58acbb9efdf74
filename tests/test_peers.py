"""The CasADi formulation of the benchmark peers (benchmarks/peers/casadi_problem.py) against
our horizon cost: the same J̄(U) for the same U, x0 and window, to 1e-9 relative (the
path-following problem's: to 1e-10, and its gradient to 1e-8). Skipped unless the `bench`
extra (casadi) is installed."""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np
import pytest
from helpers import active_bounds, path_bounds

import nmpc_jax as nj
from nmpc_jax.ocp.reference import horizon_window

casadi = pytest.importorskip("casadi")
from benchmarks.peers.casadi_problem import CasadiProblem, IpoptSolver  # noqa: E402

N = 8
TS = 0.2
CHANGE = 360  # the paper's first trim change (72 s) lies inside the window k = CHANGE - N/2


def _bounds(nx):
    """Bounds that the random U and x0 violate: F_S is active (tests/helpers.py)."""
    return active_bounds(nx, lateral=0.2)


@pytest.fixture(scope="module")
def ref():
    return nj.piecewise_reference(nj.delfimx(), nj.paper_sections(), TS, horizon=N)


@pytest.mark.parametrize(
    "integral, penalties, current",
    [(True, False, (0.0, 0.0, 0.0)), (False, False, (0.0, 0.0, 0.0)),
     (True, True, (0.1, -0.2, 0.0)), (False, True, (0.0, 0.15, 0.0))],
)  # fmt: skip
def test_casadi_cost_equals_ours(ref, integral, penalties, current):
    vehicle = nj.delfimx()
    nx = nj.state_dim(integral)
    prob = nj.TrackingProblem(
        vehicle=vehicle, horizon=N, sample_time=TS, integral=integral,
        bounds=_bounds(nx) if penalties else None, current=jnp.asarray(current),
    )  # fmt: skip
    peer = CasadiProblem(prob)
    rng = np.random.default_rng(7 + 2 * integral + penalties)
    checked_change = False
    for k in (0, CHANGE - N // 2, CHANGE - 1):
        window = horizon_window(ref, k, N, TS, False)
        checked_change |= bool(np.ptp(np.asarray(window.n)[:, 0]) > 0)
        for _ in range(3):
            # inputs up to ±15 rad/s about the trims (the saturation's soft zone is reached
            # near n_c,max only through the trims; x_n pushes into it below), mixed errors
            U = rng.normal(scale=6.0, size=(N, 2))
            x0 = rng.normal(scale=0.5, size=nx)
            x0[nx - 2] = rng.choice([-1.0, 1.0]) * 80.0  # deep in the saturation
            ours = float(nj.horizon_cost(prob, jnp.asarray(U), jnp.asarray(x0), window))
            theirs = peer.cost(U, x0, window.nu, window.n, window.psi)
            assert theirs == pytest.approx(ours, rel=1e-9)
            if penalties:
                plain = nj.horizon_cost(prob.replace(bounds=None), jnp.asarray(U),
                                        jnp.asarray(x0), window)  # fmt: skip
                assert ours > float(plain) * (1 + 1e-6)  # the penalties are active
    assert checked_change  # a trim change inside the window was covered


def assert_reaches_ipopt(prob, U0, x0, window, ours):
    """IPOPT, from U0, solves the CasADi build of `prob` and reaches our solution `ours`: the
    cost to 1e-8 relative, U to 1e-4 rad/s."""
    U, cost, iterations, status = IpoptSolver(prob).solve(
        np.asarray(U0), x0, window.nu, window.n, window.psi
    )
    assert status == "Solve_Succeeded" and iterations > 0
    assert cost == pytest.approx(float(ours.cost), rel=1e-8)
    np.testing.assert_allclose(U, ours.x, rtol=0, atol=1e-4)


def test_ipopt_reaches_our_tight_optimum(ref):
    prob = nj.TrackingProblem(vehicle=nj.delfimx(), horizon=N, sample_time=TS)
    window = horizon_window(ref, 0, N, TS, False)
    x0 = jnp.asarray([0.4, 0.0, 0.0, 0.0, 1.0, 0.5, 0.0, 0.0, 0.0, 0.0])
    U0 = jnp.zeros((N, 2))
    tight = nj.BFGSOptions(cost_tol=0.0, grad_tol=1e-9, max_iterations=500)
    ours = nj.bfgs_solve(prob, U0, x0, window, tight)
    assert_reaches_ipopt(prob, U0, x0, window, ours)


@pytest.mark.parametrize("penalties", [False, True])
def test_gauss_newton_reaches_ipopt_optimum(ref, penalties):
    """`gauss_newton_solve` (tight) reaches IPOPT's optimum of the same OCP, with and without
    active F_S penalties (the test_peers bounds, violated by x0)."""
    prob = nj.TrackingProblem(vehicle=nj.delfimx(), horizon=N, sample_time=TS,
                              bounds=_bounds(10) if penalties else None)  # fmt: skip
    window = horizon_window(ref, 0, N, TS, False)
    x0 = jnp.asarray([0.4, 0.0, 0.0, 0.0, 1.0, 0.5, 0.0, 0.0, 0.0, 0.0])
    U0 = jnp.zeros((N, 2))
    tight = nj.GaussNewtonOptions(cost_tol=0.0, grad_tol=1e-9, max_iterations=200)
    ours = nj.gauss_newton_solve(prob, U0, x0, window, tight)
    assert int(ours.result) == nj.Result.CONVERGED, nj.result_name(ours.result)
    assert_reaches_ipopt(prob, U0, x0, window, ours)


def test_otter_casadi_cost_and_ipopt_optimum():
    """The Otter's OCP (`craft: otter` in the CasADi build): the same J̄(U) as ours with the
    propellers deep in their soft zones, and BFGS (tight) reaches IPOPT's optimum. Four
    cross-flow strips instead of 20 keep the CasADi graph small (the sum is the same code)."""
    otter = dataclasses.replace(nj.otter(), strips=4)
    ref = nj.piecewise_reference(
        otter, [nj.Section(1.0, 0.0, 4.0), nj.Section(1.2, np.deg2rad(-6.0), 4.0)], TS, N
    )
    window = horizon_window(ref, 20 - N // 2, N, TS, False)  # a trim change inside
    prob = nj.TrackingProblem(vehicle=otter, horizon=N, sample_time=TS,
                              current=jnp.asarray([-0.1, 0.2, 0.0]))  # fmt: skip
    peer = CasadiProblem(prob)
    rng = np.random.default_rng(11)
    U = rng.normal(scale=30.0, size=(N, 2))
    x0 = rng.normal(scale=0.3, size=10)
    x0[8:] = [48.0, -165.0]  # the port propeller in its soft zone, the starboard one astern
    ours = float(nj.horizon_cost(prob, jnp.asarray(U), jnp.asarray(x0), window))
    assert peer.cost(U, x0, window.nu, window.n, window.psi) == pytest.approx(ours, rel=1e-9)
    x0 = jnp.asarray([0.3, 0.0, 0.0, 0.0, 1.0, 0.5, 0.0, 0.0, 0.0, 0.0])
    U0 = jnp.zeros((N, 2))
    tight = nj.BFGSOptions(cost_tol=0.0, grad_tol=1e-9, max_iterations=500)
    bfgs = nj.bfgs_solve(prob, U0, x0, window, tight)
    assert_reaches_ipopt(prob, U0, x0, window, bfgs)


# ---- the path-following problem ------------------------------------------------------------

from benchmarks.peers.casadi_problem import CasadiPathProblem  # noqa: E402

PAPER_PATH = nj.path_from_sections(nj.paper_sections(), nj.delfimx())


def _path_bounds(nx):
    """Bounds that the random cases violate: the lateral error within ±0.2 m, the absolute
    path speed v_s in [0.9, 1.1] m/s and progress s ≤ 100 m, the inputs within ±[8, 3, 20]."""
    return path_bounds(nx, 0.2, (0.9, 1.1), 100.0)


def _path_case(integral, penalties, start, speed, seed):
    """(problem, window) on the paper's path with a current, the plan from s = start at the
    plan speed `speed` (off the assignment: v_e ≠ 0), and random (U: (N, 3), x0)."""
    nx = nj.path_state_dim(integral)
    prob = nj.PathFollowingProblem(nj.delfimx(), PAPER_PATH, horizon=N, sample_time=TS,
                                   integral=integral,
                                   bounds=_path_bounds(nx) if penalties else None)  # fmt: skip
    progress = start + TS * speed * np.arange(N + 1)
    window, _ = nj.path_window(prob, progress, speed, jnp.asarray([0.1, -0.2]))
    rng = np.random.default_rng(seed)
    U = np.concatenate([rng.normal(scale=6.0, size=(N, 2)), rng.normal(scale=30.0, size=(N, 1))],
                       axis=1)  # fmt: skip
    scale = [0.3, 0.1, 0.05, 1.0, 1.0, 0.2, *([3.0, 3.0] if integral else []), 10.0, 10.0,
             0.5, 0.2]  # fmt: skip
    return prob, window, U, rng.normal(size=nx) * np.asarray(scale)


@pytest.mark.parametrize(
    "integral, penalties, start",
    [(True, False, 70.8), (False, True, 115.6), (True, True, 30.0)],
)  # the line→arc join, the arc→circle join (both crossed inside the window), the line
def test_casadi_path_cost_and_gradient_equal_ours(integral, penalties, start):
    """The CasADi build of `PathFollowingProblem`: J̄(U) to 1e-10 and ∂J̄/∂U to 1e-8 of our
    AD (relative, float64), with a current, the target off its assignment, a join crossed,
    and (with penalties) F_S active on the craft, the absolute s, v_s and the inputs."""
    prob, window, U, x0 = _path_case(integral, penalties, start, 1.2, 5 + integral)
    peer = CasadiPathProblem(prob)
    for seed in range(2):
        Uk = U * (1.0 + 0.5 * seed)
        ours, grad = nj.ad_value_and_gradient(prob, jnp.asarray(Uk), jnp.asarray(x0), window)
        assert peer.cost(Uk, x0, *window) == pytest.approx(float(ours), rel=1e-10)
        theirs = peer.gradient(Uk, x0, *window)
        scale = float(jnp.max(jnp.abs(grad)))
        np.testing.assert_allclose(theirs, np.asarray(grad), rtol=0, atol=1e-8 * scale)
        if penalties:
            plain = nj.horizon_cost(prob.replace(bounds=None), jnp.asarray(Uk),
                                    jnp.asarray(x0), window)  # fmt: skip
            assert float(ours) > float(plain) * (1 + 1e-6)  # the penalties are active


def test_gauss_newton_reaches_ipopt_optimum_on_the_path():
    """`gauss_newton_solve` (tight) on the path problem reaches IPOPT's optimum of its CasADi
    build from the same start: the cost to 1e-8 relative, U to 1e-4."""
    prob, window, _, _ = _path_case(True, False, 20.0, 1.0, 3)
    x0 = jnp.zeros(prob.state_dim).at[3:6].set(jnp.asarray([0.0, 1.0, 0.3]))  # 1 m off, 17°
    U0 = jnp.zeros((N, 3))
    tight = nj.GaussNewtonOptions(cost_tol=0.0, grad_tol=1e-9, max_iterations=200)
    ours = nj.gauss_newton_solve(prob, U0, x0, window, tight)
    assert int(ours.result) == nj.Result.CONVERGED, nj.result_name(ours.result)
    U, cost, iterations, status = IpoptSolver(prob).solve(np.asarray(U0), np.asarray(x0), *window)
    assert status == "Solve_Succeeded" and iterations > 0
    assert cost == pytest.approx(float(ours.cost), rel=1e-8)
    np.testing.assert_allclose(U, ours.x, rtol=0, atol=1e-4)
