"""The closed loop for any controller: one jit-compiled `lax.scan` over time, batchable.

Each sample k:  measure y_k → controller.step → the plant advances over [k, k+1) with the
command decided at k − 1 (the one-step computation delay of §II-C) → the command decided now
is held for the next sample. A controller is any pytree with `init(ref, previous)` and
`step(state, y, ref, k) -> (state, ControlOutput)` (`NMPC`, `LQRSwitching`).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from nmpc_jax.plant import Plant, measure, plant_step


class Trajectory(NamedTuple):
    """A closed-loop run of K samples.

    time: (K + 1,) [s]; state: (K + 1, 8) plant states s_0 … s_K; eta_ref: (K + 1, 3);
    trim_n: (K + 1, 2) the reference trim inputs; measured: (K, 6); command: (K, 2) the modes
    sent at step k (they act during [k+1, k+2)); decided: (K, 2) before saturation; applied:
    (K, 2) the modes the propellers turned at during [k, k+1); iterations, result, evaluations:
    (K,) int; cost: (K,) the horizon cost at the solution; solve_time: (K,) wall time [s]
    (NaN where the run was a jitted scan, which cannot time its steps); fallback: (K,) int
    the controller's `nmpc_jax.nmpc.Fallback` code (0: its own solution, 1: the shifted
    previous solution, 2: the trim input), nonzero where a solve failed.
    """

    time: jax.Array
    state: jax.Array
    eta_ref: jax.Array
    trim_n: jax.Array
    measured: jax.Array
    command: jax.Array
    decided: jax.Array
    applied: jax.Array
    iterations: jax.Array
    result: jax.Array
    evaluations: jax.Array
    cost: jax.Array
    solve_time: jax.Array
    fallback: jax.Array


def _closed_loop(controller, plant: Plant, ref, s0, key, steps: int, sample_time):
    ctrl0 = controller.init(ref, None)
    first = ref.n[0]

    def body(carry, k):
        s, ctrl, acting, key = carry
        key, sub = jax.random.split(key)
        y = measure(plant, s, sub)
        ctrl, out = controller.step(ctrl, y, ref, k)
        nxt = plant_step(plant, s, acting, sample_time)
        return (nxt.state, ctrl, out.command, key), (nxt.state, y, out, nxt.applied)

    init = (s0, ctrl0, first, key)
    _, (states, ys, outs, applied) = jax.lax.scan(body, init, jnp.arange(steps))
    return Trajectory(
        time=ref.time[: steps + 1],
        state=jnp.concatenate([s0[None], states]),
        eta_ref=ref.eta[: steps + 1],
        trim_n=ref.n[: steps + 1],
        measured=ys,
        command=outs.command,
        decided=outs.decided,
        applied=applied,
        iterations=outs.iterations,
        result=outs.result,
        evaluations=outs.evaluations,
        cost=outs.cost,
        solve_time=jnp.full(steps, jnp.nan, dtype=s0.dtype),
        fallback=outs.fallback,
    )


def resolve_steps(controller, ref, steps: int | None) -> int:
    """The number of samples to simulate: all the reference allows (its samples less the
    controller's preview horizon) when None, else `steps`, checked to lie in that range."""
    horizon = controller.problem.horizon if hasattr(controller, "problem") else 0
    available = np.shape(ref.time)[0] - 1 - horizon
    steps = available if steps is None else int(steps)
    if not 1 <= steps <= available:
        raise ValueError(f"steps: must be in [1, {available}] for this reference, got {steps}")
    return steps


_closed_loop_jit = jax.jit(_closed_loop, static_argnames="steps")


def closed_loop(
    controller, plant: Plant, ref, s0, key=None, steps: int | None = None, sample_time=None
):
    """Simulate `steps` samples (default: all the reference has, K) from plant state s0: (8,).

    The command acting during the first sample is the trim input of sample 0. `sample_time`
    defaults to the controller problem's. Jitted (compiled once per controller structure and
    `steps`); `jax.vmap` it over plants, controllers' leaves, initial states or keys.
    """
    steps = resolve_steps(controller, ref, steps)
    if sample_time is None:
        sample_time = controller.problem.sample_time
    key = jax.random.PRNGKey(0) if key is None else key
    return _closed_loop_jit(controller, plant, ref, s0, key, steps, sample_time)
