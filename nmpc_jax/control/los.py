"""The classical baseline of marine path following: line-of-sight guidance with heading and
speed autopilots (Fossen, "Handbook of Marine Craft Hydrodynamics and Motion Control", 2nd
ed., §12.4; Fossen, "An adaptive line-of-sight (ALOS) guidance law for path following of
aircraft and marine craft", IEEE TCST 2023).

At sample k, from the measurement y = [η, ν_r] and the run's `PathTask`:

1. Progress: s*_k, the nearest point of the path within [s*_{k−1} − 5 m, s*_{k−1} + 20 m]
   (spec §11's rule, `nmpc_jax.progress_step`), with the path's course χ = χ(s*), curvature
   κ = κ(s*) and the cross-track error y_e = [−sin χ, cos χ] (p − p(s*)) (> 0 to starboard).
2. Guidance (`mode`):
   - "alos": ψ_d = χ − β̂ − atan(y_e / Δ), with the crab-angle estimate
     β̂_{k+1} = β̂_k + T_s γ Δ y_e / √(Δ² + y_e²)  (Fossen 2023: β̂ absorbs the sideslip and the
     crab against an unknown current, so that y_e → 0 on a straight line);
   - "ilos": ψ_d = χ − atan((y_e + σ y_int) / Δ), with
     y_int,k+1 = y_int,k + T_s Δ y_e / (Δ² + (y_e + σ y_int)²)  (integral LOS).
   Δ: the lookahead distance [m]; γ: the adaptation gain [1/(m s)]; σ: the ILOS gain.
3. Autopilots through the craft interface (any craft): the feedforward is the craft's trim at
   the path's speed V(s*) (or `speed`) and the yaw rate r_d = κ V; the feedback asks for the
   accelerations
       u̇* = k_u (V − u),   ṙ* = ω² wrap(ψ_d − ψ) + 2 ζ ω (r_d − r)
   (a critically damped heading loop of natural frequency ω for ζ = 1), mapped to the inputs
   by the craft's input Jacobian at the trim, Δn = (∂[u̇, ṙ]/∂n)⁻¹ [u̇*, ṙ*]
   (`nmpc_jax.model.craft.acceleration_jacobians`). The command n_ff + Δn is sent as n̄(·),
   the craft's intrinsic saturation (valid commands, as the NMPC's).

`ControlOutput.target` reports the guidance's target: the pose [p(s*), ψ_d] at sample k and
[p(s* + T_s V), ψ_d] at k + 1, the trim inputs, s* and s* + T_s V. A non-finite measurement
sends the trim (`Fallback.TRIM`) and leaves the estimates where they were.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp

from nmpc_jax._util.checks import is_concrete, is_number, require
from nmpc_jax._util.pytree import frozen_pytree, static
from nmpc_jax.control.controller import ControlOutput, Fallback, Target
from nmpc_jax.model.craft import acceleration_jacobians, saturate, trim_unchecked
from nmpc_jax.ocp.error_model import wrap_angle
from nmpc_jax.ocp.path import progress_step
from nmpc_jax.ocp.path_task import PathTask

LOS_MODES = ("alos", "ilos")


class LOSState(NamedTuple):
    """progress: () s*_{k−1} [m]; estimate: () β̂ [rad] ("alos") or y_int [m] ("ilos");
    previous: (m,) the command sent at the last step."""

    progress: jax.Array
    estimate: jax.Array
    previous: jax.Array


@frozen_pytree
@dataclasses.dataclass(frozen=True)
class LOSGuidance:
    """ALOS/ILOS guidance with heading and speed autopilots (module docstring).

    vehicle: the craft the autopilots act on (its trims and input Jacobian); sample_time T_s
    [s] > 0; lookahead Δ [m] > 0; adaptation γ [1/(m s)] ≥ 0 ("alos"); integral_gain σ ≥ 0
    ("ilos"); heading_frequency ω [rad/s] > 0; heading_damping ζ > 0; speed_gain k_u [1/s]
    > 0; speed: the speed assignment V [m/s] > 0, or None for the path's sections' speeds;
    mode: "alos" | "ilos" (static)."""

    vehicle: object
    sample_time: float = 0.2
    lookahead: float = 8.0
    adaptation: float = 0.005
    integral_gain: float = 0.5
    heading_frequency: float = 0.5
    heading_damping: float = 1.0
    speed_gain: float = 0.1
    speed: float | None = None
    mode: str = static("alos")

    follows_path = True  # the closed loops hand it a `PathTask` (`closed_loop.check_task`)

    def __post_init__(self):
        require(self.mode in LOS_MODES, "controller.mode", f"unknown option, allowed: "
                f"{list(LOS_MODES)}", self.mode)  # fmt: skip
        numbers = dict(sample_time=(self.sample_time, False), lookahead=(self.lookahead, False),
                       adaptation=(self.adaptation, True), integral_gain=(self.integral_gain, True),
                       heading_frequency=(self.heading_frequency, False),
                       heading_damping=(self.heading_damping, False),
                       speed_gain=(self.speed_gain, False))  # fmt: skip
        for key, (value, zero) in numbers.items():
            if not is_concrete(value):
                continue
            ok = is_number(value) and (value >= 0 if zero else value > 0)
            require(ok, f"controller.{key}", "must be a finite number " + ("≥ 0" if zero else
                    "> 0"), value)  # fmt: skip
        if self.speed is not None and is_concrete(self.speed):
            ok = is_number(self.speed) and self.speed > 0
            require(ok, "controller.speed", "must be a finite number > 0 m/s or None", self.speed)

    def init(self, task: PathTask, previous=None) -> LOSState:
        """s* = 0, β̂ = y_int = 0; `previous` (default: the task's start input)."""
        dtype = task.time.dtype
        previous = task.start_input if previous is None else jnp.asarray(previous)
        zero = jnp.zeros((), dtype)
        return LOSState(zero, zero, previous)

    def _speed(self, path, s):
        return path.speed(s) if self.speed is None else jnp.asarray(self.speed, s.dtype)

    def step(self, state: LOSState, y, task: PathTask, k, active=True):
        """One step (module docstring): (new state, ControlOutput)."""
        del k
        path, ts = task.path, self.sample_time
        y = jnp.asarray(y)
        finite = jnp.all(jnp.isfinite(y))
        y = jnp.where(finite, y, jnp.zeros_like(y))
        s = progress_step(path, state.progress, y[:2])
        point = path.point(s)
        chi, kappa = point.course, point.curvature
        d = y[:2] - point.position
        ye = -jnp.sin(chi) * d[0] + jnp.cos(chi) * d[1]
        delta = jnp.asarray(self.lookahead, y.dtype)
        if self.mode == "alos":
            psi_d = chi - state.estimate - jnp.arctan(ye / delta)
            rate = self.adaptation * delta * ye / jnp.sqrt(delta**2 + ye**2)
        else:
            lead = ye + self.integral_gain * state.estimate
            psi_d = chi - jnp.arctan(lead / delta)
            rate = delta * ye / (delta**2 + lead**2)
        estimate = state.estimate + ts * rate
        speed = self._speed(path, s)
        r_d = kappa * speed
        trim, _ = trim_unchecked(self.vehicle, speed, r_d)
        n_ff = jnp.asarray(trim.n, y.dtype)
        _, dn = acceleration_jacobians(self.vehicle, jnp.asarray(trim.nu, y.dtype), n_ff)
        B = dn[jnp.array([0, 2])]  # ∂[u̇, ṙ]/∂n: (2, m), m = 2
        omega, zeta = self.heading_frequency, self.heading_damping
        demand = jnp.stack([
            self.speed_gain * (speed - y[3]),
            omega**2 * wrap_angle(psi_d - y[2]) + 2 * zeta * omega * (r_d - y[5]),
        ])  # fmt: skip
        n = n_ff + jnp.linalg.solve(B, demand)
        ok = finite & jnp.all(jnp.isfinite(n))
        decided = jnp.where(ok, n, n_ff)
        keep = ~(jnp.asarray(active, bool) & ok)
        new = LOSState(
            jnp.where(finite, s, state.progress),
            jnp.where(keep, state.estimate, estimate),
            jnp.where(jnp.asarray(active, bool), decided, state.previous),
        )
        ahead = s + ts * speed
        there = path.point(ahead)
        eta = jnp.stack([jnp.concatenate([point.position, psi_d[None]]),
                         jnp.concatenate([there.position, psi_d[None]])])  # fmt: skip
        target = Target(eta, jnp.stack([n_ff, n_ff]), jnp.stack([s, ahead]), jnp.ones((), bool))
        zero = jnp.zeros((), jnp.int32)
        out = ControlOutput(
            command=saturate(self.vehicle, decided),
            decided=decided,
            iterations=zero,
            result=zero,
            evaluations=zero,
            cost=jnp.zeros((), y.dtype),
            fallback=jnp.where(ok, Fallback.NONE, Fallback.TRIM).astype(jnp.int32),
            abort=zero,
            target=target,
        )
        return new, out
