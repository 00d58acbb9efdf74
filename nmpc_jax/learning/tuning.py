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

With `scaled=True` the factorisation is of the correlation-like matrix instead:
A = diag(s) L diag(exp(d)) Lᵀ diag(s), s = √diag(A₀) fixed, so that A₀'s scaled form has a
unit diagonal. A step δ in an entry of ΔL then changes A_ij by about δ √(A_ii A_jj) whatever
the scales of the states, where unscaled it changes A_ii by about δ d_j/d_i (P of the default
weights spans six decades, so an optimiser's uniform first step in unscaled factors is
violent). For a diagonal A the two are the same (the log-diagonals scale A_jj by exp(δ)).

Closed-loop objective over B scenarios (a current ν_f,b, an initial plant state s_0,b and
optionally a reference or path task of its own), each a closed loop of K samples, batched with
`vmap`: ℓ = (1/B) Σ_b ℓ_b, ℓ_b the loss of run b (`nmpc_jax.learning.losses`): on a timed
`Reference` the tracking loss (position, heading and effort terms), on a `PathTask` the path
loss (cross-track error to the path, heading against its tangent, effort and the lag behind
the schedule). Differentiate it through a `DifferentiableNMPC` (or any controller pytree
whose step is differentiable, e.g. the LQR).
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from nmpc_jax.learning.identification import replace_leaves
from nmpc_jax.learning.losses import LossWeights, path_loss, tracking_loss
from nmpc_jax.ocp.cost import Weights, check_spd
from nmpc_jax.ocp.path_task import PathTask
from nmpc_jax.ocp.reference import Reference
from nmpc_jax.sim.closed_loop import closed_loop_unchecked
from nmpc_jax.sim.plant import Plant
from nmpc_jax.sim.sample import is_path

__all__ = [
    "LossWeights",
    "Scenarios",
    "WeightBasis",
    "WeightParams",
    "check_weights",
    "closed_loop_objective",
    "ldl_factors",
    "spd_from_factors",
    "stack_references",
    "stack_tasks",
    "tracking_loss",
    "weight_params",
    "weights_from_params",
    "with_path",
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
    """Fixed unit lower-triangular factors L₀ of Q, R, P: (n, n) each; with `scaled`
    factors also the fixed scales s_q, s_r, s_p: (n,) (else None)."""

    L_q: jax.Array
    L_r: jax.Array
    L_p: jax.Array
    s_q: jax.Array | None = None
    s_r: jax.Array | None = None
    s_p: jax.Array | None = None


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


def weight_params(
    weights: Weights, cholesky: bool = False, scaled: bool = False
) -> tuple[WeightParams, WeightBasis]:
    """Parameters and basis that reproduce `weights` exactly (to rounding): ΔL = 0.
    scaled: factorise diag(s)⁻¹ A diag(s)⁻¹, s = √diag(A) (module docstring)."""
    weights = [jnp.asarray(w) for w in weights]
    scales = [jnp.sqrt(jnp.diag(w)) if scaled else None for w in weights]
    unit = [w if s is None else w / (s[:, None] * s[None, :]) for w, s in zip(weights, scales)]
    factors = [ldl_factors(w) for w in unit]
    basis = WeightBasis(*(L for L, _ in factors), *scales)
    logs = [d for _, d in factors]
    lowers = [jnp.zeros_like(L) if cholesky else None for L, _ in factors]
    return WeightParams(*logs, *lowers), basis


def weights_from_params(params: WeightParams, basis: WeightBasis) -> Weights:
    """Weights(Q, R, P), each SPD (in exact arithmetic) for any finite `params`."""

    def one(L0, s, log_d, lower):
        A = spd_from_factors(L0, log_d, lower)
        return A if s is None else A * (s[:, None] * s[None, :])

    return Weights(
        Q=one(basis.L_q, basis.s_q, params.log_q, params.lower_q),
        R=one(basis.L_r, basis.s_r, params.log_r, params.lower_r),
        P=one(basis.L_p, basis.s_p, params.log_p, params.lower_p),
    )


def check_weights(weights: Weights, state_dim: int, input_dim: int = 2) -> None:
    """`cost.check_spd` of Q, R and P (concrete values; R: (input_dim, input_dim), 3 for the
    path-following problem); raises ValueError naming the one that is not symmetric positive
    definite."""
    check_spd("weights.Q", weights.Q, state_dim)
    check_spd("weights.R", weights.R, input_dim)
    check_spd("weights.P", weights.P, state_dim)


def _with_problem(controller, **changes):
    """A copy of an NMPC (or PathNMPC), DifferentiableNMPC or LQRSwitching-like controller
    whose problem has these fields changed (no validation under tracing)."""
    if hasattr(controller, "nmpc"):
        return dataclasses.replace(controller, nmpc=_with_problem(controller.nmpc, **changes))
    return dataclasses.replace(controller, problem=controller.problem.replace(**changes))


def with_weights(controller, weights: Weights):
    """A copy of an NMPC, DifferentiableNMPC or LQRSwitching-like controller whose problem has
    these weights (no validation under tracing, so it can be used inside `grad`)."""
    return _with_problem(controller, weights=weights)


def with_path(controller, path):
    """A copy of a path-following controller (PathNMPC, or a DifferentiableNMPC of one) whose
    problem flies `path` (a `nmpc_jax.Path` with as many sections: no recompilation)."""
    return _with_problem(controller, path=path)


class Scenarios(NamedTuple):
    """A batch of B closed-loop scenarios: current: (B, 3) the plant's current ν_f [m/s];
    s0: (B, 8) initial plant states; ref: None (every scenario flies the reference or task
    given to `closed_loop_objective`), a `Reference` whose arrays have a leading axis B (each
    scenario its own sections, of a common number of samples S ≥ K + N + 1; e.g.
    `stack_references`) or a `PathTask` whose leaves have a leading axis B (each scenario its
    own path, of a common number of sections, and its own told current; `stack_tasks`)."""

    current: jax.Array
    s0: jax.Array
    ref: Reference | PathTask | None = None


def stack_references(refs, samples: int) -> Reference:
    """B references cut to their first `samples` samples and stacked: arrays (B, samples, …).
    Raises ValueError naming the first reference that is shorter."""
    for i, r in enumerate(refs):
        if r.time.shape[0] < samples:
            raise ValueError(
                f"references[{i}]: has {r.time.shape[0]} samples, fewer than {samples}"
            )
    return Reference(*(jnp.stack([a[:samples] for a in arrays]) for arrays in zip(*refs)))


def stack_tasks(tasks, samples: int) -> PathTask:
    """B path tasks cut to their first `samples` sample times and stacked: leaves (B, …).
    Raises ValueError naming the first task that is shorter or whose path has another number
    of sections (or speeds where the first has none) than the first's."""
    first = jax.tree_util.tree_structure(tasks[0].path), tasks[0].path.lengths.shape
    for i, t in enumerate(tasks):
        if t.time.shape[0] < samples:
            raise ValueError(f"tasks[{i}]: has {t.time.shape[0]} samples, fewer than {samples}")
        if (jax.tree_util.tree_structure(t.path), t.path.lengths.shape) != first:
            raise ValueError(
                f"tasks[{i}]: its path has {t.path.lengths.shape[0]} sections, the first's "
                f"{first[1][0]}: a batch of paths needs one section count"
            )
    cut = [t._replace(time=t.time[:samples]) for t in tasks]
    return jax.tree_util.tree_map(lambda *a: jnp.stack(a), *cut)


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
    samples) with `plant`'s current replaced by the scenario's, on `ref` or on the scenario's own
    reference or task (`Scenarios.ref`); the runs are batched with `jax.vmap`. On a `PathTask`
    the controller flies the task's path (`with_path`) and the run scores `path_loss`, on a
    `Reference` `tracking_loss`.
    Differentiable with respect to every float leaf of controller, plant, ref and scenarios
    wherever the controller's step is (use `DifferentiableNMPC` for the NMPC). Not jitted:
    jit the caller (`steps` static).
    """
    key = jax.random.PRNGKey(0) if key is None else key
    sample_time = controller.problem.sample_time

    def one(current, s0, r):
        p = replace_leaves(plant, current=current)
        if is_path(r):
            traj = closed_loop_unchecked(with_path(controller, r.path), p, r, s0, key, steps,
                                         sample_time)  # fmt: skip
            return path_loss(traj, r.path, loss)
        traj = closed_loop_unchecked(controller, p, r, s0, key, steps, sample_time)
        return tracking_loss(traj, loss)

    if scenarios.ref is None:
        losses = jax.vmap(one, in_axes=(0, 0, None))(scenarios.current, scenarios.s0, ref)
    else:
        losses = jax.vmap(one)(scenarios.current, scenarios.s0, scenarios.ref)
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
