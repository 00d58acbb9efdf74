"""The vehicle interface: what a craft provides to the error model, the solvers, the plant and
the experiments.

A craft is a parameter pytree (a NamedTuple or a `frozen_pytree` dataclass: its numbers are
leaves, so changing one never recompiles and the model is differentiable in it) with these
methods. The library calls them only through this module and the public dispatchers
(`nmpc_jax.body_acceleration`, `saturate`, `trim`, …), never through a craft's fields.

    acceleration(ν_r, n̄) -> ν̇_r: (3,)   the relative-velocity form: η̇ = J(ψ) ν_r + ν_f,
                                        ν̇_r a function of ν_r: (3,) and the inputs n̄: (m,)
                                        that actually act (the current enters only through η̇)
    saturate(n) -> n̄: (m,)              its intrinsic smooth saturation (C¹, identity inside
                                        the linear range); the NMPC sends n̄(n)
    actuator_speeds(n) -> (m,)          inputs → the speeds each actuator is asked for
    actuator_inputs(speeds) -> (m,)     the inverse map
    actuator_limits() -> (lo, hi)       per-actuator bounds the plant clips to
    actuator_time_constant              first-order actuator lag [s] of the craft (0: none)
    trim_unchecked(V, r) -> (Trim, TrimDiagnostics)   jittable, vectorisable, no checks
    trim(V, r) -> Trim                  raises `InfeasibleTrimError` naming the limit broken
    project_trim(trim, diagnostics, xp=jnp) -> (n, feasible)  the trim input projected onto
                                        what the craft can fly (current-aware quasi-trims),
                                        batched; xp the array namespace (numpy offline)
    invalid_commands(commands: (K, m)) -> (K,) bool   commands the actuators cannot obey
    validate()                          ValueError naming a field out of range (concrete values)
    input_dim: int, input_names: tuple[str, ...]

Optional, hand-derived (AD supplies them where a craft has none, `jax.jacfwd`):

    acceleration_jacobians(ν_r, n̄) -> (∂ν̇_r/∂ν_r: (3, 3), ∂ν̇_r/∂n̄: (3, m))
    saturate_with_jacobian(n) -> (n̄: (m,), ∂n̄/∂n: (m, m))

Optional, for model mismatch and identification (`perturb_vehicle`, `scale_coefficients`,
experiments/monte_carlo.py, nmpc_jax.learning.identification):

    model_coefficients: tuple[str, ...]  the fields a plant may perturb (a model's uncertain
                                        coefficients), in a fixed order (the Monte Carlo
                                        campaign draws one factor per entry, in this order)
    mismatch_signs: Mapping[str, float]  the pessimistic direction of each (±1) where it is not
                                        +1 (`perturb_vehicle`'s default signs)

A craft without `model_coefficients` runs everything else; a perturbed plant of it is refused
with a ValueError. The catamaran's: the nine hydrodynamic coefficients and k_T; the Otter's:
added masses, damping, C_d, k_pos, k_neg (`nmpc_jax.model.otter`).

The adjoint sweep keeps its structure either way (it only needs the stage Jacobians). The
error model's delay state has the craft's m entries; today every consumer assumes m = 2
(`TrackingProblem` checks it). Implementations: `nmpc_jax.Vehicle` (the catamaran, inputs
[n_c, n_d]) and `nmpc_jax.Otter` (inputs [n_port, n_stbd]). docs/extending.md, "Bring your
own craft", has a minimal one.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Protocol, runtime_checkable

import jax
import jax.numpy as jnp

from nmpc_jax._util.checks import is_concrete, is_real, require

__all__ = [
    "Craft",
    "acceleration_jacobians",
    "actuator_command",
    "is_craft",
    "model_coefficients",
    "perturb_vehicle",
    "replace_fields",
    "saturate_with_jacobian",
    "scale_coefficients",
]


@runtime_checkable
class Craft(Protocol):
    """The methods a craft implements (module docstring)."""

    @property
    def input_dim(self) -> int: ...

    @property
    def input_names(self) -> tuple[str, ...]: ...

    @property
    def actuator_time_constant(self): ...

    def acceleration(self, nu_r, n): ...

    def saturate(self, n): ...

    def actuator_speeds(self, n): ...

    def actuator_inputs(self, speeds): ...

    def actuator_limits(self): ...

    def trim_unchecked(self, speed, yaw_rate): ...

    def trim(self, speed, yaw_rate): ...

    def project_trim(self, trim, diagnostics, xp=jnp): ...

    def invalid_commands(self, commands): ...

    def validate(self) -> None: ...


def is_craft(obj) -> bool:
    """Whether `obj` implements `Craft` (every required method present)."""
    return isinstance(obj, Craft)


def acceleration_jacobians(craft, nu_r, n):
    """(∂ν̇_r/∂ν_r: (3, 3), ∂ν̇_r/∂n: (3, m)): the craft's hand-derived ones if it has them,
    else forward-mode AD of `craft.acceleration`."""
    own = getattr(craft, "acceleration_jacobians", None)
    if own is not None:
        return own(nu_r, n)
    return jax.jacfwd(craft.acceleration, argnums=(0, 1))(nu_r, n)


def saturate_with_jacobian(craft, n):
    """(n̄(n): (m,), ∂n̄/∂n: (m, m)): the craft's hand-derived pair if it has one, else
    `craft.saturate` and its forward-mode Jacobian."""
    own = getattr(craft, "saturate_with_jacobian", None)
    if own is not None:
        return own(n)
    return craft.saturate(n), jax.jacfwd(craft.saturate)(n)


def actuator_command(craft, n):
    """The actuator speeds the plant asks for: each of `craft.actuator_speeds(n)` clipped to
    `craft.actuator_limits()` (catamaran: each propeller in [0, n_max]; Otter: [n_min, n_max])."""
    lo, hi = craft.actuator_limits()
    return jnp.clip(craft.actuator_speeds(n), lo, hi)


def model_coefficients(craft) -> tuple[str, ...]:
    """The names of the craft's coefficients a plant may perturb (`craft.model_coefficients`);
    ValueError for a craft that declares none."""
    names = getattr(craft, "model_coefficients", None)
    if names is None:
        raise ValueError(
            f"vehicle: a {type(craft).__name__} declares no `model_coefficients`, so a plant "
            "that differs from the model (mismatch) cannot be built for it"
        )
    return tuple(names)


def replace_fields(craft, **changes):
    """A copy of the craft with some fields changed: `_replace` of a NamedTuple,
    `dataclasses.replace` of a dataclass (its `__post_init__` validates concrete values)."""
    if hasattr(craft, "_replace"):
        return craft._replace(**changes)
    if dataclasses.is_dataclass(craft):
        return dataclasses.replace(craft, **changes)
    raise ValueError(
        f"vehicle: cannot change the fields of a {type(craft).__name__} (neither a NamedTuple "
        "nor a dataclass)"
    )


def scale_coefficients(craft, factors: Mapping):
    """The craft with c_j × f_j for each (name j → factor f_j) of `factors`; every name must be
    one of its `model_coefficients` (ValueError naming the others)."""
    allowed = model_coefficients(craft)
    unknown = sorted(set(factors) - set(allowed))
    if unknown:
        raise ValueError(f"factors: unknown field(s) {unknown}; allowed: {list(allowed)}")
    return replace_fields(craft, **{name: getattr(craft, name) * f for name, f in factors.items()})


def perturb_vehicle(craft, mismatch: float, signs=None):
    """A plant that differs from the model: every one of the craft's `model_coefficients`
    c_j scaled by (1 + s_j · mismatch).

    signs: a mapping of field → ±1; by default the craft's `mismatch_signs` (the pessimistic
    case), +1 for a field it does not list. The catamaran: +1 for its added masses and damping
    (heavier and more damped than the model), −1 for k_T (weaker propellers); the Otter the
    same with C_d +1 and k_pos, k_neg −1. mismatch: in [0, 1) (checked when concrete).
    """
    if is_concrete(mismatch):
        ok = is_real(mismatch) and 0 <= float(mismatch) < 1
        require(ok, "mismatch", "must be a finite number in [0, 1)", mismatch)
    names = model_coefficients(craft)
    signs = {} if signs is None else dict(signs)
    unknown = sorted(set(signs) - set(names))
    if unknown:
        raise ValueError(f"signs: unknown field(s) {unknown}; allowed: {list(names)}")
    bad = {k: v for k, v in signs.items() if v not in (-1, 1)}
    if bad:
        raise ValueError(f"signs: each sign must be +1 or −1, got {bad}")
    default = dict(getattr(craft, "mismatch_signs", {}))
    return replace_fields(
        craft,
        **{
            name: getattr(craft, name) * (1.0 + signs.get(name, default.get(name, 1.0)) * mismatch)
            for name in names
        },
    )
