"""The LQR gain-switching baseline of paper §IV.

One discrete LQR gain K_s per section s, from the linearised delay-augmented error model at the
section's trim (`nmpc_jax.ocp.lqr.trim_gain`, same Q and R as the NMPC). At sample k the error state
x_k is formed exactly as the NMPC forms it (same delay and integral states), the gain of the
sample's section is applied, u_k = −K_s(k) x_k, and the command n_k = n_c,k+1 + u_k is sent
*without* the intrinsic saturation: the actuators clip each propeller to [0, n_max], so this
controller can ask for |n_d| > n_c (a validity violation) where the NMPC cannot.

Fallback: where u_k is not finite (a NaN or infinite measurement), the trim input n_c,k+1 is
sent instead (`Fallback.TRIM`), so the delay state and the next steps stay finite.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from nmpc_jax._util.checks import is_concrete, require
from nmpc_jax._util.pytree import frozen_pytree
from nmpc_jax.control.controller import (
    ControlOutput,
    Fallback,
    check_integral_rules,
    integrate_position_error,
    measured_error_state,
)
from nmpc_jax.model.trim import Trim
from nmpc_jax.ocp.lqr import trim_gain
from nmpc_jax.ocp.problem import TrackingProblem
from nmpc_jax.ocp.reference import Reference


class LQRState(NamedTuple):
    """integral: (2,) x_i; previous: (2,) the command decided at the last step."""

    integral: jax.Array
    previous: jax.Array


@frozen_pytree
@dataclasses.dataclass(frozen=True)
class LQRSwitching:
    """problem: the error model and weights (its horizon is unused); gains: (S, 2, n_x), one per
    section; integral_limit, integral_gate: the same anti-windup rules as `NMPC` (> 0)."""

    problem: TrackingProblem
    gains: jax.Array
    integral_limit: float = float("inf")
    integral_gate: float = float("inf")

    def __post_init__(self):
        check_integral_rules(self.integral_limit, self.integral_gate)
        if is_concrete(self.gains):
            n_x = self.problem.state_dim
            ok = np.ndim(self.gains) == 3 and np.shape(self.gains)[1:] == (2, n_x)
            require(ok, "gains", f"must have the shape (S, 2, {n_x})", np.shape(self.gains))

    @classmethod
    def from_trims(cls, problem: TrackingProblem, trims: Sequence[Trim], **kw) -> LQRSwitching:
        """Gains for each section's trim (raises ValueError naming a trim with no LQR gain)."""
        gains = jnp.stack([trim_gain(problem, t).K for t in trims])
        return cls(problem, gains, **kw)

    def init(self, ref: Reference, previous=None) -> LQRState:
        previous = ref.n[0] if previous is None else jnp.asarray(previous)
        return LQRState(jnp.zeros(2, ref.n.dtype), previous)

    def step(self, state: LQRState, y, ref: Reference, k, active=True):
        """One step of u = −K_s x (`active` is accepted for the closed loop's stop rule and
        ignored: the LQR has no solve to skip)."""
        del active
        prob = self.problem
        x, eta_e = measured_error_state(prob.integral, state, y, ref, k)
        u = -self.gains[ref.section[k]] @ x
        finite = jnp.all(jnp.isfinite(u))
        decided = ref.n[k + 1] + jnp.where(finite, u, jnp.zeros_like(u))
        integral = integrate_position_error(
            state.integral, eta_e, prob.sample_time, self.integral_limit, self.integral_gate
        )
        integral = jnp.where(jnp.all(jnp.isfinite(integral)), integral, state.integral)
        zero = jnp.zeros((), jnp.int32)
        fallback = jnp.where(finite, Fallback.NONE, Fallback.TRIM).astype(jnp.int32)
        cost = 0.5 * x @ prob.weights.Q @ x
        out = ControlOutput(decided, decided, zero, zero, zero, cost, fallback, zero)
        return state._replace(integral=integral, previous=decided), out
