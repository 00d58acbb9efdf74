"""The LOS guidance law, one step against a computation by hand (numpy, central finite
differences for the craft's input Jacobian): the progress, the cross-track error, the ALOS crab
estimate and the ILOS integral, the heading and speed autopilots, the target it reports, and
the fallback on a non-finite measurement. Eager, no closed loop (those are in
test_path_control.py)."""

import jax.numpy as jnp
import numpy as np
import pytest

import nmpc_jax as nj
from nmpc_jax.control.los import LOSGuidance, LOSState
from nmpc_jax.ocp.path_task import path_task

TS, RADIUS, S, YE = 0.2, 20.0, 5.0, 1.5
NU = np.array([1.1, 0.05, 0.02])  # [u, v, r] of the measurement
PSI_OFF = 0.1  # the craft's heading off the path's course [rad]


@pytest.fixture(scope="module")
def arc():
    """A 40 m arc of radius 20 m turning to starboard at 1 m/s; the craft 1.5 m to starboard
    of s = 5 m (so that s = 5 m is its nearest point), heading 0.1 rad off the course."""
    vehicle = nj.delfimx()
    path = nj.line_arc_path([40.0], [1.0 / RADIUS], speeds=[1.0])
    task = path_task(vehicle, path, TS)
    point = path.point(S)
    chi = float(point.course)
    p = np.asarray(point.position) + YE * np.array([-np.sin(chi), np.cos(chi)])
    y = np.concatenate([p, [chi + PSI_OFF], NU])
    return vehicle, path, task, y, chi


def by_hand(vehicle, chi, psi_d, speed=1.0, gains=(0.1, 0.5, 1.0)):
    """n = n_ff + B⁻¹ [k_u (V − u), ω² (ψ_d − ψ) + 2ζω (κV − r)], B = ∂[u̇, ṙ]/∂n by central
    differences of the craft's acceleration at the trim (κ V, V)."""
    k_u, omega, zeta = gains
    r_d = speed / RADIUS
    trim = nj.trim(vehicle, speed, r_d)
    n_ff, nu = np.asarray(trim.n), np.asarray(trim.nu)
    h = 1e-5
    B = np.zeros((2, 2))
    for j in range(2):
        e = np.zeros(2)
        e[j] = h
        plus = np.asarray(nj.body_acceleration(vehicle, jnp.asarray(nu), jnp.asarray(n_ff + e)))
        minus = np.asarray(nj.body_acceleration(vehicle, jnp.asarray(nu), jnp.asarray(n_ff - e)))
        B[:, j] = ((plus - minus) / (2 * h))[[0, 2]]
    psi = chi + PSI_OFF
    demand = np.array(
        [k_u * (speed - NU[0]), omega**2 * (psi_d - psi) + 2 * zeta * omega * (r_d - NU[2])]
    )
    return n_ff + np.linalg.solve(B, demand), n_ff


def test_alos_step_by_hand(arc):
    vehicle, path, task, y, chi = arc
    los = LOSGuidance(vehicle, sample_time=TS, lookahead=8.0, adaptation=0.005)
    beta = 0.01
    state = LOSState(jnp.asarray(S - 1.0), jnp.asarray(beta), task.start_input)
    new, out = los.step(state, jnp.asarray(y), task, 0)
    psi_d = chi - beta - np.arctan(YE / 8.0)
    n, n_ff = by_hand(vehicle, chi, psi_d)
    np.testing.assert_allclose(float(new.progress), S, atol=1e-6)
    np.testing.assert_allclose(
        float(new.estimate), beta + TS * 0.005 * 8.0 * YE / np.hypot(8.0, YE), rtol=1e-9
    )
    np.testing.assert_allclose(np.asarray(out.decided), n, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(np.asarray(new.previous), n, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(np.asarray(out.command), np.asarray(nj.saturate(vehicle, n)),
                               rtol=1e-6, atol=1e-6)  # fmt: skip
    np.testing.assert_allclose(float(out.target.eta[0, 2]), psi_d, atol=1e-9)
    np.testing.assert_allclose(np.asarray(out.target.eta[0, :2]),
                               np.asarray(path.point(S).position), atol=1e-6)  # fmt: skip
    np.testing.assert_allclose(np.asarray(out.target.progress), [S, S + TS * 1.0], atol=1e-6)
    np.testing.assert_allclose(np.asarray(out.target.n), [n_ff, n_ff], rtol=1e-9)
    assert int(out.fallback) == int(nj.Fallback.NONE)


def test_ilos_step_by_hand(arc):
    vehicle, _, task, y, chi = arc
    los = LOSGuidance(vehicle, sample_time=TS, lookahead=8.0, integral_gain=0.5, mode="ilos",
                      heading_frequency=0.4, heading_damping=0.7, speed_gain=0.2)  # fmt: skip
    y_int = 0.3
    state = LOSState(jnp.asarray(S - 1.0), jnp.asarray(y_int), task.start_input)
    new, out = los.step(state, jnp.asarray(y), task, 0)
    lead = YE + 0.5 * y_int
    psi_d = chi - np.arctan(lead / 8.0)
    n, _ = by_hand(vehicle, chi, psi_d, gains=(0.2, 0.4, 0.7))
    np.testing.assert_allclose(float(new.estimate), y_int + TS * 8.0 * YE / (8.0**2 + lead**2),
                               rtol=1e-9)  # fmt: skip
    np.testing.assert_allclose(np.asarray(out.decided), n, rtol=1e-6, atol=1e-6)


def test_a_nonfinite_measurement_sends_the_trim_and_keeps_the_estimates(arc):
    vehicle, _, task, y, _ = arc
    los = LOSGuidance(vehicle, sample_time=TS)
    state = LOSState(jnp.asarray(S - 1.0), jnp.asarray(0.02), task.start_input)
    bad = np.array(y)
    bad[0] = np.nan
    new, out = los.step(state, jnp.asarray(bad), task, 0)
    assert float(new.progress) == S - 1.0 and float(new.estimate) == 0.02
    assert int(out.fallback) == int(nj.Fallback.TRIM)
    assert np.all(np.isfinite(np.asarray(out.command)))
    # inactive (a held run): the estimate and the previous command stay
    held, _ = los.step(state, jnp.asarray(y), task, 0, active=False)
    assert float(held.estimate) == 0.02
    np.testing.assert_array_equal(np.asarray(held.previous), np.asarray(task.start_input))
