"""A path-following run's task: the path, its speed assignment and the run's clock, in place of a
timed reference (spec §11).

A trajectory-tracking run flies a `Reference`: a pose for every sample, which cannot wait for a
craft that falls behind. A path-following run flies a `PathTask`: the path (`nmpc_jax.Path`,
with its speed assignment `Path.speeds`) and the samples of the run, t_k = k T_s for
k = 0 … K, K = ceil(time_limit / T_s), time_limit = `time_factor` × the scheduled time
(default 1.5 × t(S), the time a craft flying the speed assignment takes). The closed loops
(`nmpc_jax.sim.closed_loop`, `sim.batch`, `sim.realtime`) hand the task to the controller
as they hand it a reference, track the progress s* of spec §11 on the true position, hold the
plant from the sample at which the path is completed (s* ≥ S − 0.5 m, as the stop rule holds a
stopped run), so that runs of one path all have K samples and stay batchable, and stop a run
whose cross-track error exceeds the stop rule's distance.

`current` is the current [V_fx, V_fy] [m/s] in {I} the controller is told: zero for a blind
controller, the true current for an aware one; with an estimator the closed loop replaces it,
each sample, by the filter's estimate V̂_f,k (as it re-trims a reference's window). A
controller that reads the path builds its own window from it (`nmpc_jax.path_window`).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from nmpc_jax._util.checks import is_number, is_real, require
from nmpc_jax.model.craft import trim
from nmpc_jax.model.trim import InfeasibleTrimError
from nmpc_jax.ocp.path import Path

TIME_FACTOR = 1.5  # the default run length: this many times the scheduled time


class PathTask(NamedTuple):
    """A path-following run (module docstring). path: the `Path` (with speeds); time: (K + 1,)
    the sample times [s]; start_input: (m,) the craft's trim input at the path's start (the
    command acting during the first sample); current: (2,) the current the controller is
    told [m/s] (replaced by the estimate where an estimator runs)."""

    path: Path
    time: jax.Array
    start_input: jax.Array
    current: jax.Array


def scheduled_time(path: Path) -> float:
    """t(S) [s]: the time a craft flying the path's speed assignment takes (`Path.speeds`)."""
    require(path.speeds is not None, "path.speed", "the path has no speed assignment: give "
            "one speed > 0 m/s", None)  # fmt: skip
    return float(path.scheduled_time(path.length))


def path_task(
    vehicle,
    path: Path,
    sample_time: float,
    *,
    time_factor: float = TIME_FACTOR,
    time_limit: float | None = None,
    current=None,
) -> PathTask:
    """The task of a run on `path` (it must have a speed assignment) with samples every
    `sample_time` [s] up to `time_limit` [s] (default: `time_factor` × the scheduled time),
    telling the controller `current` (None: zero; (2,) or (3,) [m/s]). The start input is the
    craft's trim at the first section's speed and curvature (no current); raises ValueError
    naming the argument out of range, or the path's start if that trim is infeasible."""
    require(isinstance(path, Path), "path", "expected a nmpc_jax.Path", type(path))
    ok = is_real(sample_time) and float(sample_time) > 0
    require(ok, "sample_time", "must be a finite number > 0 s", sample_time)
    schedule = scheduled_time(path)
    if time_limit is None:
        ok = is_number(time_factor) and time_factor > 0
        require(ok, "time_factor", "must be a finite number > 0", time_factor)
        time_limit = time_factor * schedule
    ok = is_number(time_limit) and time_limit >= sample_time
    require(ok, "time_limit", f"must be a finite number ≥ sample_time = {sample_time} s",
            time_limit)  # fmt: skip
    steps = int(math.ceil(time_limit / sample_time - 1e-9))
    speed = float(path.speeds[0])
    try:
        start = trim(vehicle, speed, float(path.curvatures[0]) * speed)
    except InfeasibleTrimError as err:
        raise InfeasibleTrimError(f"path: its start cannot be flown: {err}") from None
    vf = np.zeros(2) if current is None else np.asarray(current, float).reshape(-1)[:2]
    require(vf.shape == (2,) and bool(np.all(np.isfinite(vf))), "current",
            "must be finite [V_fx, V_fy(, 0)] m/s", current)  # fmt: skip
    dtype = path.offsets.dtype
    time = jnp.arange(steps + 1, dtype=dtype) * jnp.asarray(sample_time, dtype)
    return PathTask(path, time, jnp.asarray(start.n, dtype), jnp.asarray(vf, dtype))


def schedule_progress(path: Path, time) -> jax.Array:
    """The progress s(t) [m] of a craft on schedule (the inverse of `Path.scheduled_time`),
    clipped to [0, S]: time: (K,) [s] → (K,)."""
    section_times = path.lengths / path.speeds
    starts = jnp.cumsum(section_times) - section_times
    t = jnp.asarray(time, path.offsets.dtype)
    j = jnp.clip(jnp.searchsorted(starts, t, side="right") - 1, 0, starts.shape[0] - 1)
    s = path.offsets[j] + (t - starts[j]) * path.speeds[j]
    return jnp.clip(s, 0.0, path.length)
