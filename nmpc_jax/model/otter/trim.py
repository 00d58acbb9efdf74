"""Trims of the Otter (`nmpc_jax.model.otter.parameters`): ξ = [V, r] → (ν = [u, v, r],
n = [n_port, n_stbd]).

At a trim ν̇_r = 0, i.e. F(ν_r, n) = 0 (M is invertible). The thrust acts only in surge and yaw,
so the sway row fixes the sideslip alone: with u(v) = √(V² − v²),

    sway:  F_v(u(v), v, r; n = 0) = −(m − X_u̇) u r + Y_v v + Y_cf(v, r) = 0

(C_RB and C_A give −m u r and +X_u̇ u r), a scalar Newton solve in v from v = 0
(`nmpc_jax.model.trim.solve_sideslip`: it vectorises under `vmap`). Then, with F⁰ = F(ν, 0),

    T_port + T_stbd = −F⁰_u,    y_p (T_port − T_stbd) = −F⁰_r,

and each propeller n_i = sign(T_i) √(|T_i| / k_i), k_i = k_pos for T_i > 0, k_neg otherwise
(the Otter reverses: a negative thrust is a propeller astern, not an infeasibility). `otter_trim`
raises `InfeasibleTrimError` where a propeller would leave the linear range of the smooth
saturation [n_min + ε, n_max − ε] (so the predictor's n̄(n) = n there) or the solve did not
converge.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from nmpc_jax.model.otter.forces import otter_acceleration, otter_forces
from nmpc_jax.model.trim import (
    InfeasibleTrimError,
    Trim,
    TrimDiagnostics,
    check_converged,
    solve_sideslip,
    trim_arguments,
)

_NEWTON_ITERATIONS = 30


@jax.jit
def otter_trim_unchecked(p, speed, yaw_rate) -> tuple[Trim, TrimDiagnostics]:
    """The Otter's trim for ξ = [speed, yaw_rate] (module docstring): jittable, differentiable,
    vectorisable, no feasibility checks. Diagnostics: thrusts [T_port, T_stbd] [N] and the
    residual max |ν̇_r| at (ν, n)."""
    speed = jnp.asarray(speed)
    yaw_rate = jnp.asarray(yaw_rate, dtype=speed.dtype)
    zero_n = jnp.zeros(2, speed.dtype)

    def velocity(v):
        u = jnp.sqrt(jnp.maximum(speed**2 - v**2, 0.0))
        return jnp.stack([u, v, yaw_rate])

    def sway(v):
        return otter_forces(p, velocity(v), zero_n)[1]

    v = solve_sideslip(sway, speed, _NEWTON_ITERATIONS)
    nu = velocity(v)
    free = otter_forces(p, nu, zero_n)
    t_sum, t_diff = -free[0], -free[2] / p.y_p
    thrusts = jnp.stack([0.5 * (t_sum + t_diff), 0.5 * (t_sum - t_diff)])
    k = jnp.where(thrusts > 0, p.k_pos, p.k_neg)
    n = jnp.sign(thrusts) * jnp.sqrt(jnp.abs(thrusts) / k)
    residual = jnp.max(jnp.abs(otter_acceleration(p, nu, n)))
    return Trim(speed, yaw_rate, nu, n), TrimDiagnostics(thrusts, residual)


def otter_trim(p, speed: float, yaw_rate: float) -> Trim:
    """The Otter's trim for V = speed [m/s] > 0 and r = yaw_rate [rad/s]; raises
    InfeasibleTrimError (a ValueError) naming the propeller and the limit it breaks."""
    speed_f, yaw_f, where = trim_arguments(speed, yaw_rate)
    t, diag = otter_trim_unchecked(p, speed_f, yaw_f)
    eps = float(p.eps)
    lo, hi = float(p.n_min) + eps, float(p.n_max) - eps
    for side, n in zip(("port", "starboard"), np.asarray(t.n)):
        if not lo <= n <= hi:
            limit = f"n_max − eps = {hi:g}" if n > hi else f"n_min + eps = {lo:g}"
            raise InfeasibleTrimError(
                f"{where}: needs the {side} propeller at {n:.2f} rad/s, beyond {limit} rad/s "
                f"(the linear range [n_min + eps, n_max − eps] of the intrinsic saturation)"
            )
    check_converged(where, diag, speed_f)
    return t


def otter_project_trim(p, trim: Trim, diagnostics: TrimDiagnostics, xp=jnp):
    """(n: (M, 2), feasible: (M,)) for batched trims: each propeller clipped into the linear
    range [n_min + ε, n_max − ε]; feasible where no clip was needed (xp: jnp or numpy)."""
    del diagnostics
    lo, hi = p.n_min + p.eps, p.n_max - p.eps
    n = xp.asarray(trim.n)
    feasible = xp.all((n >= lo) & (n <= hi), axis=1)
    return xp.clip(n, lo, hi), feasible
