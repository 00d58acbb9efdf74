"""Differentiable tuning of the NMPC weights: an SPD parameterisation and a closed-loop loss.

SPD parameterisation. Each weight A ∈ {Q, R, P} is written A = L diag(exp(d)) Lᵀ with L unit
lower triangular (the LDLᵀ factorisation). `weight_params` factorises given weights:
d = log-diagonal (trainable), L₀ = the unit factor (fixed, the basis). With `cholesky=True`
the strictly lower entries ΔL are trainable too, L = L₀ + tril(ΔL, −1). For any finite
parameters A is symmetric positive definite in exact arithmetic (det L = 1, D > 0), so
gradient steps can never leave the SPD cone; a diagonal A (Bryson Q, R) stays diagonal without
`cholesky`. In floating point, `cost.check_spd` (run at every tuning step) also rejects an A
whose smallest eigenvalue is below the rounding floor n·eps·λ_max, i.e. parameters that have
made A numerically singular (a condition number near 1/eps), with an error naming the weight.

Closed-loop objective over B scenarios (a current ν_f,b and an initial plant state s_0,b),
each a closed loop of K samples, batched with `vmap`:

    ℓ_b = (1/(K+1)) Σ_k (‖p_k − p_c,k‖² + w_ψ wrap(ψ_k − ψ_c,k)²)
          + w_u (1/K) Σ_k ‖n_cmd,k − n_c,k+1‖²,       ℓ = (1/B) Σ_b ℓ_b,

the mean squared position [m²] and heading [rad²] errors plus an actuation-effort term (the
commands' distance from the trim input they act on, [rad²/s²]). Differentiate it through a
`DifferentiableNMPC` (or any controller pytree whose step is differentiable, e.g. the LQR).
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from nmpc_jax.closed_loop import Trajectory, closed_loop_unchecked
from nmpc_jax.cost import Weights, check_spd
from nmpc_jax.error_model import wrap_angle
from nmpc_jax.identification import replace_leaves
from nmpc_jax.plant import Plant

__all__ = [
    "LossWeights",
    "Scenarios",
    "WeightBasis",
    "WeightParams",
    "check_weights",
    "closed_loop_objective",
    "ldl_factors",
    "spd_from_factors",
    "tracking_loss",
    "weight_params",
    "weights_from_params",
    "with_weights",
]


class WeightParams(NamedTuple):
    """Trainable parameters: log_q: (n_x,), log_r: (2,), log_p: (n_x,) the log-diagonals of D;
    lower_q, lower_r, lower_p: (n, n) strictly-lower corrections of L (only the entries below
    the diagonal are used), or None when only the diagonals are tuned."""

    log_q: jax.Array
    log_r: jax.Array
    log_p: jax.Array
    lower_q: jax.Array | None = None
    lower_r: jax.Array | None = None
    lower_p: jax.Array | None = None


class WeightBasis(NamedTuple):
    """Fixed unit lower-triangular factors L₀ of Q, R, P: (n, n) each."""

    L_q: jax.Array
    L_r: jax.Array
    L_p: jax.Array


def ldl_factors(A) -> tuple[jax.Array, jax.Array]:
    """(L: (n, n) unit lower triangular, d: (n,)) with A = L diag(exp(d)) Lᵀ, for an SPD A
    (from its Cholesky factor C = L diag(exp(d/2)))."""
    C = jnp.linalg.cholesky(jnp.asarray(A))
    c = jnp.diag(C)
    return C / c[None, :], 2.0 * jnp.log(c)


def spd_from_factors(L0, log_d, lower=None) -> jax.Array:
    """A = L diag(exp(d)) Lᵀ with L = L₀ + tril(lower, −1): (n, n), symmetric by construction."""
    L = L0 if lower is None else L0 + jnp.tril(lower, -1)
    A = (L * jnp.exp(log_d)[None, :]) @ L.T
    return 0.5 * (A + A.T)


def weight_params(weights: Weights, cholesky: bool = False) -> tuple[WeightParams, WeightBasis]:
    """Parameters and basis that reproduce `weights` exactly (to rounding): ΔL = 0."""
    factors = [ldl_factors(w) for w in weights]
    basis = WeightBasis(*(L for L, _ in factors))
    logs = [d for _, d in factors]
    lowers = [jnp.zeros_like(L) if cholesky else None for L, _ in factors]
    return WeightParams(*logs, *lowers), basis


def weights_from_params(params: WeightParams, basis: WeightBasis) -> Weights:
    """Weights(Q, R, P), each SPD (in exact arithmetic) for any finite `params`."""
    return Weights(
        Q=spd_from_factors(basis.L_q, params.log_q, params.lower_q),
        R=spd_from_factors(basis.L_r, params.log_r, params.lower_r),
        P=spd_from_factors(basis.L_p, params.log_p, params.lower_p),
    )


def check_weights(weights: Weights, state_dim: int) -> None:
    """`cost.check_spd` of Q, R and P (concrete values); raises ValueError naming the one
    that is not symmetric positive definite."""
    check_spd("weights.Q", weights.Q, state_dim)
    check_spd("weights.R", weights.R, 2)
    check_spd("weights.P", weights.P, state_dim)


def with_weights(controller, weights: Weights):
    """A copy of an NMPC, DifferentiableNMPC or LQRSwitching-like controller whose problem has
    these weights (no validation under tracing, so it can be used inside `grad`)."""
    if hasattr(controller, "nmpc"):
        return dataclasses.replace(controller, nmpc=with_weights(controller.nmpc, weights))
    return dataclasses.replace(controller, problem=controller.problem.replace(weights=weights))


class LossWeights(NamedTuple):
    """heading: w_ψ [m²/rad²]; effort: w_u [m²/(rad/s)²] of the actuation-effort term."""

    heading: float = 1.0
    effort: float = 1e-4


class Scenarios(NamedTuple):
    """A batch of B closed-loop scenarios: current: (B, 3) the plant's current ν_f [m/s];
    s0: (B, 8) initial plant states."""

    current: jax.Array
    s0: jax.Array


def tracking_loss(traj: Trajectory, loss: LossWeights = LossWeights()):
    """ℓ of one trajectory (module docstring): () — differentiable in the trajectory."""
    pos = traj.state[:, :2] - traj.eta_ref[:, :2]
    head = wrap_angle(traj.state[:, 2] - traj.eta_ref[:, 2])
    track = jnp.mean(jnp.sum(pos**2, axis=1) + loss.heading * head**2)
    effort = jnp.mean(jnp.sum((traj.command - traj.trim_n[1:]) ** 2, axis=1))
    return track + loss.effort * effort


def closed_loop_objective(
    controller,
    plant: Plant,
    ref,
    scenarios: Scenarios,
    steps: int,
    loss: LossWeights = LossWeights(),
    key=None,
):
    """(ℓ: () the mean loss over the scenarios, per-scenario losses: (B,)).

    Each scenario runs `closed_loop`'s core (`closed_loop_unchecked`, a `lax.scan` of `steps`
    samples) with `plant`'s current replaced by the scenario's; the runs are batched with
    `jax.vmap`.
    Differentiable with respect to every float leaf of controller, plant, ref and scenarios
    wherever the controller's step is (use `DifferentiableNMPC` for the NMPC). Not jitted:
    jit the caller (`steps` static).
    """
    key = jax.random.PRNGKey(0) if key is None else key
    sample_time = controller.problem.sample_time

    def one(current, s0):
        p = replace_leaves(plant, current=current)
        traj = closed_loop_unchecked(controller, p, ref, s0, key, steps, sample_time)
        return tracking_loss(traj, loss)

    losses = jax.vmap(one)(scenarios.current, scenarios.s0)
    return jnp.mean(losses), losses


def spd_report(weights: Weights) -> dict:
    """Smallest eigenvalue and max asymmetry of each weight (concrete values), for logging."""
    out = {}
    for name, A in zip(("Q", "R", "P"), weights):
        a = np.asarray(A)
        out[name] = dict(
            min_eigenvalue=float(np.linalg.eigvalsh(a)[0]),
            asymmetry=float(np.max(np.abs(a - a.T))),
        )
    return out
