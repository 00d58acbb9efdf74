"""The catamaran's trims (paper §II-A, spec §5): lines and circles at constant speed.

For ξ = [V_c, r_c] the trim solves ν̇_r = 0 with u² + v² = V_c² (u > 0):

    sway:  g(v) = −m11 u(v) r_c + Y_v v + Y_vv |v| v = 0,   u(v) = sqrt(V_c² − v²)

(a scalar Newton solve in v from v = 0, `nmpc_jax.model.trim.solve_sideslip`), then the surge
and yaw equations give the thrusts

    T_p + T_s = −(m22 v r_c + X_u u + X_uu |u| u)
    T_p − T_s = −((m11 − m22) u v + N_r r_c + N_rr |r_c| r_c) / l

and both propellers forward (T_i ≥ 0) give n_i = sqrt(T_i / k_T), n_c = (n_p + n_s)/2,
n_d = (n_p − n_s)/2. A reversed propeller (|n_d| > n_c), a propeller above n_max, or a trim
input outside the linear range of the intrinsic saturation is infeasible: `catamaran_trim`
raises `InfeasibleTrimError` naming the speed, the yaw rate and the limit broken.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from nmpc_jax.model.catamaran.dynamics import catamaran_acceleration
from nmpc_jax.model.trim import (
    InfeasibleTrimError,
    Trim,
    TrimDiagnostics,
    check_converged,
    solve_sideslip,
    trim_arguments,
)

_NEWTON_ITERATIONS = 40


@jax.jit
def catamaran_trim_unchecked(vehicle, speed, yaw_rate) -> tuple[Trim, TrimDiagnostics]:
    """The catamaran's trim for ξ = [speed, yaw_rate], jittable and differentiable, without
    feasibility checks: a reversed propeller shows as a negative thrust in the diagnostics and
    a NaN in n."""
    m11, m22 = vehicle.m11, vehicle.m22
    speed = jnp.asarray(speed)
    yaw_rate = jnp.asarray(yaw_rate, dtype=speed.dtype)

    def sway(v):
        u = jnp.sqrt(jnp.maximum(speed**2 - v**2, 0.0))
        return -m11 * u * yaw_rate + vehicle.Y_v * v + vehicle.Y_vv * jnp.abs(v) * v

    v = solve_sideslip(sway, speed, _NEWTON_ITERATIONS)
    u = jnp.sqrt(speed**2 - v**2)
    r = yaw_rate
    t_sum = -(m22 * v * r + vehicle.X_u * u + vehicle.X_uu * jnp.abs(u) * u)
    t_diff = -((m11 - m22) * u * v + vehicle.N_r * r + vehicle.N_rr * jnp.abs(r) * r) / vehicle.l
    thrusts = jnp.stack([0.5 * (t_sum + t_diff), 0.5 * (t_sum - t_diff)])
    n_ps = jnp.sqrt(thrusts / vehicle.k_T)  # NaN where a propeller would have to reverse
    n = jnp.stack([0.5 * (n_ps[0] + n_ps[1]), 0.5 * (n_ps[0] - n_ps[1])])
    nu = jnp.stack([u, v, r])
    residual = jnp.max(jnp.abs(catamaran_acceleration(vehicle, nu, n)))
    return Trim(speed, yaw_rate, nu, n), TrimDiagnostics(thrusts, residual)


def catamaran_trim(vehicle, speed: float, yaw_rate: float) -> Trim:
    """The catamaran's trim for V_c = speed [m/s] > 0 and r_c = yaw_rate [rad/s], both
    propellers forward. Raises InfeasibleTrimError (a ValueError) naming the limit broken."""
    speed_f, yaw_f, where = trim_arguments(speed, yaw_rate)
    t, diag = catamaran_trim_unchecked(vehicle, speed_f, yaw_f)
    thrusts = np.asarray(diag.thrusts)
    for side, thrust in zip(("port", "starboard"), thrusts):
        if not thrust >= 0.0:
            raise InfeasibleTrimError(
                f"{where}: needs the {side} propeller reversed (thrust {thrust:.1f} N < 0), "
                "i.e. |n_d| > n_c: the turn is too tight for this speed"
            )
    n_c, n_d = (float(x) for x in np.asarray(t.n))
    n_p, n_s = n_c + n_d, n_c - n_d
    eps = float(vehicle.eps)
    if max(n_p, n_s) > float(vehicle.n_max):
        raise InfeasibleTrimError(
            f"{where}: needs a propeller at {max(n_p, n_s):.2f} rad/s, above n_max = "
            f"{float(vehicle.n_max):g} rad/s"
        )
    lo, hi = float(vehicle.n_c_min) + eps, float(vehicle.n_c_max) - eps
    if not lo <= n_c <= hi:
        raise InfeasibleTrimError(
            f"{where}: needs n_c = {n_c:.2f} rad/s, outside the linear range of the intrinsic "
            f"saturation [n_c_min + eps, n_c_max − eps] = [{lo:g}, {hi:g}] rad/s"
        )
    d = min(n_c, float(vehicle.n_max) - n_c)
    if abs(n_d) > d - min(eps, d):
        raise InfeasibleTrimError(
            f"{where}: needs |n_d| = {abs(n_d):.2f} rad/s, outside the linear range of the "
            f"intrinsic saturation |n_d| ≤ min(n_c, n_max − n_c) − eps = {d - min(eps, d):.2f} "
            "rad/s"
        )
    check_converged(where, diag, speed_f)
    return t


def catamaran_project_trim(vehicle, trim: Trim, diagnostics: TrimDiagnostics, xp=jnp):
    """(n: (M, 2), feasible: (M,)) for batched trims: thrusts clipped at zero (no reversed
    propeller) and |n_d| kept inside the saturation's linear range
    max(min(n_c, n_max − n_c) − ε, 0). xp: the array namespace (jnp, or numpy offline)."""
    del trim
    thrusts = xp.asarray(diagnostics.thrusts)
    props = xp.sqrt(xp.maximum(thrusts, 0.0) / vehicle.k_T)
    n_c = 0.5 * (props[:, 0] + props[:, 1])
    n_d_raw = 0.5 * (props[:, 0] - props[:, 1])
    limit = xp.maximum(xp.minimum(n_c, vehicle.n_max - n_c) - vehicle.eps, 0.0)
    n_d = xp.clip(n_d_raw, -limit, limit)
    feasible = xp.all(thrusts >= 0.0, axis=1) & (xp.abs(n_d_raw) <= limit)
    return xp.stack([n_c, n_d], axis=1), feasible
