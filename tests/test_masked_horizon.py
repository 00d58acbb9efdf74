"""Padded horizons: `TrackingProblem.active_horizon` = N_a inside a static horizon N.

The padded problem must be the unpadded problem of length N_a: the same cost, the same
gradient on the first N_a stages and zero beyond, by AD and by the masked adjoint sweep, the
same BFGS solution, and one compiled program for every N_a.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import random_case
from test_gradients import active_bounds

import nmpc_jax as nj

PADDED = 8
TIGHT = nj.BFGSOptions(cost_tol=0.0, grad_tol=1e-10, max_iterations=500)


@jax.jit
def evaluate(prob, U, x0, ref):
    """(J̄ by horizon_cost, (J̄, g) by AD, (J̄, g) by the adjoint sweep): one compile each."""
    return (
        nj.horizon_cost(prob, U, x0, ref),
        nj.ad_value_and_gradient(prob, U, x0, ref),
        nj.adjoint_value_and_gradient(prob, U, x0, ref),
    )


# options traced: one executable per problem structure serves every BFGSOptions
solve = jax.jit(nj.bfgs_solve, static_argnames="gradient")


def cases(active, integral, penalties, seed=1):
    """(padded problem, unpadded problem, U: (8, 2), x0, ref: 9 stages, ref: N_a + 1 stages)."""
    bounds = active_bounds(10 if integral else 8) if penalties else None
    prob, U, x0, ref = random_case(seed, PADDED, integral, current=(-0.1, 0.2, 0.0), bounds=bounds)
    short_ref = jax.tree_util.tree_map(lambda a: a[: active + 1], ref)
    return prob.replace(active_horizon=active), prob.replace(horizon=active), U, x0, ref, short_ref


@pytest.mark.parametrize("active", [3, 5, 8])
@pytest.mark.parametrize("integral", [True, False])
@pytest.mark.parametrize("penalties", [False, True])
@pytest.mark.slow
def test_padded_cost_and_gradients_equal_the_short_problem(active, integral, penalties):
    padded, short, U, x0, ref, short_ref = cases(active, integral, penalties)
    _, (J_ad_ref, g_ad_ref), (J_ref, g_ref) = evaluate(short, U[:active], x0, short_ref)
    assert float(J_ad_ref) == pytest.approx(float(J_ref), rel=1e-14)

    J, (J_ad, g_ad), (J_adj, g_adj) = evaluate(padded, U, x0, ref)
    for value in (J, J_ad, J_adj):
        assert float(value) == pytest.approx(float(J_ref), rel=1e-13)
    scale = float(jnp.max(jnp.abs(g_ref)))
    for g, g0 in ((g_ad, g_ad_ref), (g_adj, g_ref)):
        assert g.shape == (PADDED, 2)
        np.testing.assert_allclose(g[:active], g0, rtol=1e-11, atol=1e-11 * scale)
        assert np.all(np.asarray(g[active:]) == 0.0)  # padded stages: exactly zero
    np.testing.assert_allclose(g_ad, g_adj, rtol=1e-10, atol=1e-11 * scale)
    if penalties:  # the penalty is active on the first stages
        _, pen_grad = nj.box_penalty(
            U[0], padded.bounds.input_lower, padded.bounds.input_upper, padded.bounds.input_weight
        )
        assert float(jnp.abs(pen_grad).sum()) > 0


@pytest.mark.parametrize("active", [3, 5])
@pytest.mark.slow
def test_padded_stages_do_not_change_anything(active):
    """Whatever the padded entries of U hold, cost and gradient stay the same."""
    padded, _, U, x0, ref, _ = cases(active, True, True)
    _, _, (J, g) = evaluate(padded, U, x0, ref)
    wild = U.at[active:].set(1e3)
    _, (J3, g3), (J2, g2) = evaluate(padded, wild, x0, ref)
    assert float(J2) == float(J) == pytest.approx(float(J3), rel=1e-14)
    np.testing.assert_array_equal(g2, g)
    np.testing.assert_allclose(g3, g, rtol=1e-11, atol=1e-12)
    X = nj.rollout(padded, U, x0, ref)
    assert X.shape == (PADDED + 1, padded.state_dim)
    np.testing.assert_array_equal(X[active:], jnp.broadcast_to(X[active], X[active:].shape))


@pytest.mark.parametrize("active", [3, 5, 8])
@pytest.mark.parametrize("integral", [True, False])
@pytest.mark.slow
def test_bfgs_on_the_padded_problem_gives_the_short_solution(active, integral):
    # Why the BFGS iterates coincide: the gradient is exactly zero on the padded entries, so
    # from H0 = I the direction d = −H g is zero there, so are s = αd and y = Δg, and the
    # update H+ = (I − ρsyᵀ)H(I − ρysᵀ) + ρssᵀ (and the first scaling by yᵀs/yᵀy) keeps H
    # block-diagonal: [H_a 0; 0 c·I]. The active block then sees exactly the unpadded
    # problem's numbers (f, g, gᵀd, yᵀs, ‖g‖∞ and ‖d‖ gain only exact zeros), so the line
    # search and the stop rules take the same decisions and the padded entries never move.
    # What remains is rounding: reductions over 2N instead of 2N_a entries may be ordered
    # differently.
    padded, short, U, x0, ref, short_ref = cases(active, integral, True, seed=2)
    for options, tol in ((nj.BFGSOptions(), 1e-7), (TIGHT, 1e-10)):
        sol = solve(padded, U, x0, ref, options)
        sol0 = solve(short, U[:active], x0, short_ref, options)
        assert int(sol.result) == int(sol0.result) == nj.Result.CONVERGED
        assert int(sol.iterations) == int(sol0.iterations)
        np.testing.assert_allclose(sol.x[:active], sol0.x, rtol=0, atol=tol)
        np.testing.assert_array_equal(sol.x[active:], U[active:])  # padded entries untouched
        assert float(sol.cost) == pytest.approx(float(sol0.cost), rel=1e-12)
        H = np.asarray(sol.inverse_hessian)
        assert np.all(H[: 2 * active, 2 * active :] == 0.0)  # block-diagonal
    sol_ad = solve(padded, U, x0, ref, TIGHT, gradient="ad")
    np.testing.assert_allclose(sol_ad.x[:active], sol0.x, rtol=0, atol=1e-8)


@pytest.mark.slow
def test_vmap_over_active_horizons_matches_separate_runs():
    prob, U, x0, ref = random_case(3, PADDED, True, current=(-0.1, 0.2, 0.0))
    actives = jnp.array([1, 3, 5, 8], dtype=jnp.int32)

    @jax.jit
    def batched(act):
        def one(a):
            p = prob.replace(active_horizon=a)
            J, g = nj.adjoint_value_and_gradient(p, U, x0, ref)
            return J, g, nj.ad_gradient(p, U, x0, ref)

        return jax.vmap(one)(act)

    Js, gs, gads = batched(actives)
    for k, a in enumerate(np.asarray(actives)):
        a = int(a)
        short = prob.replace(horizon=a)
        sref = jax.tree_util.tree_map(lambda v: v[: a + 1], ref)
        J0, g0 = nj.adjoint_value_and_gradient(short, U[:a], x0, sref)
        assert float(Js[k]) == pytest.approx(float(J0), rel=1e-13)
        np.testing.assert_allclose(gs[k, :a], g0, rtol=1e-11, atol=1e-13)
        np.testing.assert_allclose(gads[k, :a], g0, rtol=1e-10, atol=1e-12)
        assert np.all(np.asarray(gs[k, a:]) == 0.0) and np.all(np.asarray(gads[k, a:]) == 0.0)
    # the same with the problem itself vmapped: a pytree whose active_horizon leaf is (4,)
    p1 = prob.replace(active_horizon=1)
    probs = jax.tree_util.tree_map(lambda v: actives if v is p1.active_horizon else v, p1)
    axes = jax.tree_util.tree_map(lambda v: 0 if v is p1.active_horizon else None, p1)
    J_tree = jax.vmap(nj.horizon_cost, in_axes=(axes, None, None, None))(probs, U, x0, ref)
    np.testing.assert_allclose(J_tree, Js, rtol=1e-14, atol=0)  # other programs: rounding


def test_a_new_active_horizon_does_not_recompile():
    prob, U, x0, ref = random_case(4, PADDED, True)
    nj.horizon_cost(prob.replace(active_horizon=3), U, x0, ref)
    nj.adjoint_value_and_gradient(prob.replace(active_horizon=3), U, x0, ref)
    nj.ad_value_and_gradient(prob.replace(active_horizon=3), U, x0, ref)
    fns = (nj.horizon_cost, nj.adjoint_value_and_gradient, nj.ad_value_and_gradient)
    sizes = [f._cache_size() for f in fns]
    for a in (1, 6, 8):
        p = prob.replace(active_horizon=a)
        J = nj.horizon_cost(p, U, x0, ref)
        assert float(nj.adjoint_value_and_gradient(p, U, x0, ref)[0]) == float(J)
        nj.ad_value_and_gradient(p, U, x0, ref)
    assert [f._cache_size() for f in fns] == sizes
    # numpy and Python integers give the same (int32) leaf, so the same executable
    for a in (np.int64(4), jnp.asarray(4, jnp.int64), 4):
        assert prob.replace(active_horizon=a).active_horizon.dtype == jnp.int32
        nj.horizon_cost(prob.replace(active_horizon=a), U, x0, ref)
    assert [f._cache_size() for f in fns] == sizes


def test_none_is_the_full_horizon():
    prob, U, x0, ref = random_case(5, PADDED, True)
    assert prob.active_horizon is None
    J, g = nj.adjoint_value_and_gradient(prob, U, x0, ref)
    Jf, gf = nj.adjoint_value_and_gradient(prob.replace(active_horizon=PADDED), U, x0, ref)
    assert float(Jf) == float(J)
    np.testing.assert_array_equal(gf, g)
    # None adds no leaf: the flattened problem is the one it was before padding existed
    leaves = jax.tree_util.tree_leaves(prob)
    assert len(jax.tree_util.tree_leaves(prob.replace(active_horizon=3))) == len(leaves) + 1


@pytest.mark.parametrize(
    "value, match",
    [
        (0, r"active_horizon: must be in \[1, horizon = 8\], got 0"),
        (9, r"active_horizon: must be in \[1, horizon = 8\], got 9"),
        (-2, "active_horizon"),
        (3.0, "active_horizon: must be an integer"),
        (jnp.asarray(3.0), "active_horizon: must be an integer"),
        (True, "active_horizon"),
        (jnp.array([3, 4]), "active_horizon: must be an integer scalar"),
        ("3", "active_horizon"),
    ],
)
def test_bad_active_horizon_raises(value, match):
    with pytest.raises(ValueError, match=match):
        nj.TrackingProblem(vehicle=nj.delfimx(), horizon=PADDED, active_horizon=value)
