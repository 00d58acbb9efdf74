"""The catamaran's parameters: the `Vehicle` pytree, its validation, the built-in surrogates
of the DELFIMx, and its craft interface (`nmpc_jax.model.craft.Craft`), whose methods are backed
by its own modules: the equations (`nmpc_jax.model.catamaran.dynamics`), the intrinsic
saturation (`.saturation`) and the trims (`.trim`). Inputs are the propeller modes
[n_c, n_d]; the port and starboard propellers turn at n_p = n_c + n_d, n_s = n_c − n_d.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from types import MappingProxyType
from typing import NamedTuple

import jax.numpy as jnp

from nmpc_jax._util.checks import require
from nmpc_jax.model.catamaran.dynamics import (
    catamaran_acceleration,
    catamaran_acceleration_jacobians,
    catamaran_force_acceleration,
    propeller_modes,
    propeller_speeds,
)
from nmpc_jax.model.catamaran.saturation import (
    catamaran_saturate,
    catamaran_saturate_with_jacobian,
)
from nmpc_jax.model.catamaran.trim import (
    catamaran_project_trim,
    catamaran_trim,
    catamaran_trim_unchecked,
)


class Vehicle(NamedTuple):
    """Physical parameters of the 3-DOF catamaran. Every field is a pytree leaf (SI units).

    Changing a value never recompiles, and the model is differentiable in each of them.
    """

    m: float  # mass [kg]
    I_z: float  # yaw moment of inertia [kg m²]
    X_udot: float  # surge added mass [kg] (negative)
    Y_vdot: float  # sway added mass [kg] (negative)
    N_rdot: float  # yaw added inertia [kg m²] (negative)
    X_u: float  # linear surge damping [N s/m]
    X_uu: float  # quadratic surge damping [N s²/m²]
    Y_v: float  # linear sway damping [N s/m]
    Y_vv: float  # quadratic sway damping [N s²/m²]
    N_r: float  # linear yaw damping [N m s]
    N_rr: float  # quadratic yaw damping [N m s²]
    l: float  # half distance between the propellers [m]
    k_T: float  # thrust coefficient [N/(rad/s)²]
    n_max: float  # maximum propeller speed [rad/s]; each propeller in [0, n_max]
    n_c_min: float  # lower bound of the common mode [rad/s]
    n_c_max: float  # upper bound of the common mode [rad/s]
    eps: float  # smooth-saturation transition length [rad/s]

    @property
    def m11(self):
        return self.m - self.X_udot

    @property
    def m22(self):
        return self.m - self.Y_vdot

    @property
    def m33(self):
        return self.I_z - self.N_rdot

    # ---- the vehicle interface (`nmpc_jax.model.craft.Craft`): inputs are the modes [n_c, n_d]

    input_dim = 2
    input_names = ("n_c", "n_d")
    actuator_time_constant = 0.0  # the plant's `motor_time_constant` sets the lag
    # the hull length L [m] of spec §10 (DELFIMx, both versions): a class constant, not a field,
    # so that the fields, the vehicle config schema and the campaigns' fingerprints stay
    length = 3.5
    # what a perturbed plant scales (`perturb_vehicle`, the Monte Carlo campaign's draws, in
    # this order): the hydrodynamic coefficients and k_T; pessimistic signs: k_T weaker
    model_coefficients = (
        "X_udot", "Y_vdot", "N_rdot", "X_u", "X_uu", "Y_v", "Y_vv", "N_r", "N_rr", "k_T",
    )  # fmt: skip
    mismatch_signs = MappingProxyType({"k_T": -1.0})

    def acceleration(self, nu_r, n):
        """ν̇_r(ν_r, n̄): (3,) for the modes n̄ = [n_c, n_d] that turn."""
        return catamaran_acceleration(self, nu_r, n)

    def acceleration_jacobians(self, nu_r, n):
        return catamaran_acceleration_jacobians(self, nu_r, n)

    def force_acceleration(self, tau):
        """M3⁻¹τ for an external force τ = [X, Y, N] in {B} (a wave drift force)."""
        return catamaran_force_acceleration(self, tau)

    def saturate(self, n):
        return catamaran_saturate(self, n)

    def saturate_with_jacobian(self, n):
        return catamaran_saturate_with_jacobian(self, n)

    def actuator_speeds(self, n):
        """[n_c, n_d] → [n_p, n_s]."""
        return propeller_speeds(n)

    def actuator_inputs(self, speeds):
        """[n_p, n_s] → [n_c, n_d]."""
        return propeller_modes(speeds)

    def actuator_limits(self):
        """Each propeller in [0, n_max] (they do not reverse)."""
        return 0.0, self.n_max

    def trim_unchecked(self, speed, yaw_rate):
        return catamaran_trim_unchecked(self, speed, yaw_rate)

    def trim(self, speed, yaw_rate):
        return catamaran_trim(self, speed, yaw_rate)

    def project_trim(self, trim, diagnostics, xp=jnp):
        return catamaran_project_trim(self, trim, diagnostics, xp)

    def invalid_commands(self, commands):
        """(K,) bool: commands asking for a reversed propeller, |n_d| > n_c."""
        return jnp.abs(commands[:, 1]) > commands[:, 0]

    def validate(self) -> None:
        validate_vehicle(self)


# The spec's surrogate DELFIMx, version 2 (not identified data: see docs/vehicle.md). Version 2
# changed l (0.75 → 1.0 m) and N_r (−420 → −350 N m s): with version 1 the paper's §IV reference
# under the paper's current needs a reversed propeller on part of the full circle. The one copy
# of these numbers: experiments/config.py registers every entry of VEHICLES as an option of the
# Hydra `vehicle` group (`vehicle=delfimx`, `vehicle=delfimx_v1`).
_DELFIMX = dict(
    m=400.0,
    I_z=326.0,
    X_udot=-47.0,
    Y_vdot=-160.0,
    N_rdot=-163.0,
    X_u=-0.5,
    X_uu=-23.1,
    Y_v=-926.0,
    Y_vv=-900.0,
    N_r=-350.0,
    N_rr=-1200.0,
    l=1.0,
    k_T=4.6e-3,
    n_max=120.0,
    n_c_min=10.0,
    n_c_max=120.0,
    eps=1.2,
)
# Version 1 of the spec: the project's case of a reference the craft cannot fly.
_DELFIMX_V1 = {**_DELFIMX, "N_r": -420.0, "l": 0.75}

VEHICLES = {"delfimx": _DELFIMX, "delfimx_v1": _DELFIMX_V1}


def delfimx() -> Vehicle:
    """The documented surrogate of the DELFIMx catamaran, spec version 2 (§3): m11 = 447,
    m22 = 560, m33 = 489, l = 1.0 m, N_r = −350 N m s, top speed ≈ 2.38 m/s at n_c = n_max.
    Its trims (spec §5): (1 m/s, 0) → n = (50.648, 0); (1.5 m/s, −3 deg/s) → (75.641, −11.075);
    (1 m/s, +1.6 deg/s) → (49.867, 10.033)."""
    return Vehicle(**_DELFIMX)


def delfimx_v1() -> Vehicle:
    """Version 1 of the surrogate (l = 0.75 m, N_r = −420 N m s), kept as the case of a
    reference the craft cannot fly: under the paper's current, 289 of the 1666 samples of the
    paper's current-aware reference need a reversed propeller. Its turning trims:
    (1.5 m/s, −3 deg/s) → n = (74.138, −18.648); (1 m/s, +1.6 deg/s) → (47.994, 16.851)."""
    return Vehicle(**_DELFIMX_V1)


def vehicle_from_mapping(values: Mapping[str, float]) -> Vehicle:
    """Build and validate a Vehicle from a mapping of field names to numbers.

    Raises ValueError naming any unknown or missing field and any value out of range.
    """
    fields = Vehicle._fields
    unknown = sorted(set(values) - set(fields))
    if unknown:
        raise ValueError(f"vehicle: unknown field(s) {unknown}; allowed fields are {list(fields)}")
    missing = [f for f in fields if f not in values]
    if missing:
        raise ValueError(f"vehicle: missing field(s) {missing}")
    parsed = {}
    for name in fields:
        try:
            parsed[name] = float(values[name])
        except (TypeError, ValueError):
            raise ValueError(f"vehicle.{name}: expected a number, got {values[name]!r}") from None
        if not math.isfinite(parsed[name]):
            raise ValueError(f"vehicle.{name}: must be finite, got {parsed[name]}")
    vehicle = Vehicle(**parsed)
    validate_vehicle(vehicle)
    return vehicle


def validate_vehicle(v: Vehicle) -> None:
    """Check the physical ranges of a vehicle with concrete values; raise ValueError naming the
    first field out of range."""

    def need(cond: bool, field: str, rule: str, value: float) -> None:
        require(cond, f"vehicle.{field}", f"must be {rule}", value)

    need(v.m > 0, "m", "> 0", v.m)
    need(v.I_z > 0, "I_z", "> 0", v.I_z)
    need(v.m11 > 0, "X_udot", "< m (so that m11 = m − X_udot > 0)", v.X_udot)
    need(v.m22 > 0, "Y_vdot", "< m (so that m22 = m − Y_vdot > 0)", v.Y_vdot)
    need(v.m33 > 0, "N_rdot", "< I_z (so that m33 = I_z − N_rdot > 0)", v.N_rdot)
    for name in ("X_u", "X_uu", "Y_v", "Y_vv", "N_r", "N_rr"):
        need(getattr(v, name) <= 0, name, "≤ 0 (a damping coefficient)", getattr(v, name))
    need(v.l > 0, "l", "> 0", v.l)
    need(v.k_T > 0, "k_T", "> 0", v.k_T)
    need(v.n_max > 0, "n_max", "> 0", v.n_max)
    need(0 <= v.n_c_min < v.n_c_max, "n_c_min", f"in [0, n_c_max = {v.n_c_max})", v.n_c_min)
    need(v.n_c_max <= v.n_max, "n_c_max", f"≤ n_max = {v.n_max}", v.n_c_max)
    span = v.n_c_max - v.n_c_min
    need(0 < v.eps <= span / 2, "eps", f"in (0, (n_c_max − n_c_min)/2 = {span / 2}]", v.eps)


def load_vehicle(name: str) -> Vehicle:
    """A named vehicle from the built-in table (`delfimx`, `delfimx_v1`). Raises ValueError for
    other names."""
    if name not in VEHICLES:
        raise ValueError(
            f"vehicle.name: unknown vehicle {name!r}; known vehicles are {list(VEHICLES)}"
        )
    return Vehicle(**VEHICLES[name])


# the model's identifiable coefficients: the hydrodynamic ones and the thrust coefficient
MODEL_COEFFICIENTS = Vehicle.model_coefficients
