"""The window of a path-following problem: each stage's trim for the path at the planned
progress and speed, through the water with the estimated current.

At stage i the plan puts the virtual target at the arc length s̄_i with the speed v̄_i (the
controller's choice, e.g. its previous plan shifted by one stage). The path there has the
course χ_i = χ(s̄_i) and the curvature κ_i = κ(s̄_i), so the target moves over ground with

    g_i = v̄_i [cos χ_i, sin χ_i],   ġ_i = κ_i v̄_i S g_i,   S = [[0, −1], [1, 0]],

and for a current estimate V̂_f the craft must fly, through the water (`water_trims`),

    w_i = g_i − V̂_f,   V_i = ‖w_i‖,   χ̇_i = (w_i × ġ_i) / ‖w_i‖²,

the trim ξ_i = [V_i, χ̇_i] (`trim_unchecked`, vectorised over the stages), with the heading
ψ_i = atan2(w_i) − β_i (β_i = atan2(v_i, u_i) the trim's sideslip) and, where the trim cannot
be flown, its input projected by the craft's `project_trim` (flagged infeasible). This is,
stage for stage, the rule of the tracking problem's online current-aware trims
(`nmpc_jax.estimation.online_reference.current_aware_stages`, which starts from a ground
reference instead of a path). The window stores the crab δ_i = wrap(χ_i − ψ_i), so that the
problem's reference heading at its own s is ψ_c(s) = χ(s) − δ_i, the speed assignment V_i of
the problem (the sections' speeds `Path.speed(s̄_i)` or its one speed) and V̂_f.

A target planned at (or below) standstill gets the trims of STANDSTILL = 1 cm/s along the
path: the trim at rest is not defined (its sideslip solve divides by zero) and a zero ground
velocity has no direction, while at 1 cm/s the trim is nearly the rest's (the catamaran's
n_c = 0.89 rad/s) and its heading is the path's course (crabbed against the current, if any).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from nmpc_jax.model.craft import project_trim, trim_unchecked
from nmpc_jax.ocp.error_model import wrap_angle
from nmpc_jax.ocp.path_model import PathStages

STANDSTILL = 0.01  # [m/s]: the slowest plan speed the trims are taken at (module docstring)


class WaterTrims(NamedTuple):
    """Trims through the water of M stages: nu: (M, 3) trim velocity; n: (M, 2) the
    (projected) trim input; heading: (M,) ψ = atan2(w) − β [rad] in (−π − β, π − β];
    feasible: (M,) bool, False where the trim was projected."""

    nu: jax.Array
    n: jax.Array
    heading: jax.Array
    feasible: jax.Array


def water_trims(vehicle, ground_velocity, ground_acceleration, current) -> WaterTrims:
    """The trims through the water (module docstring) for the velocity over ground
    ground_velocity: (M, 2) [m/s], its rate ground_acceleration: (M, 2) [m/s²] and the current
    current: (2,) [m/s] in {I}."""
    g = jnp.asarray(ground_velocity)
    w = g - jnp.asarray(current, g.dtype)[:2]
    w_dot = jnp.asarray(ground_acceleration, g.dtype)
    speed = jnp.hypot(w[:, 0], w[:, 1])
    moving = speed > 0
    square = jnp.where(moving, speed**2, jnp.ones_like(speed))
    rate = (w[:, 0] * w_dot[:, 1] - w[:, 1] * w_dot[:, 0]) / square
    trims, diag = jax.vmap(lambda V, r: trim_unchecked(vehicle, V, r))(speed, rate)
    n, feasible = project_trim(vehicle, trims, diag)
    beta = jnp.arctan2(trims.nu[:, 1], trims.nu[:, 0])
    heading = jnp.arctan2(w[:, 1], w[:, 0]) - beta
    return WaterTrims(nu=trims.nu, n=n, heading=heading, feasible=feasible)


def path_window(prob, progress, speed, current=None):
    """(PathStages, feasible: (N + 1,) bool) for a `PathFollowingProblem` (its craft, path
    and speed assignment): the trims at the planned progress progress: (N + 1,) [m] and speed
    speed: (N + 1,) or () [m/s] (taken at STANDSTILL where slower) under the current estimate
    current: (2,) or (3,) [m/s] (None: no current). Pure JAX: jittable, vmappable,
    differentiable in the plan and the current (away from the projection's kinks)."""
    path = prob.path
    progress = jnp.asarray(progress, path.offsets.dtype)
    dtype = progress.dtype
    speed = jnp.broadcast_to(jnp.asarray(speed, dtype), progress.shape)
    speed = jnp.maximum(speed, STANDSTILL)
    vf = jnp.zeros(2, dtype) if current is None else jnp.asarray(current, dtype)[:2]
    points = jax.vmap(path.point)(progress)
    tangent = jnp.stack([jnp.cos(points.course), jnp.sin(points.course)], axis=1)
    ground = speed[:, None] * tangent
    turning = (points.curvature * speed)[:, None]
    ground_rate = turning * jnp.stack([-ground[:, 1], ground[:, 0]], axis=1)
    trims = water_trims(prob.vehicle, ground, ground_rate, vf)
    assigned = assigned_speed(prob, progress)
    stages = PathStages(
        nu=trims.nu,
        n=trims.n,
        progress=progress,
        speed=assigned,
        crab=wrap_angle(points.course - trims.heading),
        current=jnp.broadcast_to(vf, (progress.shape[0], 2)),
    )
    return stages, trims.feasible


def assigned_speed(prob, progress):
    """The speed assignment V [m/s] of a `PathFollowingProblem` at the arc lengths progress:
    (M,) [m]: its one `assigned_speed`, or the path's section speeds (`Path.speed`)."""
    progress = jnp.asarray(progress)
    if prob.assigned_speed is None:
        return jax.vmap(prob.path.speed)(progress)
    return jnp.broadcast_to(jnp.asarray(prob.assigned_speed, progress.dtype), progress.shape)
