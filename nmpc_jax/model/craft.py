"""The vehicle interface: what a craft provides to the error model, the solvers, the plant and
the experiments, and the one dispatcher per operation through which the library calls it.

A craft is a parameter pytree (a NamedTuple or a `frozen_pytree` dataclass: its numbers are
leaves, so changing one never recompiles and the model is differentiable in it) with these
methods. The library calls them only through the functions of this module: `f(craft, …)` calls
`craft.f(…)` (`acceleration`, public as `nmpc_jax.body_acceleration`; `saturate`, `trim`, …),
and for the optional methods falls back on AD; it never reads a craft's fields.

    acceleration(ν_r, n̄) -> ν̇_r: (3,)   the relative-velocity form: η̇ = J(ψ) ν_r + ν_f,
                                        ν̇_r a function of ν_r: (3,) and the inputs n̄: (m,)
                                        that actually act (the current enters only through η̇,
                                        `nmpc_jax.model.vector_field`)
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

Optional, for model mismatch and identification (`nmpc_jax.model.mismatch`,
experiments/monte_carlo.py, nmpc_jax.learning.identification):

    model_coefficients: tuple[str, ...]  the fields a plant may perturb (a model's uncertain
                                        coefficients), in a fixed order (the Monte Carlo
                                        campaign draws one factor per entry, in this order)
    mismatch_signs: Mapping[str, float]  the pessimistic direction of each (±1) where it is not
                                        +1 (`perturb_vehicle`'s default signs)

A craft without `model_coefficients` runs everything else; a perturbed plant of it is refused
with a ValueError. The catamaran's: the nine hydrodynamic coefficients and k_T; the Otter's:
added masses, damping, C_d, k_pos, k_neg.

Optional, for a plant in waves (`nmpc_jax.model.waves`, `nmpc_jax.sim.plant`) and a filter with
a drift-force bias (`nmpc_jax.estimation.estimator`):

    length: float                       the hull length L [m] that averages the orbital
                                        motion (spec §10; the catamaran 3.5, the Otter 2.0)
    force_acceleration(τ) -> M⁻¹τ: (3,) the acceleration an external force τ = [X, Y, N] in
                                        {B} adds to ν̇_r (the equations are M ν̇_r = F + τ)

A craft without them runs everything else; a plant in waves refuses it with a ValueError
(`hull_length`, `force_acceleration`). The catamaran's `length` is a class constant, not a
field, so `Vehicle._fields`, its config schema and the campaigns' fingerprints stay as they were.

The adjoint sweep keeps its structure either way (it only needs the stage Jacobians). The
error model's delay state has the craft's m entries; the tracking error model is written for
m = 2 (`TrackingProblem` checks it). Implementations: `nmpc_jax.Vehicle` (the catamaran,
inputs [n_c, n_d], `nmpc_jax.model.catamaran`) and `nmpc_jax.Otter` (inputs [n_port, n_stbd],
`nmpc_jax.model.otter`). docs/extending.md, "Bring your own craft", has a minimal one.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import jax
import jax.numpy as jnp

__all__ = [
    "Craft",
    "acceleration",
    "acceleration_jacobians",
    "actuator_command",
    "actuator_inputs",
    "actuator_limits",
    "delivered_input",
    "force_acceleration",
    "has_wave_interface",
    "hull_length",
    "invalid_commands",
    "is_craft",
    "project_trim",
    "saturate",
    "saturate_with_jacobian",
    "trim",
    "trim_unchecked",
    "validate",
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


# ------------------------------------------------------------------------- the equations


def acceleration(craft, nu_r, n):
    """ν̇_r(ν_r, n): (3,) of the craft for ν_r: (3,) and its own inputs n: (m,), the ones that
    act (saturate a command first): the catamaran's modes [n_c, n_d], ν̇_r = M3⁻¹ τ2(ν_r, n);
    the Otter's propeller speeds [n_port, n_stbd] [rad/s], ν̇_r = M⁻¹ F(ν_r, n)."""
    return craft.acceleration(nu_r, n)


def acceleration_jacobians(craft, nu_r, n):
    """(∂ν̇_r/∂ν_r: (3, 3), ∂ν̇_r/∂n: (3, m)): the craft's hand-derived ones if it has them
    (the catamaran), else forward-mode AD of `craft.acceleration` (the Otter)."""
    own = getattr(craft, "acceleration_jacobians", None)
    if own is not None:
        return own(nu_r, n)
    return jax.jacfwd(craft.acceleration, argnums=(0, 1))(nu_r, n)


# ------------------------------------------------------------------------- the saturation


def saturate(craft, n):
    """n̄(n): (m,), the craft's intrinsic smooth saturation of its inputs n: (m,) (the
    catamaran's moving differential bound, the Otter's per-propeller box)."""
    return craft.saturate(n)


def saturate_with_jacobian(craft, n):
    """(n̄(n): (m,), ∂n̄/∂n: (m, m)): the craft's hand-derived pair if it has one (the
    catamaran), else `craft.saturate` and its forward-mode Jacobian (the Otter)."""
    own = getattr(craft, "saturate_with_jacobian", None)
    if own is not None:
        return own(n)
    return craft.saturate(n), jax.jacfwd(craft.saturate)(n)


# ------------------------------------------------------------------------------ the trims


def trim_unchecked(craft, speed, yaw_rate):
    """(Trim, TrimDiagnostics) for ξ = [speed, yaw_rate], without feasibility checks:
    jittable, differentiable, vectorisable (the built-in crafts' are jitted)."""
    return craft.trim_unchecked(speed, yaw_rate)


def trim(craft, speed: float, yaw_rate: float):
    """The craft's Trim for V_c = speed [m/s] > 0 and r_c = yaw_rate [rad/s]; raises
    InfeasibleTrimError (a ValueError) naming the limit broken."""
    return craft.trim(speed, yaw_rate)


def project_trim(craft, trim, diagnostics, xp=jnp):
    """(n: (M, m), feasible: (M,)) for batched trims and their diagnostics: the trim inputs
    projected onto what the craft can fly, feasible where no projection was needed; xp the
    array namespace (jnp, or numpy offline)."""
    return craft.project_trim(trim, diagnostics, xp=xp)


# -------------------------------------------------------------------------- the actuators


def actuator_command(craft, n):
    """The actuator speeds the plant asks for: each of `craft.actuator_speeds(n)` clipped to
    `craft.actuator_limits()` (catamaran: each propeller in [0, n_max]; Otter: [n_min, n_max])."""
    lo, hi = craft.actuator_limits()
    return jnp.clip(craft.actuator_speeds(n), lo, hi)


def actuator_inputs(craft, speeds):
    """The craft's inputs: (m,) for actuator speeds: (m,) (catamaran: [n_p, n_s] → [n_c, n_d])."""
    return craft.actuator_inputs(speeds)


def delivered_input(craft, n):
    """The input the actuators deliver for a command n: (m,) with no lag: each actuator's speed
    clipped into its limits (`actuator_command`), back in the craft's inputs. The catamaran:
    each propeller in [0, n_max], back in modes [n_c, n_d]."""
    return craft.actuator_inputs(actuator_command(craft, n))


def has_wave_interface(craft) -> bool:
    """Whether the craft has the optional `length` and `force_acceleration` of a plant in waves."""
    return hasattr(craft, "length") and callable(getattr(craft, "force_acceleration", None))


def _require_wave_interface(craft) -> None:
    if not has_wave_interface(craft):
        raise ValueError(
            f"plant.vehicle: a craft in waves needs `length` and `force_acceleration` "
            f"(nmpc_jax.model.craft), got {type(craft).__name__}"
        )


def hull_length(craft):
    """L [m]: the craft's hull length (spec §10); ValueError for a craft without one."""
    _require_wave_interface(craft)
    return craft.length


def force_acceleration(craft, tau):
    """M⁻¹τ: (3,) the acceleration an external force τ: (3,) [N, N, N m] in {B} adds to ν̇_r;
    ValueError for a craft without `force_acceleration`."""
    _require_wave_interface(craft)
    return craft.force_acceleration(tau)


def actuator_limits(craft):
    """(lo, hi): the bounds of each actuator's speed."""
    return craft.actuator_limits()


def invalid_commands(craft, commands):
    """(K,) bool for commands: (K, m): the ones the actuators cannot obey."""
    return craft.invalid_commands(commands)


def validate(craft) -> None:
    """ValueError naming a field of the craft (concrete values) out of range."""
    craft.validate()
