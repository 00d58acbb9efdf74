"""The SPD weight parameterisation and the closed-loop tracking loss."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import nmpc_jax as nj
from nmpc_jax.cost import check_spd
from nmpc_jax.tuning import (
    LossWeights,
    check_weights,
    ldl_factors,
    spd_from_factors,
    tracking_loss,
    weight_params,
    weights_from_params,
)


@pytest.fixture(scope="module")
def default():
    return nj.default_weights(True, nj.delfimx())


@pytest.mark.parametrize("cholesky", [False, True])
def test_params_reproduce_the_weights(default, cholesky):
    params, basis = weight_params(default, cholesky=cholesky)
    for got, want in zip(weights_from_params(params, basis), default):
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12 * float(jnp.max(want)))
    assert (params.lower_q is not None) == cholesky


def test_ldl_factors_are_unit_lower_triangular(default):
    L, d = ldl_factors(default.P)
    np.testing.assert_allclose(jnp.diag(L), 1.0)
    np.testing.assert_array_equal(jnp.triu(L, 1), 0.0)
    np.testing.assert_allclose(spd_from_factors(L, d), default.P, rtol=1e-12, atol=1e-12)


def test_perturbed_params_give_spd_weights(default):
    # log-diagonals and factors moved by N(0, 1): conditioning stays well within float64, so
    # check_spd's rounding floor (n eps lambda_max) does not reject them
    params, basis = weight_params(default, cholesky=True)
    for seed in range(5):
        keys = jax.random.split(jax.random.PRNGKey(seed), 6)
        noisy = jax.tree_util.tree_map(
            lambda a, k: a + 1.0 * jax.random.normal(k, a.shape), params,
            type(params)(*keys),
        )  # fmt: skip
        w = weights_from_params(noisy, basis)
        check_weights(w, 10)
        for A in w:
            np.testing.assert_array_equal(A, A.T)


def test_check_weights_names_the_bad_one(default):
    bad = default._replace(R=-default.R)
    with pytest.raises(ValueError, match="weights.R"):
        check_weights(bad, 10)
    assert check_spd("weights.Q", default.Q, 10).shape == (10, 10)


def test_tracking_loss_by_hand():
    K = 4
    rng = np.random.default_rng(0)
    state = rng.normal(size=(K + 1, 8))
    eta_ref = rng.normal(size=(K + 1, 3))
    trim_n = rng.normal(size=(K + 1, 2)) + 50
    command = rng.normal(size=(K, 2)) + 50
    traj = nj.Trajectory(*(jnp.zeros(1),) * len(nj.Trajectory._fields))._replace(
        state=jnp.asarray(state), eta_ref=jnp.asarray(eta_ref), trim_n=jnp.asarray(trim_n),
        command=jnp.asarray(command),
    )  # fmt: skip
    dpsi = np.angle(np.exp(1j * (state[:, 2] - eta_ref[:, 2])))
    pos = np.sum((state[:, :2] - eta_ref[:, :2]) ** 2, axis=1)
    effort = np.sum((command - trim_n[1:]) ** 2, axis=1)
    want = np.mean(pos + 2.0 * dpsi**2) + 1e-3 * np.mean(effort)
    got = tracking_loss(traj, LossWeights(heading=2.0, effort=1e-3))
    np.testing.assert_allclose(got, want, rtol=1e-12)
