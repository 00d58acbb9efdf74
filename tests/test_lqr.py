import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg

import nmpc_jax as nj
from nmpc_jax.ocp import lqr

TRIMS = [(1.0, 0.0), (1.5, -3.0), (1.0, 1.6)]  # spec: (V [m/s], r [deg/s])


def random_system(seed, n, m, unstable=1.3):
    """A random (A, B, Q, R), generically controllable, with A scaled to spectral radius
    `unstable`."""
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(n, n))
    A *= unstable / np.max(np.abs(np.linalg.eigvals(A)))
    B = rng.normal(size=(n, m))
    M = rng.normal(size=(n, n))
    N = rng.normal(size=(m, m))
    Q = M @ M.T / n + 0.1 * np.eye(n)
    R = N @ N.T / m + 0.5 * np.eye(m)
    return A, B, Q, R


def assert_close_to_scipy(A, B, Q, R, P, rtol=1e-8):
    P_ref = scipy.linalg.solve_discrete_are(A, B, Q, R)
    np.testing.assert_allclose(P, P_ref, rtol=rtol, atol=rtol * np.max(np.abs(P_ref)))


# shapes shared with the other tests (one compilation each): (2, 1), (4, 1), (8, 2), (10, 2)
@pytest.mark.parametrize("seed, n, m", [(0, 2, 1), (1, 4, 1), (2, 5, 3), (3, 8, 2), (4, 10, 2)])
def test_solve_dare_matches_scipy_on_random_systems(seed, n, m):
    A, B, Q, R = random_system(seed, n, m)
    sol = lqr.solve_dare(A, B, Q, R)
    assert bool(sol.converged) and int(sol.iterations) <= 20
    assert_close_to_scipy(A, B, Q, R, sol.P)
    np.testing.assert_array_equal(sol.P, sol.P.T)
    assert float(sol.residual) < 1e-12
    gain = lqr.lqr_gain(A, B, Q, R)
    assert lqr.check_gain(A, B, gain) < 1.0


@pytest.mark.parametrize("integral", [True, False])
@pytest.mark.parametrize("speed, rate", TRIMS)
def test_trim_gain_matches_scipy_and_stabilises(integral, speed, rate):
    v = nj.delfimx()
    prob = nj.TrackingProblem(vehicle=v, integral=integral)
    t = nj.trim(v, speed, np.deg2rad(rate))
    A, B = lqr.linearize(prob, t)
    Q, R = np.asarray(prob.weights.Q), np.asarray(prob.weights.R)
    gain = lqr.trim_gain(prob, t)
    assert bool(gain.converged) and int(gain.iterations) <= 16
    assert_close_to_scipy(np.asarray(A), np.asarray(B), Q, R, gain.P)
    assert gain.K.shape == (2, prob.state_dim)
    P = np.asarray(gain.P)
    K_ref = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
    np.testing.assert_allclose(gain.K, K_ref, rtol=1e-10, atol=1e-12 * np.max(np.abs(K_ref)))
    residual = lqr.dare_operator(A, B, Q, R, gain.P) - gain.P
    assert float(jnp.max(jnp.abs(residual))) < 1e-12 * float(jnp.max(jnp.abs(gain.P)))
    rho = np.max(np.abs(np.linalg.eigvals(np.asarray(A - B @ gain.K))))
    assert rho < 1.0 and lqr.check_gain(A, B, gain) == pytest.approx(rho)


def test_control_law_sign_and_cost():
    """u = −Kx from x0 costs Σ xᵀQx + uᵀRu = x0ᵀ P x0."""
    A, B, Q, R = random_system(5, 4, 1)
    gain = lqr.lqr_gain(A, B, Q, R)
    K = np.asarray(gain.K)
    x = x0 = np.array([1.0, -0.5, 0.3, 2.0])
    cost = 0.0
    for _ in range(400):
        u = -K @ x
        cost += x @ Q @ x + u @ R @ u
        x = A @ x + B @ u
    assert cost == pytest.approx(x0 @ np.asarray(gain.P) @ x0, rel=1e-10)


@pytest.mark.parametrize("integral", [True, False])
@pytest.mark.parametrize("speed, rate", TRIMS)
def test_linearize_matches_hand_jacobian(integral, speed, rate):
    v = nj.delfimx()
    prob = nj.TrackingProblem(vehicle=v, integral=integral, current=jnp.array([0.1, -0.2, 0.0]))
    t = nj.trim(v, speed, np.deg2rad(rate))
    psi = 0.7
    A, B = lqr.linearize(prob, t, psi=psi)
    ref = nj.StageReference(nu=t.nu, n=t.n, psi=jnp.asarray(psi))
    x0 = jnp.zeros(prob.state_dim)
    A_hand = jax.jit(nj.error_step_jacobian, static_argnums=3)(
        v, prob.sample_time, prob.current, integral, x0, ref
    )
    np.testing.assert_allclose(A, A_hand, rtol=1e-12, atol=1e-14)
    np.testing.assert_array_equal(B, jnp.zeros((prob.state_dim, 2)).at[-2:].set(jnp.eye(2)))


@pytest.mark.parametrize("speed, rate", TRIMS)
def test_linearization_is_independent_of_reference_heading(speed, rate):
    v = nj.delfimx()
    t = nj.trim(v, speed, np.deg2rad(rate))
    prob = nj.TrackingProblem(vehicle=v)
    A0, B0 = lqr.linearize(prob, t)
    # ψ_c along the trim, as in constant_reference, and some arbitrary headings
    for psi in [*np.asarray(nj.constant_reference(prob, t, psi0=0.3).psi[::10]), -2.5, np.pi]:
        A, B = lqr.linearize(prob, t, psi=psi)
        np.testing.assert_array_equal(A, A0)
        np.testing.assert_array_equal(B, B0)
    # ... but not when the predictor is told a current
    told = prob.replace(current=jnp.array([0.2, 0.1, 0.0]))
    A1, _ = lqr.linearize(told, t, psi=0.0)
    A2, _ = lqr.linearize(told, t, psi=1.0)
    assert float(jnp.max(jnp.abs(A1 - A2))) > 1e-3


def test_solve_dare_is_differentiable():
    """Reverse mode through the Newton step gives the implicit derivative of P(A, B, Q, R)."""
    A, B, Q, R = (jnp.asarray(M) for M in random_system(6, 4, 1, unstable=1.1))
    rng = np.random.default_rng(7)
    dA, dB = rng.normal(size=A.shape), rng.normal(size=B.shape)
    dQ, dR = (lambda M: M + M.T)(rng.normal(size=Q.shape)), np.eye(1)
    W = jnp.asarray(rng.normal(size=Q.shape))

    def f(s):
        P = lqr.solve_dare(A + s * dA, B + s * dB, Q + s * dQ, R + s * dR).P
        return jnp.sum(W * P)

    h = 1e-5
    slope_fd = (f(h) - f(-h)) / (2 * h)
    assert float(jax.grad(f)(0.0)) == pytest.approx(float(slope_fd), rel=1e-6)


def test_solve_dare_float32():
    A, B, Q, R = random_system(8, 4, 1)
    sol = lqr.solve_dare(*(jnp.asarray(M, dtype=jnp.float32) for M in (A, B, Q, R)))
    assert sol.P.dtype == jnp.float32 and bool(sol.converged)
    assert_close_to_scipy(A, B, Q, R, np.asarray(sol.P, dtype=float), rtol=1e-4)


def test_bad_cases_raise_clear_errors():
    # (A, B) with an uncontrollable unstable mode
    A, B = np.diag([1.2, 0.5]), np.array([[0.0], [1.0]])
    Q, R = np.eye(2), np.eye(1)
    gain = lqr.lqr_gain(A, B, Q, R)
    assert not bool(gain.converged)
    with pytest.raises(ValueError, match=r"toy: \(A, B\) is not stabilisable: the mode λ = 1\.2"):
        lqr.check_gain(A, B, gain, "toy")
    # a stabilisable pair, but too few doubling steps
    A, B, Q, R = random_system(9, 4, 1)
    with pytest.raises(ValueError, match="did not converge"):
        lqr.check_gain(A, B, lqr.lqr_gain(A, B, Q, R, max_iter=1))
    # a gain that does not stabilise
    bad = lqr.lqr_gain(A, B, Q, R)._replace(K=jnp.zeros((1, 4)))
    with pytest.raises(ValueError, match="not Schur stable"):
        lqr.check_gain(A, B, bad)
    # Q of the wrong shape, named with the trim
    v = nj.delfimx()
    prob = nj.TrackingProblem(vehicle=v, integral=True)
    t = nj.trim(v, 1.5, np.deg2rad(-3.0))
    with pytest.raises(
        ValueError,
        match=r"trim_gain\(speed=1\.5 m/s, yaw_rate=-3 deg/s\): Q: expected shape \(10, 10\)",
    ):
        lqr.trim_gain(prob, t, Q=jnp.eye(8))
    with pytest.raises(ValueError, match="R: must be positive definite"):
        lqr.trim_gain(prob, t, R=-jnp.eye(2))
