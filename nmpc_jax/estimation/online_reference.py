"""Current-aware trims online: the reference window re-trimmed for an estimated current.

The offline reference (`piecewise_reference` without current) fixes the path over ground: at
stage i its pose η_c,i = [p_c,i, ψ_c,i] and its trim ν_c,i = [u_c, v_c, r_c] give the velocity
and the turn rate over ground,

    g_i = R(ψ_c,i) [u_c, v_c]ᵀ,   ġ_i = r_c,i S g_i,   S = [[0, −1], [1, 0]].

For a current estimate V̂_f = [V̂_fx, V̂_fy] the craft must fly, through the water,

    w_i = g_i − V̂_f,   V_i = ‖w_i‖,   χ̇_i = (w_i × ġ_i) / ‖w_i‖²   (ẇ = ġ: the current is
    constant in {I}),

the trim ξ_i = [V_i, χ̇_i] (`trim_unchecked`: a Newton solve of the sway equation, vectorised
over the stages by `vmap`), with the heading crabbed to ψ_i = atan2(w_i) − β_i, β_i =
atan2(v_i, u_i) the trim's sideslip, on the 2π branch nearest to the offline ψ_c,i. Where the
quasi-trim cannot be flown it is projected onto the feasible set by the craft's `project_trim`
(the catamaran, where it needs a reversed propeller (a thrust < 0) or |n_d| beyond the
saturation's linear range: thrusts clipped at 0, then |n_d| ≤ d(n_c) =
max(min(n_c, n_max − n_c) − ε, 0); the Otter: each propeller clipped into
[n_min + ε, n_max − ε]); such stages are flagged infeasible. This is, stage for
stage, the rule of `piecewise_reference(..., current_aware=True)` (its `_current_aware_trims`),
so at the true current the two agree (tests/test_online_reference.py).

Such a reference moves as ṗ_c = J(ψ_c) ν_c + V̂_f, so the predictor's error dynamics carry no
current term: with it, a `TrackingProblem` whose `current` is zero predicts *with* the
estimated current (the current cancels from η̇_e = J(ψ)ᵀ(η̇ − η̇_c) − S(r) η_e exactly).

Pure JAX: jittable, vmappable and differentiable in the current estimate (away from the
projection's kinks).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from nmpc_jax.ocp.path_window import water_trims
from nmpc_jax.ocp.reference import Reference


class AwareStages(NamedTuple):
    """Current-aware trims of M stages: eta: (M, 3) the pose [p_c, ψ] with the crab heading;
    nu: (M, 3) the trim velocity through the water; n: (M, 2) the (projected) trim input;
    feasible: (M,) bool, False where the quasi-trim was projected."""

    eta: jax.Array
    nu: jax.Array
    n: jax.Array
    feasible: jax.Array


def current_aware_stages(vehicle, eta, nu, current) -> AwareStages:
    """The trims through the water (module docstring) for the ground reference eta: (M, 3),
    nu: (M, 3) (the no-current reference's poses and trims) under the current current: (≥ 2,)
    [V_fx, V_fy(, 0)] in {I}."""
    eta, nu = jnp.asarray(eta), jnp.asarray(nu)
    vf = jnp.asarray(current, eta.dtype)[:2]
    psi = eta[:, 2]
    c, s = jnp.cos(psi), jnp.sin(psi)
    ground = jnp.stack([c * nu[:, 0] - s * nu[:, 1], s * nu[:, 0] + c * nu[:, 1]], axis=1)
    ground_rate = nu[:, 2:3] * jnp.stack([-ground[:, 1], ground[:, 0]], axis=1)
    trims = water_trims(vehicle, ground, ground_rate, vf)
    heading = trims.heading + 2 * jnp.pi * jnp.round((psi - trims.heading) / (2 * jnp.pi))
    return AwareStages(
        eta=jnp.concatenate([eta[:, :2], heading[:, None]], axis=1),
        nu=trims.nu,
        n=trims.n,
        feasible=trims.feasible,
    )


def current_aware_reference(vehicle, ref: Reference, k, horizon: int, current):
    """`ref` (the no-current, ground reference) with its samples k … k + N (N = horizon)
    re-trimmed for `current` (`current_aware_stages`): a `Reference` of the same shapes, for a
    controller at sample k (k: () int, traced or not), and the AwareStages of the window.

    Only the window changes (its eta, nu, n and feasible rows); the rest is the ground
    reference, which the controller at sample k never reads."""
    take = lambda a: jax.lax.dynamic_slice_in_dim(a, k, horizon + 1)  # noqa: E731
    stages = current_aware_stages(vehicle, take(ref.eta), take(ref.nu), current)
    put = lambda a, rows: jax.lax.dynamic_update_slice_in_dim(a, rows.astype(a.dtype), k, 0)  # noqa: E731
    aware = ref._replace(
        eta=put(ref.eta, stages.eta),
        nu=put(ref.nu, stages.nu),
        n=put(ref.n, stages.n),
        feasible=put(ref.feasible, stages.feasible),
    )
    return aware, stages
