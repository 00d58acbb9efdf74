"""The explicit Hamiltonian (adjoint) gradient of paper §III-B, a reverse `lax.scan`.

With H_i = L̄_i + λ_{i+1}ᵀ f(x_i, u_i), the multipliers chosen as

    λ_N = ∂F̄_N/∂x_N,   λ_i = ∂H_i/∂x_i = ∂L̄_i/∂x_i + A_iᵀ λ_{i+1}   (i = N−1, …, 1)

make ∂J̄/∂u_i = ∂H_i/∂u_i = ∂L̄_i/∂u_i + B_iᵀ λ_{i+1}, for any horizon problem
(`nmpc_jax.ocp.horizon.HorizonProblem`): A_i = ∂f/∂x are its hand-derived Jacobians
(`state_jacobians`; tracking: `error_model.error_step_jacobian`) and B_iᵀ λ_{i+1} its
`costate_input` (tracking: B_i = ∂f/∂u = [0; I₂], u_i only enters the delay state, so
∂H_i/∂u_i = R u_i + ∂F_S/∂u_i + λ_{i+1}[x_n]). No automatic differentiation is involved:
this is the independent check on `jax.grad` of the rollout.

Evaluation order (for speed on a CPU, where every small XLA operation inside a loop costs
about as much as its arithmetic): the forward rollout is one scan; then the stage gradients
∂L̄_i/∂x_i, ∂L̄_i/∂u_i and the Jacobians A_i: (N, n_x, n_x) of all stages are computed at
once, vectorised over the stages (they depend on X only, not on λ); the reverse scan is left
with the linear recursion λ_i = ∂L̄_i/∂x_i + A_iᵀ λ_{i+1} alone. The gradient rows are then
∂L̄_i/∂u_i + B_iᵀ λ_{i+1} for all i at once.

Padded horizon (`prob.active_horizon` = N_a): with the stage masks w_i = [i < N_a] and the
terminal indicator t_i = [i = N_a] (i = 0 … N), J̄ = Σ_i w_i L̄_i + Σ_i t_i F̄(x_i) and

    λ_N = t_N ∂F̄/∂x_N,   λ_i = w_i ∂L̄_i/∂x_i + t_i ∂F̄/∂x_i + A_iᵀ λ_{i+1},
    ∂J̄/∂u_i = w_i ∂L̄_i/∂u_i + B_iᵀ λ_{i+1},

so λ_i = 0 for i > N_a, λ_{N_a} = ∂F̄/∂x_{N_a}, and the rows i ≥ N_a of the gradient are zero:
the first N_a rows are the gradient of the unpadded problem of length N_a. (The rollout holds
the state past N_a, so ∂F̄/∂x at x_N = x_{N_a} is the one t_i selects, and every A_i is
evaluated at a finite state.)
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from nmpc_jax.ocp.horizon import HorizonProblem
from nmpc_jax.ocp.rollout import check_shapes, rollout_unchecked, stage_masks, stage_pairs


def stage_derivatives(prob: HorizonProblem, X, U, ref):
    """(∂L̄_i/∂x_i: (N, n_x), ∂L̄_i/∂u_i: (N, n_u), A_i: (N, n_x, n_x)) at x_i = X[i], i < N."""
    now, _ = stage_pairs(ref)
    _, dl_dx, dl_du = prob.stage_costs(X, U, ref)
    return dl_dx, dl_du, prob.state_jacobians(X, now)


def _sweep(lam_n, forcing, A):
    """λ_i = forcing_i + A_iᵀ λ_{i+1} backwards from λ_N = lam_n: Λ = (λ_1, …, λ_N): (N, n_x)."""

    def body(lam_next, stage):
        f_i, A_i = stage
        lam = f_i + jnp.sum(A_i * lam_next[:, None], axis=0)  # A_iᵀ λ_{i+1}, fused
        return lam, lam_next

    _, lam_next = jax.lax.scan(body, lam_n, (forcing, A), reverse=True)
    return lam_next  # row i holds λ_{i+1}


def adjoint_unchecked(prob: HorizonProblem, U, x0, ref):
    """(J̄, ∂J̄/∂U: (N, n_u)) by the sweep, without the shape checks or the `jit` of
    `adjoint_value_and_gradient`: the building block inside other traced code (the solvers)."""
    if prob.active_horizon is not None:
        return _masked_adjoint(prob, U, x0, ref)
    X, cost = rollout_unchecked(prob, U, x0, ref)
    _, lam_n = prob.terminal_cost(X[-1], ref)
    dl_dx, dl_du, A = stage_derivatives(prob, X, U, ref)
    lam_next = _sweep(lam_n, dl_dx, A)
    return cost, dl_du + prob.costate_input(lam_next)


def _masked_adjoint(prob: HorizonProblem, U, x0, ref):
    X, cost = rollout_unchecked(prob, U, x0, ref)
    index, w, active = stage_masks(prob)
    t = index == active  # t_i for i < N; t_N = [N_a = N]
    # ∂F̄/∂x at x_{N_a} = x_N (the rollout holds the state past N_a)
    _, dF = prob.terminal_cost(X[-1], ref)
    zero = jnp.zeros_like(dF)
    lam_n = jnp.where(active == prob.horizon, dF, zero)
    dl_dx, dl_du, A = stage_derivatives(prob, X, U, ref)
    forcing = jnp.where(w[:, None], dl_dx, zero) + jnp.where(t[:, None], dF, zero)
    lam_next = _sweep(lam_n, forcing, A)
    masked = jnp.where(w[:, None], dl_du, jnp.zeros_like(dl_du))
    return cost, masked + prob.costate_input(lam_next)


@jax.jit
def adjoint_value_and_gradient(prob: HorizonProblem, U, x0, ref):
    """(J̄, ∂J̄/∂U: (N, n_u)) from one forward rollout and the backward Hamiltonian sweep
    (padded problem: the masked sweep, rows i ≥ N_a zero)."""
    check_shapes(prob, U, x0, ref)
    return adjoint_unchecked(prob, U, x0, ref)


@jax.jit
def adjoint_gradient(prob: HorizonProblem, U, x0, ref):
    """∂J̄/∂U: (N, n_u), the Hamiltonian sweep."""
    return adjoint_value_and_gradient(prob, U, x0, ref)[1]
