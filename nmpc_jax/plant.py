"""The plant simulator: the catamaran under a constant current, its actuators and sensors.

Plant state s = [x, y, ψ, u, v, r, n_p, n_s]: (8,): the pose, the velocity relative to the
water, and the speeds the two propellers actually turn at. Over one sample time T_s the
commanded modes n = [n_c, n_d] are held; the actuators clip each propeller to [0, n_max]
(n_p = n_c + n_d, n_s = n_c − n_d) and, with a motor time constant τ > 0, follow the clipped
command through a first-order lag ṅ_i = (n_i,cmd − n_i)/τ (with τ = 0 they follow at once).
The motion is integrated by RK4 with `substeps` sub-steps, through the same vector field as
the predictor (`vehicle.plant_vector_field`); the plant's vehicle may differ from the
predictor's (model mismatch). Measurements add Gaussian noise with an explicit key.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp

from nmpc_jax.integrators import rk4
from nmpc_jax.pytree import frozen_pytree, static
from nmpc_jax.vehicle import Vehicle, plant_vector_field, propeller_modes, propeller_speeds

PLANT_STATE_DIM = 8


@frozen_pytree
@dataclasses.dataclass(frozen=True)
class Plant:
    """vehicle: the true craft; current ν_f: (3,); motor_time_constant τ ≥ 0 [s];
    pose_noise: (3,) std of x, y [m], ψ [rad]; velocity_noise: (3,) std of u, v [m/s], r [rad/s];
    substeps (static): RK4 sub-steps per sample."""

    vehicle: Vehicle
    current: jax.Array = dataclasses.field(default_factory=lambda: jnp.zeros(3))
    motor_time_constant: float = 0.0
    pose_noise: jax.Array = dataclasses.field(default_factory=lambda: jnp.zeros(3))
    velocity_noise: jax.Array = dataclasses.field(default_factory=lambda: jnp.zeros(3))
    substeps: int = static(4)

    def __post_init__(self):
        if (
            isinstance(self.substeps, bool)
            or not isinstance(self.substeps, int)
            or self.substeps < 1
        ):
            raise ValueError(f"plant.substeps: must be an integer ≥ 1, got {self.substeps!r}")
        leaves = jax.tree_util.tree_leaves(
            (self.current, self.motor_time_constant, self.pose_noise, self.velocity_noise)
        )
        if any(isinstance(leaf, jax.core.Tracer) for leaf in leaves):
            return
        for name in ("current", "pose_noise", "velocity_noise"):
            value = jnp.asarray(getattr(self, name))
            if value.shape != (3,) or not bool(jnp.all(jnp.isfinite(value))):
                raise ValueError(f"plant.{name}: expected a finite (3,) vector, got {value}")
            if name != "current" and bool(jnp.any(value < 0)):
                raise ValueError(f"plant.{name}: standard deviations must be ≥ 0, got {value}")
            object.__setattr__(self, name, value)
        tau = float(self.motor_time_constant)
        if not tau >= 0.0:
            raise ValueError(f"plant.motor_time_constant: must be ≥ 0 s, got {tau}")


class PlantStep(NamedTuple):
    state: jax.Array  # (8,) plant state at the end of the sample
    applied: jax.Array  # (2,) modes the propellers turned at on average over the sample


def initial_state(plant: Plant, eta0, nu0, n0):
    """s_0: (8,) from the pose η0: (3,), velocity ν0: (3,) and the propellers' modes n0: (2,)."""
    props = jnp.clip(propeller_speeds(jnp.asarray(n0)), 0.0, plant.vehicle.n_max)
    return jnp.concatenate([jnp.asarray(eta0), jnp.asarray(nu0), props])


def actuator_command(plant: Plant, n):
    """The propeller speeds [n_p, n_s] the actuators are asked for: clip(n_c ± n_d, 0, n_max)."""
    return jnp.clip(propeller_speeds(n), 0.0, plant.vehicle.n_max)


def plant_step(plant: Plant, state, n, sample_time) -> PlantStep:
    """Advance the plant by one sample time with the commanded modes n: (2,) held."""
    target = actuator_command(plant, n)
    tau = plant.motor_time_constant
    lagged = tau > 0.0
    safe_tau = jnp.where(lagged, tau, 1.0)

    def field(s, props_cmd):
        props = jnp.where(lagged, s[6:], props_cmd)
        motion = plant_vector_field(plant.vehicle, s[:6], propeller_modes(props), plant.current)
        props_dot = jnp.where(lagged, (props_cmd - s[6:]) / safe_tau, 0.0)
        return jnp.concatenate([motion, props_dot])

    start = jnp.concatenate([state[:6], jnp.where(lagged, state[6:], target)])
    end = rk4(field, sample_time, plant.substeps)(start, target)
    end = end.at[6:].set(jnp.where(lagged, end[6:], target))
    applied = propeller_modes(0.5 * (start[6:] + end[6:]))
    return PlantStep(end, applied)


def measure(plant: Plant, state, key):
    """y = [η, ν_r] + noise: (6,), with independent Gaussian noise of the configured stds."""
    std = jnp.concatenate([plant.pose_noise, plant.velocity_noise]).astype(state.dtype)
    return state[:6] + std * jax.random.normal(key, (6,), dtype=state.dtype)
