"""The closed loop for any controller: one jit-compiled `lax.scan` over time, batchable.

Each sample k:  measure y_k → controller.step → the plant advances over [k, k+1) with the
command decided at k − 1 (the one-step computation delay of §II-C) → the command decided now
is held for the next sample. A controller is any pytree with `init(ref, previous)` and
`step(state, y, ref, k, active=True) -> (state, ControlOutput)` (`NMPC`, `LQRSwitching`,
`DifferentiableNMPC`).

Stop rule (`stop_error`, for campaigns where a lost craft would only burn solver time): the
run stops at the first sample k_s whose true position error e_k = ‖p_k − p_c,k‖ exceeds
`stop_error` [m] (or is not finite). From k_s on the controller is called with active=False
(the NMPC skips its solve: result SKIPPED, zero iterations; under vmap the run leaves the
batched solver loops, which then wait only for the runs still flying) and the plant is held:
s_{k+1} = s_k, applied modes 0. `Trajectory.stopped` marks those samples; samples 0 … k_s are
the run's record (e_{k_s} > stop_error is its last, censored, error). Without `stop_error`
(None, the default) the program is the ungated one.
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
    the controller's `nmpc_jax.controller.Fallback` code (0: its own solution, 1: the shifted
    previous solution, 2: the trim input), nonzero where a solve failed; abort: (K,) int the
    `nmpc_jax.controller.Abort` code of each step (0: not aborted; 1: the wall-clock runner aborted
    the solve and sent the previous command again; 2: it aborted and sent the aborted
    iterate's command; always 0 in the jitted closed loop, which has no clock); stopped: (K,) bool,
    True from the sample at which the stop rule ended the run (module docstring; all False
    without one): state k + 1 repeats state k there and step k's solve was skipped.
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
    abort: jax.Array
    stopped: jax.Array


def closed_loop_unchecked(
    controller, plant: Plant, ref, s0, key, steps: int, sample_time, stop_error=None
):
    """The closed loop's `lax.scan` (`closed_loop` without its checks and its `jit`): a building
    block for batched loops and differentiable objectives; returns the `Trajectory`."""
    ctrl0 = controller.init(ref, None)
    first = ref.n[0]
    gated = stop_error is not None  # static: None traces the ungated program

    def body(carry, k):
        s, ctrl, acting, key, live = carry
        key, sub = jax.random.split(key)
        y = measure(plant, s, sub)
        if gated:
            e = jnp.hypot(s[0] - ref.eta[k, 0], s[1] - ref.eta[k, 1])
            live = live & (e <= stop_error)  # a NaN error stops the run too
            ctrl, out = controller.step(ctrl, y, ref, k, active=live)
        else:
            ctrl, out = controller.step(ctrl, y, ref, k)
        nxt = plant_step(plant, s, acting, sample_time)
        state, applied = nxt.state, nxt.applied
        if gated:
            state = jnp.where(live, state, s)
            applied = jnp.where(live, applied, jnp.zeros_like(applied))
        return (state, ctrl, out.command, key, live), (state, y, out, applied, ~live)

    init = (s0, ctrl0, first, key, jnp.ones((), bool))
    _, (states, ys, outs, applied, stopped) = jax.lax.scan(body, init, jnp.arange(steps))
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
        abort=outs.abort,
        stopped=stopped,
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


_closed_loop_jit = jax.jit(closed_loop_unchecked, static_argnames="steps")


def check_stop_error(stop_error):
    """None, or a float > 0 [m] (ValueError naming `stop_error` otherwise)."""
    if stop_error is None:
        return None
    ok = isinstance(stop_error, (int, float, np.integer, np.floating)) and not isinstance(
        stop_error, bool
    )
    if not ok or not float(stop_error) > 0:
        raise ValueError(f"stop_error: must be None or a position error > 0 m, got {stop_error!r}")
    return float(stop_error)


def closed_loop(
    controller,
    plant: Plant,
    ref,
    s0,
    key=None,
    steps: int | None = None,
    sample_time=None,
    stop_error: float | None = None,
):
    """Simulate `steps` samples (default: all the reference has, K) from plant state s0: (8,).

    The command acting during the first sample is the trim input of sample 0. `sample_time`
    defaults to the controller problem's. stop_error: None (default) or a position error [m]
    beyond which the run stops (module docstring). Jitted (compiled once per controller
    structure, `steps` and whether there is a stop rule); `jax.vmap` it over plants,
    controllers' leaves, initial states or keys.
    """
    steps = resolve_steps(controller, ref, steps)
    stop_error = check_stop_error(stop_error)
    if sample_time is None:
        sample_time = controller.problem.sample_time
    key = jax.random.PRNGKey(0) if key is None else key
    return _closed_loop_jit(controller, plant, ref, s0, key, steps, sample_time, stop_error)
