"""The wall-clock runner: the NMPC under a real-time budget, as on the vehicle (paper §IV).

Each sample the solver is advanced in jitted chunks of `chunk` BFGS iterations. When the
solve converges (or spends its iteration budget) its command is used. When the wall-clock
budget (default 1.25 T_s, the vehicle's rule) runs out first, the solve is aborted: the
previous command is kept, and the aborted iterate is saved so that the next sample's warm
start resumes from where it stopped. The wall time of every step (error state, warm start,
iterations and decision) is recorded.

This is a Python loop over samples around jitted pieces (`NMPC.prepare`, `NMPC.iterate`,
`NMPC.finish`, the plant step), so its timings include dispatch; `closed_loop` is the
deterministic, fully jitted alternative (a fixed iteration budget, no clock).
"""

from __future__ import annotations

import time
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from nmpc_jax.closed_loop import Trajectory, resolve_steps
from nmpc_jax.nmpc import NMPC
from nmpc_jax.plant import Plant, measure, plant_step

_prepare = jax.jit(lambda c, state, y, ref, k: c.prepare(state, y, ref, k))
_iterate = jax.jit(lambda c, prepared, n: c.iterate(prepared, n))
_finish = jax.jit(lambda c, state, prepared, abort: c.finish(state, prepared, abort))
_plant_step = jax.jit(plant_step)
_measure = jax.jit(measure)


def run_realtime(
    controller: NMPC,
    plant: Plant,
    ref,
    s0,
    key=None,
    steps: int | None = None,
    budget: float | None = None,
    chunk: int = 2,
    clock: Callable[[], float] = time.perf_counter,
) -> Trajectory:
    """Simulate like `closed_loop`, but with a wall-clock budget [s] per solve.

    budget: seconds per sample (default 1.25 T_s); chunk ≥ 1: iterations per jitted call.
    Returns a Trajectory whose `solve_time` holds the measured wall time of each step and
    whose `result` marks aborted solves as MAX_ITERATIONS (a budget hit).
    """
    prob = controller.problem
    ts = float(prob.sample_time)
    budget = 1.25 * ts if budget is None else float(budget)
    if not budget >= 0:
        raise ValueError(f"budget: must be ≥ 0 s, got {budget}")
    if isinstance(chunk, bool) or not isinstance(chunk, int) or chunk < 1:
        raise ValueError(f"chunk: must be an integer ≥ 1, got {chunk!r}")
    steps = resolve_steps(controller, ref, steps)
    key = jax.random.PRNGKey(0) if key is None else key
    chunk_arr = jnp.asarray(chunk, jnp.int32)

    state = controller.init(ref, None)
    acting = ref.n[0]
    s = jnp.asarray(s0)
    rows = {name: [] for name in ("state", "y", "command", "decided", "applied", "iterations",
                                  "result", "evaluations", "cost", "solve_time")}  # fmt: skip
    rows["fallback"] = []
    for k in range(steps):
        key, sub = jax.random.split(key)
        y = _measure(plant, s, sub)
        start = clock()
        prepared = _prepare(controller, state, y, ref, jnp.asarray(k))
        while True:
            prepared = _iterate(controller, prepared, chunk_arr)
            done = bool(prepared.solver.done)
            elapsed = clock() - start
            if done or elapsed > budget:
                break
        state, out = _finish(controller, state, prepared, jnp.asarray(not done))
        jax.block_until_ready(out)
        rows["solve_time"].append(clock() - start)
        nxt = _plant_step(plant, s, acting, ts)
        acting = out.command
        s = nxt.state
        for name, value in (("state", s), ("y", y), ("command", out.command),
                            ("decided", out.decided), ("applied", nxt.applied),
                            ("iterations", out.iterations), ("result", out.result),
                            ("evaluations", out.evaluations), ("cost", out.cost)):  # fmt: skip
            rows[name].append(value)
        rows["fallback"].append(out.fallback)
    stack = {name: np.stack([np.asarray(v) for v in vals]) for name, vals in rows.items()}
    return Trajectory(
        time=ref.time[: steps + 1],
        state=jnp.concatenate([jnp.asarray(s0)[None], jnp.asarray(stack["state"])]),
        eta_ref=ref.eta[: steps + 1],
        trim_n=ref.n[: steps + 1],
        measured=jnp.asarray(stack["y"]),
        command=jnp.asarray(stack["command"]),
        decided=jnp.asarray(stack["decided"]),
        applied=jnp.asarray(stack["applied"]),
        iterations=jnp.asarray(stack["iterations"]),
        result=jnp.asarray(stack["result"]),
        evaluations=jnp.asarray(stack["evaluations"]),
        cost=jnp.asarray(stack["cost"]),
        solve_time=jnp.asarray(stack["solve_time"]),
        fallback=jnp.asarray(stack["fallback"]),
    )
