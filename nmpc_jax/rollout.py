"""The horizon rollout and cost as one `jax.lax.scan` over the N stages (spec §7).

    x_{i+1} = f(x_i, u_i),  J̄(U) = F̄(x_N) + Σ_{i<N} L̄(x_i, u_i)

U: (N, 2), x0: (n_x,), ref: StageReference with leading axis N + 1. Differentiating
`horizon_cost` with `jax.grad` gives the reverse-mode AD gradient that `adjoint_gradient`
is checked against.

Padded horizon (`prob.active_horizon` = N_a, 1 ≤ N_a ≤ N): with w_i = [i < N_a] and
t_i = [i = N_a],

    x_{i+1} = f(x_i, u_i) if i < N_a else x_i,   J̄(U) = Σ_{i<N} w_i L̄_i + Σ_{i≤N} t_i F̄(x_i),

the cost of the unpadded problem of length N_a; stages i ≥ N_a contribute nothing and their
u_i get a zero gradient. The state is held past N_a (x_i = x_{N_a} for i ≥ N_a) so that
padded entries of U, whatever they hold, cannot make the rollout overflow and poison the
masked gradients with inf · 0; hence Σ t_i F̄(x_i) = F̄(x_{N_a}) = F̄(x_N) and the cost is
accumulated in the same order as the unpadded one. All shapes stay those of horizon N.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from nmpc_jax.cost import stage_cost, terminal_cost
from nmpc_jax.error_model import StageReference, error_step
from nmpc_jax.problem import TrackingProblem


def _stage_pairs(ref: StageReference):
    """(ref_i, ref_{i+1}) for i < N, each with leading axis N."""
    now = jax.tree_util.tree_map(lambda a: a[:-1], ref)
    nxt = jax.tree_util.tree_map(lambda a: a[1:], ref)
    return now, nxt


def step_fn(prob: TrackingProblem):
    """f(x, u, ref_i, ref_next) of this problem."""

    def f(x, u, ref_i, ref_next):
        return error_step(
            prob.vehicle, prob.sample_time, prob.current, prob.integral, x, u, ref_i, ref_next
        )

    return f


def _rollout(prob: TrackingProblem, U, x0, ref: StageReference):
    """(X: (N + 1, n_x), J̄: ()); with `prob.active_horizon` the padded rollout and cost."""
    if prob.active_horizon is not None:
        return _masked_rollout(prob, U, x0, ref)
    f = step_fn(prob)
    now, nxt = _stage_pairs(ref)

    def body(carry, stage):
        x, cost = carry
        u, r_i, r_next = stage
        value, _, _ = stage_cost(prob.weights, prob.bounds, x, u)
        x_next = f(x, u, r_i, r_next)
        return (x_next, cost + value), x_next

    (x_n, cost), xs = jax.lax.scan(body, (x0, jnp.zeros((), x0.dtype)), (U, now, nxt))
    final, _ = terminal_cost(prob.weights, prob.bounds, x_n)
    return jnp.concatenate([x0[None], xs]), cost + final


def stage_masks(prob: TrackingProblem):
    """(index: (N,), w: (N,) bool, N_a: ()) for a padded problem: w_i = [i < N_a]."""
    active = jnp.asarray(prob.active_horizon)
    index = jnp.arange(prob.horizon, dtype=active.dtype)
    return index, index < active, active


def _masked_rollout(prob: TrackingProblem, U, x0, ref: StageReference):
    f = step_fn(prob)
    now, nxt = _stage_pairs(ref)
    _, w, _ = stage_masks(prob)

    def body(carry, stage):
        x, cost = carry
        u, r_i, r_next, w_i = stage
        value, _, _ = stage_cost(prob.weights, prob.bounds, x, u)
        x_next = jnp.where(w_i, f(x, u, r_i, r_next), x)
        return (x_next, cost + jnp.where(w_i, value, jnp.zeros_like(value))), x_next

    (x_n, cost), xs = jax.lax.scan(body, (x0, jnp.zeros((), x0.dtype)), (U, now, nxt, w))
    # x_n = x_{N_a}: the state is held past the active horizon
    final, _ = terminal_cost(prob.weights, prob.bounds, x_n)
    return jnp.concatenate([x0[None], xs]), cost + final


def check_shapes(prob: TrackingProblem, U, x0, ref: StageReference) -> None:
    """Raise ValueError naming the argument whose shape does not fit the problem."""
    n, nx = prob.horizon, prob.state_dim
    if U.shape != (n, 2):
        raise ValueError(f"U: expected shape (horizon, 2) = ({n}, 2), got {U.shape}")
    if x0.shape != (nx,):
        raise ValueError(f"x0: expected shape (state_dim,) = ({nx},), got {x0.shape}")
    want = {"nu": (n + 1, 3), "n": (n + 1, 2), "psi": (n + 1,)}
    for field, shape in want.items():
        got = getattr(ref, field).shape
        if got != shape:
            raise ValueError(f"ref.{field}: expected shape {shape} (horizon + 1 stages), got {got}")


@jax.jit
def rollout(prob: TrackingProblem, U, x0, ref: StageReference):
    """X: (N + 1, n_x), the predicted error states x_0 … x_N (padded problem: x_0 … x_{N_a},
    then x_{N_a} repeated)."""
    check_shapes(prob, U, x0, ref)
    return _rollout(prob, U, x0, ref)[0]


@jax.jit
def horizon_cost(prob: TrackingProblem, U, x0, ref: StageReference):
    """J̄(U): the scalar horizon cost (padded problem: that of the first N_a stages)."""
    check_shapes(prob, U, x0, ref)
    return _rollout(prob, U, x0, ref)[1]


def _cost(prob, U, x0, ref):
    return _rollout(prob, U, x0, ref)[1]


@jax.jit
def ad_value_and_gradient(prob: TrackingProblem, U, x0, ref: StageReference):
    """(J̄, ∂J̄/∂U: (N, 2)) by reverse-mode AD through the rollout scan (padded problem: rows
    i ≥ N_a are zero)."""
    check_shapes(prob, U, x0, ref)
    return jax.value_and_grad(_cost, argnums=1)(prob, U, x0, ref)


@jax.jit
def ad_gradient(prob: TrackingProblem, U, x0, ref: StageReference):
    """∂J̄/∂U: (N, 2) by reverse-mode AD."""
    return ad_value_and_gradient(prob, U, x0, ref)[1]
