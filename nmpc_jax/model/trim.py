"""Trimming trajectories (paper §II-A, spec §5): lines and circles at constant speed.

For ξ = [V_c, r_c] the trim solves ν̇_r = 0 with u² + v² = V_c² (u > 0):

    sway:  g(v) = −m11 u(v) r_c + Y_v v + Y_vv |v| v = 0,   u(v) = sqrt(V_c² − v²)

(a scalar Newton solve in v from v = 0), then the surge and yaw equations give the thrusts

    T_p + T_s = −(m22 v r_c + X_u u + X_uu |u| u)
    T_p − T_s = −((m11 − m22) u v + N_r r_c + N_rr |r_c| r_c) / l

and both propellers forward (T_i ≥ 0) give n_i = sqrt(T_i / k_T), n_c = (n_p + n_s)/2,
n_d = (n_p − n_s)/2. A reversed propeller (|n_d| > n_c), a propeller above n_max, or a trim
input outside the linear range of the intrinsic saturation is infeasible: `trim` raises
`InfeasibleTrimError` naming the speed, the yaw rate and the limit broken.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from nmpc_jax.model.catamaran import Vehicle, body_acceleration

_NEWTON_ITERATIONS = 40


class InfeasibleTrimError(ValueError):
    """A requested trim cannot be flown by the vehicle within its actuator limits."""


class Trim(NamedTuple):
    """A trimming trajectory. speed V_c [m/s], yaw_rate r_c [rad/s], nu = [u, v, r]: (3,),
    n = [n_c, n_d]: (2,) the trim propeller modes [rad/s]."""

    speed: jax.Array
    yaw_rate: jax.Array
    nu: jax.Array
    n: jax.Array


class TrimDiagnostics(NamedTuple):
    thrusts: jax.Array  # [T_p, T_s]: (2,) [N]
    residual: jax.Array  # max |ν̇_r| at the trim, with the unsaturated modes


@jax.jit
def trim_unchecked(vehicle, speed, yaw_rate) -> tuple[Trim, TrimDiagnostics]:
    """The trim for ξ = [speed, yaw_rate], jittable and differentiable, without feasibility
    checks, for any craft (`nmpc_jax.model.craft.Craft.trim_unchecked`). The catamaran's: a reversed
    propeller shows as a negative thrust in the diagnostics and a NaN in n."""
    if not isinstance(vehicle, Vehicle):
        return vehicle.trim_unchecked(speed, yaw_rate)
    m11, m22 = vehicle.m11, vehicle.m22
    speed = jnp.asarray(speed)
    yaw_rate = jnp.asarray(yaw_rate, dtype=speed.dtype)

    def sway(v):
        u = jnp.sqrt(jnp.maximum(speed**2 - v**2, 0.0))
        return -m11 * u * yaw_rate + vehicle.Y_v * v + vehicle.Y_vv * jnp.abs(v) * v

    def newton(_, v):
        g, dg = jax.jvp(sway, (v,), (jnp.ones_like(v),))
        step = g / jnp.where(dg == 0.0, 1.0, dg)
        return jnp.clip(v - step, -0.99 * speed, 0.99 * speed)

    v = jax.lax.fori_loop(0, _NEWTON_ITERATIONS, newton, jnp.zeros_like(speed))
    u = jnp.sqrt(speed**2 - v**2)
    r = yaw_rate
    t_sum = -(m22 * v * r + vehicle.X_u * u + vehicle.X_uu * jnp.abs(u) * u)
    t_diff = -((m11 - m22) * u * v + vehicle.N_r * r + vehicle.N_rr * jnp.abs(r) * r) / vehicle.l
    thrusts = jnp.stack([0.5 * (t_sum + t_diff), 0.5 * (t_sum - t_diff)])
    n_ps = jnp.sqrt(thrusts / vehicle.k_T)  # NaN where a propeller would have to reverse
    n = jnp.stack([0.5 * (n_ps[0] + n_ps[1]), 0.5 * (n_ps[0] - n_ps[1])])
    nu = jnp.stack([u, v, r])
    residual = jnp.max(jnp.abs(body_acceleration(vehicle, nu, n)))
    return Trim(speed, yaw_rate, nu, n), TrimDiagnostics(thrusts, residual)


def trim_arguments(speed, yaw_rate) -> tuple[float, float, str]:
    """(V, r, where) as floats and the "trim(speed=…, yaw_rate=…)" prefix of every message;
    raises InfeasibleTrimError unless V is finite and > 0 and r finite. Shared by the crafts'
    checked trims."""
    speed_f, yaw_f = float(speed), float(yaw_rate)
    where = f"trim(speed={speed_f:g} m/s, yaw_rate={math.degrees(yaw_f):g} deg/s)"
    if not (math.isfinite(speed_f) and speed_f > 0.0):
        raise InfeasibleTrimError(f"{where}: speed must be a finite number > 0 m/s")
    if not math.isfinite(yaw_f):
        raise InfeasibleTrimError(f"{where}: yaw_rate must be finite")
    return speed_f, yaw_f, where


def check_converged(where: str, diagnostics: TrimDiagnostics, speed: float) -> None:
    """InfeasibleTrimError unless the trim equations' residual is below √eps · max(1, V)."""
    residual = np.asarray(diagnostics.residual)
    tol = float(np.sqrt(np.finfo(residual.dtype).eps))
    if not float(residual) < tol * max(1.0, speed):
        raise InfeasibleTrimError(
            f"{where}: the trim equations did not converge (residual {float(residual):.2e})"
        )


def trim(vehicle, speed: float, yaw_rate: float) -> Trim:
    """The trim for V_c = speed [m/s] > 0 and r_c = yaw_rate [rad/s] of any craft (its
    `trim` method); the catamaran's with both propellers forward. Raises InfeasibleTrimError
    (a ValueError) naming the limit broken."""
    if not isinstance(vehicle, Vehicle):
        return vehicle.trim(speed, yaw_rate)
    speed_f, yaw_f, where = trim_arguments(speed, yaw_rate)
    t, diag = trim_unchecked(vehicle, speed_f, yaw_f)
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
