"""The Otter's equations of motion in the horizontal plane (`nmpc_jax.model.otter.parameters`
derives each number from Fossen's otter.py), its propellers and its intrinsic saturation.

With ν_r = [u, v, r] the velocity relative to the water and n = [n_port, n_stbd] the propeller
speeds that turn [rad/s]:

    M ν̇_r = F(ν_r, n) = τ(n) − C_RB(ν_r) ν_r − C_A(ν_r) ν_r + D ν_r + N_rr |r| r e₃ + τ_cf(ν_r)

    M = [[m − X_u̇, 0, 0], [0, m − Y_v̇, m x_g], [0, m x_g, I_z + m x_g² − N_ṙ]]
    C_RB ν_r = [−m (v r + x_g r²), m u r, m x_g u r]
    C_A ν_r = [Y_v̇ v r, −X_u̇ u r, (X_u̇ − Y_v̇) u v]
    D = diag(X_u, Y_v, N_r),   τ(n) = [T_port + T_stbd, 0, y_p (T_port − T_stbd)]

with T_i = k_pos n_i|n_i| ahead (n_i > 0), k_neg n_i|n_i| astern, and τ_cf the strip sum of the
cross-flow drag (`cross_flow_drag`). The intrinsic saturation is sat(n_i; n_min, n_max) per
propeller (both reverse), transition length ε.
"""

from __future__ import annotations

import jax.numpy as jnp

from nmpc_jax.model.saturation import smooth_saturation


def _sway_yaw_block(p):
    """(m22, m26, m66) of M: the coupled sway–yaw block."""
    return p.m - p.Y_vdot, p.m * p.x_g, p.I_z + p.m * p.x_g**2 - p.N_rdot


def otter_mass_matrix(p):
    """M = M_RB + M_A: (3, 3), rows and columns surge, sway, yaw:
    [[m − X_u̇, 0, 0], [0, m − Y_v̇, m x_g], [0, m x_g, I_z + m x_g² − N_ṙ]]."""
    m22, m26, m66 = _sway_yaw_block(p)
    m11 = p.m - p.X_udot
    zero = jnp.zeros_like(m11 * m26)
    return jnp.stack(
        [jnp.stack([m11, zero, zero]), jnp.stack([zero, m22, m26]), jnp.stack([zero, m26, m66])]
    )


def propeller_thrust(p, n):
    """T_i = k n_i|n_i| with k = k_pos for n_i > 0, k_neg otherwise: (2,) for n: (2,).
    C¹ in n (both branches have zero value and slope at 0)."""
    return jnp.where(n > 0, p.k_pos, p.k_neg) * n * jnp.abs(n)


def propeller_forces(p, n):
    """τ(n) = [T_port + T_stbd, 0, y_p (T_port − T_stbd)]: (3,), n = [n_port, n_stbd]: (2,)."""
    t = propeller_thrust(p, n)
    return jnp.stack([t[0] + t[1], jnp.zeros_like(t[0]), p.y_p * (t[0] - t[1])])


def cross_flow_drag(p, nu_r):
    """τ_cf = [0, Y_cf, N_cf]: (3,), the strip sum of the module docstring for ν_r: (3,)."""
    dx = p.L / p.strips
    x = -0.5 * p.L + dx * jnp.arange(p.strips + 1, dtype=jnp.result_type(nu_r, float))
    v_local = nu_r[1] + x * nu_r[2]
    drag = -0.5 * p.rho * p.draft * p.C_d * jnp.abs(v_local) * v_local * dx
    return jnp.stack([jnp.zeros_like(nu_r[0]), jnp.sum(drag), jnp.sum(x * drag)])


def otter_forces(p, nu_r, n):
    """The generalised force of the right-hand side, M ν̇_r = F: (3,), for ν_r = [u, v, r]: (3,)
    and propeller speeds n = [n_port, n_stbd]: (2,) [rad/s]:

        F = τ(n) − C_RB(ν_r) ν_r − C_A(ν_r) ν_r + D ν_r + [0, 0, N_rr |r| r] + τ_cf(ν_r).
    """
    u, v, r = nu_r[0], nu_r[1], nu_r[2]
    c_rb = jnp.stack([-p.m * (v * r + p.x_g * r**2), p.m * u * r, p.m * p.x_g * u * r])
    c_a = jnp.stack([p.Y_vdot * v * r, -p.X_udot * u * r, (p.X_udot - p.Y_vdot) * u * v])
    damping = jnp.stack([p.X_u * u, p.Y_v * v, p.N_r * r + p.N_rr * jnp.abs(r) * r])
    return propeller_forces(p, n) - c_rb - c_a + damping + cross_flow_drag(p, nu_r)


def otter_force_acceleration(p, f):
    """M⁻¹f: (3,) for a generalised force f = [X, Y, N]: (3,) in {B}. Surge is decoupled; the
    sway–yaw block is inverted in closed form."""
    m22, m26, m66 = _sway_yaw_block(p)
    det = m22 * m66 - m26**2
    return jnp.stack(
        [f[0] / (p.m - p.X_udot), (m66 * f[1] - m26 * f[2]) / det, (m22 * f[2] - m26 * f[1]) / det]
    )


def otter_acceleration(p, nu_r, n):
    """ν̇_r = M⁻¹ F(ν_r, n): (3,) (`otter_forces`, `otter_force_acceleration`). n are the speeds
    that turn (saturate a command first)."""
    return otter_force_acceleration(p, otter_forces(p, nu_r, n))


def otter_saturate(p, n):
    """n̄ = sat(n_i; n_min, n_max) per propeller with transition length ε: (2,) for n: (2,).
    The Otter's input set is the box [n_min, n_max]² (both propellers reverse)."""
    return smooth_saturation(n, p.n_min, p.n_max, p.eps)


def otter_propeller_rate(p, n, n_command):
    """ṅ = (n_command − n) / T_n: (2,), the first-order propeller lag of otter.py."""
    return (n_command - n) / p.T_n


def otter_trim_surge(p, n):
    """Steady surge speed u* [m/s] for n_port = n_stbd = n (scalar, rad/s), with v = r = 0.

    At v = r = 0 every Coriolis, cross-flow and yaw term vanishes and the thrust moment cancels,
    so the surge balance 2 T(n) + X_u u = 0 gives u* = 2 T(n) / (−X_u) in closed form (otter.py
    has no quadratic surge damping): u*(n_max) = 24.4 g / (−X_u) = U_max = 3.0864 m/s.
    """
    n = jnp.asarray(n)
    t = propeller_thrust(p, jnp.stack([n, n]))
    return (t[0] + t[1]) / -p.X_u
