"""The LQR gain-switching baseline: its gains, its step (exact at a trim, the section's gain,
the delay and integral states), its closed loop, and its unsaturated commands."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import nmpc_jax as nj

N = 8
TS = 0.2
STEPS = 40
LINE_END, QUARTER_END = 360, 510  # first samples of the quarter and the full circle


@pytest.fixture(scope="module")
def vehicle():
    return nj.delfimx()


@pytest.fixture(scope="module")
def prob(vehicle):
    return nj.TrackingProblem(vehicle=vehicle, horizon=N, sample_time=TS)


@pytest.fixture(scope="module")
def trims(vehicle):
    return nj.section_trims(vehicle, nj.paper_sections())


@pytest.fixture(scope="module")
def lqr(prob, trims):
    return nj.LQRSwitching.from_trims(prob, trims)


@pytest.fixture(scope="module")
def ref(vehicle):
    return nj.piecewise_reference(vehicle, nj.paper_sections(), TS, N)


@pytest.fixture(scope="module")
def plant(vehicle):
    return nj.Plant(vehicle)


lqr_step = jax.jit(lambda c, state, y, ref, k: c.step(state, y, ref, k))


def initial_state(plant, ref, psi0):
    eta0, nu0 = jnp.array([0.0, -1.0, psi0]), jnp.array([0.6, 0.0, 0.0])
    return nj.plant_initial_state(plant, eta0, nu0, ref.n[0])


def test_gains_are_the_trim_gains(prob, trims, lqr):
    assert lqr.gains.shape == (3, 2, prob.state_dim) == (3, 2, 10)
    for gain, tr in zip(lqr.gains, trims):
        np.testing.assert_array_equal(gain, nj.trim_gain(prob, tr).K)
    for a, b in ((0, 1), (1, 2), (0, 2)):
        assert float(jnp.max(jnp.abs(lqr.gains[a] - lqr.gains[b]))) > 1e-3


def test_gains_without_integral_action(vehicle, trims):
    prob = nj.TrackingProblem(vehicle=vehicle, horizon=N, sample_time=TS, integral=False)
    lqr = nj.LQRSwitching.from_trims(prob, trims)
    assert lqr.gains.shape == (3, 2, 8)
    np.testing.assert_array_equal(lqr.gains[1], nj.trim_gain(prob, trims[1]).K)


def test_init(lqr, ref):
    state = lqr.init(ref)
    np.testing.assert_array_equal(state.previous, ref.n[0])
    np.testing.assert_array_equal(state.integral, [0.0, 0.0])
    np.testing.assert_array_equal(lqr.init(ref, previous=jnp.array([1.0, 2.0])).previous, [1, 2])


@pytest.mark.parametrize("k", [100, LINE_END - 1, LINE_END, 600])
def test_zero_error_commands_the_trim_input_exactly(lqr, ref, k):
    """x = 0 gives u = −K x = 0: n_k = n_c,k+1 (at k = 359 that is the quarter circle's)."""
    state = lqr.init(ref)._replace(previous=ref.n[k])
    y = jnp.concatenate([ref.eta[k], ref.nu[k]])
    new, out = lqr_step(lqr, state, y, ref, k)
    np.testing.assert_array_equal(out.decided, ref.n[k + 1])
    np.testing.assert_array_equal(out.command, ref.n[k + 1])  # no intrinsic saturation
    np.testing.assert_array_equal(new.previous, ref.n[k + 1])
    np.testing.assert_array_equal(new.integral, [0.0, 0.0])
    assert float(out.cost) == 0.0
    assert int(out.iterations) == 0 and int(out.result) == nj.Result.CONVERGED


@pytest.mark.parametrize(
    "k, section", [(LINE_END - 1, 0), (LINE_END, 1), (QUARTER_END - 1, 1), (QUARTER_END, 2)]
)
def test_the_gain_switches_at_the_section_joins(lqr, ref, prob, k, section):
    assert int(ref.section[k]) == section
    rng = np.random.default_rng(k)
    state = lqr.init(ref)._replace(
        previous=ref.n[k] + jnp.asarray(rng.normal(size=2)),
        integral=jnp.asarray(rng.normal(size=2)),
    )
    y = jnp.concatenate([ref.eta[k] + jnp.asarray([0.4, -0.3, 0.1]), ref.nu[k] + 0.05])
    new, out = lqr_step(lqr, state, y, ref, k)
    nu_e, eta_e = nj.tracking_error(y[:3], y[3:], ref.eta[k], ref.nu[k])
    x = jnp.concatenate([nu_e, eta_e, state.integral, state.previous - ref.n[k]])
    expected = ref.n[k + 1] - lqr.gains[section] @ x
    np.testing.assert_allclose(out.decided, expected, rtol=1e-13, atol=1e-12)
    for other in {0, 1, 2} - {section}:
        wrong = ref.n[k + 1] - lqr.gains[other] @ x
        assert float(jnp.max(jnp.abs(out.decided - wrong))) > 1e-3
    np.testing.assert_array_equal(out.command, out.decided)
    np.testing.assert_allclose(out.cost, 0.5 * x @ prob.weights.Q @ x, rtol=1e-13)
    # The delay and integral states advance as the NMPC's do.
    np.testing.assert_array_equal(new.previous, out.decided)
    np.testing.assert_allclose(new.integral, state.integral + TS * eta_e[:2], rtol=1e-13)


@pytest.fixture(scope="module")
def traj(lqr, plant, ref):
    return nj.closed_loop(lqr, plant, ref, initial_state(plant, ref, -jnp.pi / 4), steps=STEPS)


def test_closed_loop_is_finite_and_delayed(traj, ref):
    for leaf in (traj.state, traj.command, traj.applied, traj.cost):
        assert bool(jnp.all(jnp.isfinite(leaf)))
    assert traj.state.shape == (STEPS + 1, 8) and traj.command.shape == (STEPS, 2)
    np.testing.assert_array_equal(traj.command, traj.decided)
    np.testing.assert_array_equal(traj.iterations, np.zeros(STEPS))
    np.testing.assert_allclose(traj.applied[0], ref.n[0], rtol=0, atol=1e-12)
    # The actuators clip each propeller to [0, n_max]; the plant turns the clipped command.
    props = np.clip(nj.propeller_speeds(traj.command[:-1]), 0.0, 120.0)
    np.testing.assert_allclose(
        traj.applied[1:], nj.propeller_modes(jnp.asarray(props)), rtol=0, atol=1e-12
    )


def test_the_lqr_commands_invalid_modes_from_the_paper_initial_state(traj):
    """Unsaturated: from a 45° heading error it asks for |n_d| > n_c (a reversed propeller)."""
    cmd = np.asarray(traj.command)
    violations = int(np.sum(np.abs(cmd[:, 1]) > cmd[:, 0]))
    assert violations > 0
    m = nj.tracking_metrics(traj, TS, solver=False)
    assert m["validity_violations"] == violations and m["finite"] is True
    assert float(np.max(np.abs(cmd[:, 1]))) > 120.0  # far beyond what a propeller can turn


def test_the_closed_loop_follows_the_line_from_a_small_error(lqr, plant, ref):
    """Near the trim (0.2 m off, 0.05 rad) the linear controller tracks without violations."""
    s0 = nj.plant_initial_state(
        plant, jnp.array([0.0, -0.2, 0.05]), jnp.array([1.0, 0.0, 0.0]), ref.n[0]
    )
    traj = nj.closed_loop(lqr, plant, ref, s0, steps=STEPS)  # same shapes: no recompile
    m = nj.tracking_metrics(traj, TS, solver=False)
    assert m["validity_violations"] == 0
    e = np.hypot(*(np.asarray(traj.state[:, :2]) - np.asarray(traj.eta_ref[:, :2])).T)
    assert e[-1] < e[0]


@pytest.mark.parametrize(
    "kw, match",
    [
        (dict(integral_limit=0.0), r"^controller\.integral_limit: must be a number > 0"),
        (dict(integral_gate=-1.0), r"^controller\.integral_gate: "),
        (dict(integral_gate=float("nan")), r"^controller\.integral_gate: "),
        (dict(gains=jnp.zeros((3, 2, 8))), r"^gains: must have the shape \(S, 2, 10\)"),
    ],
)
def test_bad_fields_are_named(prob, lqr, kw, match):
    """The anti-windup rules are the NMPC's (`check_integral_rules`); inf turns them off."""
    with pytest.raises(ValueError, match=match):
        nj.LQRSwitching(**{"problem": prob, "gains": lqr.gains, **kw})
    nj.LQRSwitching(prob, lqr.gains, integral_limit=float("inf"))
