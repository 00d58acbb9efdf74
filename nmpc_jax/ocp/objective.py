"""The horizon cost as a solver's objective.

An objective is `fun(U, args) -> (J̄, ∂J̄/∂U)` with U: (N, n_u), args = (problem, x0, window),
the problem any horizon problem (`nmpc_jax.ocp.horizon.HorizonProblem`: tracking, path
following): the signature every solver of this package minimises (`nmpc_jax.solvers.protocol`).
Two gradients of the same cost:

    adjoint   the explicit Hamiltonian (adjoint) sweep on hand-derived Jacobians (default)
    ad        reverse-mode AD through the rollout's `lax.scan`

They agree to rounding (tests/test_gradients.py); the sweep is the faster.

A Newton-type solver also needs the stage linearisations: `model_objective(U, args) ->
(J̄, ∂J̄/∂U, StageModel)` (`nmpc_jax.ocp.linearisation`), and for its line search the cost alone,
`value_objective(U, args) -> J̄`.
"""

from __future__ import annotations

import jax

from nmpc_jax.ocp.adjoint import adjoint_unchecked
from nmpc_jax.ocp.linearisation import horizon_model
from nmpc_jax.ocp.rollout import cost_unchecked


def adjoint_objective(U, args):
    """(J̄, ∂J̄/∂U) by the adjoint sweep; args = (problem, x0, window)."""
    prob, x0, ref = args
    return adjoint_unchecked(prob, U, x0, ref)


def ad_objective(U, args):
    """(J̄, ∂J̄/∂U) by reverse-mode AD; args = (problem, x0, window)."""
    prob, x0, ref = args
    return jax.value_and_grad(cost_unchecked, argnums=1)(prob, U, x0, ref)


def model_objective(U, args, input_curvature=1.0):
    """(J̄, ∂J̄/∂U, StageModel) at U (`linearisation.horizon_model`, κ = input_curvature);
    args = (problem, x0, window)."""
    prob, x0, ref = args
    return horizon_model(prob, U, x0, ref, input_curvature)


def value_objective(U, args):
    """J̄(U) alone (one rollout); args = (problem, x0, window)."""
    prob, x0, ref = args
    return cost_unchecked(prob, U, x0, ref)


#: the objectives by name (`NMPC.gradient`, `bfgs_solve(..., gradient=...)`)
OBJECTIVES = {"adjoint": adjoint_objective, "ad": ad_objective}


def objective(gradient: str, field: str = "gradient"):
    """The objective named `gradient`; ValueError naming `field` and the allowed names."""
    if gradient not in OBJECTIVES:
        raise ValueError(f"{field}: unknown option {gradient!r}; allowed: {list(OBJECTIVES)}")
    return OBJECTIVES[gradient]
