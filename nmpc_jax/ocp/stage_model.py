"""The local model of a horizon cost that Newton-type solvers step on, and its costate sweep.

A `StageModel` is the local model of J̄(U) = F̄(x_N) + Σ_{i<N} L̄_i(x_i, u_i) with
x_{i+1} = f_i(x_i, u_i), x_0 fixed, at a point (X, U): the stage linearisations
A_i = ∂f_i/∂x_i, B_i = ∂f_i/∂u_i, the gradients g^x_i, g^u_i, g^N and the (positive
semidefinite, resp. definite) Hessians H^xx_i, H^uu_i, H^N of the outer terms. A horizon
problem builds it (`nmpc_jax.ocp.linearisation`); a solver steps on it
(`nmpc_jax.solvers.riccati`) without knowing the craft.

The gradient of the cost is the costate sweep on the same model: λ_N = g^N,
λ_i = g^x_i + A_iᵀ λ_{i+1}, ∂J̄/∂u_i = g^u_i + B_iᵀ λ_{i+1} (`costate_gradient`).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

__all__ = ["StageModel", "costate_gradient", "fused_matmul", "fused_matvec"]


class StageModel(NamedTuple):
    """The local model of a horizon cost (module docstring), for N stages:

    A: (N, n_x, n_x), B: (N, n_x, n_u), Hxx: (N, n_x, n_x), Huu: (N, n_u, n_u),
    gx: (N, n_x), gu: (N, n_u), HN: (n_x, n_x), gN: (n_x,). Row i of Hxx, gx belongs to x_i
    (row 0, at the fixed x_0, is never used)."""

    A: jax.Array
    B: jax.Array
    Hxx: jax.Array
    Huu: jax.Array
    gx: jax.Array
    gu: jax.Array
    HN: jax.Array
    gN: jax.Array


def fused_matmul(X, Y):
    """X @ Y as a broadcast product and a sum: XLA fuses it into one loop, where a tiny `dot`
    inside a scan body is a library call that costs more than its arithmetic on a CPU."""
    return jnp.sum(X[:, :, None] * Y[None, :, :], axis=1)


def fused_matvec(X, y):
    return jnp.sum(X * y[None, :], axis=1)


def costate_gradient(model: StageModel):
    """(∂J̄/∂U: (N, n_u), Λ: (N, n_x)) by the costate sweep λ_i = g^x_i + A_iᵀ λ_{i+1} from
    λ_N = g^N; row i of Λ is λ_{i+1}."""

    def body(lam_next, stage):
        A, B, gx, gu = stage
        return gx + fused_matvec(A.T, lam_next), (gu + fused_matvec(B.T, lam_next), lam_next)

    stages = (model.A, model.B, model.gx, model.gu)
    _, (grad, lam_next) = jax.lax.scan(body, model.gN, stages, reverse=True)
    return grad, lam_next
