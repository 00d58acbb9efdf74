"""AD and the explicit adjoint sweep against each other and against central differences."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import random_case

import nmpc_jax as nj


def active_bounds(state_dim):
    """Tight bounds so that the penalty is active at the random test points."""
    b = nj.unbounded(state_dim)
    return b._replace(
        state_lower=b.state_lower.at[:6].set(jnp.array([-0.1, -0.05, -0.02, -0.5, -0.5, -0.2])),
        state_upper=b.state_upper.at[:6].set(jnp.array([0.1, 0.05, 0.02, 0.5, 0.5, 0.2])),
        state_weight=b.state_weight.at[:6].set(50.0),
        input_lower=jnp.array([-5.0, -4.0]),
        input_upper=jnp.array([5.0, 6.0]),
        input_weight=jnp.array([2.0, 3.0]),
    )


@jax.jit
def central_differences(prob, U, x0, ref, h):
    basis = jnp.eye(U.size).reshape(U.size, *U.shape)

    def one(e):
        return (
            nj.horizon_cost(prob, U + h * e, x0, ref) - nj.horizon_cost(prob, U - h * e, x0, ref)
        ) / (2 * h)

    return jax.vmap(one)(basis).reshape(U.shape)


def rel(a, b):
    return float(jnp.linalg.norm(a - b) / jnp.linalg.norm(b))


@pytest.mark.parametrize("horizon", [1, 7, 25])
@pytest.mark.parametrize("integral", [True, False])
@pytest.mark.parametrize("penalties", [False, True])
def test_ad_adjoint_and_finite_differences_agree(horizon, integral, penalties):
    for seed in range(2):
        nx = 10 if integral else 8
        bounds = active_bounds(nx) if penalties else None
        prob, U, x0, ref = random_case(
            seed, horizon, integral, current=(-0.1, 0.2, 0.0), bounds=bounds
        )
        J_ad, g_ad = nj.ad_value_and_gradient(prob, U, x0, ref)
        J_adj, g_adj = nj.adjoint_value_and_gradient(prob, U, x0, ref)
        # three compiled programs of the same sum: equal to rounding, not bitwise
        J = float(nj.horizon_cost(prob, U, x0, ref))
        assert float(J_adj) == pytest.approx(J, rel=1e-14)
        assert float(J_ad) == pytest.approx(J, rel=1e-14)
        if penalties:
            _, pen_grad = nj.box_penalty(
                U[0], bounds.input_lower, bounds.input_upper, bounds.input_weight
            )
            assert float(jnp.abs(pen_grad).sum()) > 0  # the penalty is really active
        assert rel(g_ad, g_adj) < 1e-10
        g_fd = central_differences(prob, U, x0, ref, 1e-5)
        assert rel(g_ad, g_fd) < 1e-6
        assert rel(g_adj, g_fd) < 1e-6


def test_vmap_over_states_matches_a_loop():
    prob, U, x0, ref = random_case(4, 10, True)
    X0 = x0[None] * jnp.linspace(0.2, 2.0, 5)[:, None]
    batched = jax.vmap(nj.adjoint_value_and_gradient, in_axes=(None, None, 0, None))(
        prob, U, X0, ref
    )
    for k in range(5):
        J, g = nj.adjoint_value_and_gradient(prob, U, X0[k], ref)
        np.testing.assert_allclose(batched[0][k], J, rtol=1e-13)
        np.testing.assert_allclose(batched[1][k], g, rtol=1e-12, atol=1e-14)
    Jad = jax.vmap(nj.horizon_cost, in_axes=(None, None, 0, None))(prob, U, X0, ref)
    np.testing.assert_allclose(Jad, batched[0], rtol=1e-13)


def test_new_parameter_values_do_not_recompile():
    prob, U, x0, ref = random_case(5, 9, True)
    nj.adjoint_value_and_gradient(prob, U, x0, ref)
    nj.horizon_cost(prob, U, x0, ref)
    sizes = (nj.adjoint_value_and_gradient._cache_size(), nj.horizon_cost._cache_size())
    w = prob.weights
    other = prob.replace(
        vehicle=prob.vehicle._replace(m=420.0, Y_v=-900.0),
        sample_time=0.1,
        weights=nj.Weights(2.0 * w.Q, 3.0 * w.R, 0.5 * w.P),
        current=jnp.array([0.3, -0.1, 0.0]),
    )
    J1 = nj.adjoint_value_and_gradient(other, U * 0.5, x0 * 2.0, ref)[0]
    J2 = nj.horizon_cost(other, U * 0.5, x0 * 2.0, ref)
    assert (nj.adjoint_value_and_gradient._cache_size(), nj.horizon_cost._cache_size()) == sizes
    assert float(J1) == pytest.approx(float(J2), rel=1e-14)
    assert float(J2) != pytest.approx(float(nj.horizon_cost(prob, U * 0.5, x0 * 2.0, ref)))


def test_float32_gradients_agree_loosely():
    prob, U, x0, ref = random_case(6, 10, True)
    to32 = lambda t: jax.tree_util.tree_map(lambda a: jnp.asarray(a, jnp.float32), t)
    g32 = nj.adjoint_gradient(to32(prob), to32(U), to32(x0), to32(ref))
    assert g32.dtype == jnp.float32
    g64 = nj.adjoint_gradient(prob, U, x0, ref)
    assert rel(g32.astype(jnp.float64), g64) < 1e-4
