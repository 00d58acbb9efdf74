"""Gradients with respect to the vehicle's physical coefficients: identification from recorded
trajectories, and the closed-loop objective as a function of the predictor's model.

Coefficients are addressed by name — the craft's `model_coefficients` (`nmpc_jax.model.craft`; the
catamaran's damping X_u, X_uu, Y_v, Y_vv, N_r, N_rr, added masses X_udot, Y_vdot, N_rdot and
k_T; the Otter's added masses, damping, C_d, k_pos, k_neg) and "current_x", "current_y" (the
plant's current ν_f [m/s]) — and parameterised relative to a nominal value:

    c_j = c_j,nom (1 + θ_j)            (current: ν_f,j = ν_f,nom,j + θ_j [m/s]),

so θ = 0 is the nominal model and every θ_j is of order one whatever the coefficient's units.

Prediction error (one-step, "equation error") of recorded plant states s_0 … s_K: (K + 1, 8)
with the craft's inputs n_0 … n_{K−1}: (K, 2) (the catamaran's modes) that acted during each sample:

    E(θ) = (1/K) Σ_k ‖W (ŝ_{k+1}(θ) − s_{k+1})‖²,   ŝ_{k+1} = plant_step(model(θ), s_k, n_k),

with W = diag(1/scale) on [x, y, ψ, u, v, r] (the propeller speeds are not compared). It is
smooth in θ (RK4 of the model's vector field) and differentiated by reverse-mode AD.
"""

from __future__ import annotations

import copy
import dataclasses
from collections.abc import Sequence

import jax
import jax.numpy as jnp
import optax

from nmpc_jax.model.catamaran.parameters import MODEL_COEFFICIENTS
from nmpc_jax.model.mismatch import model_coefficients, replace_fields
from nmpc_jax.sim.plant import Plant, plant_step

CURRENT_NAMES = ("current_x", "current_y")
COEFFICIENTS = MODEL_COEFFICIENTS  # the catamaran's (a craft's own: `coefficient_names`)
PREDICTION_SCALES = (0.1, 0.1, 0.05, 0.05, 0.05, 0.02)  # x, y [m], ψ [rad], u, v [m/s], r [rad/s]

__all__ = [
    "COEFFICIENTS",
    "check_names",
    "coefficient_names",
    "fit",
    "model_controller",
    "model_plant",
    "prediction_error",
]


def replace_leaves(obj, **changes):
    """A copy of a frozen pytree dataclass (Plant, …) with some leaves changed, without
    re-running its validation (which cannot look at traced values inside `jit`)."""
    new = copy.copy(obj)
    for name, value in changes.items():
        object.__setattr__(new, name, value)
    return new


def coefficient_names(vehicle=None) -> tuple[str, ...]:
    """The names a fit may address: the craft's `model_coefficients` (default: the
    catamaran's `COEFFICIENTS`) and CURRENT_NAMES."""
    own = COEFFICIENTS if vehicle is None else model_coefficients(vehicle)
    return (*own, *CURRENT_NAMES)


def check_names(names: Sequence[str], vehicle=None) -> tuple[str, ...]:
    """Validate coefficient names (of `vehicle`, default the catamaran: `coefficient_names`);
    raise ValueError naming an unknown or repeated one."""
    names = tuple(names)
    allowed = coefficient_names(vehicle)
    for name in names:
        if name not in allowed:
            raise ValueError(f"coefficients: unknown name {name!r}; allowed: {list(allowed)}")
    if len(set(names)) != len(names):
        raise ValueError(f"coefficients: repeated names in {list(names)}")
    if not names:
        raise ValueError("coefficients: select at least one coefficient")
    return names


def model_vehicle(vehicle, names: Sequence[str], theta):
    """The craft with c_j = c_j,nom (1 + θ_j) for each of its fields among `names`."""
    changes = {
        name: getattr(vehicle, name) * (1.0 + theta[i])
        for i, name in enumerate(names)
        if name not in CURRENT_NAMES
    }
    return replace_fields(vehicle, **changes)


def model_current(current, names: Sequence[str], theta):
    """ν_f: (3,) with θ added to the components named current_x / current_y."""
    current = jnp.asarray(current)
    for i, name in enumerate(names):
        if name in CURRENT_NAMES:
            current = current.at[CURRENT_NAMES.index(name)].add(theta[i])
    return current


def model_plant(plant: Plant, names: Sequence[str], theta) -> Plant:
    """The plant model of parameters θ: (len(names),) (vehicle coefficients and current)."""
    return replace_leaves(
        plant,
        vehicle=model_vehicle(plant.vehicle, names, theta),
        current=model_current(plant.current, names, theta),
    )


def model_controller(controller, names: Sequence[str], theta):
    """A controller (NMPC, DifferentiableNMPC, LQRSwitching-like) whose predictor's vehicle and
    told current are those of θ: for gradients of the closed-loop objective with respect to the
    model's coefficients (the reference trims stay those of the nominal model)."""
    if hasattr(controller, "nmpc"):
        inner = model_controller(controller.nmpc, names, theta)
        return dataclasses.replace(controller, nmpc=inner)
    prob = controller.problem
    prob = prob.replace(
        vehicle=model_vehicle(prob.vehicle, names, theta),
        current=model_current(prob.current, names, theta),
    )
    return dataclasses.replace(controller, problem=prob)


def prediction_error(
    theta, plant: Plant, names: Sequence[str], states, modes, sample_time, scales=PREDICTION_SCALES
):
    """E(θ): () the mean one-step prediction error (module docstring).

    theta: (len(names),); plant: the nominal model (its vehicle, current, motor lag and
    substeps); states: (K + 1, 8) recorded plant states; modes: (K, 2) the commanded modes
    that acted during each sample; scales: (6,) of W.
    """
    model = model_plant(plant, names, theta)
    w = 1.0 / jnp.asarray(scales, dtype=states.dtype)

    def one(s, n, s_next):
        pred = plant_step(model, s, n, sample_time).state
        return jnp.sum((w * (pred[:6] - s_next[:6])) ** 2)

    return jnp.mean(jax.vmap(one)(states[:-1], modes, states[1:]))


def fit(loss, theta0, optimizer: optax.GradientTransformation, steps: int):
    """Minimise loss(θ) from θ0 with an optax optimiser (one jitted step, `steps` times).

    Returns (θ: the last iterate, history: (steps,) the loss before each update). Raises
    ValueError naming the step of a non-finite loss or gradient.
    """
    if steps < 1:
        raise ValueError(f"steps: must be an integer ≥ 1, got {steps}")

    @jax.jit
    def update(theta, state):
        value, grad = jax.value_and_grad(loss)(theta)
        updates, state = optimizer.update(grad, state, theta)
        ok = jnp.isfinite(value) & jnp.all(jnp.isfinite(grad))
        return optax.apply_updates(theta, updates), state, value, ok

    theta = jnp.asarray(theta0)
    state = optimizer.init(theta)
    history = []
    for step in range(steps):
        new, state, value, ok = update(theta, state)
        if not bool(ok):
            raise ValueError(f"fit: non-finite loss or gradient at step {step} (loss {value})")
        history.append(float(value))
        theta = new
    return theta, jnp.asarray(history)
