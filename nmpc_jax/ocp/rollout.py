"""The horizon rollout as one `jax.lax.scan` over the N stages, and the cost (spec §7).

    x_{i+1} = f(x_i, u_i),  J̄(U) = F̄(x_N) + Σ_{i<N} L̄(x_i, u_i)

for any horizon problem (`nmpc_jax.ocp.horizon.HorizonProblem`: the tracking problem, the
path-following problem): U: (N, n_u), x0: (n_x,), ref: the problem's window (its
`StageReference`, `PathStages`) with leading axis N + 1. Differentiating `horizon_cost` with
`jax.grad` gives the reverse-mode AD gradient that `adjoint_gradient` is checked against.

Padded horizon (`prob.active_horizon` = N_a, 1 ≤ N_a ≤ N): with w_i = [i < N_a] and
t_i = [i = N_a],

    x_{i+1} = f(x_i, u_i) if i < N_a else x_i,   J̄(U) = Σ_{i<N} w_i L̄_i + Σ_{i≤N} t_i F̄(x_i),

the cost of the unpadded problem of length N_a; stages i ≥ N_a contribute nothing and their
u_i get a zero gradient. The state is held past N_a (x_i = x_{N_a} for i ≥ N_a) so that
padded entries of U, whatever they hold, cannot make the rollout overflow and poison the
masked gradients with inf · 0; hence Σ t_i F̄(x_i) = F̄(x_{N_a}) = F̄(x_N). All shapes stay
those of horizon N.

Evaluation order: the scan carries the state alone (one packed input row per stage, the
problem's `stage_rows`: (N, 11) for tracking); the stage costs L̄_i are evaluated afterwards for
all stages at once and summed. On a CPU,
where every operation inside a loop body costs about as much as its arithmetic, this is ~2x
faster than accumulating the cost in the scan; the sum is the same up to rounding order.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from nmpc_jax.ocp.horizon import HorizonProblem


def stage_pairs(ref):
    """(ref_i, ref_{i+1}) for i < N, each with leading axis N (any window)."""
    now = jax.tree_util.tree_map(lambda a: a[:-1], ref)
    nxt = jax.tree_util.tree_map(lambda a: a[1:], ref)
    return now, nxt


def step_fn(prob: HorizonProblem):
    """f(x, u, ref_i, ref_next) of this problem."""
    return prob.step


def _states(prob: HorizonProblem, U, x0, ref, w=None):
    """X: (N + 1, n_x) by x_{i+1} = f(x_i, u_i) (with stage masks w: (N,) held where ¬w_i).

    The scan carries x alone over the problem's packed rows (the mask, if any, appended as a
    last column); the stage costs are evaluated afterwards, vectorised over the stages (on a
    CPU each operation in a loop body costs about as much as its arithmetic)."""
    dtype = x0.dtype
    stages = prob.stage_rows(U, ref)
    if w is not None:
        stages = jnp.concatenate([stages, w[:, None].astype(dtype)], axis=1)

    def body(x, row):
        x_next = prob.row_step(x, row)
        if w is not None:
            x_next = jnp.where(row[-1] > 0, x_next, x)
        return x_next, x_next

    _, xs = jax.lax.scan(body, x0, stages)
    return jnp.concatenate([x0[None], xs])


def _stage_costs(prob: HorizonProblem, X, U, ref):
    """L̄(x_i, u_i): (N,) for all stages at once."""
    values, _, _ = prob.stage_costs(X, U, ref)
    return values


def rollout_unchecked(prob: HorizonProblem, U, x0, ref):
    """(X: (N + 1, n_x), J̄: ()); with `prob.active_horizon` the padded rollout and cost. No
    shape checks and no `jit` (those are `rollout`'s and `horizon_cost`'s): the building block
    inside other traced code."""
    if prob.active_horizon is not None:
        return _masked_rollout(prob, U, x0, ref)
    X = _states(prob, U, x0, ref)
    final, _ = prob.terminal_cost(X[-1], ref)
    return X, jnp.sum(_stage_costs(prob, X, U, ref)) + final


def stage_masks(prob: HorizonProblem):
    """(index: (N,), w: (N,) bool, N_a: ()) for a padded problem: w_i = [i < N_a]."""
    active = jnp.asarray(prob.active_horizon)
    index = jnp.arange(prob.horizon, dtype=active.dtype)
    return index, index < active, active


def _masked_rollout(prob: HorizonProblem, U, x0, ref):
    _, w, _ = stage_masks(prob)
    X = _states(prob, U, x0, ref, w)
    values = _stage_costs(prob, X, U, ref)
    # x_N = x_{N_a}: the state is held past the active horizon
    final, _ = prob.terminal_cost(X[-1], ref)
    return X, jnp.sum(jnp.where(w, values, jnp.zeros_like(values))) + final


def check_shapes(prob: HorizonProblem, U, x0, ref) -> None:
    """Raise ValueError naming the argument whose shape does not fit the problem."""
    prob.check_shapes(U, x0, ref)


@jax.jit
def rollout(prob: HorizonProblem, U, x0, ref):
    """X: (N + 1, n_x), the predicted error states x_0 … x_N (padded problem: x_0 … x_{N_a},
    then x_{N_a} repeated)."""
    check_shapes(prob, U, x0, ref)
    return rollout_unchecked(prob, U, x0, ref)[0]


@jax.jit
def horizon_cost(prob: HorizonProblem, U, x0, ref):
    """J̄(U): the scalar horizon cost (padded problem: that of the first N_a stages)."""
    check_shapes(prob, U, x0, ref)
    return rollout_unchecked(prob, U, x0, ref)[1]


def cost_unchecked(prob, U, x0, ref):
    """J̄(U) as `horizon_cost` computes it, without its shape checks and its `jit`."""
    return rollout_unchecked(prob, U, x0, ref)[1]


@jax.jit
def ad_value_and_gradient(prob: HorizonProblem, U, x0, ref):
    """(J̄, ∂J̄/∂U: (N, n_u)) by reverse-mode AD through the rollout scan (padded problem: rows
    i ≥ N_a are zero)."""
    check_shapes(prob, U, x0, ref)
    return jax.value_and_grad(cost_unchecked, argnums=1)(prob, U, x0, ref)


@jax.jit
def ad_gradient(prob: HorizonProblem, U, x0, ref):
    """∂J̄/∂U: (N, n_u) by reverse-mode AD."""
    return ad_value_and_gradient(prob, U, x0, ref)[1]
