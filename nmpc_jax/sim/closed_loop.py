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

The sample step (measure, estimate, window; the controller; the plant step and the filter's
prediction) is `nmpc_jax.sim.sample`'s, which the wall-clock runner calls too.

On a path (`ref` a `nmpc_jax.PathTask`, for a path-following controller: `PathNMPC`,
`LOSGuidance`) the run lasts the task's K samples. Each sample the progress s*_k of spec §11
is taken on the true position (`sample.follow`); from the first sample at which the path is
complete (s*_k ≥ S − 0.5 m) the run is held as the stop rule holds a stopped one (the
controller called with active=False, the plant held, applied modes 0), marked in
`Trajectory.completed`, so that every run of a path has K samples and runs stay batchable.
The stop rule's error is the cross-track error (spec §11: a run whose craft is more than
`stop_error` from the path is lost). The controller's `ControlOutput.target` is recorded as the
run's reference (`eta_ref`, `trim_n`, `progress`, `reference_feasible`).

Sensors and estimator (optional, both None by default: the measurement is
`nmpc_jax.sim.plant.measure`, y = [η, ν_r], and the controller reads it). `sensors`
(`nmpc_jax.estimation.sensors.Sensors`) replaces the measurement by its suite's (`paper` or `gnss`).
With an `estimator` (`nmpc_jax.estimation.estimator.CurrentEKF`) each sample k runs, before the
controller: the filter's update with y_k (skipped, and flagged, where y_k is not finite); the
reference window k … k + N re-trimmed for the current estimate V̂_f,k
(`nmpc_jax.estimation.online_reference.current_aware_reference`, N the controller problem's
horizon); the controller fed y = [η̂, ν̂_r] and that reference; then, after it, the filter's
prediction to k + 1 with the command acting during [k, k+1). `Trajectory.eta_ref` and `trim_n` then
hold the online, current-aware pose (crab heading) and trim input of each sample.

Waves (`plant.waves`, `nmpc_jax.sim.plant`): sample k runs at t_k = k T_s; the state stays the
LF motion (what the errors are measured on), the sensors see the total motion, and
`Trajectory.wave_motion` records the WF motion η_w of every sample (total pose = LF + η_w).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from nmpc_jax._util.checks import is_concrete, require
from nmpc_jax.control.controller import ControlOutput
from nmpc_jax.sim.plant import Plant, wave_pose
from nmpc_jax.sim.sample import (
    EstimateRecord,
    advance,
    follow,
    initial_input,
    initial_prior,
    initial_status,
    is_path,
    observe,
    record,
)


class Trajectory(NamedTuple):
    """A closed-loop run of K samples.

    time: (K + 1,) [s]; state: (K + 1, 8) plant states s_0 … s_K; eta_ref: (K + 1, 3);
    trim_n: (K + 1, 2) the reference trim inputs; measured: (K, 6); command: (K, 2) the modes
    sent at step k (they act during [k+1, k+2)); decided: (K, 2) before saturation; applied:
    (K, 2) the modes the propellers turned at during [k, k+1); iterations, result, evaluations:
    (K,) int; cost: (K,) the horizon cost at the solution; solve_time: (K,) wall time [s]
    (NaN where the run was a jitted scan, which cannot time its steps); fallback: (K,) int
    the controller's `nmpc_jax.control.controller.Fallback` code (0: its own solution, 1: the
    shifted previous solution, 2: the trim input), nonzero where a solve failed; abort: (K,) int the
    `nmpc_jax.control.controller.Abort` code of each step (0: not aborted; 1: the wall-clock runner
    aborted the solve and sent the previous command again; 2: it aborted and sent the aborted
    iterate's command; always 0 in the jitted closed loop, which has no clock); stopped: (K,) bool,
    True from the sample at which the stop rule ended the run (module docstring; all False
    without one): state k + 1 repeats state k there and step k's solve was skipped.

    With an estimator (module docstring; None without one): estimate: (K, 8) the filter's
    posterior ẑ_k = [η̂, ν̂_r, V̂_fx, V̂_fy] at sample k, after its update with y_k;
    estimate_var: (K, 8) the diagonal of its covariance; skipped: (K,) bool, True where the
    update was skipped (a non-finite measurement); reference_feasible: (K,) bool, False where
    the online trim of sample k was projected (the craft cannot fly it under V̂_f);
    rejected: (K,) bool, True where the filter's gate rejected the position fix (None without
    a gate).

    In waves (None without): wave_motion: (K + 1, 3) the WF motion η_w [m, m, rad] at each
    sample, so that the total pose is state[:, :3] + wave_motion.

    On a path (module docstring; None for a reference): eta_ref and trim_n are the target the
    controller chose (its pose [p(s), ψ_c] and trim at sample k, and at stage 1 of the last
    sample for sample K); progress: (K + 1,) the target's arc length s [m] alike;
    reference_feasible: (K,) its trim flown without projection; completed: (K,) bool, True
    from the sample at which the path was completed (the run is held there, as when
    `stopped`).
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
    estimate: jax.Array | None = None
    estimate_var: jax.Array | None = None
    skipped: jax.Array | None = None
    reference_feasible: jax.Array | None = None
    rejected: jax.Array | None = None
    wave_motion: jax.Array | None = None
    progress: jax.Array | None = None
    completed: jax.Array | None = None


def closed_loop_unchecked(
    controller,
    plant: Plant,
    ref,
    s0,
    key,
    steps: int,
    sample_time,
    stop_error=None,
    sensors=None,
    estimator=None,
):
    """The closed loop's `lax.scan` (`closed_loop` without its checks and its `jit`): a building
    block for batched loops and differentiable objectives; returns the `Trajectory`."""
    if is_path(ref):
        return _path_loop(controller, plant, ref, s0, key, steps, sample_time, stop_error,
                          sensors, estimator)  # fmt: skip
    ctrl0 = controller.init(ref, None)
    first = ref.n[0]
    gated = stop_error is not None  # static: None traces the ungated program
    horizon = None if estimator is None else controller.problem.horizon

    def body(carry, k):
        s, ctrl, acting, key, live, prior = carry
        time = jnp.asarray(k, s0.dtype) * sample_time  # t_k: in waves, with sensor faults
        obs = observe(plant, sensors, estimator, ref, horizon, s, key, k, prior, time)
        estimate = record(obs)
        if gated:
            e = jnp.hypot(s[0] - ref.eta[k, 0], s[1] - ref.eta[k, 1])
            live = live & (e <= stop_error)  # a NaN error stops the run too
            ctrl, out = controller.step(ctrl, obs.fed, obs.reference, k, active=live)
        else:
            ctrl, out = controller.step(ctrl, obs.fed, obs.reference, k)
        nxt = advance(plant, s, acting, sample_time, estimator, obs.posterior, time)
        state, applied = nxt.plant.state, nxt.plant.applied
        if gated:
            state = jnp.where(live, state, s)
            applied = jnp.where(live, applied, jnp.zeros_like(applied))
        carry = (state, ctrl, out.command, obs.key, live, nxt.prior)
        return carry, (state, obs.measured, out, applied, ~live, estimate, obs.wave)

    init = (s0, ctrl0, first, key, jnp.ones((), bool), initial_prior(estimator, s0.dtype))
    _, (states, ys, outs, applied, stopped, estimates, waves) = jax.lax.scan(
        body, init, jnp.arange(steps)
    )
    solve_time = jnp.full(steps, jnp.nan, dtype=s0.dtype)  # a scan cannot time its steps
    waves = wave_record(plant, waves, states, steps * sample_time)
    return assemble_trajectory(
        ref, s0, states, ys, outs, applied, solve_time, stopped, estimates, waves
    )


def wave_record(plant: Plant, waves, states, end_time):
    """The WF motion of samples 0 … K: (K + 1, 3) from the samples' own, waves: (K, 3), and
    that of the last state s_K at t_K = `end_time`; None without waves."""
    if plant.waves is None:
        return None
    last, _ = wave_pose(plant, states[-1], end_time)
    return jnp.concatenate([waves, last[None]])


def _path_loop(controller, plant, task, s0, key, steps, sample_time, stop_error, sensors,
               estimator):  # fmt: skip
    """`closed_loop_unchecked` on a path (module docstring)."""
    ctrl0 = controller.init(task, None)
    gated = stop_error is not None

    def body(carry, k):
        s, ctrl, acting, key, live, prior, status = carry
        time = jnp.asarray(k, s0.dtype) * sample_time  # t_k: in waves, with sensor faults
        obs = observe(plant, sensors, estimator, task, None, s, key, k, prior, time)
        estimate = record(obs)
        status = follow(task, status, s)
        if gated:
            live = live & (status.error <= stop_error)  # a NaN position stops the run too
        active = live & ~status.complete
        ctrl, out = controller.step(ctrl, obs.fed, obs.reference, k, active=active)
        nxt = advance(plant, s, acting, sample_time, estimator, obs.posterior, time)
        state = jnp.where(active, nxt.plant.state, s)
        applied = jnp.where(active, nxt.plant.applied, jnp.zeros_like(nxt.plant.applied))
        carry = (state, ctrl, out.command, obs.key, live, nxt.prior, status)
        held = (~live, status.complete & live)
        return carry, (state, obs.measured, out, applied, held, estimate, obs.wave)

    init = (s0, ctrl0, initial_input(task), key, jnp.ones((), bool),
            initial_prior(estimator, s0.dtype), initial_status(task, s0.dtype))  # fmt: skip
    _, (states, ys, outs, applied, held, estimates, waves) = jax.lax.scan(
        body, init, jnp.arange(steps)
    )
    solve_time = jnp.full(steps, jnp.nan, dtype=s0.dtype)
    stopped, completed = held
    waves = wave_record(plant, waves, states, steps * sample_time)
    return assemble_trajectory(task, s0, states, ys, outs, applied, solve_time, stopped,
                               estimates, waves, completed)  # fmt: skip


def assemble_trajectory(
    ref,
    s0,
    states,
    measured,
    outputs: ControlOutput,
    applied,
    solve_time,
    stopped,
    estimates: EstimateRecord | None = None,
    wave_motion=None,
    completed=None,
) -> Trajectory:
    """The `Trajectory` of K samples from their records: s0: (8,); states: (K, 8) s_1 … s_K;
    measured: (K, 6); outputs: the controller's `ControlOutput`s stacked over the samples
    (every field with a leading axis K); applied: (K, 2); solve_time: (K,); stopped: (K,)
    bool; estimates: the samples' `EstimateRecord`s stacked (None without an estimator);
    wave_motion: (K + 1, 3) η_w of samples 0 … K (`wave_record`; None without waves);
    completed: (K,) bool on a path (None on a reference). eta_ref and trim_n are the
    reference's samples 0 … K, or with an estimator the online window's: stage 0 of each
    sample's window, and stage 1 of the last one for sample K; on a path the same of the
    controller's targets (`ControlOutput.target`)."""
    steps = measured.shape[0]
    records = {}
    if outputs.target is not None:
        target = outputs.target
        join = lambda a: jnp.concatenate([a[:, 0], a[-1:, 1]])  # noqa: E731
        eta_ref, trim_n = join(target.eta), join(target.n)
        records = dict(progress=join(target.progress), reference_feasible=target.feasible)
    else:
        eta_ref, trim_n = ref.eta[: steps + 1], ref.n[: steps + 1]
    if estimates is not None:
        if estimates.eta_window is not None:
            eta_ref = jnp.concatenate([estimates.eta_window[:, 0], estimates.eta_window[-1:, 1]])
            trim_n = jnp.concatenate([estimates.n_window[:, 0], estimates.n_window[-1:, 1]])
            records["reference_feasible"] = estimates.reference_feasible
        records |= dict(
            estimate=estimates.estimate,
            estimate_var=estimates.estimate_var,
            skipped=estimates.skipped,
            rejected=estimates.rejected,
        )
    return Trajectory(
        time=ref.time[: steps + 1],
        state=jnp.concatenate([jnp.asarray(s0)[None], states]),
        eta_ref=eta_ref,
        trim_n=trim_n,
        measured=measured,
        command=outputs.command,
        decided=outputs.decided,
        applied=applied,
        iterations=outputs.iterations,
        result=outputs.result,
        evaluations=outputs.evaluations,
        cost=outputs.cost,
        solve_time=solve_time,
        fallback=outputs.fallback,
        abort=outputs.abort,
        stopped=stopped,
        wave_motion=wave_motion,
        completed=completed,
        **records,
    )


def last_sample(controller, ref) -> int:
    """The last sample k a controller may be stepped at on `ref`: its samples less one and
    the controller's preview horizon (that of its `problem`; 0 without one, and on a path,
    whose window the controller builds from the path itself)."""
    if is_path(ref):
        return np.shape(ref.time)[0] - 1
    horizon = controller.problem.horizon if hasattr(controller, "problem") else 0
    return np.shape(ref.time)[0] - 1 - horizon


def controller_sample_time(controller):
    """T_s of a controller: its problem's, or its own `sample_time` (a controller without a
    horizon problem, e.g. `LOSGuidance`)."""
    if hasattr(controller, "problem"):
        return controller.problem.sample_time
    return controller.sample_time


def resolve_steps(controller, ref, steps: int | None) -> int:
    """The number of samples to simulate: all the reference allows (`last_sample`) when
    None, else `steps`, checked to lie in that range."""
    available = last_sample(controller, ref)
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


def check_sensors(controller, sensors, estimator, ref=None) -> None:
    """ValueError unless the sensors, the estimator and the controller fit together: a `gnss`
    suite needs an estimator (the controllers read [η, ν_r]); the estimator's suite must be
    the sensors' (`paper` without sensors); on a reference, an estimator needs a controller
    with a `problem` (its horizon N: the window it re-trims)."""
    suite = "paper" if sensors is None else sensors.suite
    if estimator is None:
        if suite != "paper":
            raise ValueError(
                f"sensors.suite: the {suite!r} suite does not measure ν_r, which the controller "
                "reads: it needs an estimator"
            )
        return
    if estimator.suite != suite:
        raise ValueError(
            f"estimator.suite: {estimator.suite!r} does not match the sensors' suite {suite!r}"
        )
    if not is_path(ref) and not hasattr(controller, "problem"):
        raise ValueError("estimator: the controller needs a `problem` (its horizon N)")


def check_task(controller, ref) -> None:
    """ValueError unless the controller and the run fit together: a path-following controller
    (one whose `init` reads a `PathTask`) flies a path, and a controller with a path of its own
    (`problem.path`) flies that path (compared where both are concrete)."""
    path = getattr(getattr(controller, "problem", None), "path", None)
    follows = path is not None or getattr(controller, "follows_path", False)
    if follows != is_path(ref):
        want = "a nmpc_jax.PathTask" if follows else "a nmpc_jax.Reference"
        raise ValueError(f"ref: {type(controller).__name__} flies {want}, got {type(ref).__name__}")
    if path is None or not (is_concrete(path) and is_concrete(ref.path)):
        return
    same = jax.tree_util.tree_structure(path) == jax.tree_util.tree_structure(ref.path) and all(
        np.array_equal(np.asarray(a), np.asarray(b))
        for a, b in zip(jax.tree_util.tree_leaves(path), jax.tree_util.tree_leaves(ref.path))
    )
    require(same, "ref.path", "must be the controller's path (problem.path)", "another path")


def closed_loop(
    controller,
    plant: Plant,
    ref,
    s0,
    key=None,
    steps: int | None = None,
    sample_time=None,
    stop_error: float | None = None,
    sensors=None,
    estimator=None,
):
    """Simulate `steps` samples (default: all the reference has, K) from plant state s0: (8,).

    The command acting during the first sample is the trim input of sample 0. `sample_time`
    defaults to the controller problem's. stop_error: None (default) or a position error [m]
    beyond which the run stops (module docstring). sensors: None (`plant.measure`) or a
    `Sensors` suite; estimator: None or a `CurrentEKF`, run before the controller with the
    reference re-trimmed online for its current estimate (module docstring). Jitted
    (compiled once per controller structure, `steps`, whether there is a stop rule, the
    sensors' suite and the estimator's static fields); `jax.vmap` it over plants, controllers'
    leaves, initial states or keys.
    """
    check_task(controller, ref)
    steps = resolve_steps(controller, ref, steps)
    stop_error = check_stop_error(stop_error)
    if sample_time is None:
        sample_time = controller_sample_time(controller)
    key = jax.random.PRNGKey(0) if key is None else key
    check_sensors(controller, sensors, estimator, ref)
    return _closed_loop_jit(
        controller, plant, ref, s0, key, steps, sample_time, stop_error, sensors, estimator
    )
