"""Controller fallbacks on a failed solve (nmpc_jax.control.nmpc `Fallback`), with injected
failures: a predictor cost that is NaN in part of the domain, a zero budget, NaN measurements and a
non-finite previous solution. The closed loop must never carry a NaN forward."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import nmpc_jax as nj
from nmpc_jax.control.controller import Fallback
from nmpc_jax.ocp.objective import OBJECTIVES

N = 5
TS = 0.2
STEPS = 40
TIGHT = nj.BFGSOptions(cost_tol=0.0, grad_tol=1e-9, max_iterations=200, max_evaluations=2000)
FLOAT_FIELDS = ("state", "measured", "command", "decided", "applied")


@pytest.fixture(scope="module")
def vehicle():
    return nj.delfimx()


@pytest.fixture(scope="module")
def ref(vehicle):
    return nj.piecewise_reference(vehicle, nj.paper_sections(), TS, N)


@pytest.fixture(scope="module")
def prob(vehicle):
    return nj.TrackingProblem(vehicle=vehicle, horizon=N, sample_time=TS)


@pytest.fixture(scope="module")
def plant(vehicle):
    return nj.Plant(vehicle)


@pytest.fixture(scope="module")
def s0(plant, ref):
    """0.8 m off the first line, on its heading and speed (N = 5 converges from there)."""
    eta0, nu0 = jnp.array([0.0, -0.8, 0.0]), jnp.array([1.0, 0.0, 0.0])
    return nj.plant_initial_state(plant, eta0, nu0, ref.n[0])


def assert_finite(traj):
    for name in FLOAT_FIELDS:
        assert np.all(np.isfinite(np.asarray(getattr(traj, name)))), name


def nan_band(U, args):
    """The adjoint cost and gradient, NaN wherever the measured position error ‖η_e‖ lies in
    [0.3, 0.6] m: a predictor that fails in part of its domain (x0[3:5] is Π η_e)."""
    prob, x0, ref = args
    J, g = nj.adjoint_value_and_gradient(prob, U, x0, ref)
    distance = jnp.linalg.norm(x0[3:5])
    bad = (distance >= 0.3) & (distance <= 0.6)
    return jnp.where(bad, jnp.nan, J), jnp.where(bad, jnp.nan, g)


@pytest.mark.slow
def test_a_cost_nan_in_part_of_the_domain_falls_back_to_the_shifted_solution(
    monkeypatch, prob, plant, ref, s0
):
    monkeypatch.setitem(OBJECTIVES, "nan_band", nan_band)
    ctrl = nj.NMPC(prob, TIGHT, gradient="nan_band")
    traj = nj.closed_loop(ctrl, plant, ref, s0, steps=STEPS)
    assert_finite(traj)
    fallback, result = np.asarray(traj.fallback), np.asarray(traj.result)
    eta_e = np.hypot(*(np.asarray(traj.measured)[:, :2] - np.asarray(traj.eta_ref)[:-1, :2]).T)
    band = (eta_e >= 0.3) & (eta_e <= 0.6)
    assert 0 < band.sum() < STEPS  # the craft crosses the band and leaves it
    np.testing.assert_array_equal(fallback, np.where(band, Fallback.SHIFTED, Fallback.NONE))
    np.testing.assert_array_equal(result == nj.Result.NONFINITE, band)
    assert np.all(np.isnan(np.asarray(traj.cost)[band]))  # reported, not hidden
    assert np.all(np.isfinite(np.asarray(traj.cost)[~band]))
    m = nj.tracking_metrics(traj, TS)
    assert m["fallbacks"] == band.sum() and m["finite"]


def test_a_zero_budget_uses_the_shifted_solution(prob, plant, ref, s0):
    # max_evaluations = 1: the warm start's evaluation is the whole budget, no iteration runs
    zero = nj.BFGSOptions(max_evaluations=1)
    traj = nj.closed_loop(nj.NMPC(prob, zero), plant, ref, s0, steps=STEPS)
    assert_finite(traj)
    np.testing.assert_array_equal(traj.iterations, np.zeros(STEPS))
    assert np.all(np.asarray(traj.result) == nj.Result.MAX_EVALUATIONS)
    np.testing.assert_array_equal(traj.fallback, np.zeros(STEPS))  # a budget hit, not a failure
    # the plan is never revised: the trims of the first section, shifted along
    np.testing.assert_array_equal(traj.decided, np.broadcast_to(ref.n[1], (STEPS, 2)))


_step = jax.jit(lambda c, st, y, ref, k: c.step(st, y, ref, k))
_plant_step = jax.jit(nj.plant_step)


def manual_loop(ctrl, plant, ref, s0, steps, corrupt):
    """The closed loop by hand (jitted step), with y replaced by corrupt(k, y); returns the
    outputs and the controller states before each step."""
    state, s, acting = ctrl.init(ref), s0, ref.n[0]
    outs, states = [], []
    for k in range(steps):
        y = corrupt(k, s[:6])
        states.append(state)
        state, out = _step(ctrl, state, y, ref, jnp.asarray(k))
        s = _plant_step(plant, s, acting, TS).state
        acting = out.command
        outs.append(out)
    return outs, states, s


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_bad_measurements_fall_back_and_do_not_poison_the_next_steps(prob, plant, ref, s0, bad):
    ctrl = nj.NMPC(prob, TIGHT, integral_limit=10.0, integral_gate=2.0, keep_hessian=True)
    hit = {5, 6, 11}
    corrupt = lambda k, y: y.at[1].set(bad) if k in hit else y
    outs, states, s_end = manual_loop(ctrl, plant, ref, s0, 15, corrupt)
    assert np.all(np.isfinite(np.asarray(s_end)))
    for k, out in enumerate(outs):
        assert np.all(np.isfinite(np.asarray(out.decided))), k
        if k in hit:
            assert int(out.fallback) == Fallback.SHIFTED and int(out.result) == 3, k
            # the previous plan, one stage on: its second command
            np.testing.assert_array_equal(out.decided, states[k].commands[1])
            np.testing.assert_array_equal(states[k + 1].integral, states[k].integral)
            np.testing.assert_array_equal(states[k + 1].H, np.eye(2 * N))
        else:
            assert int(out.fallback) == Fallback.NONE, k
            assert int(out.result) == nj.Result.CONVERGED, k
        assert np.all(np.isfinite(np.asarray(states[min(k + 1, 14)].H)))


def test_a_non_finite_previous_solution_falls_back_to_the_trims(prob, ref):
    ctrl = nj.NMPC(prob, TIGHT, keep_hessian=True)
    state = ctrl.init(ref)
    state = state._replace(commands=state.commands.at[2, 0].set(jnp.nan), H=state.H * jnp.inf)
    y = jnp.concatenate([ref.eta[3], ref.nu[3]])  # on the reference at k = 3
    new, out = _step(ctrl, state, y, ref, jnp.asarray(3))
    assert int(out.fallback) == Fallback.TRIM
    np.testing.assert_array_equal(out.decided, ref.n[4])
    np.testing.assert_array_equal(new.commands, ref.n[4 : 4 + N])
    assert np.all(np.isfinite(np.asarray(new.H)))


def test_the_lqr_sends_the_trim_for_a_nan_measurement(prob, plant, ref, s0):
    trims = nj.section_trims(prob.vehicle, nj.paper_sections())
    lqr = nj.LQRSwitching.from_trims(prob, trims, integral_limit=10.0, integral_gate=2.0)
    corrupt = lambda k, y: y.at[0].set(jnp.nan) if k == 4 else y
    outs, states, s_end = manual_loop(lqr, plant, ref, s0, 10, corrupt)
    assert np.all(np.isfinite(np.asarray(s_end)))
    assert [int(o.fallback) for o in outs] == [Fallback.TRIM if k == 4 else 0 for k in range(10)]
    np.testing.assert_array_equal(outs[4].decided, ref.n[5])
    assert all(np.all(np.isfinite(np.asarray(o.decided))) for o in outs)
    np.testing.assert_array_equal(states[5].integral, states[4].integral)
