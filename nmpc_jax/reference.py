"""Stage references over a horizon: the trim seen at each of the N + 1 stages."""

from __future__ import annotations

import jax.numpy as jnp

from nmpc_jax.error_model import StageReference
from nmpc_jax.trim import Trim


def constant_reference(prob, trim: Trim, psi0=0.0) -> StageReference:
    """One trim over the whole horizon: nu: (N + 1, 3), n: (N + 1, 2), psi: (N + 1,), with the
    reference heading ψ_c,i = ψ0 + r_c i T_s."""
    steps = prob.horizon + 1
    nu = jnp.broadcast_to(jnp.asarray(trim.nu), (steps, 3))
    n = jnp.broadcast_to(jnp.asarray(trim.n), (steps, 2))
    psi = psi0 + trim.yaw_rate * prob.sample_time * jnp.arange(steps, dtype=nu.dtype)
    return StageReference(nu=nu, n=n, psi=psi)
