"""The explicit Hamiltonian (adjoint) gradient of paper §III-B, a reverse `lax.scan`.

With H_i = L̄_i + λ_{i+1}ᵀ f(x_i, u_i), the multipliers chosen as

    λ_N = ∂F̄_N/∂x_N,   λ_i = ∂H_i/∂x_i = ∂L̄_i/∂x_i + A_iᵀ λ_{i+1}   (i = N−1, …, 1)

make ∂J̄/∂u_i = ∂H_i/∂u_i = ∂L̄_i/∂u_i + B_iᵀ λ_{i+1}. Here A_i = ∂f/∂x comes from the
hand-derived Jacobians of `error_model.error_step_jacobian`, and B_i = ∂f/∂u = [0; I₂] (u_i
only enters the delay state), so ∂H_i/∂u_i = R u_i + ∂F_S/∂u_i + λ_{i+1}[x_n]. No automatic
differentiation is involved: this is the independent check on `jax.grad` of the rollout.
"""

from __future__ import annotations

import jax

from nmpc_jax.cost import stage_cost, terminal_cost
from nmpc_jax.error_model import StageReference, error_step_jacobian
from nmpc_jax.problem import TrackingProblem
from nmpc_jax.rollout import _rollout, _stage_pairs, check_shapes


def _adjoint(prob: TrackingProblem, U, x0, ref: StageReference):
    X, cost = _rollout(prob, U, x0, ref)
    now, _ = _stage_pairs(ref)
    _, lam_n = terminal_cost(prob.weights, prob.bounds, X[-1])

    def body(lam_next, stage):
        x, u, r_i = stage
        _, dl_dx, dl_du = stage_cost(prob.weights, prob.bounds, x, u)
        A = error_step_jacobian(prob.vehicle, prob.sample_time, prob.current, prob.integral, x, r_i)
        grad_u = dl_du + lam_next[-2:]
        lam = dl_dx + A.T @ lam_next
        return lam, grad_u

    _, grads = jax.lax.scan(body, lam_n, (X[:-1], U, now), reverse=True)
    return cost, grads


@jax.jit
def adjoint_value_and_gradient(prob: TrackingProblem, U, x0, ref: StageReference):
    """(J̄, ∂J̄/∂U: (N, 2)) from one forward rollout and the backward Hamiltonian sweep."""
    check_shapes(prob, U, x0, ref)
    return _adjoint(prob, U, x0, ref)


@jax.jit
def adjoint_gradient(prob: TrackingProblem, U, x0, ref: StageReference):
    """∂J̄/∂U: (N, 2), the Hamiltonian sweep."""
    return adjoint_value_and_gradient(prob, U, x0, ref)[1]
