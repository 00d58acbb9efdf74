"""The planar kinematics every craft shares and its full vector field.

    η̇ = J(ψ) ν_r + ν_f,   J(ψ) = [[cψ, −sψ, 0], [sψ, cψ, 0], [0, 0, 1]],   ν̇_r = the craft's

for the pose η = [x, y, ψ] in {I} (NED), ν_r = [u, v, r] the velocity relative to the water in
{B}, and a constant current ν_f = [V_fx, V_fy, 0] in {I} (it enters only through η̇). The
plant simulator and the estimator's process model integrate this one field.
"""

from __future__ import annotations

import jax.numpy as jnp

from nmpc_jax.model.craft import acceleration


def rotation(psi):
    """J(ψ): (3, 3), the rotation from {B} to {I} for the planar pose."""
    c, s = jnp.cos(psi), jnp.sin(psi)
    zero, one = jnp.zeros_like(psi), jnp.ones_like(psi)
    return jnp.stack(
        [jnp.stack([c, -s, zero]), jnp.stack([s, c, zero]), jnp.stack([zero, zero, one])]
    )


def pose_rate(state, current):
    """η̇ = J(ψ) ν_r + ν_f: (3,) the pose rate over ground for state = [x, y, ψ, u, v, r]: (6,)
    and the current ν_f: (3,)."""
    return rotation(state[2]) @ state[3:6] + current


def plant_vector_field(vehicle, state, n, current):
    """d/dt [η, ν_r] for state = [x, y, ψ, u, v, r]: (6,), the craft's inputs that act n: (m,)
    (the catamaran's modes, the Otter's propeller speeds), current ν_f: (3,)."""
    eta_dot = pose_rate(state, current)
    return jnp.concatenate([eta_dot, acceleration(vehicle, state[3:], n)])
