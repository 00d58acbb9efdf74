"""The linear-quadratic subproblem of a Gauss–Newton step, solved stage-wise by a Riccati
recursion in O(N (n_x + n_u)³).

A `StageModel` is the local model of a horizon cost J̄(U) = F̄(x_N) + Σ_{i<N} L̄_i(x_i, u_i)
with x_{i+1} = f_i(x_i, u_i), x_0 fixed, at a point (X, U): the stage linearisations
A_i = ∂f_i/∂x_i, B_i = ∂f_i/∂u_i, the gradients g^x_i, g^u_i, g^N and the (positive
semidefinite, resp. definite) Hessians H^xx_i, H^uu_i, H^N of the outer terms (no x–u
coupling). The Gauss–Newton direction δU minimises the quadratic model

    m(δU) = Σ_{i<N} [g^xᵢᵀ δx_i + g^uᵢᵀ δu_i + ½ δx_iᵀ H^xx_i δx_i + ½ δu_iᵀ (H^uu_i + μ I) δu_i]
            + g^Nᵀ δx_N + ½ δx_Nᵀ H^N δx_N,     δx_0 = 0,  δx_{i+1} = A_i δx_i + B_i δu_i,

that is gᵀδU + ½ δUᵀ (Jᵀ 𝓗 J + H^uu + μ I) δU with J = ∂X/∂U (the generalised Gauss–Newton
matrix: the curvature of the dynamics, Σ λ_{i+1}ᵀ ∇²f_i, is left out, so the model is convex
whenever every H^uu_i + μ I ≻ 0). Backward, from P_N = H^N, p_N = g^N:

    Q^uu = H^uu_i + μ I + B_iᵀ P_{i+1} B_i,   Q^ux = B_iᵀ P_{i+1} A_i,   q^u = g^u_i + B_iᵀ p_{i+1}
    K_i = −(Q^uu)⁻¹ Q^ux,   k_i = −(Q^uu)⁻¹ q^u
    P_i = H^xx_i + A_iᵀ P_{i+1} A_i + Q^uxᵀ K_i,   p_i = g^x_i + A_iᵀ p_{i+1} + Q^uxᵀ k_i

and forward, δx_0 = 0: δu_i = K_i δx_i + k_i, δx_{i+1} = A_i δx_i + B_i δu_i.

The gradient of the same cost is the costate sweep on the same model: λ_N = g^N,
λ_i = g^x_i + A_iᵀ λ_{i+1}, ∂J̄/∂u_i = g^u_i + B_iᵀ λ_{i+1} (`costate_gradient`).
Nothing here knows the vehicle: the model (`nmpc_jax.ocp.stage_model.StageModel`) is built by
`nmpc_jax.ocp.linearisation`.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from nmpc_jax.ocp.stage_model import StageModel
from nmpc_jax.ocp.stage_model import fused_matmul as _mm
from nmpc_jax.ocp.stage_model import fused_matvec as _mv

__all__ = ["riccati_direction"]


def _solve_spd(M, rhs):
    """M⁻¹ rhs for a symmetric positive definite M: (n_u, n_u); in closed form for n_u = 2
    (on a CPU a LAPACK call per stage costs more than the recursion's arithmetic)."""
    if M.shape[-1] != 2:
        return jnp.linalg.solve(M, rhs)
    a, b, c = M[0, 0], M[0, 1], M[1, 1]
    det = a * c - b * b
    return jnp.stack([c * rhs[0] - b * rhs[1], a * rhs[1] - b * rhs[0]]) / det


def riccati_direction(model: StageModel, damping=0.0):
    """The Gauss–Newton direction δU: (N, n_u), the minimiser of the quadratic model with
    H^uu_i + μ I (μ = `damping` ≥ 0, a Levenberg–Marquardt term on the inputs), by the
    backward Riccati recursion and the forward rollout of the affine feedback law.

    One problem: the small products are fused broadcast-and-sums (`fused_matmul`). Under
    `vmap` (a custom batching rule) they are batched `dot`s instead, the faster form per lane
    on a CPU once the batch is large (docs/solvers.md, "Where a step goes", measures
    both)."""
    return _riccati_one(model, jnp.asarray(damping, model.Huu.dtype))


@jax.custom_batching.custom_vmap
def _riccati_one(model, damping):
    return _riccati(model, damping, _mm, _mv)


@_riccati_one.def_vmap
def _riccati_batched(axis_size, in_batched, model, damping):
    batched_model, batched_damping = in_batched

    def full(x, b):
        return x if b else jnp.broadcast_to(x, (axis_size, *x.shape))

    model = jax.tree_util.tree_map(full, model, batched_model)
    damping = full(damping, batched_damping)
    dots = jax.vmap(lambda m, d: _riccati(m, d, jnp.matmul, jnp.matmul))
    return dots(model, damping), True


def _riccati(model: StageModel, damping, mm, mv):
    """The recursion with the products `mm` (matrix @ matrix) and `mv` (matrix @ vector)."""
    nu = model.Huu.shape[-1]
    eye = jnp.eye(nu, dtype=model.Huu.dtype)

    def backward(carry, stage):
        P, p = carry
        A, B, Hxx, Huu, gx, gu = stage
        BtP = mm(B.T, P)  # (n_u, n_x)
        Quu = Huu + damping * eye + mm(BtP, B)
        Qux = mm(BtP, A)
        qu = gu + mv(B.T, p)
        gains = -_solve_spd(Quu, jnp.concatenate([Qux, qu[:, None]], axis=1))
        K, k = gains[:, :-1], gains[:, -1]
        AtP = mm(A.T, P)
        P_new = Hxx + mm(AtP, A) + mm(Qux.T, K)
        p_new = gx + mv(A.T, p) + mv(Qux.T, k)
        return (0.5 * (P_new + P_new.T), p_new), (K, k)

    stages = (model.A, model.B, model.Hxx, model.Huu, model.gx, model.gu)
    _, (K, k) = jax.lax.scan(backward, (model.HN, model.gN), stages, reverse=True)

    def forward(dx, stage):
        A, B, K_i, k_i = stage
        du = mv(K_i, dx) + k_i
        return mv(A, dx) + mv(B, du), du

    dx0 = jnp.zeros(model.A.shape[-1], dtype=model.A.dtype)
    _, dU = jax.lax.scan(forward, dx0, (model.A, model.B, K, k))
    return dU
