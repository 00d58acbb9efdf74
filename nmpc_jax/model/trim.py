"""Trimming trajectories (paper §II-A, spec §5), the pieces every craft's trim shares: the
`Trim` and its `TrimDiagnostics`, `InfeasibleTrimError`, the sideslip's Newton solve, and the
checked trim's argument and convergence checks.

For ξ = [V_c, r_c] a craft's trim solves ν̇_r = 0 with u² + v² = V_c² (u > 0): a scalar Newton
solve of its sway equation g(v) = 0 in v, from v = 0, with u(v) = sqrt(V_c² − v²)
(`solve_sideslip`); the surge and yaw equations then give the thrusts. The crafts' trims: the
catamaran's (`nmpc_jax.model.catamaran.trim`), the Otter's (`nmpc_jax.model.otter.trim`).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np


class InfeasibleTrimError(ValueError):
    """A requested trim cannot be flown by the vehicle within its actuator limits."""


class Trim(NamedTuple):
    """A trimming trajectory. speed V_c [m/s], yaw_rate r_c [rad/s], nu = [u, v, r]: (3,),
    n: (m,) the trim inputs (the catamaran's modes [n_c, n_d], the Otter's propeller speeds)."""

    speed: jax.Array
    yaw_rate: jax.Array
    nu: jax.Array
    n: jax.Array


class TrimDiagnostics(NamedTuple):
    thrusts: jax.Array  # (2,) [N]: the catamaran's [T_p, T_s], the Otter's [T_port, T_stbd]
    residual: jax.Array  # max |ν̇_r| at the trim, with the unsaturated inputs


def solve_sideslip(sway, speed, iterations: int):
    """v with sway(v) = 0: `iterations` Newton steps from v = 0 (forward-mode AD for the slope,
    a zero slope taken as 1), each iterate clipped to |v| ≤ 0.99 V; jittable, vectorisable
    (`lax.fori_loop`). sway: the craft's sway equation at u(v) = sqrt(V² − v²)."""

    def newton(_, v):
        g, dg = jax.jvp(sway, (v,), (jnp.ones_like(v),))
        step = g / jnp.where(dg == 0.0, 1.0, dg)
        return jnp.clip(v - step, -0.99 * speed, 0.99 * speed)

    return jax.lax.fori_loop(0, iterations, newton, jnp.zeros_like(speed))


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
