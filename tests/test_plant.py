"""The plant simulator: trims, the current, actuator clipping, motor lag, measurements and
input validation (float64, strict dtype promotion via conftest)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import nmpc_jax as nj
from nmpc_jax.sim.plant import measure

TS = 0.2
step = jax.jit(nj.plant_step)
measure_jit = jax.jit(measure)


@pytest.fixture(scope="module")
def vehicle():
    return nj.delfimx()


def simulate(plant, s, n, samples):
    states, applied = [s], []
    for _ in range(samples):
        out = step(plant, s, n, TS)
        s = out.state
        states.append(s)
        applied.append(out.applied)
    return jnp.stack(states), jnp.stack(applied)


@pytest.mark.parametrize("speed, rate_deg", [(1.0, 0.0), (1.5, -3.0), (1.0, 1.6)])
def test_trim_velocity_is_held(vehicle, speed, rate_deg):
    tr = nj.trim(vehicle, speed, np.deg2rad(rate_deg))
    plant = nj.Plant(vehicle)
    s0 = nj.plant_initial_state(plant, jnp.zeros(3), tr.nu, tr.n)
    states, applied = simulate(plant, s0, tr.n, 25)
    np.testing.assert_allclose(states[:, 3:6], np.broadcast_to(tr.nu, (26, 3)), rtol=0, atol=1e-10)
    np.testing.assert_allclose(applied, np.broadcast_to(tr.n, (25, 2)), rtol=1e-12, atol=1e-12)
    t = TS * np.arange(26)
    np.testing.assert_allclose(states[:, 2], float(tr.yaw_rate) * t, rtol=0, atol=1e-10)
    dist = np.hypot(states[1:, 0] - states[:-1, 0], states[1:, 1] - states[:-1, 1])
    chord = 2 * speed * np.sinc(float(tr.yaw_rate) * TS / (2 * np.pi)) * TS / 2
    np.testing.assert_allclose(dist, chord, rtol=1e-8)


def test_current_adds_its_drift_exactly(vehicle):
    tr = nj.trim(vehicle, 1.0, np.deg2rad(1.6))
    current = jnp.array([-0.1, 0.2, 0.0])
    still, drifting = nj.Plant(vehicle), nj.Plant(vehicle, current=current)
    s0 = nj.plant_initial_state(still, jnp.array([3.0, -2.0, 0.4]), tr.nu, tr.n)
    a, _ = simulate(still, s0, tr.n, 50)  # 10 s
    b, _ = simulate(drifting, s0, tr.n, 50)
    t = TS * np.arange(51)[:, None]
    np.testing.assert_allclose(b[:, :3] - a[:, :3], t * np.asarray(current), rtol=0, atol=1e-12)
    np.testing.assert_allclose(b[:, 3:], a[:, 3:], rtol=0, atol=1e-12)  # ν_r is unaffected
    np.testing.assert_allclose(b[-1, :2] - a[-1, :2], [-1.0, 2.0], atol=1e-12)


@pytest.mark.parametrize(
    "command, props, modes",
    [
        ((100.0, 60.0), (120.0, 40.0), (80.0, 40.0)),  # n_p = 160 clipped to n_max
        ((20.0, 30.0), (50.0, 0.0), (25.0, 25.0)),  # starboard reversed: 0
        ((20.0, -30.0), (0.0, 50.0), (25.0, -25.0)),  # port reversed: 0
        ((-10.0, 0.0), (0.0, 0.0), (0.0, 0.0)),  # both reversed
        ((50.0, 10.0), (60.0, 40.0), (50.0, 10.0)),  # inside: unchanged
    ],
)
def test_actuators_clip_each_propeller(vehicle, command, props, modes):
    plant = nj.Plant(vehicle)
    n = jnp.asarray(command)
    np.testing.assert_array_equal(nj.actuator_command(plant.vehicle, n), props)
    s0 = nj.plant_initial_state(plant, jnp.zeros(3), jnp.array([1.0, 0.0, 0.0]), jnp.zeros(2))
    out = step(plant, s0, n, TS)
    np.testing.assert_allclose(out.applied, modes, rtol=0, atol=1e-12)
    np.testing.assert_allclose(out.state[6:], props, rtol=0, atol=1e-12)
    # The motion is that of the clipped modes.
    ref_out = step(plant, s0, jnp.asarray(modes), TS)
    np.testing.assert_allclose(out.state, ref_out.state, rtol=0, atol=1e-12)


def test_motor_lag_follows_first_order_response(vehicle):
    tau = 0.5
    plant = nj.Plant(vehicle, motor_time_constant=tau)
    start = np.array([50.0, 50.0])
    s0 = nj.plant_initial_state(
        plant, jnp.zeros(3), jnp.array([1.0, 0.0, 0.0]), jnp.array([50.0, 0.0])
    )
    np.testing.assert_array_equal(s0[6:], start)
    cmd = jnp.array([80.0, 10.0])  # propellers asked for [90, 70]
    target = np.array([90.0, 70.0])
    states, applied = simulate(plant, s0, cmd, 6)
    t = TS * np.arange(7)[:, None]
    expected = target + (start - target) * np.exp(-t / tau)
    np.testing.assert_allclose(states[:, 6:], expected, rtol=1e-4, atol=0)
    # The applied modes average the propellers over the sample: between its two ends.
    lo = nj.propeller_modes(jnp.asarray(np.minimum(states[:-1, 6:], states[1:, 6:])))
    hi = nj.propeller_modes(jnp.asarray(np.maximum(states[:-1, 6:], states[1:, 6:])))
    assert np.all(applied[:, 0] >= lo[:, 0] - 1e-12) and np.all(applied[:, 0] <= hi[:, 0] + 1e-12)
    # Without a lag the propellers jump to the command at once.
    fast, _ = simulate(nj.Plant(vehicle), s0, cmd, 1)
    np.testing.assert_array_equal(fast[1, 6:], target)


def test_initial_state_layout(vehicle):
    plant = nj.Plant(vehicle)
    eta0, nu0 = jnp.array([1.0, -1.0, -np.pi / 4]), jnp.array([0.6, 0.0, 0.01])
    s0 = nj.plant_initial_state(plant, eta0, nu0, jnp.array([50.0, 10.0]))
    assert s0.shape == (8,) and s0.dtype == jnp.float64
    np.testing.assert_array_equal(s0, [1.0, -1.0, -np.pi / 4, 0.6, 0.0, 0.01, 60.0, 40.0])
    clipped = nj.plant_initial_state(plant, eta0, nu0, jnp.array([100.0, 60.0]))
    np.testing.assert_array_equal(clipped[6:], [120.0, 40.0])


def test_measurement_noise(vehicle):
    s = jnp.array([1.0, 2.0, 0.3, 1.0, -0.1, 0.02, 50.0, 40.0])
    key = jax.random.PRNGKey(3)
    exact = measure_jit(nj.Plant(vehicle), s, key)
    np.testing.assert_array_equal(exact, s[:6])
    pose_std, vel_std = jnp.array([0.5, 0.2, 0.01]), jnp.array([0.05, 0.02, 0.003])
    noisy = nj.Plant(vehicle, pose_noise=pose_std, velocity_noise=vel_std)
    y1, y2 = measure_jit(noisy, s, key), measure_jit(noisy, s, key)
    np.testing.assert_array_equal(y1, y2)
    y3 = measure_jit(noisy, s, jax.random.PRNGKey(4))
    assert np.all(np.asarray(y1) != np.asarray(y3)) and np.all(np.asarray(y1) != np.asarray(s[:6]))
    keys = jax.random.split(jax.random.PRNGKey(0), 4000)
    ys = jax.vmap(measure_jit, in_axes=(None, None, 0))(noisy, s, keys)
    std = np.concatenate([pose_std, vel_std])
    err = np.asarray(ys - s[:6])
    np.testing.assert_allclose(err.std(axis=0), std, rtol=0.06)  # ≈ 5 standard errors
    np.testing.assert_allclose(err.mean(axis=0) / std, 0.0, atol=0.08)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(pose_noise=jnp.array([-0.1, 0.0, 0.0])), r"^plant\.pose_noise: "),
        (dict(velocity_noise=jnp.array([0.0, -1e-3, 0.0])), r"^plant\.velocity_noise: "),
        (dict(velocity_noise=jnp.array([0.0, jnp.nan, 0.0])), r"^plant\.velocity_noise: "),
        (dict(current=jnp.array([0.1, 0.2])), r"^plant\.current: "),
        (dict(current=jnp.array([0.1, jnp.inf, 0.0])), r"^plant\.current: "),
        (dict(pose_noise=jnp.zeros(2)), r"^plant\.pose_noise: "),
        (dict(motor_time_constant=-0.1), r"^plant\.motor_time_constant: "),
        (dict(motor_time_constant=float("nan")), r"^plant\.motor_time_constant: "),
        (dict(motor_time_constant=float("inf")), r"^plant\.motor_time_constant: "),
        (dict(motor_time_constant="0.1"), r"^plant\.motor_time_constant: "),
        (dict(pose_noise=[0.1, True, 0.0]), r"^plant\.pose_noise: "),
        (dict(vehicle=nj.delfimx()._replace(m=-1.0)), r"^vehicle\.m: "),
        (dict(substeps=0), r"^plant\.substeps: "),
        (dict(substeps=2.0), r"^plant\.substeps: "),
        (dict(substeps=True), r"^plant\.substeps: "),
    ],
)
def test_bad_plant_fields_raise_naming_the_field(vehicle, kwargs, match):
    with pytest.raises(ValueError, match=match):
        nj.Plant(**{"vehicle": vehicle, **kwargs})


@pytest.mark.parametrize(
    "eta0, nu0, match",
    [([0.0, 0.0], [1.0, 0.0, 0.0], r"^eta0: must be 3 finite numbers"),
     ([0.0, 0.0, 0.0], [1.0, float("nan"), 0.0], r"^nu0: must be 3 finite numbers")],
)  # fmt: skip
def test_bad_initial_state_names_the_argument(vehicle, eta0, nu0, match):
    with pytest.raises(ValueError, match=match):
        nj.plant_initial_state(nj.Plant(vehicle), eta0, nu0, jnp.zeros(2))


def test_more_substeps_converge_at_fourth_order(vehicle):
    """RK4: halving the sub-step divides the change of the end state by 2⁴ = 16 (Richardson:
    (x_h − x_{h/2}) / (x_{h/2} − x_{h/4}) → 2^p; a third-order method would give 8). Measured
    17.3 with 2, 4, 8 sub-steps of the 0.2 s sample (1 sub-step is not yet asymptotic: 10)."""
    s0 = jnp.array([0.0, 0.0, 0.0, 0.5, 0.1, -0.05, 0.0, 0.0])
    n = jnp.array([90.0, 20.0])
    ends = [simulate(nj.Plant(vehicle, substeps=m), s0, n, 10)[0][-1] for m in (2, 4, 8)]
    coarse = float(jnp.max(jnp.abs(ends[0] - ends[1])))
    fine = float(jnp.max(jnp.abs(ends[1] - ends[2])))
    assert 13.0 < coarse / fine < 21.0 and fine < 1e-7
