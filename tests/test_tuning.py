"""The SPD weight parameterisation and the closed-loop tracking loss."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import nmpc_jax as nj
from nmpc_jax.learning.tuning import (
    LossWeights,
    Scenarios,
    check_weights,
    closed_loop_objective,
    ldl_factors,
    spd_from_factors,
    stack_references,
    tracking_loss,
    weight_params,
    weights_from_params,
)
from nmpc_jax.ocp.cost import check_spd


@pytest.fixture(scope="module")
def default():
    return nj.default_weights(True, nj.delfimx())


@pytest.mark.parametrize("cholesky", [False, True])
def test_params_reproduce_the_weights(default, cholesky):
    params, basis = weight_params(default, cholesky=cholesky)
    for got, want in zip(weights_from_params(params, basis), default):
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12 * float(jnp.max(want)))
    assert (params.lower_q is not None) == cholesky


def test_the_default_parameters_are_the_ldl_diagonals(default):
    """weight_params' default tunes the log-diagonals of the LDL factors only (L fixed): one
    parameter per diagonal entry of Q, R and P."""
    params, _ = weight_params(default)
    assert params.lower_q is None and params.lower_r is None and params.lower_p is None
    sizes = [a.size for a in jax.tree_util.tree_leaves(params)]
    assert sizes == [len(default.Q), len(default.R), len(default.P)]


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


def random_record(K: int, seed: int):
    """A Trajectory of K steps with random states, references, trims and commands (the other
    records zero), and those four arrays."""
    rng = np.random.default_rng(seed)
    state = rng.normal(size=(K + 1, 8))
    eta_ref = rng.normal(size=(K + 1, 3))
    trim_n = rng.normal(size=(K + 1, 2)) + 50
    command = rng.normal(size=(K, 2)) + 50
    traj = nj.Trajectory(*(jnp.zeros(1),) * len(nj.Trajectory._fields))._replace(
        state=jnp.asarray(state), eta_ref=jnp.asarray(eta_ref), trim_n=jnp.asarray(trim_n),
        command=jnp.asarray(command),
    )  # fmt: skip
    return traj, (state, eta_ref, trim_n, command)


def test_tracking_loss_by_hand():
    K = 4
    traj, (state, eta_ref, trim_n, command) = random_record(K, seed=0)
    dpsi = np.angle(np.exp(1j * (state[:, 2] - eta_ref[:, 2])))
    pos = np.sum((state[:, :2] - eta_ref[:, :2]) ** 2, axis=1)
    effort = np.sum((command - trim_n[1:]) ** 2, axis=1)
    want = np.mean(pos + 2.0 * dpsi**2) + 1e-3 * np.mean(effort)
    got = tracking_loss(traj, LossWeights(heading=2.0, effort=1e-3))
    np.testing.assert_allclose(got, want, rtol=1e-12)


def test_scaled_params_reproduce_the_weights_and_scale_their_steps(default):
    params, basis = weight_params(default, cholesky=True, scaled=True)
    for got, want in zip(weights_from_params(params, basis), default):
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12 * float(jnp.max(want)))
    # the scaled matrix of P has a unit diagonal at the start
    np.testing.assert_allclose(jnp.diag(spd_from_factors(basis.L_p, params.log_p)), 1.0)
    # a step δ in the lower entry (i, j) moves P_ij by δ d_j √(P_ii P_jj) to first order
    # (∂(L D Lᵀ)_ij/∂L_ij = d_j ≤ 1), whatever the two states' scales: here the delay state
    # n_c and ψ, P_jj/P_ii ≈ 1.5e6, where the unscaled step would move P_ii by δ d_j/d_i
    i, j, delta = 8, 5, 1e-6
    lower = params.lower_p.at[i, j].add(delta)
    P = weights_from_params(params._replace(lower_p=lower), basis).P
    P0 = default.P
    want = delta * float(jnp.exp(params.log_p[j]) * jnp.sqrt(P0[i, i] * P0[j, j]))
    np.testing.assert_allclose(float(P[i, j] - P0[i, j]), want, rtol=1e-4)
    check_weights(weights_from_params(params._replace(lower_p=lower), basis), 10)


def test_tracking_loss_settle_and_norm_by_hand():
    K = 6
    traj, (state, eta_ref, trim_n, command) = random_record(K, seed=1)
    k0 = 2
    dpsi = np.angle(np.exp(1j * (state[k0:, 2] - eta_ref[k0:, 2])))
    e = np.linalg.norm(state[k0:, :2] - eta_ref[k0:, :2], axis=1)
    effort = np.mean(np.sum((command - trim_n[1:]) ** 2, axis=1))
    want = np.mean(np.sqrt(e**2 + 1e-6) - 1e-3 + 0.5 * dpsi**2) + 1e-3 * effort
    got = tracking_loss(traj, LossWeights(0.5, 1e-3, settle=k0, position="norm"))
    np.testing.assert_allclose(got, want, rtol=1e-12)
    with pytest.raises(ValueError, match="loss.position: unknown option"):
        tracking_loss(traj, LossWeights(position="cube"))
    for kw, key in [(dict(heading=-1.0), "heading"), (dict(effort=float("nan")), "effort"),
                    (dict(settle=-1), "settle"), (dict(settle=1.5), "settle")]:  # fmt: skip
        with pytest.raises(ValueError, match=f"^loss.{key}: must be"):
            LossWeights(**kw)


def test_per_scenario_references_batch_like_a_loop():
    """closed_loop_objective over scenarios with their own references (vmap) equals each
    scenario's closed loop run alone; stack_references names a short reference."""
    veh = nj.delfimx()
    N, K = 3, 5
    sections = [
        [nj.Section(1.0, 0.0, 2.0), nj.Section(1.2, 0.04, 4.0)],
        [nj.Section(0.9, -0.03, 3.0), nj.Section(1.1, 0.0, 3.0)],
    ]
    refs = [nj.piecewise_reference(veh, s, 0.2, N) for s in sections]
    prob = nj.TrackingProblem(veh, horizon=N, sample_time=0.2, integral=True)
    lqr = nj.LQRSwitching.from_trims(prob, nj.section_trims(veh, sections[0]))
    plant = nj.Plant(veh)
    s0 = jnp.stack([nj.plant_initial_state(plant, jnp.asarray([0.0, y, 0.1]),
                                           jnp.asarray([0.9, 0.0, 0.0]), r.n[0])
                    for y, r in zip((0.5, -0.3), refs)])  # fmt: skip
    currents = jnp.asarray([[0.0, 0.0, 0.0], [0.1, -0.05, 0.0]])
    batch = Scenarios(currents, s0, stack_references(refs, K + N + 1))
    total, each = closed_loop_objective(lqr, plant, refs[0], batch, K)
    for b in range(2):
        p = nj.Plant(veh, current=currents[b])
        traj = nj.closed_loop(lqr, p, refs[b], s0[b], steps=K)
        np.testing.assert_allclose(each[b], tracking_loss(traj), rtol=1e-12)
    np.testing.assert_allclose(total, jnp.mean(each), rtol=1e-14)
    with pytest.raises(ValueError, match=r"references\[1\]: has"):
        stack_references([refs[0], nj.Reference(*(a[:4] for a in refs[1]))], K + N + 1)
