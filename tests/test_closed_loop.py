"""The jitted closed loop and the wall-clock runner with the NMPC: delay, validity of the
commands, vmap over plants, the real-time budget, no recompilation, and the metrics.

Every closed loop here runs the same controller structure with steps=40, so `closed_loop`
compiles once (plus once for the vmapped run). The solver is run to tight tolerances: with
the default stop rule (cost_tol = 1e-2) the closed loop amplifies rounding differences
(e.g. batched vs unbatched kernels) into different stopping iterations and, within a few
seconds, into visibly different trajectories, so bit-for-bit-like comparisons need converged
solves.
"""

import dataclasses
import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import compile_count

import nmpc_jax as nj

# `nmpc_jax.sim.closed_loop` the attribute is the function; the module holds the jitted scan.

N = 8
TS = 0.2
STEPS = 40
TIGHT = nj.BFGSOptions(cost_tol=0.0, grad_tol=1e-9, max_iterations=300, max_evaluations=3000)
CURRENTS = [(0.0, 0.0, 0.0), (-0.1, 0.2, 0.0), (0.2, -0.1, 0.0)]
METRIC_KEYS = {
    "position_error_mean_m",
    "position_error_max_m",
    "position_error_rms_m",
    "position_error_mean_after_30s_m",
    "position_error_max_after_30s_m",
    "position_error_lf_mean_after_30s_m",
    "position_error_total_mean_after_30s_m",
    "actuator_activity_rms_after_30s",
    "heading_error_mean_rad",
    "validity_violations",
    "control_effort",
    "control_variation",
    "finite",
    "fallbacks",
    "recovery_steps",
    "stopped_at_s",
    "iterations_mean",
    "iterations_max",
    "budget_hits",
    "solve_failures",
}
TIMING_KEYS = {"solve_time_mean_s", "solve_time_median_s", "solve_time_p99_s", "solve_time_max_s",
               "aborts", "aborts_kept"}  # fmt: skip


@pytest.fixture(scope="module")
def vehicle():
    return nj.delfimx()


@pytest.fixture(scope="module")
def ref(vehicle):
    return nj.piecewise_reference(vehicle, nj.paper_sections(), TS, N)


@pytest.fixture(scope="module")
def ctrl(vehicle):
    return nj.NMPC(nj.TrackingProblem(vehicle=vehicle, horizon=N, sample_time=TS), TIGHT)


@pytest.fixture(scope="module")
def plant(vehicle):
    return nj.Plant(vehicle)


@pytest.fixture(scope="module")
def s0(plant, ref):
    """The paper's initial condition: 1 m off the line, 45° heading error, 0.6 m/s."""
    eta0, nu0 = jnp.array([0.0, -1.0, -jnp.pi / 4]), jnp.array([0.6, 0.0, 0.0])
    return nj.plant_initial_state(plant, eta0, nu0, ref.n[0])


@pytest.fixture(scope="module")
def traj(ctrl, plant, ref, s0):
    return nj.closed_loop(ctrl, plant, ref, s0, steps=STEPS)


def with_current(plant, current):
    return dataclasses.replace(plant, current=current)


def test_closed_loop_is_finite_valid_and_delayed(traj, ref, s0):
    K = STEPS
    assert traj.time.shape == (K + 1,) and traj.state.shape == (K + 1, 8)
    assert traj.measured.shape == (K, 6) and traj.command.shape == (K, 2)
    assert traj.applied.shape == (K, 2) and traj.result.shape == (K,)
    for leaf in (traj.state, traj.command, traj.decided, traj.applied, traj.cost):
        assert bool(jnp.all(jnp.isfinite(leaf)))
    np.testing.assert_array_equal(traj.state[0], s0)
    np.testing.assert_array_equal(traj.time, ref.time[: K + 1])
    np.testing.assert_array_equal(traj.eta_ref, ref.eta[: K + 1])
    np.testing.assert_array_equal(traj.trim_n, ref.n[: K + 1])
    # Noise-free measurement of the state at each sample.
    np.testing.assert_array_equal(traj.measured, traj.state[:-1, :6])
    # The intrinsic saturation: every command is valid.
    cmd = np.asarray(traj.command)
    assert np.all(np.abs(cmd[:, 1]) <= cmd[:, 0])
    assert np.all(cmd[:, 0] + np.abs(cmd[:, 1]) <= 120.0)
    np.testing.assert_allclose(
        cmd, jax.vmap(nj.saturate, (None, 0))(nj.delfimx(), traj.decided), rtol=0, atol=1e-12
    )
    # One-step delay: the trim of sample 0 acts first, then the command decided one step earlier.
    np.testing.assert_allclose(traj.applied[0], ref.n[0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(traj.applied[1:], traj.command[:-1], rtol=0, atol=1e-12)
    assert set(np.asarray(traj.result).tolist()) <= {
        nj.Result.CONVERGED,
        nj.Result.LINE_SEARCH_FAILED,
    }
    assert np.all(np.isnan(np.asarray(traj.solve_time)))
    # It turns towards the line: the 45° heading error shrinks.
    err = nj.wrap_angle(traj.state[:, 2] - traj.eta_ref[:, 2])
    assert abs(float(err[-1])) < 0.5 * abs(float(err[0]))


@pytest.mark.slow
def test_vmap_over_plant_currents_matches_separate_runs(ctrl, plant, ref, s0):
    # The Plant is rebuilt inside the vmapped function: stacking Plants with tree_map fails,
    # because Plant.__post_init__ (run on unflatten) rejects a (3, 3) current.
    currents = jnp.asarray(CURRENTS)
    batched = jax.vmap(
        lambda c: nj.closed_loop(ctrl, with_current(plant, c), ref, s0, steps=STEPS)
    )(currents)
    assert batched.state.shape == (3, STEPS + 1, 8)
    finals = []
    for i in range(3):
        one = nj.closed_loop(ctrl, with_current(plant, currents[i]), ref, s0, steps=STEPS)
        # Converged solves: rounding differences stay ~1e-9 (observed ≤ 5e-9 rad/s).
        np.testing.assert_allclose(batched.state[i], one.state, rtol=0, atol=1e-6)
        np.testing.assert_allclose(batched.command[i], one.command, rtol=0, atol=1e-6)
        np.testing.assert_array_equal(batched.time[i], one.time)
        finals.append(np.asarray(one.state[-1, :2]))
    assert np.min([np.linalg.norm(a - b) for a, b in itertools.combinations(finals, 2)]) > 0.1


@pytest.mark.slow
def test_realtime_with_a_huge_budget_matches_closed_loop(ctrl, plant, ref, s0, traj):
    rt = nj.run_realtime(ctrl, plant, ref, s0, steps=15, budget=1e3, chunk=4)
    np.testing.assert_allclose(rt.state, traj.state[:16], rtol=0, atol=1e-9)
    np.testing.assert_allclose(rt.command, traj.command[:15], rtol=0, atol=1e-9)
    np.testing.assert_allclose(rt.applied, traj.applied[:15], rtol=0, atol=1e-9)
    np.testing.assert_array_equal(rt.iterations, traj.iterations[:15])
    np.testing.assert_array_equal(rt.result, traj.result[:15])
    times = np.asarray(rt.solve_time)
    assert times.shape == (15,) and np.all(np.isfinite(times)) and np.all(times > 0)
    m = nj.tracking_metrics(rt, TS)
    assert METRIC_KEYS | TIMING_KEYS == set(m)
    assert m["solve_time_max_s"] == pytest.approx(float(times.max()))


@pytest.mark.slow
def test_realtime_with_no_budget_keeps_the_previous_command(ctrl, plant, ref, s0):
    ticks = itertools.count()
    clock = lambda: float(next(ticks))  # 1 s per reading: every check is over budget
    rt = nj.run_realtime(
        ctrl, plant, ref, s0, steps=15, budget=0.0, chunk=1, clock=clock, abort_policy="keep"
    )
    first = nj.saturate(ctrl.problem.vehicle, ref.n[0])
    np.testing.assert_array_equal(rt.decided, np.broadcast_to(ref.n[0], (15, 2)))
    np.testing.assert_array_equal(rt.command, np.broadcast_to(first, (15, 2)))
    np.testing.assert_allclose(rt.applied, np.broadcast_to(ref.n[0], (15, 2)), rtol=0, atol=1e-12)
    assert np.all(np.asarray(rt.result) == nj.Result.MAX_ITERATIONS)
    np.testing.assert_array_equal(rt.iterations, np.ones(15))  # one chunk of one iteration
    np.testing.assert_array_equal(rt.solve_time, np.full(15, 2.0))  # start, check, end
    np.testing.assert_array_equal(rt.abort, np.full(15, nj.Abort.KEEP))
    m = nj.tracking_metrics(rt, TS)
    assert m["budget_hits"] == m["aborts"] == m["aborts_kept"] == 15


def test_bad_realtime_arguments(ctrl, plant, ref, s0):
    with pytest.raises(ValueError, match=r"^budget: "):
        nj.run_realtime(ctrl, plant, ref, s0, steps=2, budget=-1.0)
    with pytest.raises(ValueError, match=r"^chunk: "):
        nj.run_realtime(ctrl, plant, ref, s0, steps=2, chunk=0)
    with pytest.raises(ValueError, match=r"^steps: "):
        nj.run_realtime(ctrl, plant, ref, s0, steps=0)


def test_new_values_do_not_recompile(ctrl, plant, ref, s0, traj):
    w = ctrl.problem.weights
    other = dataclasses.replace(
        ctrl,
        problem=ctrl.problem.replace(weights=nj.Weights(2.0 * w.Q, 3.0 * w.R, w.P)),
        integral_limit=5.0,
        options=TIGHT._replace(grad_tol=1e-8, max_iterations=200),
    )
    noisy = dataclasses.replace(
        plant, current=jnp.array([0.1, 0.1, 0.0]), pose_noise=jnp.array([0.05, 0.05, 0.01])
    )
    k1, k2 = jax.random.PRNGKey(1), jax.random.PRNGKey(2)
    compiled = compile_count()  # `traj` (the fixture) compiled this loop's program
    a = nj.closed_loop(other, noisy, ref, s0, key=k1, steps=STEPS)
    b = nj.closed_loop(other, noisy, ref, s0, key=k1, steps=STEPS)
    c = nj.closed_loop(ctrl, noisy, ref, s0, key=k2, steps=STEPS)
    assert compile_count() == compiled
    np.testing.assert_array_equal(a.state, b.state)  # the key fixes the noise
    assert float(jnp.max(jnp.abs(a.measured - a.state[:-1, :6]))) > 0.0
    assert float(jnp.max(jnp.abs(a.state - traj.state))) > 1e-3
    assert float(jnp.max(jnp.abs(c.measured - a.measured))) > 0.0


@pytest.mark.parametrize("steps", [0, -1, 1636])
def test_steps_out_of_range_raise(ctrl, plant, ref, s0, steps):
    assert ref.time.shape[0] - 1 - N == 1635  # K samples available
    with pytest.raises(ValueError, match=r"^steps: must be in \[1, 1635\]"):
        nj.closed_loop(ctrl, plant, ref, s0, steps=steps)


def test_tracking_metrics_of_the_nmpc(traj):
    m = nj.tracking_metrics(traj, TS)
    assert set(m) == METRIC_KEYS  # no timing keys: the jitted scan does not time its steps
    assert m["validity_violations"] == 0 and m["finite"] is True
    assert isinstance(m["validity_violations"], int) and isinstance(m["iterations_max"], int)
    e = np.hypot(*(np.asarray(traj.state[:, :2]) - np.asarray(traj.eta_ref[:, :2])).T)
    assert m["position_error_max_m"] == pytest.approx(float(e.max()), rel=1e-12)
    assert m["position_error_mean_m"] == pytest.approx(float(e.mean()), rel=1e-12)
    assert m["iterations_max"] == int(np.max(traj.iterations))
    result = np.asarray(traj.result)
    R = nj.Result
    assert m["budget_hits"] == int(np.sum(np.isin(result, (R.MAX_ITERATIONS, R.MAX_EVALUATIONS))))
    assert m["solve_failures"] == int(np.sum(np.isin(result, (R.LINE_SEARCH_FAILED, R.NONFINITE))))
    assert m["budget_hits"] + m["solve_failures"] == int(np.sum(result != R.CONVERGED))
    no_solver = nj.tracking_metrics(traj, TS, solver=False)
    solver_keys = {"iterations_mean", "iterations_max", "budget_hits", "solve_failures"}
    assert set(no_solver) == METRIC_KEYS - solver_keys
