"""The plant simulator: a craft under a constant current, its actuators and sensors.

Plant state s = [x, y, ψ, u, v, r, a_1, a_2]: (8,): the pose, the velocity relative to the
water, and the speeds the two actuators actually turn at (`craft.actuator_speeds`: the
catamaran's n_p = n_c + n_d, n_s = n_c − n_d; the Otter's n_port, n_stbd). Over one sample time
T_s the commanded inputs n are held; the actuators clip each speed to the craft's
`actuator_limits` (catamaran [0, n_max], Otter [n_min, n_max]) and, with a motor time constant
τ > 0, follow the clipped command through a first-order lag ȧ_i = (a_i,cmd − a_i)/τ (with τ = 0
they follow at once). τ defaults to the craft's own `actuator_time_constant` (catamaran 0, the
Otter's T_n = 0.1 s).
The motion is integrated by RK4 with `substeps` sub-steps, through the same vector field as
the predictor (`nmpc_jax.model.vector_field`); the plant's vehicle may differ from the
predictor's (model mismatch). Measurements add Gaussian noise with an explicit key.

Waves (spec §10, optional: `waves` a realisation `nmpc_jax.model.waves.WaveComponents`, drawn
by `nmpc_jax.wave_components(sea_state, key)` with the run's own key; None, the default, is
the plant without waves, the same program as before they existed). The state s stays the LF
motion: the second-order drift force τ_d(t, η) (`wave_drift`, in {B}) is added to the craft's
forces, ν̇_r += M⁻¹τ_d (`force_acceleration`), integrated with the time t as one more RK4 state
(ṫ = 1) from the sample's start t_k = k T_s; the first-order WF motion (η_w, η̇_w)
(`wave_motion` at the LF pose and its rate over ground η̇ = J(ψ)ν_r + ν_f) is what the sensors
add (`wave_pose`, `nmpc_jax.sim.sample`) and never feeds back.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from nmpc_jax._util.checks import is_concrete, is_int, is_real, is_vector, require, shown
from nmpc_jax._util.pytree import frozen_pytree, static
from nmpc_jax.model import craft as _craft
from nmpc_jax.model.integrators import rk4
from nmpc_jax.model.vector_field import plant_vector_field, pose_rate
from nmpc_jax.model.waves import WaveComponents, wave_drift, wave_motion

PLANT_STATE_DIM = 8


@frozen_pytree
@dataclasses.dataclass(frozen=True)
class Plant:
    """vehicle: the true craft (`nmpc_jax.model.craft.Craft`); current ν_f: (3,);
    motor_time_constant τ ≥ 0 [s] (None: the craft's `actuator_time_constant`);
    pose_noise: (3,) std of x, y [m], ψ [rad]; velocity_noise: (3,) std of u, v [m/s], r [rad/s];
    substeps (static): RK4 sub-steps per sample; waves: None (no waves) or a realisation
    `WaveComponents` (module docstring; the craft then needs `length` and
    `force_acceleration`, `nmpc_jax.model.craft`)."""

    vehicle: _craft.Craft
    current: jax.Array = dataclasses.field(default_factory=lambda: jnp.zeros(3))
    motor_time_constant: float | None = None
    pose_noise: jax.Array = dataclasses.field(default_factory=lambda: jnp.zeros(3))
    velocity_noise: jax.Array = dataclasses.field(default_factory=lambda: jnp.zeros(3))
    substeps: int = static(4)
    waves: WaveComponents | None = None

    def __post_init__(self):
        ok = is_int(self.substeps) and self.substeps >= 1
        require(ok, "plant.substeps", "must be an integer ≥ 1", self.substeps)
        if not _craft.is_craft(self.vehicle):
            raise ValueError(
                "plant.vehicle: expected a craft (nmpc_jax.model.craft.Craft), got "
                f"{type(self.vehicle)}"
            )
        if self.waves is not None:
            ok = isinstance(self.waves, WaveComponents)
            require(ok, "plant.waves", "must be None or nmpc_jax.model.waves.WaveComponents",
                    type(self.waves).__name__)  # fmt: skip
            _craft.hull_length(self.vehicle)  # ValueError for a craft without the interface
        if self.motor_time_constant is None:
            object.__setattr__(self, "motor_time_constant", self.vehicle.actuator_time_constant)
        values = (self.current, self.motor_time_constant, self.pose_noise, self.velocity_noise)
        if is_concrete(self.vehicle):
            self.vehicle.validate()
        if not is_concrete(values):
            return
        for name in ("current", "pose_noise", "velocity_noise"):
            value = getattr(self, name)
            require(is_vector(value, 3), f"plant.{name}", "must be 3 finite numbers", shown(value))
            if name != "current":
                ok = bool(np.all(np.asarray(value) >= 0))
                require(ok, f"plant.{name}", "standard deviations must be ≥ 0", shown(value))
            object.__setattr__(self, name, jnp.asarray(value))
        tau = self.motor_time_constant
        ok = is_real(tau) and float(tau) >= 0.0
        require(ok, "plant.motor_time_constant", "must be a finite number ≥ 0 s", shown(tau))


class PlantStep(NamedTuple):
    state: jax.Array  # (8,) plant state at the end of the sample
    applied: jax.Array  # (2,) the inputs (catamaran: modes) the actuators gave on average


def initial_state(plant: Plant, eta0, nu0, n0):
    """s_0: (8,) from the pose η0: (3,), velocity ν0: (3,) and the craft's inputs n0: (2,);
    ValueError naming `eta0` or `nu0` unless it is 3 finite numbers (when concrete)."""
    for key, value in (("eta0", eta0), ("nu0", nu0)):
        ok = not is_concrete(value) or is_vector(value, 3)
        require(ok, key, "must be 3 finite numbers", shown(value))
    props = _craft.actuator_command(plant.vehicle, jnp.asarray(n0))
    return jnp.concatenate([jnp.asarray(eta0), jnp.asarray(nu0), props])


def _sample_start(plant: Plant, time):
    """t_k [s], required in waves (the phases depend on it; unused without them)."""
    if plant.waves is not None and time is None:
        raise ValueError("time: a plant in waves needs the sample's time t_k = k T_s, got None")
    return time


def plant_step(plant: Plant, state, n, sample_time, time=None) -> PlantStep:
    """Advance the plant by one sample time with the commanded inputs n: (2,) held, from the
    time t_k = `time` [s] (needed in waves only; module docstring)."""
    time = _sample_start(plant, time)
    target = _craft.actuator_command(plant.vehicle, n)
    tau = plant.motor_time_constant
    lagged = tau > 0.0
    safe_tau = jnp.where(lagged, tau, 1.0)

    def field(s, props_cmd):
        props = jnp.where(lagged, s[6:], props_cmd)
        inputs = _craft.actuator_inputs(plant.vehicle, props)
        motion = plant_vector_field(plant.vehicle, s[:6], inputs, plant.current)
        props_dot = jnp.where(lagged, (props_cmd - s[6:]) / safe_tau, 0.0)
        return jnp.concatenate([motion, props_dot])

    def field_in_waves(q, props_cmd):  # q = [s, t]: the time is integrated too, ṫ = 1
        s, t = q[:-1], q[-1:]
        drift = wave_drift(plant.waves, t[0], s[:3], plant.vehicle)
        push = _craft.force_acceleration(plant.vehicle, drift).astype(s.dtype)
        return jnp.concatenate([field(s, props_cmd).at[3:6].add(push), jnp.ones_like(t)])

    start = jnp.concatenate([state[:6], jnp.where(lagged, state[6:], target)])
    if plant.waves is None:
        end = rk4(field, sample_time, plant.substeps)(start, target)
    else:
        t0 = jnp.asarray(time, start.dtype)[None]
        end = rk4(field_in_waves, sample_time, plant.substeps)(
            jnp.concatenate([start, t0]), target
        )[:-1]
    end = end.at[6:].set(jnp.where(lagged, end[6:], target))
    applied = _craft.actuator_inputs(plant.vehicle, 0.5 * (start[6:] + end[6:]))
    return PlantStep(end, applied)


def measure(plant: Plant, state, key):
    """y = [η, ν_r] + noise: (6,) of the LF state, with independent Gaussian noise of the
    configured stds (in waves the sample step adds the WF motion, `wave_pose`)."""
    std = jnp.concatenate([plant.pose_noise, plant.velocity_noise]).astype(state.dtype)
    return state[:6] + std * jax.random.normal(key, (6,), dtype=state.dtype)


def wave_pose(plant: Plant, state, time):
    """(η_w, η̇_w): ((3,), (3,)) the WF motion at time t [s] of the plant state s: (≥ 6,) (its LF
    pose and pose rate over ground J(ψ)ν_r + ν_f); zeros without waves."""
    if plant.waves is None:
        zero = jnp.zeros(3, state.dtype)
        return zero, zero
    rate = pose_rate(state[:6], plant.current.astype(state.dtype))
    eta_w, eta_w_dot = wave_motion(plant.waves, time, state[:3], rate, plant.vehicle)
    return eta_w.astype(state.dtype), eta_w_dot.astype(state.dtype)
