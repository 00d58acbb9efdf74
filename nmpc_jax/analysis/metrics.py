"""Closed-loop metrics: tracking errors, actuation validity and effort, solver statistics.

Definitions (per run of K samples, t_k = k T_s):
- position error e_k = ‖p_k − p_c,k‖ [m] (inertial), over k = 0 … K; the `_after_30s` figures
  over the samples from t = settle_time (30 s) on, or over the last sample of a shorter run;
- heading error |wrap(ψ_k − ψ_c,k)| [rad];
- in waves (spec §10) the errors above are those of the LF pose, the plant's state, which a
  controller can and should control: `position_error_lf_mean_after_30s_m` is
  `position_error_mean_after_30s_m`, and `position_error_total_mean_after_30s_m` is the same
  figure for the total pose p_k + p_w,k (`Trajectory.wave_motion`; equal in calm water);
  `actuator_activity_rms_after_30s` = √(mean_k ‖n_k − n_{k−1}‖²) [rad/s per sample] over the
  steps k from t = settle_time on of the *applied* inputs n_k: (2,) (`Trajectory.applied`),
  both inputs together: what chasing the WF motion wears out, and wave filtering brings down;
- validity violations: samples whose *commanded* modes break |n_d| ≤ n_c (a reversed
  propeller asked for; the NMPC's saturated commands never do);
- control effort: the RMS over samples of ‖n_cmd,k − n_c,k+1‖ [rad/s], the commanded modes'
  distance from the trim input of the sample they act on (a steady trim costs nothing);
- control variation: the mean of ‖n_cmd,k − n_cmd,k−1‖ [rad/s] (how much the actuators move);
- solver statistics over the steps: iterations, `budget_hits` (solves that ran out of their
  budget: MAX_EVALUATIONS, and MAX_ITERATIONS unless the solver runs a fixed number of
  iterations per sample, `budget_hit_codes`), `solve_failures` (LINE_SEARCH_FAILED or
  NONFINITE, `SOLVE_FAILURES`), and, where the steps were timed (the wall-clock runner), the
  wall time per step, the aborts
  (steps whose solve the runner aborted at its budget, `Trajectory.abort` ≠ 0) and
  `aborts_kept` (those of them that sent the previous command again, `Abort.KEEP`);
- current estimate (runs with an estimator, `Trajectory.estimate`): the RMS over the samples
  k ≥ 30 s of the record of ‖V̂_f,k − V_f‖ [m/s], the filter's current estimate after its
  update at k against the true current (`current_estimate_error_rms_after_30s_mps`), and the
  updates skipped for a non-finite measurement (`estimate_updates_skipped`);
- fallbacks: steps where the controller did not use its own solution because its solve failed
  (`Trajectory.fallback` SHIFTED or TRIM, see `nmpc_jax.control.controller.Fallback`);
  `recovery_steps`: steps where a recovery supervisor's feedback law was in charge
  (`Fallback.RECOVERY`, `nmpc_jax.control.supervisor`).

A run ended by the closed loop's stop rule (`Trajectory.stopped`, at sample k_s) is measured
over its record only: the errors over samples 0 … k_s, the per-step figures over steps
0 … k_s − 1 (the steps whose solves ran); `stopped_at_s` = t_{k_s} (None if it never stopped).
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from nmpc_jax.control.controller import Abort
from nmpc_jax.estimation.estimator import CURRENT
from nmpc_jax.model.craft import invalid_commands
from nmpc_jax.solvers.solution import Result

#: the result codes of a solve that failed: no decrease found (LINE_SEARCH_FAILED; its iterate
#: is the last accepted one) or a start that is not finite (NONFINITE; the controller falls
#: back, `Trajectory.fallback`)
SOLVE_FAILURES = (Result.LINE_SEARCH_FAILED, Result.NONFINITE)


def budget_hit_codes(fixed_iterations: bool = False) -> tuple[int, ...]:
    """The result codes of a budget hit, a solve that ran out of its budget before its stop
    test was met: MAX_EVALUATIONS, and MAX_ITERATIONS unless the solver runs a fixed number of
    iterations per solve (`fixed_iterations`, e.g. `nmpc_jax.RealTimeIteration`: every one of
    its solves ends at MAX_ITERATIONS by design). A wall-clock abort ends at MAX_ITERATIONS
    too, and counts (the time budget ran out).

    Not budget hits: CONVERGED; SKIPPED (no solve ran: the closed loop had stopped the run, or
    a recovery supervisor's feedback law was in charge);
    LINE_SEARCH_FAILED and NONFINITE, which are failures (`SOLVE_FAILURES`, counted apart as
    `solve_failures`): a larger budget would not have changed them, and counting them as budget
    hits would let a failing solver pass for a slow one."""
    if fixed_iterations:
        return (Result.MAX_EVALUATIONS,)
    return (Result.MAX_ITERATIONS, Result.MAX_EVALUATIONS)


def settle_index(settle_time: float, sample_time: float, samples: int) -> int:
    """The first sample of the `_after_30s` figures: the one at t = settle_time, or the last of
    a record of `samples` samples that ends sooner."""
    return min(int(round(settle_time / sample_time)), samples - 1)


def position_error(traj) -> np.ndarray:
    """e_k: (K + 1,) [m] ((B, K + 1) for a batched Trajectory)."""
    d = np.asarray(traj.state)[..., :2] - np.asarray(traj.eta_ref)[..., :2]
    return np.hypot(d[..., 0], d[..., 1])


def total_position_error(traj) -> np.ndarray:
    """‖p_k + p_w,k − p_c,k‖: (K + 1,) [m], the error of the total pose (`position_error` in
    calm water, `traj.wave_motion` None)."""
    wave = getattr(traj, "wave_motion", None)
    if wave is None:
        return position_error(traj)
    d = (np.asarray(traj.state)[..., :2] + np.asarray(wave)[..., :2]
         - np.asarray(traj.eta_ref)[..., :2])  # fmt: skip
    return np.hypot(d[..., 0], d[..., 1])


def actuator_activity(applied, first: int) -> float:
    """√(mean_k ‖n_k − n_{k−1}‖²) over the steps k ≥ max(first, 1) of applied: (K, 2) (module
    docstring); 0.0 for no such step."""
    change = np.diff(np.asarray(applied), axis=0)[max(first, 1) - 1 :]
    return float(np.sqrt(_mean(np.sum(change**2, axis=1))))


def heading_error(traj) -> np.ndarray:
    """|wrap(ψ − ψ_c)|: (K + 1,) [rad] ((B, K + 1) for a batched Trajectory)."""
    d = np.asarray(traj.state)[..., 2] - np.asarray(traj.eta_ref)[..., 2]
    return np.abs(np.pi - np.mod(np.pi - d, 2 * np.pi))


def tracking_metrics(
    traj,
    sample_time: float,
    settle_time: float = 30.0,
    solver: bool = True,
    current=None,
    vehicle=None,
    fixed_iterations: bool = False,
):
    """A flat dict of floats and ints (JSON-ready) for one run. With an estimator's records
    (`traj.estimate` not None) and the true current ν_f: (3,) given, also
    `current_estimate_error_rms_after_30s_mps` (module docstring). `vehicle`: the craft whose
    `invalid_commands` define the validity violations (default: the catamaran's rule
    |n_d| > n_c; the Otter's is a propeller outside [n_min, n_max]). `fixed_iterations`: the
    solver runs a set number of iterations per sample (its `fixed_iterations`, e.g.
    `nmpc_jax.RealTimeIteration`), so MAX_ITERATIONS is no budget hit (`budget_hit_codes`)."""
    stopped = np.asarray(traj.stopped, bool)
    live = ~stopped  # the steps whose solves ran
    k_s = int(np.argmax(stopped)) if stopped.any() else None
    e = position_error(traj)[: None if k_s is None else k_s + 1]
    h = heading_error(traj)[: e.size]
    cmd = np.asarray(traj.command)[live]
    trim_next = np.asarray(traj.trim_n)[1:][live]
    settle = settle_index(settle_time, sample_time, e.size)
    if vehicle is None:
        invalid = np.abs(cmd[:, 1]) > cmd[:, 0]
    else:
        invalid = np.asarray(invalid_commands(vehicle, jnp.asarray(cmd)))
    out = {
        "position_error_mean_m": float(e.mean()),
        "position_error_max_m": float(e.max()),
        "position_error_rms_m": float(np.sqrt(np.mean(e**2))),
        "position_error_mean_after_30s_m": float(e[settle:].mean()),
        "position_error_max_after_30s_m": float(e[settle:].max()),
        "position_error_lf_mean_after_30s_m": float(e[settle:].mean()),
        "position_error_total_mean_after_30s_m": float(
            total_position_error(traj)[: e.size][settle:].mean()
        ),
        "actuator_activity_rms_after_30s": actuator_activity(
            np.asarray(traj.applied)[: e.size - 1], settle
        ),
        "heading_error_mean_rad": float(h.mean()),
        "validity_violations": int(np.sum(invalid)),
        "control_effort": float(np.sqrt(_mean(np.sum((cmd - trim_next) ** 2, axis=1)))),
        "control_variation": _mean(np.linalg.norm(np.diff(cmd, axis=0), axis=1)),
        "finite": bool(np.all(np.isfinite(np.asarray(traj.state)))),
        "fallbacks": int(np.sum(np.isin(np.asarray(traj.fallback)[live], (1, 2)))),
        "recovery_steps": int(np.sum(np.asarray(traj.fallback)[live] == 3)),
        "stopped_at_s": None if k_s is None else float(np.asarray(traj.time)[k_s]),
    }
    if getattr(traj, "estimate", None) is not None and current is not None:
        est = np.asarray(traj.estimate)[: e.size - 1, CURRENT]
        miss = np.linalg.norm(est - np.asarray(current, float)[:2], axis=1)[settle:]
        out["current_estimate_error_rms_after_30s_mps"] = float(np.sqrt(_mean(miss**2)))
        out["estimate_updates_skipped"] = int(np.sum(np.asarray(traj.skipped)[live]))
    if solver and cmd.shape[0] > 0:
        it = np.asarray(traj.iterations)[live]
        res = np.asarray(traj.result)[live]
        out.update(
            iterations_mean=float(it.mean()),
            iterations_max=int(it.max()),
            budget_hits=int(np.sum(np.isin(res, budget_hit_codes(fixed_iterations)))),
            solve_failures=int(np.sum(np.isin(res, SOLVE_FAILURES))),
        )
        times = np.asarray(traj.solve_time)[live]
        if np.all(np.isfinite(times)):
            abort = np.asarray(traj.abort)[live]
            out.update(
                solve_time_mean_s=float(times.mean()),
                solve_time_median_s=float(np.median(times)),
                solve_time_p99_s=float(np.percentile(times, 99)),
                solve_time_max_s=float(times.max()),
                aborts=int(np.sum(abort != Abort.NONE)),
                aborts_kept=int(np.sum(abort == Abort.KEEP)),
            )
    return out


def _mean(x) -> float:
    """The mean, 0.0 for no values (a run stopped before its second step)."""
    return float(np.mean(x)) if np.size(x) else 0.0
