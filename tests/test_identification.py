"""Gradients with respect to the vehicle's coefficients: prediction error and recovery."""

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

import nmpc_jax as nj
from nmpc_jax.learning import identification as ident

NAMES = ("N_r", "Y_v", "current_x")


@pytest.fixture(scope="module")
def data():
    """60 samples of the true plant (N_r +30 %, Y_v −20 %, a 0.1 m/s current) under trim
    plus sinusoids."""
    vehicle = nj.delfimx()
    nominal = nj.Plant(vehicle)
    truth = jnp.array([0.3, -0.2, 0.1])
    plant = ident.model_plant(nominal, NAMES, truth)
    trim = nj.trim(vehicle, 1.0, 0.0)
    t = jnp.arange(60, dtype=jnp.float64) * 0.2
    modes = trim.n + jnp.stack([8.0 * jnp.sin(t / 2.7), 6.0 * jnp.sin(t / 1.1)], axis=1)
    s0 = nj.plant_initial_state(plant, jnp.zeros(3), trim.nu, trim.n)

    def body(s, n):
        s = nj.plant_step(plant, s, n, 0.2).state
        return s, s

    _, states = jax.lax.scan(body, s0, modes)
    return nominal, truth, jnp.concatenate([s0[None], states]), modes


def loss_fn(data):
    nominal, _, states, modes = data
    return lambda th: ident.prediction_error(th, nominal, NAMES, states, modes, 0.2)


@pytest.mark.slow
def test_prediction_error_vanishes_at_the_truth_and_its_gradient(data):
    loss = loss_fn(data)
    truth = data[1]
    assert float(loss(truth)) < 1e-20
    theta = jnp.array([0.1, 0.05, -0.02])
    g = jax.grad(loss)(theta)
    h = 1e-6
    fd = [(loss(theta.at[i].add(h)) - loss(theta.at[i].add(-h))) / (2 * h) for i in range(3)]
    # step 1e-6: truncation ~1e-12 relative; rounding ~eps·E/h ~ 1e-10 absolute
    np.testing.assert_allclose(g, jnp.asarray(fd), rtol=1e-6, atol=1e-9)


def test_fit_recovers_the_perturbed_coefficients(data):
    with jax.numpy_dtype_promotion("standard"):  # optax mixes int32 counts with floats
        theta, history = ident.fit(loss_fn(data), jnp.zeros(3), optax.adam(0.05), 400)
    np.testing.assert_allclose(theta, data[1], atol=1e-4)
    assert history[-1] < 1e-6 * history[0]


def test_model_controller_changes_the_predictor():
    prob = nj.TrackingProblem(nj.delfimx(), horizon=4)
    nmpc = ident.model_controller(nj.NMPC(prob), NAMES, jnp.array([0.5, 0.0, 0.2]))
    assert float(nmpc.problem.vehicle.N_r) == pytest.approx(1.5 * nj.delfimx().N_r)
    np.testing.assert_allclose(nmpc.problem.current, [0.2, 0.0, 0.0])


def test_bad_names_are_rejected():
    with pytest.raises(ValueError, match="unknown name 'mass'"):
        ident.check_names(["mass"])
    with pytest.raises(ValueError, match="repeated"):
        ident.check_names(["N_r", "N_r"])
