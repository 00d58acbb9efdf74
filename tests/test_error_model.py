import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import random_case, stage

import nmpc_jax as nj


@functools.partial(jax.jit, static_argnames="integral")
def _jacobians(vehicle, ts, current, integral, x, u, ref_i, ref_next):
    """(hand A, AD A, AD B) at one stage, compiled once per `integral`."""
    args = (vehicle, ts, current, integral)
    A = nj.error_step_jacobian(*args, x, ref_i)
    A_ad = jax.jacfwd(lambda z: nj.error_step(*args, z, u, ref_i, ref_next))(x)
    B_ad = jax.jacfwd(lambda w: nj.error_step(*args, x, w, ref_i, ref_next))(u)
    return A, A_ad, B_ad


@pytest.mark.parametrize("integral", [True, False])
@pytest.mark.parametrize("current", [(0.0, 0.0, 0.0), (-0.1, 0.2, 0.0)])
def test_hand_jacobian_matches_autodiff(integral, current):
    prob, U, x0, ref = random_case(0, 6, integral, current)
    assert prob.state_dim == (10 if integral else 8)
    B_want = jnp.zeros((prob.state_dim, 2)).at[-2:].set(jnp.eye(2))
    for i in range(6):
        x = x0 * (1.0 + 0.3 * i)
        A, A_ad, B_ad = _jacobians(
            prob.vehicle, prob.sample_time, prob.current, integral, x, U[i],
            stage(ref, i), stage(ref, i + 1),
        )  # fmt: skip
        np.testing.assert_allclose(A, A_ad, rtol=1e-12, atol=1e-14)
        np.testing.assert_array_equal(B_ad, B_want)


def test_zero_error_is_an_equilibrium_on_each_trim():
    v = nj.delfimx()
    for speed, rate in [(1.0, 0.0), (1.5, -3.0), (1.0, 1.6)]:
        t = nj.trim(v, speed, np.deg2rad(rate))
        prob = nj.TrackingProblem(vehicle=v, horizon=20)
        X = nj.rollout(prob, jnp.zeros((20, 2)), jnp.zeros(10), nj.constant_reference(prob, t))
        np.testing.assert_allclose(X, 0.0, atol=1e-12)


def test_velocity_error_is_rereferenced_at_a_change_of_trim():
    v = nj.delfimx()
    t1, t2 = nj.trim(v, 1.0, 0.0), nj.trim(v, 1.5, np.deg2rad(-3.0))
    prob = nj.TrackingProblem(vehicle=v, horizon=4, integral=False)
    r1, r2 = nj.constant_reference(prob, t1), nj.constant_reference(prob, t2)
    ref = jax.tree_util.tree_map(lambda a, b: jnp.concatenate([a[:2], b[2:]]), r1, r2)
    # u_i acts during stage i + 1, relative to that stage's trim: u_1 = n_c1 − n_c2 keeps the
    # craft on trim 1's inputs after the change, and its velocity error is then ν_c1 − ν_c2.
    U = jnp.zeros((4, 2)).at[1:].set(t1.n - t2.n)
    X = nj.rollout(prob, U, jnp.zeros(8), ref)
    np.testing.assert_allclose(X[1, :6], 0.0, atol=1e-12)
    for k in (2, 3, 4):
        np.testing.assert_allclose(X[k, :3], t1.nu - t2.nu, atol=1e-12)


def test_tracking_error_rotates_into_the_body_frame_and_wraps():
    eta = jnp.array([1.0, 2.0, np.pi / 2])
    nu_e, eta_e = nj.tracking_error(
        eta,
        jnp.array([1.0, 0.0, 0.0]),
        jnp.zeros(3) - jnp.array([0, 0, 3.0]),
        jnp.array([1.0, 0.0, 0.0]),
    )
    np.testing.assert_allclose(nu_e, 0.0)
    np.testing.assert_allclose(eta_e[:2], [2.0, -1.0], atol=1e-15)
    assert -np.pi < float(eta_e[2]) <= np.pi
    assert float(eta_e[2]) == pytest.approx(np.pi / 2 + 3.0 - 2 * np.pi)
    assert float(nj.wrap_angle(jnp.array(np.pi))) == pytest.approx(np.pi)
    assert float(nj.wrap_angle(jnp.array(-np.pi))) == pytest.approx(np.pi)


def test_predictor_told_the_current_matches_the_plant_over_one_step():
    # With the current known, the Euler error step equals the Euler step of the plant, mapped.
    v = nj.delfimx()
    t = nj.trim(v, 1.0, np.deg2rad(1.6))
    current = jnp.array([-0.1, 0.2, 0.0])
    dt = 1e-4
    state = jnp.array([0.3, -0.8, 0.2, 0.9, 0.05, 0.01])
    n = t.n + jnp.array([5.0, -2.0])
    psi_c = 0.1
    eta_c = jnp.array([0.0, 0.0, psi_c])
    nu_e, eta_e = nj.tracking_error(state[:3], state[3:], eta_c, t.nu)
    x = jnp.concatenate([nu_e, eta_e, n - t.n])
    ref = nj.StageReference(t.nu, t.n, jnp.asarray(psi_c))
    x1 = nj.error_step(v, dt, current, False, x, n - t.n, ref, ref)
    state1 = state + dt * nj.plant_vector_field(v, state, nj.saturate(v, n), current)
    eta_c1 = eta_c + dt * (nj.rotation(psi_c) @ t.nu)
    nu_e1, eta_e1 = nj.tracking_error(state1[:3], state1[3:], eta_c1, t.nu)
    np.testing.assert_allclose(x1[:3], nu_e1, atol=1e-12)
    np.testing.assert_allclose(x1[3:6], eta_e1, atol=1e-7)  # O(dt²) apart
