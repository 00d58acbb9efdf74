"""Shared test fixtures: random but reproducible states, controls and problems."""

import jax
import jax.numpy as jnp
import numpy as np

import nmpc_jax as nj

_COMPILES = {"n": 0}


def _count_compiles(event, duration, **kwargs):
    if event == "/jax/core/compile/backend_compile_duration":
        _COMPILES["n"] += 1


jax.monitoring.register_event_duration_secs_listener(_count_compiles)


def compile_count() -> int:
    """XLA compilations so far in this process, from jax.monitoring's public compile event (a
    check built on it cannot vanish with a private API). Prepare every argument first: eager
    operations compile too."""
    return _COMPILES["n"]


# Typical magnitudes of each error-state entry, for drawing random states.
STATE_SCALE = {True: [0.3, 0.1, 0.05, 2.0, 2.0, 0.5, 3.0, 3.0, 10.0, 10.0],
               False: [0.3, 0.1, 0.05, 2.0, 2.0, 0.5, 10.0, 10.0]}  # fmt: skip


def random_case(seed, horizon, integral, current=(0.0, 0.0, 0.0), bounds=None, weights=None):
    """A problem, U: (N, 2), x0 and a reference spanning a change of trim mid-horizon."""
    vehicle = nj.delfimx()
    prob = nj.TrackingProblem(
        vehicle=vehicle, horizon=horizon, sample_time=0.2, integral=integral,
        weights=weights, bounds=bounds, current=jnp.asarray(current),
    )  # fmt: skip
    t1 = nj.trim(vehicle, 1.0, 0.0)
    t2 = nj.trim(vehicle, 1.5, np.deg2rad(-3.0))
    r1, r2 = nj.constant_reference(prob, t1), nj.constant_reference(prob, t2, psi0=0.0)
    cut = (horizon + 1) // 2
    ref = jax.tree_util.tree_map(lambda a, b: jnp.concatenate([a[:cut], b[cut:]]), r1, r2)
    k1, k2 = jax.random.split(jax.random.PRNGKey(seed))
    U = 8.0 * jax.random.normal(k1, (horizon, 2))
    x0 = jax.random.normal(k2, (prob.state_dim,)) * jnp.asarray(STATE_SCALE[integral])
    return prob, U, x0, ref


def active_bounds(nx, lateral):
    """Bounds that random_case's U and x0 violate, so F_S is active in x and u: the lateral
    error within ±lateral [m], the surge error ≤ 0.1 (one-sided), the delay state's n_c
    within ±5, and the inputs within ±[8, 3]."""
    inf = np.inf
    lower, upper = np.full(nx, -inf), np.full(nx, inf)
    lower[4], upper[4] = -lateral, lateral  # lateral error
    upper[0] = 0.1  # surge error, one-sided
    lower[nx - 2], upper[nx - 2] = -5.0, 5.0  # delay state n_c
    weight = np.zeros(nx)
    weight[[0, 4, nx - 2]] = [50.0, 10.0, 0.01]
    return nj.Bounds(
        jnp.asarray(lower), jnp.asarray(upper), jnp.asarray(weight),
        jnp.asarray([-8.0, -3.0]), jnp.asarray([8.0, 3.0]), jnp.asarray([0.02, 0.05]),
    )  # fmt: skip


def stage(ref, i):
    return jax.tree_util.tree_map(lambda a: a[i], ref)


def path_bounds(nx, lateral, speed, progress):
    """F_S bounds of a path-following problem of nx states: the lateral error within ±lateral
    [m] (weight 10), the absolute path speed v_s in speed = [low, high] [m/s] (weight 50), the
    progress s ≤ progress [m] (weight 1), the inputs within ±[8, 3, 20] (weights 0.02, 0.05,
    1e-4)."""
    lower, upper, weight = np.full(nx, -np.inf), np.full(nx, np.inf), np.zeros(nx)
    lower[4], upper[4], weight[4] = -lateral, lateral, 10.0
    upper[nx - 2], weight[nx - 2] = progress, 1.0
    lower[nx - 1], upper[nx - 1], weight[nx - 1] = speed[0], speed[1], 50.0
    return nj.Bounds(jnp.asarray(lower), jnp.asarray(upper), jnp.asarray(weight),
                     jnp.asarray([-8.0, -3.0, -20.0]), jnp.asarray([8.0, 3.0, 20.0]),
                     jnp.asarray([0.02, 0.05, 1e-4]))  # fmt: skip


def closed_loop_directional(nmpc, plant, ref, scenarios, samples, loss=None, h=1e-4):
    """(fd, along) for ℓ(θ) = `closed_loop_objective` over `samples` samples, θ the
    log-diagonals of Q, R, P (`weight_params` of nmpc's weights), v a fixed random direction:
    fd the central difference of ℓ along v (step h) with the plain `nmpc`, along(ctrl) the
    directional derivative ∇ℓ·v by reverse-mode AD through `ctrl` (e.g. a DifferentiableNMPC)."""
    from nmpc_jax.learning.tuning import (
        closed_loop_objective,
        weight_params,
        weights_from_params,
        with_weights,
    )

    loss = nj.LossWeights() if loss is None else loss
    params, basis = weight_params(nmpc.problem.weights)
    v = jax.tree_util.tree_map(
        lambda a: jax.random.normal(jax.random.PRNGKey(a.size), a.shape), params
    )

    def objective(ctrl):
        @jax.jit
        def f(p):
            c = with_weights(ctrl, weights_from_params(p, basis))
            return closed_loop_objective(c, plant, ref, scenarios, samples, loss)[0]

        return f

    f = objective(nmpc)
    move = lambda s: jax.tree_util.tree_map(lambda a, b: a + s * h * b, params, v)
    fd = float((f(move(1.0)) - f(move(-1.0))) / (2 * h))

    def along(ctrl):
        g = jax.grad(objective(ctrl))(params)
        return float(sum(jnp.vdot(a, b) for a, b in zip(g[:3], v[:3])))

    return fd, along
