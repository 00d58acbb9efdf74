"""The wall-clock runner: the NMPC under a real-time budget, as on the vehicle (paper §IV).

Each sample the solver is advanced in jitted chunks of `chunk` BFGS iterations. When the
solve converges (or spends its iteration budget) its command is used. When the wall-clock
budget (default 1.25 T_s, the vehicle's rule) runs out first, the solve is aborted: the
previous command is kept, and the aborted iterate is saved so that the next sample's warm
start resumes from where it stopped. The wall time of every step (error state, warm start,
iterations and decision) is recorded.

This is a Python loop over samples around jitted pieces, so its timings include dispatch;
`closed_loop` is the deterministic, fully jitted alternative (a fixed iteration budget, no
clock). A sample costs one jitted call when its solve is done within the first chunk:

    start:  measure y_k (new noise key), `NMPC.prepare`, the first `chunk` iterations, and,
            speculatively, `NMPC.finish` (no abort) and the plant step over [k, k+1) with
            the command acting now; used as they are when the solve is done
    (otherwise more chunks of `NMPC.iterate`, each ending with a host check of `done` and
    the clock, then)
    end:    `NMPC.finish` (abort if the budget ran out) and the plant step

The measurement and the plant step are computed inside these calls, so the recorded wall
time also holds their (small) computation. The controller, plant and reference are
flattened once into device arrays, so a call passes a flat tuple of arrays (jax's fast C++
dispatch path) instead of flattening the dataclass pytrees in Python at every call.

Threads: for one controller in real time, run the process pinned to one core
(`taskset -c 0 python ...`). XLA's CPU thread pool costs more than it gains on operations
this small; `python benchmarks/run.py --only threads` measures it against the default and
against `XLA_FLAGS=--xla_cpu_multi_thread_eigen=false` (pinning was the faster on the 2-core
benchmark machine; see docs/benchmarks.md).
"""

from __future__ import annotations

import functools
import time
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from nmpc_jax.closed_loop import Trajectory, resolve_steps
from nmpc_jax.nmpc import NMPC
from nmpc_jax.plant import Plant, measure, plant_step


@functools.partial(jax.jit, static_argnames="treedef")
def _start(treedef, leaves, state, s, key, k, n, acting, ts):
    controller, plant, ref = jax.tree_util.tree_unflatten(treedef, leaves)
    key, sub = jax.random.split(key)
    y = measure(plant, s, sub)
    prepared = controller.iterate(controller.prepare(state, y, ref, k), n)
    # what `_end` gives when this first chunk finished the solve (abort = False)
    new_state, out = controller.finish(state, prepared, jnp.asarray(False))
    return prepared, y, key, (new_state, out, plant_step(plant, s, acting, ts))


@functools.partial(jax.jit, static_argnames="treedef")
def _iterate(treedef, leaves, prepared, n):
    controller, _, _ = jax.tree_util.tree_unflatten(treedef, leaves)
    return controller.iterate(prepared, n)


@functools.partial(jax.jit, static_argnames="treedef")
def _end(treedef, leaves, state, prepared, abort, s, acting, ts):
    controller, plant, _ = jax.tree_util.tree_unflatten(treedef, leaves)
    state, out = controller.finish(state, prepared, abort)
    return state, out, plant_step(plant, s, acting, ts)


def _device_leaves(tree):
    """(treedef, leaves as device arrays): Python numbers become weakly typed arrays, as jit
    would make them at every call."""
    leaves, treedef = jax.tree_util.tree_flatten(tree)
    return treedef, tuple(jax.device_put(leaf) for leaf in leaves)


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
    treedef, leaves = _device_leaves((controller, plant, ref))
    ts_arr = jax.device_put(ts)
    go, stop = jax.device_put(np.bool_(False)), jax.device_put(np.bool_(True))
    ks = [jax.device_put(np.int32(k)) for k in range(steps)]  # the sample indices, uploaded once

    state = controller.init(ref, None)
    acting = ref.n[0]
    s = jnp.asarray(s0)
    rows = {name: [] for name in ("state", "y", "command", "decided", "applied", "iterations",
                                  "result", "evaluations", "cost", "solve_time")}  # fmt: skip
    rows["fallback"] = []
    # Compile every jitted piece before the clock runs: one untimed call of each on the first
    # sample's arguments (results discarded), so no compile lands inside a timed step (the
    # first sample whose solve needs a second chunk would otherwise compile `_iterate` and
    # `_end` and abort on the budget).
    warm, _, _, _ = _start(treedef, leaves, state, s, key, ks[0], chunk_arr, acting, ts_arr)
    warm = _iterate(treedef, leaves, warm, chunk_arr)
    jax.block_until_ready(_end(treedef, leaves, state, warm, go, s, acting, ts_arr))
    for k in range(steps):
        start = clock()
        prepared, y, key, ended = _start(
            treedef, leaves, state, s, key, ks[k], chunk_arr, acting, ts_arr
        )
        first = True
        while True:
            done = bool(prepared.solver.done)
            elapsed = clock() - start
            if done or elapsed > budget:
                break
            prepared = _iterate(treedef, leaves, prepared, chunk_arr)
            first = False
        if not (done and first):
            ended = _end(
                treedef, leaves, state, prepared, stop if not done else go, s, acting, ts_arr
            )
        state, out, nxt = ended
        jax.block_until_ready(out)
        rows["solve_time"].append(clock() - start)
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
        stopped=jnp.zeros(steps, bool),  # the wall-clock runner has no stop rule
    )
