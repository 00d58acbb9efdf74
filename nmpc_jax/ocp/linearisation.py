"""A horizon problem's local model for a Gauss–Newton step
(`nmpc_jax.ocp.stage_model.StageModel`), for any `nmpc_jax.ocp.horizon.HorizonProblem`.

At (U, x0, ref), with X the rollout: A_i = ∂f/∂x from the problem's hand-derived Jacobians
(the ones the adjoint sweep uses; tracking: `error_model.error_step_jacobian`), B_i = ∂f/∂u
(tracking: [0; I₂], u_i enters the delay state only; path following: also T_s on the path
speed), the stage gradients g^x_i = ∂L̄_i/∂x_i, g^u_i = ∂L̄_i/∂u_i, g^N = ∂F̄/∂x_N, and the
Hessians of the convex outer terms,

    H^xx_i = Q + diag(w_x [x_i outside its box]) + κ C_i⁺,   H^uu_i = R + diag(w_u [u_i outside]),
    H^N = P + diag(w_x [x_N outside]),

the F_S penalties being quadratic in the violation (`cost.stage_cost_hessians`). With κ = 0
this is the generalised Gauss–Newton matrix. The inputs act through the smooth saturation and
the quadratic thrust law, ν_e' = ν_e + T_s ν̇_r(ν_r, n̄(n_c + x_n)) + …, whose curvature the
Gauss–Newton matrix leaves out; where the optimum presses an input into its saturation (the
n̄_d bound d(n̄_c), a turn at full differential) that curvature dominates the cost's Hessian
and plain Gauss–Newton crawls (measured: local contraction factor ≈ 90 on a case where the
bound is active, against 0.16 with the term). So κ C_i⁺ (κ = `input_curvature`, default 1)
adds, on the x_n block only, the positive semidefinite part of

    C_i = ∂²/∂x_n² [ λ_{i+1,ν}ᵀ T_s ν̇_r(ν_r,i, n̄(n_c,i + x_n)) ]   (2 × 2, by AD),

the exact second derivative of the costate-weighted dynamics in the two inputs (λ from the
costate sweep of the same model; ν̇_r is additively separable in ν_r and n̄, so the ν–x_n
cross terms vanish; x_n = x[j : j + 2], j the problem's `delay_index`, enters the velocity
rows only, with the same stage trims ν_c,i, n_c,i in either problem). Projecting
onto the PSD cone keeps every H^xx_i ⪰ 0 and the step a descent direction. The decision
variables U stay unconstrained.

Padded horizon (`prob.active_horizon` = N_a): the rollout holds the state past N_a
(x_{i+1} = x_i), so the model of stages i ≥ N_a is A_i = I, B_i = 0, H^xx_i = 0, g^x_i = 0,
g^u_i = 0 and H^uu_i = I (any positive definite block: the direction there is then 0), and
F̄ is taken at x_N = x_{N_a}. The costate sweep on this model gives the masked gradient of
`adjoint.py` (λ_i = λ_{N_a} = ∂F̄/∂x_{N_a} for i ≥ N_a, rows i ≥ N_a zero).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from nmpc_jax.model.craft import acceleration_jacobians, saturate_with_jacobian
from nmpc_jax.ocp.adjoint import stage_derivatives
from nmpc_jax.ocp.horizon import HorizonProblem
from nmpc_jax.ocp.rollout import rollout_unchecked, stage_masks, stage_pairs
from nmpc_jax.ocp.stage_model import StageModel, costate_gradient

__all__ = ["horizon_model", "input_curvature", "psd_part_2x2", "tracking_model"]


def psd_part_2x2(H):
    """The projection of a symmetric H: (..., 2, 2) onto the PSD cone, V max(Λ, 0) Vᵀ, in
    closed form: with eigenvalues w± = m ± ρ (m = tr H / 2, ρ = √(((a − c)/2)² + b²)), H where
    w₋ ≥ 0, 0 where w₊ ≤ 0, else w₊ (H − w₋ I) / (2ρ)."""
    a, b, c = H[..., 0, 0], H[..., 0, 1], H[..., 1, 1]
    m = 0.5 * (a + c)
    rho = jnp.sqrt((0.5 * (a - c)) ** 2 + b * b)
    hi, lo = m + rho, m - rho
    eye = jnp.eye(2, dtype=H.dtype)
    mixed = (hi > 0) & (lo < 0)
    scale = jnp.where(mixed, hi / jnp.where(mixed, 2.0 * rho, 1.0), 0.0)
    rank1 = scale[..., None, None] * (H - lo[..., None, None] * eye)
    out = jnp.where((lo >= 0)[..., None, None], H, jnp.zeros_like(H))
    return jnp.where(mixed[..., None, None], rank1, out)


def input_curvature(prob: HorizonProblem, x, ref, lam_next):
    """C = ∂²/∂x_n² [λ_{i+1,ν}ᵀ T_s ν̇_r(ν_r, n̄(n_c + x_n))]: (2, 2) at the stage state x:
    (n_x,), the stage window `ref` (its trim ν_c, n_c) and the costate λ_{i+1}: (n_x,);
    forward-mode AD of the hand-derived first derivative T_s λ_νᵀ ∂ν̇_r/∂n̄ · ∂n̄/∂n."""
    j = prob.delay_index
    nu_r = x[0:3] + ref.nu

    def slope(x_n):
        n_bar, dsat = saturate_with_jacobian(prob.vehicle, ref.n + x_n)
        _, a_n = acceleration_jacobians(prob.vehicle, nu_r, n_bar)
        return prob.sample_time * (lam_next[0:3] @ a_n @ dsat)

    H = jax.jacfwd(slope)(x[j : j + 2])
    return 0.5 * (H + H.T)


def horizon_model(prob: HorizonProblem, U, x0, ref, input_curvature_weight=1.0):
    """(J̄: (), ∂J̄/∂U: (N, n_u), StageModel) at U: (N, n_u) from one rollout (module
    docstring; `input_curvature_weight` is κ). No shape checks and no `jit`: the building
    block inside traced code (the solver)."""
    X, cost = rollout_unchecked(prob, U, x0, ref)
    n, nx, nu = prob.horizon, prob.state_dim, prob.input_dim
    dtype = X.dtype
    gx, gu, A = stage_derivatives(prob, X, U, ref)
    Hxx, Huu = prob.stage_cost_hessians(X, U, ref)
    Hxx = jnp.broadcast_to(Hxx, (n, nx, nx)).astype(dtype)
    Huu = jnp.broadcast_to(Huu, (n, nu, nu)).astype(dtype)
    _, gN = prob.terminal_cost(X[-1], ref)
    HN = prob.terminal_cost_hessian(X[-1], ref).astype(dtype)
    B = prob.input_jacobians(dtype)
    w = None
    if prob.active_horizon is not None:
        _, w, _ = stage_masks(prob)
        on = w[:, None, None]
        A = jnp.where(on, A, jnp.eye(nx, dtype=dtype))
        B = jnp.where(on, B, jnp.zeros_like(B))
        Hxx = jnp.where(on, Hxx, jnp.zeros_like(Hxx))
        Huu = jnp.where(on, Huu, jnp.eye(nu, dtype=dtype))
        gx = jnp.where(w[:, None], gx, jnp.zeros_like(gx))
        gu = jnp.where(w[:, None], gu, jnp.zeros_like(gu))
    model = StageModel(A=A, B=B, Hxx=Hxx, Huu=Huu, gx=gx, gu=gu, HN=HN, gN=gN)
    grad, lam_next = costate_gradient(model)
    now, _ = stage_pairs(ref)
    C = jax.vmap(input_curvature, in_axes=(None, 0, 0, 0))(prob, X[:-1], now, lam_next)
    C = jnp.asarray(input_curvature_weight, dtype) * psd_part_2x2(C)
    if w is not None:
        C = jnp.where(w[:, None, None], C, jnp.zeros_like(C))
    j = prob.delay_index
    Hxx = Hxx.at[:, j : j + 2, j : j + 2].add(C)
    return cost, grad, model._replace(Hxx=Hxx)


#: the tracking problem's name for `horizon_model` (it serves every horizon problem)
tracking_model = horizon_model
