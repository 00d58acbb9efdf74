"""The sample step of every closed loop: what happens at sample k around the controller.

    observe   y_k = the measurement of the plant state s_k (`nmpc_jax.sim.plant.measure`, or
              the sensor suite's), with a new noise key; with an estimator: its prior (the
              filter's `init` on y_0 at k = 0), its update with y_k, the reference window
              k … k + N re-trimmed for the current estimate V̂_f,k
              (`nmpc_jax.estimation.online_reference.current_aware_reference`, N the
              controller problem's horizon), or on a path (a `PathTask`) the task told V̂_f,k
              (the controller builds its window from it), and the controller fed
              y = [η̂, ν̂_r]; without one, the controller is fed y_k and the reference or
              task as it is
    follow    on a path: the progress s*_k of spec §11 on the true position (the nearest
              point within [s*_{k−1} − 5 m, s*_{k−1} + 20 m]), the cross-track error, and
              whether the path is complete (s*_k ≥ S − 0.5 m: from then on the run is held)
    (the controller: `step`, or the wall-clock runner's prepare/iterate/finish)
    advance   the plant over [k, k + 1) with the command acting then (decided at k − 1), and
              the filter's prediction to k + 1 with that command

In waves (`plant.waves`) the measurement is that of the total motion: the suite's y_k of the LF
state plus the WF motion's part (`nmpc_jax.estimation.sensors.wave_measurement` of
`nmpc_jax.sim.plant.wave_pose` at t_k = `time`); the sensors' faults (`Sensors.faults`) come
last, from a key of their own (the noise key folded with 1, so the noise is the same with and
without them). Both need `time` = t_k = k T_s; the plant step in waves too.

Neither half reads the controller's decision at k (it acts from k + 1 on), so the wall-clock
runner may advance before the solve has finished. `record` is what a `Trajectory` keeps of a
sample's estimate. The jitted closed loop (`nmpc_jax.sim.closed_loop`, vmapped by
`nmpc_jax.sim.batch`) and the wall-clock runner (`nmpc_jax.sim.realtime`) call these.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from nmpc_jax._util.checks import require
from nmpc_jax.estimation.online_reference import AwareStages, current_aware_reference
from nmpc_jax.estimation.sensors import wave_measurement
from nmpc_jax.ocp.path import cross_track_error, progress_step
from nmpc_jax.ocp.path_task import PathTask
from nmpc_jax.sim.plant import Plant, PlantStep, measure, plant_step, wave_pose

#: a path is complete once its progress s* reaches S − this [m] (spec §11)
COMPLETION_TOLERANCE = 0.5


class Observation(NamedTuple):
    """What sample k observes, before the controller. measured: (6,) y_k; fed: (6,) what the
    controller reads (y_k, or the estimate's [η̂, ν̂_r]); reference: the `Reference` the
    controller reads (the window re-trimmed for V̂_f,k with an estimator); key: the key of the
    next sample. With an estimator (None without one): posterior: the filter's `EKFState`
    after its update with y_k; skipped: () bool, True where the update was skipped (y_k not
    finite); stages: the window's `AwareStages` (N + 1 stages); rejected: () bool, the gate
    rejected the position fix (None without a gate). wave: (3,) the plant's WF motion η_w at
    sample k (None without waves)."""

    measured: jax.Array
    fed: jax.Array
    reference: Any
    key: jax.Array
    posterior: Any = None
    skipped: jax.Array | None = None
    stages: AwareStages | None = None
    rejected: jax.Array | None = None
    wave: jax.Array | None = None


class Advance(NamedTuple):
    """What sample k hands to sample k + 1. plant: the `PlantStep` over [k, k + 1) (the state
    s_{k+1}: (8,) and the inputs applied: (2,)); prior: the filter's prior `EKFState` at
    k + 1 (None without an estimator)."""

    plant: PlantStep
    prior: Any = None


class EstimateRecord(NamedTuple):
    """What a `Trajectory` keeps of sample k's estimate. estimate: (8,) the posterior mean ẑ_k;
    estimate_var: (8,) the diagonal of its covariance; skipped: () bool; reference_feasible:
    () bool, the window's stage 0 flown without projection; eta_window: (2, 3), n_window:
    (2, 2) the window's poses and trim inputs at stages 0 and 1 (the online reference of
    samples k and k + 1); rejected: () bool, the gate's rejection (None without a gate). On a
    path the window is the controller's (`ControlOutput.target`): reference_feasible,
    eta_window and n_window are None."""

    estimate: jax.Array
    estimate_var: jax.Array
    skipped: jax.Array
    reference_feasible: jax.Array
    eta_window: jax.Array
    n_window: jax.Array
    rejected: jax.Array | None = None


class PathStatus(NamedTuple):
    """Where a run on a path stands at sample k (`follow`). progress: () s*_k [m]; error: ()
    the cross-track error [m] (inf where the position is not finite); complete: () bool, the
    path completed at or before sample k."""

    progress: jax.Array
    error: jax.Array
    complete: jax.Array


def is_path(task) -> bool:
    """Whether a run flies a path (a `PathTask`) rather than a timed reference."""
    return isinstance(task, PathTask)


def initial_input(task):
    """The command acting during the first sample: the trim input of the reference's sample 0,
    or of the path's start."""
    return task.start_input if is_path(task) else task.n[0]


def initial_status(task, dtype) -> PathStatus | None:
    """The status carried into sample 0 (s* = 0, not complete), None for a reference."""
    if not is_path(task):
        return None
    zero = jnp.zeros((), dtype)
    return PathStatus(zero, zero, jnp.zeros((), bool))


def follow(task: PathTask, status: PathStatus, s) -> PathStatus:
    """Sample k's status on the path from the plant state s: (8,) and sample k − 1's status
    (module docstring; s*_k = `progress_step`, so that over a run it is `nmpc_jax.progress`
    of the positions)."""
    path, p = task.path, s[:2]
    progress = progress_step(path, status.progress, p)
    error = cross_track_error(path, p)
    error = jnp.where(jnp.isfinite(error), error, jnp.inf)
    complete = status.complete | (progress >= path.length - COMPLETION_TOLERANCE)
    return PathStatus(progress, error, complete)


def initial_prior(estimator, dtype):
    """The filter's prior carried into sample 0 (replaced there by its `init` on y_0, whose
    structure it has): `init` on zeros, or None without an estimator."""
    return None if estimator is None else estimator.init(jnp.zeros(6, dtype))


def observe(
    plant: Plant, sensors, estimator, ref, horizon: int | None, s, key, k, prior, time=None
) -> Observation:
    """Sample k's measurement and, with an estimator, its filter update and current-aware
    window (module docstring). s: (8,) the plant state s_k; key: this sample's key (split
    here: the noise uses one half, the next sample the other); k: () int; horizon: N, and
    prior: the filter's prior (`initial_prior` at k = 0), both unused without an estimator;
    time: t_k [s], needed in waves and with sensor faults."""
    key, sub = jax.random.split(key)
    y = measure(plant, s, sub) if sensors is None else sensors.measure(s, plant.current, sub)
    wave = None
    if plant.waves is not None or (sensors is not None and sensors.faults is not None):
        require(time is not None, "time", "waves and sensor faults need t_k = k T_s", time)
    if plant.waves is not None:
        wave, wave_rate = wave_pose(plant, s, time)
        y = y + wave_measurement("paper" if sensors is None else sensors.suite, wave, wave_rate)
    if sensors is not None and sensors.faults is not None:
        y = sensors.faults.apply(y, time, jax.random.fold_in(sub, 1))
    if estimator is None:
        return Observation(y, y, ref, key, wave=wave)
    prior = jax.tree_util.tree_map(lambda a, b: jnp.where(k == 0, a, b), estimator.init(y), prior)
    post, skipped, rejected = estimator.measurement_update(prior, y)
    if is_path(ref):
        told = ref._replace(current=post.current.astype(ref.current.dtype))
        return Observation(y, post.motion, told, key, post, skipped, None, rejected, wave)
    ref_k, stages = current_aware_reference(estimator.vehicle, ref, k, horizon, post.current)
    return Observation(y, post.motion, ref_k, key, post, skipped, stages, rejected, wave)


def record(observation: Observation) -> EstimateRecord | None:
    """The estimate's record of one sample (None without an estimator)."""
    if observation.posterior is None:
        return None
    post, stages = observation.posterior, observation.stages
    if stages is None:  # a path: the window is the controller's
        return EstimateRecord(post.mean, post.variance, observation.skipped, None, None, None,
                              observation.rejected)  # fmt: skip
    return EstimateRecord(post.mean, post.variance, observation.skipped, stages.feasible[0],
                          stages.eta[:2], stages.n[:2], observation.rejected)  # fmt: skip


def advance(
    plant: Plant, s, acting, sample_time, estimator=None, posterior=None, time=None
) -> Advance:
    """The plant over [k, k + 1) from s: (8,) with the command acting: (2,) held, and with an
    estimator its prediction from `posterior` (the observation's) with the same command;
    time: t_k [s], needed in waves."""
    nxt = plant_step(plant, s, acting, sample_time, time)
    prior = None if estimator is None else estimator.predict(posterior, acting)
    return Advance(nxt, prior)
