"""The wall-clock runner: the NMPC under a real-time budget, as on the vehicle (paper §IV).

Each sample the solver is advanced in jitted chunks of `chunk` BFGS iterations. When the
solve converges (or spends its iteration budget) its command is used. When the wall-clock
budget (default 1.25 T_s, the vehicle's rule) runs out first, the solve is aborted: the
aborted iterate is saved so that the next sample's warm start resumes from where it stopped,
and the abort policy says which command is sent (`NMPC.finish`'s `Abort` code):

    keep       the previous command n_{k−1} again, at every abort (the paper's rule, kept for
               the reproduction)
    iterate    the aborted iterate's command n_c,k+1 + û_0, the same as `finish` without abort
               on that solver state (finite by construction, and by the line search's
               sufficient decrease never costlier than the warm start, whose first command is
               the previous plan's û_1 for the same interval [k+1, k+2): with no progress at
               all it follows the previous plan)
    keep_once  keep on the first abort of a run of consecutive aborts, the iterate from the
               second on (one slow solve changes nothing; a run of them cannot freeze the
               command)

With a non-finite previous command every policy sends the iterate. Why `iterate` is the
default: under `keep`, once a few solves overrun the command stays frozen, the error grows,
every following solve is harder and overruns too, and the craft is lost (then nearly every
step aborts); the iterate's command follows the plan however few iterations fitted.
`experiments/stress.py` measures the policies against the budget (docs/realtime.md): `iterate`
tracks at budgets below the typical solve time, where `keep` loses the craft, and `keep_once`
tracks like `iterate` but sends hundreds of stale commands and has a larger initial error.

`Trajectory.abort` records, per step, whether the solve was aborted and which command was
sent (the `Abort` code applied); `Trajectory.result` marks aborted solves as MAX_ITERATIONS
(a budget hit). The wall time of every step (error state, warm start, iterations and decision)
is recorded. `slowed_clock` scales the clock, to simulate a computer `slowdown` times slower:
every interval the runner measures, and so every comparison with the budget and the recorded
solve times, is multiplied by `slowdown`.

This is a Python loop over samples around jitted pieces, so its timings include dispatch;
`closed_loop` is the deterministic, fully jitted alternative (a fixed iteration budget, no
clock). Both run the same sample step (`nmpc_jax.sim.sample`: `observe`, the controller,
`advance`), the runner with the controller in phases (a `PhasedController`). A sample costs
one jitted call when its solve is done within the first chunk:

    start:  `observe` (measure y_k with a new noise key; with an estimator its update and the
            online re-trim of the window), `prepare`, the first `chunk` iterations, and,
            speculatively, `finish` (no abort) and `advance` (the plant step over [k, k+1)
            with the command acting now, and the filter's prediction, which no decision at k
            changes); used as they are when the solve is done
    (otherwise more chunks of `iterate`, each ending with a host check of `done` and the
    clock, then)
    end:    `finish` (with the policy's `Abort` code if the budget ran out) and the plant
            step again (the prediction made in start stands)

The measurement and the plant step are computed inside these calls, so the recorded wall
time also holds their (small) computation. The controller, plant and reference are
flattened once into device arrays, so a call passes a flat tuple of arrays (jax's fast C++
dispatch path) instead of flattening the dataclass pytrees in Python at every call.

Threads: for one controller in real time, run the process pinned to one core
(`taskset -c 0 python ...`): XLA's CPU thread pool costs more than it gains on operations
this small. `python benchmarks/run.py --only threads` measures it against the default and
against `XLA_FLAGS=--xla_cpu_multi_thread_eigen=false` (docs/benchmarks.md gives the figures).
"""

from __future__ import annotations

import functools
import math
import time
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from nmpc_jax._util.checks import is_int, is_real, require
from nmpc_jax.control.controller import Abort, PhasedController
from nmpc_jax.sim.closed_loop import (
    Trajectory,
    assemble_trajectory,
    check_sensors,
    check_task,
    resolve_steps,
    wave_record,
)
from nmpc_jax.sim.plant import Plant
from nmpc_jax.sim.sample import (
    advance,
    follow,
    initial_input,
    initial_prior,
    initial_status,
    observe,
    record,
)


@functools.partial(jax.jit, static_argnames="treedef")
def _start(treedef, leaves, state, s, key, k, n, acting, ts, prior, status=None):
    """`observe`, prepare and the first chunk; speculatively, finish (not aborted) and
    `advance` (module docstring). On a path (`status` not None) also the path's status of
    this sample: a completed path holds the run (the solve skipped, the plant held)."""
    controller, plant, ref, sensors, estimator = jax.tree_util.tree_unflatten(treedef, leaves)
    horizon = None if estimator is None else controller.problem.horizon
    time = jnp.asarray(k, ts.dtype) * ts  # t_k, used in waves and with sensor faults
    obs = observe(plant, sensors, estimator, ref, horizon, s, key, k, prior, time)
    estimate = record(obs)
    active = True
    if status is not None:
        status = follow(ref, status, s)
        active = ~status.complete
    prepared = controller.iterate(controller.prepare(state, obs.fed, obs.reference, k, active), n)
    # what `_end` gives when this first chunk finished the solve (not aborted)
    new_state, out = controller.finish(state, prepared, jnp.asarray(Abort.NONE, jnp.int32))
    nxt = advance(plant, s, acting, ts, estimator, obs.posterior, time)
    plant_step = _held(nxt.plant, s, active)
    return (prepared, obs.measured, obs.key, (new_state, out, plant_step), nxt.prior, estimate,
            obs.wave, status)  # fmt: skip


def _held(step, s, active):
    """The plant step, or on a completed path the plant held (state s, applied modes 0)."""
    if active is True:
        return step
    return step._replace(
        state=jnp.where(active, step.state, s),
        applied=jnp.where(active, step.applied, jnp.zeros_like(step.applied)),
    )


@functools.partial(jax.jit, static_argnames="treedef")
def _iterate(treedef, leaves, prepared, n):
    controller = jax.tree_util.tree_unflatten(treedef, leaves)[0]
    return controller.iterate(prepared, n)


@functools.partial(jax.jit, static_argnames="treedef")
def _end(treedef, leaves, state, prepared, abort, s, acting, ts, k, status=None):
    controller, plant = jax.tree_util.tree_unflatten(treedef, leaves)[:2]
    state, out = controller.finish(state, prepared, abort)
    time = jnp.asarray(k, ts.dtype) * ts
    active = True if status is None else ~status.complete
    # `_start` made the prediction
    return state, out, _held(advance(plant, s, acting, ts, time=time).plant, s, active)


ABORT_POLICIES = ("iterate", "keep_once", "keep")
DEFAULT_ABORT_POLICY = "iterate"
# the most consecutive aborts that keep the previous command; later ones send the iterate
_KEPT_IN_A_ROW = {"iterate": 0, "keep_once": 1, "keep": math.inf}


def check_abort_policy(abort_policy) -> str:
    """`abort_policy` if it is one of ABORT_POLICIES (ValueError naming it otherwise)."""
    if not isinstance(abort_policy, str) or abort_policy not in ABORT_POLICIES:
        raise ValueError(
            f"abort_policy: unknown option {abort_policy!r}; allowed: {list(ABORT_POLICIES)}"
        )
    return abort_policy


def check_runner_arguments(budget, chunk, abort_policy) -> None:
    """`run_realtime`'s own arguments, ValueError naming the first bad one: budget None (1.25
    T_s) or a finite number ≥ 0 s, chunk an integer ≥ 1, abort_policy one of ABORT_POLICIES."""
    ok = budget is None or (is_real(budget) and float(budget) >= 0)
    require(ok, "budget", "must be None or a finite number ≥ 0 s", budget)
    require(is_int(chunk) and chunk >= 1, "chunk", "must be an integer ≥ 1", chunk)
    check_abort_policy(abort_policy)


def abort_code(abort_policy: str, overruns: int) -> int:
    """The `Abort` code the runner asks `NMPC.finish` for when a solve is aborted as the
    `overruns`-th (≥ 1) of consecutive aborted solves: KEEP while overruns ≤ the policy's
    limit (iterate: 0, keep_once: 1, keep: ∞), else ITERATE."""
    if overruns < 1:
        raise ValueError(f"overruns: must be ≥ 1 for an aborted solve, got {overruns}")
    limit = _KEPT_IN_A_ROW[check_abort_policy(abort_policy)]
    return Abort.KEEP if overruns <= limit else Abort.ITERATE


def slowed_clock(
    slowdown: float, clock: Callable[[], float] = time.perf_counter
) -> Callable[[], float]:
    """A clock for `run_realtime` that simulates a computer `slowdown` times slower: it reads
    slowdown · clock(), so every interval t₁ − t₀ the runner measures (and compares with its
    budget, and records as `solve_time`) is multiplied by `slowdown`. slowdown: finite, > 0
    (1: the clock itself)."""
    ok = isinstance(slowdown, (int, float, np.integer, np.floating)) and not isinstance(
        slowdown, bool
    )
    if not ok or not (math.isfinite(slowdown) and slowdown > 0):
        raise ValueError(f"slowdown: must be a finite number > 0, got {slowdown!r}")
    if slowdown == 1:
        return clock
    factor = float(slowdown)
    return lambda: factor * clock()


def device_leaves(tree):
    """(treedef, leaves as device arrays): Python numbers become weakly typed arrays, as jit
    would make them at every call."""
    leaves, treedef = jax.tree_util.tree_flatten(tree)
    return treedef, tuple(jax.device_put(leaf) for leaf in leaves)


def run_realtime(
    controller: PhasedController,
    plant: Plant,
    ref,
    s0,
    key=None,
    steps: int | None = None,
    budget: float | None = None,
    chunk: int = 2,
    clock: Callable[[], float] = time.perf_counter,
    abort_policy: str = DEFAULT_ABORT_POLICY,
    sensors=None,
    estimator=None,
) -> Trajectory:
    """Simulate like `closed_loop`, but with a wall-clock budget [s] per solve.

    controller: a `PhasedController` (prepare/iterate/finish: an `NMPC`, a
    `RecoverySupervisor` over one; ValueError naming `controller` otherwise);
    budget: seconds per sample ≥ 0 (default 1.25 T_s); chunk ≥ 1: iterations per jitted call;
    clock: seconds, read at the start of a step, before each further chunk and at its end
    (`slowed_clock` simulates a slower computer); abort_policy: one of ABORT_POLICIES, the
    command sent when the budget aborts a solve (module docstring; default `iterate`).
    sensors, estimator: as in `closed_loop` (the filter's update and the online re-trim of the
    window run inside each timed step before the solve, and its prediction in the same call:
    their time counts against the budget, as on a craft).
    Returns a Trajectory whose `solve_time` holds the measured wall time of each step, whose
    `result` marks aborted solves as MAX_ITERATIONS (a budget hit) and whose `abort` holds
    the `Abort` code applied at each step; with an estimator, its records as `closed_loop`'s.
    """
    if not isinstance(controller, PhasedController):
        raise ValueError(
            "controller: the wall-clock runner needs a PhasedController (init/step and "
            f"prepare/iterate/finish), got {type(controller).__name__}"
        )
    check_runner_arguments(budget, chunk, abort_policy)
    check_task(controller, ref)
    prob = controller.problem
    ts = float(prob.sample_time)
    budget = 1.25 * ts if budget is None else float(budget)
    check_sensors(controller, sensors, estimator, ref)
    steps = resolve_steps(controller, ref, steps)
    key = jax.random.PRNGKey(0) if key is None else key
    chunk_arr = jnp.asarray(chunk, jnp.int32)
    treedef, leaves = device_leaves((controller, plant, ref, sensors, estimator))
    ts_arr = jax.device_put(ts)
    codes = {c: jax.device_put(np.int32(c)) for c in (Abort.NONE, Abort.KEEP, Abort.ITERATE)}
    ks = [jax.device_put(np.int32(k)) for k in range(steps)]  # the sample indices, uploaded once

    state = controller.init(ref, None)
    acting = initial_input(ref)
    s = jnp.asarray(s0)
    prior = initial_prior(estimator, s.dtype)
    status = initial_status(ref, s.dtype)
    states, ys, outs, applied, solve_time, estimates = [], [], [], [], [], []
    waves, completed = [], []
    # Compile every jitted piece before the clock runs: one untimed call of each on the first
    # sample's arguments (results discarded), so no compile lands inside a timed step (the
    # first sample whose solve needs a second chunk would otherwise compile `_iterate` and
    # `_end` and abort on the budget).
    warm = _start(treedef, leaves, state, s, key, ks[0], chunk_arr, acting, ts_arr, prior,
                  status)  # fmt: skip
    warm_status = warm[-1]
    warm = _iterate(treedef, leaves, warm[0], chunk_arr)
    jax.block_until_ready(_end(treedef, leaves, state, warm, codes[Abort.NONE], s, acting, ts_arr,
                               ks[0], warm_status))  # fmt: skip
    overruns = 0  # consecutive aborted solves, up to this step
    for k in range(steps):
        start = clock()
        prepared, y, key, ended, prior, estimate, wave, status = _start(
            treedef, leaves, state, s, key, ks[k], chunk_arr, acting, ts_arr, prior, status
        )
        first = True
        while True:
            done = bool(prepared.solver.done)
            elapsed = clock() - start
            if done or elapsed > budget:
                break
            prepared = _iterate(treedef, leaves, prepared, chunk_arr)
            first = False
        overruns = 0 if done else overruns + 1
        if not (done and first):
            code = Abort.NONE if done else abort_code(abort_policy, overruns)
            ended = _end(treedef, leaves, state, prepared, codes[code], s, acting, ts_arr, ks[k],
                         status)  # fmt: skip
        state, out, nxt = ended
        jax.block_until_ready(out)
        solve_time.append(clock() - start)
        acting = out.command
        s = nxt.state
        states.append(s)
        ys.append(y)
        outs.append(out)
        applied.append(nxt.applied)
        estimates.append(estimate)
        waves.append(wave)
        completed.append(None if status is None else status.complete)

    def stacked(records):
        return jax.tree_util.tree_map(
            lambda *rows: jnp.asarray(np.stack([np.asarray(v) for v in rows])), *records
        )

    states = stacked(states)
    wave_motion = None if plant.waves is None else stacked(waves)
    return assemble_trajectory(
        ref,
        s0,
        states,
        stacked(ys),
        stacked(outs),
        stacked(applied),
        stacked(solve_time),
        jnp.zeros(steps, bool),  # the wall-clock runner has no stop rule
        None if estimator is None else stacked(estimates),
        wave_record(plant, wave_motion, states, steps * ts),
        None if status is None else stacked(completed),
    )
