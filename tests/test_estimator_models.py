"""Two parts of the current estimator (nmpc_jax/estimation/estimator.py) that its
convergence tests never pin: the `gnss` prior's velocity through the water, recovered by hand
from a measurement built from a known state, and the actuators' clip inside the process model
(a command no propeller can deliver predicts as the command clipped here by hand, which
differs from the command itself)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import nmpc_jax as nj
from nmpc_jax.model.integrators import rk4
from nmpc_jax.model.vector_field import plant_vector_field

CURRENT = np.asarray([0.15, -0.25])


@pytest.fixture(scope="module")
def vehicle():
    return nj.delfimx()


def test_gnss_prior_recovers_the_velocity_through_the_water(vehicle):
    ekf = nj.CurrentEKF(vehicle, suite="gnss", initial_current=jnp.asarray(CURRENT))
    pose, nu = np.asarray([3.0, -2.0, 0.7]), np.asarray([1.2, -0.3, 0.05])
    c, s = np.cos(pose[2]), np.sin(pose[2])
    # GNSS: the velocity over ground R(ψ)[u, v] + V_f, and the gyro's r
    ground = np.asarray([c * nu[0] - s * nu[1], s * nu[0] + c * nu[1]]) + CURRENT
    y = jnp.asarray(np.concatenate([pose, ground, nu[2:]]))
    prior = ekf.init(y)
    np.testing.assert_allclose(np.asarray(prior.mean[:3]), pose, rtol=0, atol=1e-15)
    np.testing.assert_allclose(np.asarray(prior.mean[3:6]), nu, rtol=0, atol=1e-14)
    np.testing.assert_array_equal(np.asarray(prior.mean[6:]), CURRENT)
    # the paper suite reads ν_r directly: the same numbers are read as [u, v, r]
    paper = nj.CurrentEKF(vehicle, suite="paper", initial_current=jnp.asarray(CURRENT))
    np.testing.assert_array_equal(np.asarray(paper.init(y).mean[3:6]), np.asarray(y[3:6]))


def test_the_process_model_clips_the_actuators(vehicle):
    ekf = nj.CurrentEKF(vehicle)
    z = jnp.asarray([0.0, 0.0, 0.3, 1.0, 0.05, 0.02, 0.1, -0.1])
    n_max = float(vehicle.n_max)
    # n_c + n_d beyond n_max, n_c − n_d below 0: both propellers out of range
    command = jnp.asarray([0.6 * n_max, 0.8 * n_max])
    props = np.clip([1.4 * n_max, -0.2 * n_max], 0.0, n_max)
    clipped = jnp.asarray([0.5 * (props[0] + props[1]), 0.5 * (props[0] - props[1])])
    transition = jax.jit(ekf.transition)
    np.testing.assert_allclose(
        np.asarray(transition(z, command)), np.asarray(transition(z, clipped)), rtol=0, atol=1e-14
    )

    # the clip matters: the unclipped command, integrated the same way, predicts otherwise
    def field(q, n):
        current = jnp.concatenate([q[6:8], jnp.zeros(1)])
        return jnp.concatenate([plant_vector_field(vehicle, q[:6], n, current), jnp.zeros(2)])

    unclipped = jax.jit(lambda z, n: rk4(field, ekf.sample_time, ekf.substeps)(z, n))
    np.testing.assert_allclose(
        np.asarray(unclipped(z, clipped)), np.asarray(transition(z, clipped)), rtol=0, atol=1e-14
    )
    gap = np.abs(np.asarray(unclipped(z, command)) - np.asarray(transition(z, command)))
    assert gap[3:6].max() > 1e-3


def test_the_filter_defaults_are_the_paper_sample_and_the_documented_options(vehicle):
    """CurrentEKF(vehicle) alone: T_s = 0.2 s (the paper's sample), the paper suite, one RK4
    step, no waves, no gate, a zero current guess and a 1e-3 measurement floor; its prediction
    equals the one of a filter given those values."""
    ekf = nj.CurrentEKF(vehicle)
    assert (ekf.sample_time, ekf.suite, ekf.substeps, ekf.waves, ekf.gate) == (
        0.2, "paper", 1, None, None)  # fmt: skip
    np.testing.assert_array_equal(np.asarray(ekf.initial_current), [0.0, 0.0])
    np.testing.assert_array_equal(np.asarray(ekf.measurement_noise), np.full(6, 1e-3))
    given = nj.CurrentEKF(vehicle, 0.2, suite="paper", substeps=1)
    z = jnp.asarray([1.0, 2.0, 0.3, 1.1, 0.05, 0.01, 0.1, -0.2])
    n = jnp.asarray([50.0, 3.0])
    np.testing.assert_array_equal(np.asarray(ekf.transition(z, n)),
                                  np.asarray(given.transition(z, n)))  # fmt: skip


def test_the_state_dimension_counts_the_wave_states(vehicle):
    """8 (pose, velocity through the water, current) + 6 wave states (x, y, ψ), + 2 for the
    force bias, + 1 for an online ω_0; and the prior has that many entries."""
    for kwargs, n in ((None, 8), ({}, 14), ({"drift": "force"}, 16), ({"online": True}, 15),
                      ({"drift": "force", "online": True}, 17)):  # fmt: skip
        waves = None if kwargs is None else nj.WaveModel(1.5, **kwargs)
        ekf = nj.CurrentEKF(vehicle, suite="gnss", measurement_noise=jnp.full(6, 0.1),
                            waves=waves)  # fmt: skip
        assert ekf.state_dim == n, kwargs
        prior = ekf.init(jnp.asarray([0.0, 0.0, 0.1, 1.0, 0.0, 0.0]))
        assert prior.mean.shape == (n,) and prior.cov.shape == (n, n), kwargs


@pytest.mark.parametrize("name", ["measurement_noise", "process_noise", "initial_std"])
def test_a_zero_noise_or_prior_std_is_refused_naming_the_key(vehicle, name):
    """The filter's R, Q and P_0 need every std > 0 (a zero would make S singular); the
    initial current may be anything finite."""
    size = 6 if name == "measurement_noise" else 8
    with pytest.raises(ValueError, match=f"^estimator.{name}: expected {size} finite numbers > 0"):
        nj.CurrentEKF(vehicle, **{name: jnp.zeros(size)})
    nj.CurrentEKF(vehicle, initial_current=jnp.zeros(2))


def test_the_random_walks_of_the_force_bias_and_the_online_frequency(vehicle):
    """b and ω_0 are random walks (their rows of the process model are the identity), so one
    prediction adds exactly their noise variance to their prior variance: force_noise² on each
    entry of b, frequency_noise² on ω_0; their prior is diag(force_std², frequency_std²)."""
    w = nj.WaveModel(1.5, drift="force", online=True)
    ekf = nj.CurrentEKF(vehicle, suite="gnss", measurement_noise=jnp.full(6, 0.1), waves=w)
    prior = ekf.init(jnp.asarray([0.0, 0.0, 0.1, 1.0, 0.0, 0.0]))
    P0 = np.asarray(prior.cov)
    np.testing.assert_allclose(np.diag(P0)[14:16], float(w.force_std) ** 2, rtol=1e-12)
    np.testing.assert_allclose(P0[16, 16], float(w.frequency_std) ** 2, rtol=1e-12)
    assert float(prior.mean[16]) == 1.5
    P1 = np.asarray(ekf.predict(prior, jnp.asarray([50.0, 2.0])).cov)
    np.testing.assert_allclose(np.diag(P1)[14:16] - np.diag(P0)[14:16],
                               float(w.force_noise) ** 2, rtol=1e-9)  # fmt: skip
    np.testing.assert_allclose(P1[16, 16] - P0[16, 16], float(w.frequency_noise) ** 2, rtol=1e-9)
