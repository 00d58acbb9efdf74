"""The catamaran's equations of motion (paper eqs. (1)-(2)) and their hand-derived Jacobians.

Frames are NED: {I} has x north, y east; {B} has x forward, y starboard, and a positive yaw
rate turns to starboard. With η = [x, y, ψ], ν_r = [u, v, r] the velocity relative to the
water in {B}, and ν_f = [V_fx, V_fy, 0] a constant current in {I}:

    η̇ = J(ψ) ν_r + ν_f,        J(ψ) = [[cψ, −sψ, 0], [sψ, cψ, 0], [0, 0, 1]]
    m11 u̇ =  m22 v r + X_u u + X_uu |u| u + T_p + T_s
    m22 v̇ = −m11 u r + Y_v v + Y_vv |v| v
    m33 ṙ = (m11 − m22) u v + N_r r + N_rr |r| r + l (T_p − T_s)

with m11 = m − X_u̇, m22 = m − Y_v̇, m33 = I_z − N_ṙ and thrusts T_i = k_T |n_i| n_i of the port
and starboard propellers n_p = n_c + n_d, n_s = n_c − n_d. η̇ is every craft's
(`nmpc_jax.model.vector_field`); ν̇_r is here.

The vector field takes the propeller modes that actually turn. The predictor feeds it the
smoothly saturated n̄(n) (`nmpc_jax.model.catamaran.saturation`); the plant simulator feeds it
the speeds the actuators deliver. Both share this one function.
"""

from __future__ import annotations

import jax.numpy as jnp


def propeller_speeds(n):
    """[n_c, n_d] → [n_p, n_s] = [n_c + n_d, n_c − n_d]; n: (..., 2)."""
    return jnp.stack([n[..., 0] + n[..., 1], n[..., 0] - n[..., 1]], axis=-1)


def propeller_modes(n_ps):
    """[n_p, n_s] → [n_c, n_d] = [(n_p + n_s)/2, (n_p − n_s)/2]; n_ps: (..., 2)."""
    return jnp.stack(
        [0.5 * (n_ps[..., 0] + n_ps[..., 1]), 0.5 * (n_ps[..., 0] - n_ps[..., 1])], axis=-1
    )


def catamaran_acceleration(vehicle, nu_r, n):
    """ν̇_r = M3⁻¹ τ2(ν_r, n): (3,), for the catamaran (`Vehicle`), ν_r: (3,) and the propeller
    modes that turn n = [n_c, n_d]: (2,)."""
    u, v, r = nu_r[0], nu_r[1], nu_r[2]
    n_p, n_s = n[0] + n[1], n[0] - n[1]
    t_p = vehicle.k_T * jnp.abs(n_p) * n_p
    t_s = vehicle.k_T * jnp.abs(n_s) * n_s
    m11, m22, m33 = vehicle.m11, vehicle.m22, vehicle.m33
    du = (m22 * v * r + vehicle.X_u * u + vehicle.X_uu * jnp.abs(u) * u + t_p + t_s) / m11
    dv = (-m11 * u * r + vehicle.Y_v * v + vehicle.Y_vv * jnp.abs(v) * v) / m22
    dr = (
        (m11 - m22) * u * v
        + vehicle.N_r * r
        + vehicle.N_rr * jnp.abs(r) * r
        + vehicle.l * (t_p - t_s)
    ) / m33
    return jnp.stack([du, dv, dr])


def catamaran_force_acceleration(vehicle, tau):
    """M3⁻¹τ = [X/m11, Y/m22, N/m33]: (3,), the acceleration an external force τ = [X, Y, N]: (3,)
    in {B} adds to ν̇_r (the mass matrix is diagonal)."""
    return jnp.stack([tau[0] / vehicle.m11, tau[1] / vehicle.m22, tau[2] / vehicle.m33])


def catamaran_acceleration_jacobians(vehicle, nu_r, n):
    """Jacobians of `catamaran_acceleration`: (∂ν̇_r/∂ν_r: (3, 3), ∂ν̇_r/∂n: (3, 2)).

    Hand-derived: d|a|a/da = 2|a|, so every entry is explicit; used by the adjoint sweep and
    the LQR.
    """
    u, v, r = nu_r[0], nu_r[1], nu_r[2]
    m11, m22, m33 = vehicle.m11, vehicle.m22, vehicle.m33
    dm = m11 - m22
    a_nu = jnp.stack(
        [
            jnp.stack([vehicle.X_u + 2 * vehicle.X_uu * jnp.abs(u), m22 * r, m22 * v]) / m11,
            jnp.stack([-m11 * r, vehicle.Y_v + 2 * vehicle.Y_vv * jnp.abs(v), -m11 * u]) / m22,
            jnp.stack([dm * v, dm * u, vehicle.N_r + 2 * vehicle.N_rr * jnp.abs(r)]) / m33,
        ]
    )
    n_p, n_s = n[0] + n[1], n[0] - n[1]
    dt_p = 2 * vehicle.k_T * jnp.abs(n_p)  # dT_p/dn_p
    dt_s = 2 * vehicle.k_T * jnp.abs(n_s)
    zero = jnp.zeros_like(dt_p)
    # n_p = n_c + n_d, n_s = n_c − n_d
    a_n = jnp.stack(
        [
            jnp.stack([(dt_p + dt_s) / m11, (dt_p - dt_s) / m11]),
            jnp.stack([zero, zero]),
            jnp.stack([vehicle.l * (dt_p - dt_s) / m33, vehicle.l * (dt_p + dt_s) / m33]),
        ]
    )
    return a_nu, a_n
