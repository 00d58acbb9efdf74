"""The Monte Carlo campaign's per-run metrics and its summary (experiments/monte_carlo.py).

Per run (arrays over the runs of a batched Trajectory, e_k the position error [m]): the mean,
max and final e_k, the mean and max after 30 s (past the initial transient), the mean heading
error |wrap(ψ − ψ_c)| [rad]; `nonfinite`: any NaN/inf in the states,
measurements, commands, applied modes or costs; `diverged`: max e_k above `divergence_m`, or
non-finite; `lost`: the closed loop's stop rule ended the run (e_k above `lost_m`; its
`stop_step` k_s, −1 if never); the steps per solver result code (`nmpc_jax.Result`, 0 … 5) and
per fallback code (`nmpc_jax.Fallback`, 0 … 2); validity violations and control effort as in
`nmpc_jax.analysis.metrics`. A lost run is measured over its record (errors over samples 0 … k_s,
per-step figures over the steps whose solves ran): its stored errors are censored at the stop.
Per controller: quantiles of the mean and max error, in which a lost run counts as an infinite
error (it is worse than every run that was not lost, by how much is not simulated), as does a
non-finite one; the divergence, lost and non-finite fractions, result-code totals, budget
hits and solve failures (`nmpc_jax.analysis.metrics.budget_hit_codes`, `SOLVE_FAILURES`),
fallback totals and the worst runs (largest max error, lost ones first) with their keys and
replay commands. An infinite quantile shows as inf in summary.md and as null in metrics.json
(JSON has no infinity).

In waves (`waves=True`: runs with `Trajectory.wave_motion`), per run also docs/waves.md's
figures: the LF error after 30 s is `error_mean_after_30s` (the plant's state is the LF
motion); `total_error_mean_after_30s` the same for the total pose p + p_w;
`actuator_activity_rms_after_30s` √(mean_k ‖n_k − n_{k−1}‖²) of the applied modes over the
record's steps from 30 s on; per controller their quantiles and a table by bins of H_s
(`by_wave_height`).

On a path (`path_run_metrics`): the campaign's errors are about the target the controller
chose, over the record up to completion (as track.py's); spec §11's metrics
(`nmpc_jax.path_metrics`: the cross-track error's mean and max after 30 s, the completion time
and along-track speed, NaN where not completed) beside them; `lost` is the stop rule's on the
cross-track error (`lost_m`, spec §11's 50 m by default), `diverged` a cross-track error above
`divergence_m` anywhere in the record (or a non-finite run). Per controller: the cross-track
quantiles (a lost or non-finite run an infinite error), the completed and lost fractions, and
a table by current speed (`path_by_current_speed`).
"""

from __future__ import annotations

import pathlib

import jax
import jax.numpy as jnp
import numpy as np

import nmpc_jax as nj
from experiments import builders
from nmpc_jax.analysis import plotting
from nmpc_jax.analysis.metrics import (
    SOLVE_FAILURES,
    budget_hit_codes,
    settle_index,
    total_position_error,
)
from nmpc_jax.estimation.estimator import CURRENT

QUANTILES = (0.05, 0.25, 0.5, 0.75, 0.95, 0.99)
N_CODES = 6  # nmpc_jax.Result codes 0 … 5 (5: SKIPPED, the steps after a run was lost)
N_FALLBACKS = 3  # nmpc_jax.Fallback codes 0 … 2


# --------------------------------------------------------------------------- per-run metrics


def run_metrics(
    traj,
    sample_time: float,
    divergence_m: float,
    current=None,
    recovery: bool = False,
    vehicle=None,
    waves: bool = False,
) -> dict:
    """Per-run metrics of a batched Trajectory (numpy leaves with a leading axis B): arrays.
    With an estimator's records (`traj.estimate`) and the runs' true currents (B, 3), also
    `current_estimate_error_rms_after_30s`: the RMS of ‖V̂_f − V_f‖ over the run's record
    after 30 s [m/s] (`nmpc_jax.analysis.metrics`' definition, run by run; over the whole record
    for a run with no sample after 30 s), and `estimate_updates_skipped`. recovery: a supervised
    controller's runs (`nmpc_jax.control.supervisor`), which also get `recovery_steps`, the steps
    its recovery law was in charge (only those: the other controllers' chunk files keep their
    fields). vehicle: the craft whose `invalid_commands` count the validity violations
    (default: the catamaran's rule |n_d| > n_c, as its own). waves: runs in a seaway (their
    `wave_motion` recorded), which also get the waves metrics of the module docstring."""
    e = nj.position_error(traj)  # (B, K + 1)
    B, K = traj.stopped.shape
    stopped = np.asarray(traj.stopped, bool)  # (B, K)
    live = ~stopped  # the steps whose solves ran
    lost = stopped.any(axis=1)
    stop_step = np.where(lost, np.argmax(stopped, axis=1), -1)
    # samples 0 … k_s are the run's record (all K + 1 for a run never stopped)
    last = np.where(lost, stop_step, K)
    record = np.arange(K + 1)[None, :] <= last[:, None]  # (B, K + 1)
    settle = settle_index(30.0, sample_time, K + 1)
    fields = (traj.state, traj.measured, traj.command, traj.decided, traj.applied, traj.cost)
    bad = np.zeros(B, dtype=bool)
    for a in fields:
        bad |= ~np.all(np.isfinite(a.reshape(B, -1)), axis=1)
    # a non-finite run counts as an infinite error in every statistic (never a NaN that
    # would turn every quantile of the campaign into NaN)
    e_finite = np.where(np.isfinite(e), e, np.inf)
    err_max = _masked_max(e_finite, record)
    after = record & (np.arange(K + 1)[None, :] >= settle)
    heading = nj.heading_error(traj)  # |wrap(ψ − ψ_c)| [rad]
    heading = np.where(np.isfinite(heading), heading, np.inf)
    cmd, trim_next = traj.command, traj.trim_n[:, 1:]
    codes = np.stack([np.sum(traj.result == c, axis=1) for c in range(N_CODES)], axis=1)
    falls = np.stack([np.sum(live & (traj.fallback == c), axis=1) for c in range(N_FALLBACKS)], 1)
    n_live = np.maximum(live.sum(axis=1), 1)
    effort = np.where(live, np.sum((cmd - trim_next) ** 2, axis=-1), 0.0).sum(axis=1) / n_live
    extra = {}
    if getattr(traj, "estimate", None) is not None and current is not None:
        miss = np.asarray(traj.estimate)[..., CURRENT] - np.asarray(current)[:, None, :2]
        sq = np.sum(miss**2, axis=-1)  # (B, K): samples 0 … K − 1 (the filter runs at each)
        sq = np.where(np.isfinite(sq), sq, np.inf)
        # a run without samples after 30 s (a short or early-lost run): its whole record
        est_after = np.where(after[:, :K].any(axis=1)[:, None], after[:, :K], record[:, :K])
        extra["current_estimate_error_rms_after_30s"] = np.sqrt(_masked_mean(sq, est_after))
        extra["estimate_updates_skipped"] = np.sum(live & np.asarray(traj.skipped), axis=1)
    if recovery:
        extra["recovery_steps"] = np.sum(live & (traj.fallback == nj.Fallback.RECOVERY), axis=1)
    if waves:
        total = total_position_error(traj)
        total = np.where(np.isfinite(total), total, np.inf)
        extra["total_error_mean_after_30s"] = np.where(
            after.any(axis=1), _masked_mean(total, after), total[np.arange(B), last]
        )
        extra["actuator_activity_rms_after_30s"] = _activity(traj.applied, settle, last)
    return extra | {
        "error_mean": _masked_mean(e_finite, record),
        "error_max": err_max,
        "error_final": e_finite[np.arange(B), last],
        "error_mean_after_30s": np.where(
            after.any(axis=1), _masked_mean(e_finite, after), e_finite[np.arange(B), last]
        ),
        "error_max_after_30s": np.where(
            after.any(axis=1), _masked_max(e_finite, after), e_finite[np.arange(B), last]
        ),
        "heading_error_mean": _masked_mean(heading, record),
        "nonfinite": bad,
        "diverged": bad | (err_max > divergence_m),
        "lost": lost,
        "stop_step": stop_step,
        "iterations_mean": np.where(live, traj.iterations, 0).sum(axis=1) / n_live,
        "iterations_max": np.where(live, traj.iterations, 0).max(axis=1),
        "result_counts": codes,  # (B, 6): steps per nmpc_jax.Result code
        "fallback_counts": falls,  # (B, 3): steps per nmpc_jax.Fallback code 0 … 2
        "validity_violations": np.sum(live & _invalid(vehicle, cmd), axis=1),
        "control_effort": np.sqrt(effort),
    }


def _activity(applied, settle: int, last: np.ndarray) -> np.ndarray:
    """√(mean_k ‖n_k − n_{k−1}‖²) over the steps max(settle, 1) ≤ k < last of applied: (B, K, 2)
    (`nmpc_jax.analysis.metrics.actuator_activity`, run by run; 0 for no such step)."""
    applied = np.asarray(applied)
    change = np.sum(np.diff(applied, axis=1) ** 2, axis=-1)  # (B, K − 1): steps 1 … K − 1
    k = np.arange(1, applied.shape[1])[None, :]
    mask = (k >= max(settle, 1)) & (k < last[:, None])
    change = np.where(np.isfinite(change), change, np.inf)
    return np.sqrt(_masked_mean(change, mask))


_cross_track = jax.jit(jax.vmap(jax.vmap(nj.cross_track_error, in_axes=(None, 0)),
                                in_axes=(None, 0)))  # fmt: skip


def path_run_metrics(traj, sample_time: float, divergence_m: float, path, current=None,
                     vehicle=None, waves: bool = False) -> dict:  # fmt: skip
    """Per-run metrics of a batched Trajectory on `path` (module docstring): `run_metrics` over
    each run's record up to its completion, with `lost`, `stop_step` and `diverged` on the
    cross-track error, and spec §11's `cross_track_error_mean_after_30s`, `_max_after_30s`,
    `cross_track_error_max` (the whole record), `completed`, `completion_time` [s] and
    `along_track_speed_mean` [m/s] (NaN where not completed)."""
    stopped = np.asarray(traj.stopped, bool)
    held = traj._replace(stopped=stopped | np.asarray(traj.completed, bool))
    m = run_metrics(held, sample_time, divergence_m, current, vehicle=vehicle, waves=waves)
    pos = np.asarray(traj.state)[..., :2]
    spec = nj.path_metrics(pos, sample_time, path)
    e = np.asarray(_cross_track(path, jnp.asarray(pos)))
    e = np.where(np.isfinite(e), e, np.inf)
    lost = stopped.any(axis=1)
    nan = lambda values: np.asarray([np.nan if v is None else v for v in values])  # noqa: E731
    completion = nan(spec["completion_time_s"])
    xte_max = e.max(axis=1)
    return m | {
        "lost": lost,
        "stop_step": np.where(lost, np.argmax(stopped, axis=1), -1),
        "diverged": m["nonfinite"] | (xte_max > divergence_m),
        "cross_track_error_max": xte_max,
        "cross_track_error_mean_after_30s": np.asarray(spec["cross_track_error_mean_after_30s_m"]),
        "cross_track_error_max_after_30s": np.asarray(spec["cross_track_error_max_after_30s_m"]),
        "completed": np.isfinite(completion),
        "completion_time": completion,
        "along_track_speed_mean": nan(spec["along_track_speed_mean_mps"]),
    }


def _invalid(vehicle, cmd: np.ndarray) -> np.ndarray:
    """(B, K) bool: the commands `vehicle` cannot obey (None: the catamaran's |n_d| > n_c)."""
    if vehicle is None:
        return np.abs(cmd[..., 1]) > cmd[..., 0]
    flat = np.asarray(vehicle.invalid_commands(jnp.asarray(cmd.reshape(-1, cmd.shape[-1]))))
    return flat.reshape(cmd.shape[:-1])


def _masked_mean(x: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Row means of x over mask (B, M); an infinite entry inside the mask gives inf."""
    total = np.where(mask, x, 0.0).sum(axis=1)
    return total / np.maximum(mask.sum(axis=1), 1)


def _masked_max(x: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Row maxima of x over mask (B, M) (−inf for an empty row)."""
    return np.where(mask, x, -np.inf).max(axis=1)


# ---------------------------------------------------------------------------------- summary


_HUGE = 1e300  # stands for an infinite error inside np.quantile (whose interpolation gives
# inf − inf = NaN); any quantile that interpolates towards it is infinite


def _quantiles(x: np.ndarray) -> dict:
    """Linearly interpolated quantiles, mean and max; the infinite errors of non-finite runs
    make the quantiles that reach them inf, never NaN."""
    q = np.quantile(np.minimum(x, _HUGE), QUANTILES)
    q = np.where(q > 1e-10 * _HUGE, np.inf, q)
    out = {f"q{round(100 * level):02d}": float(v) for level, v in zip(QUANTILES, q)}
    out.update(mean=float(np.mean(x)), max=float(np.max(x)))
    return out


SPEED_BINS = 6  # equal bins of the current speed (0.1 m/s wide for the default 0–0.6 m/s)


def _speed_bins(runs: dict, speed_range, bins: int):
    """The edges of `bins` equal bins of the current speed [m/s] and each run's bin (the top
    edge belongs to the last bin)."""
    speed = np.hypot(runs["current"][:, 0], runs["current"][:, 1])
    edges = np.linspace(speed_range[0], speed_range[1], bins + 1)
    return edges, np.clip(np.searchsorted(edges, speed, side="right") - 1, 0, bins - 1)


def _by_speed(runs: dict, speed_range, bins: int = SPEED_BINS) -> list[dict]:
    """The divergence and lost fractions in `bins` equal bins of the current speed [m/s]."""
    edges, row = _speed_bins(runs, speed_range, bins)
    out = []
    for i in range(bins):
        inside = row == i
        n = int(inside.sum())
        frac = float(runs["diverged"][inside].mean()) if n else None
        lost = float(runs["lost"][inside].mean()) if n else None
        out.append({"speed_m_s": [float(edges[i]), float(edges[i + 1])], "runs": n,
                    "divergence_fraction": frac, "lost_fraction": lost})  # fmt: skip
    return out


SECTORS = 8  # sectors of the current's direction, 45° wide, the first centred on north


def _by_current(runs: dict, speed_range, bins: int = SPEED_BINS) -> dict:
    """The divergence and lost fractions on a grid of current speed (rows, equal bins) ×
    direction (columns: the direction the current flows towards, from north through east,
    sectors of 45° centred on 0°, 45°, …): {"speed_edges", "direction_centres_deg", "runs",
    "divergence_fraction", "lost_fraction"} (fractions None where a cell has no run)."""
    vx, vy = runs["current"][:, 0], runs["current"][:, 1]
    width = 360.0 / SECTORS
    towards = np.degrees(np.arctan2(vy, vx)) + 0.5 * width
    sector = (np.floor(towards / width) % SECTORS).astype(int)
    edges, row = _speed_bins(runs, speed_range, bins)
    count = np.zeros((bins, SECTORS), int)
    np.add.at(count, (row, sector), 1)

    def fraction(flag):
        hits = np.zeros((bins, SECTORS))
        np.add.at(hits, (row, sector), flag.astype(float))
        return [[hits[i, j] / count[i, j] if count[i, j] else None for j in range(SECTORS)]
                for i in range(bins)]  # fmt: skip

    return {
        "speed_edges_m_s": edges.tolist(),
        "direction_centres_deg": [width * j for j in range(SECTORS)],
        "runs": count.tolist(),
        "divergence_fraction": fraction(runs["diverged"]),
        "lost_fraction": fraction(runs["lost"]),
    }


def summarise(cfg, runs: dict, outdir: pathlib.Path, factor_names, hs_range=None) -> dict:
    """The campaign's figures for one controller from its per-run arrays; each worst run
    with its replay command (add the campaign's own overrides, .hydra/overrides.yaml).
    hs_range: the range [m] of the drawn H_s in waves (its bins, `wave_summary`)."""
    o = cfg.monte_carlo
    n = runs["index"].size
    lost = runs["lost"]
    codes = runs["result_counts"].sum(axis=0)
    falls = runs["fallback_counts"].sum(axis=0)
    # lost runs first (earliest loss first), then by max error
    order = np.lexsort((-runs["error_max"], np.where(lost, runs["stop_step"], np.iinfo(int).max)))
    worst = []
    for j in order[: o.worst]:
        i = int(runs["index"][j])
        worst.append({
            "run": i, "key": f"fold_in(PRNGKey({cfg.seed}), {i})",
            "lost": bool(lost[j]),
            "lost_at_s": float(runs["stop_step"][j] * cfg.sample_time) if lost[j] else None,
            "error_max_m": float(runs["error_max"][j]),
            "error_mean_m": float(runs["error_mean"][j]),
            "current": runs["current"][j].tolist(),
            "current_speed": float(np.hypot(*runs["current"][j][:2])),
            "factors": dict(zip(factor_names, runs["factors"][j].tolist())),
            "motor_time_constant": float(runs["motor_time_constant"][j]),
            "initial_offset": runs["offset"][j].tolist(),
            "replay": f"python experiments/monte_carlo.py hydra.run.dir={outdir} "
                      f"monte_carlo.replay={i}",
        })  # fmt: skip
    steps = int(runs["result_counts"][0].sum())
    budget = list(budget_hit_codes(builders.build_options(cfg).fixed_iterations))
    failures = list(SOLVE_FAILURES)
    hits_per_run = runs["result_counts"][:, budget].sum(axis=1)
    censored = lambda key: np.where(lost, np.inf, runs[key])  # noqa: E731
    return {
        "runs": n,
        "steps_per_run": steps,
        "position_error_mean_m": _quantiles(censored("error_mean")),
        "position_error_max_m": _quantiles(censored("error_max")),
        "position_error_mean_after_30s_m": _quantiles(censored("error_mean_after_30s")),
        "position_error_max_after_30s_m": _quantiles(censored("error_max_after_30s")),
        "heading_error_mean_rad": _quantiles(censored("heading_error_mean")),
        "position_error_final_m": _quantiles(censored("error_final")),
        "final_error_above_divergence_m": int(
            np.sum(lost | ~(runs["error_final"] <= o.divergence_m))
        ),
        "divergence_m": o.divergence_m,
        "diverged": int(runs["diverged"].sum()),
        "divergence_fraction": float(runs["diverged"].mean()),
        "lost_m": o.lost_m,
        "lost": int(lost.sum()),
        "lost_fraction": float(lost.mean()),
        "lost_at_s": _quantiles(runs["stop_step"][lost] * cfg.sample_time) if lost.any() else None,
        "divergence_by_current_speed": _by_speed(runs, o.current_speed),
        "by_current_speed_and_direction": _by_current(runs, o.current_speed),
        "nonfinite_runs": int(runs["nonfinite"].sum()),
        "nonfinite_fraction": float(runs["nonfinite"].mean()),
        "result_codes": {nj.result_name(c): int(codes[c]) for c in range(N_CODES)},
        "budget_hits": int(codes[budget].sum()),
        "runs_with_budget_hits": int(np.sum(hits_per_run > 0)),
        "solve_failures": int(codes[failures].sum()),
        "fallbacks": {"shifted": int(falls[1]), "trim": int(falls[2])},
        "runs_with_fallbacks": int(np.sum(runs["fallback_counts"][:, 1:].sum(axis=1) > 0)),
        "iterations_mean": float(runs["iterations_mean"].mean()),
        "iterations_max": int(runs["iterations_max"].max()),
        "validity_violations_mean": float(runs["validity_violations"].mean()),
        "control_effort_mean": float(runs["control_effort"].mean()),
        "compute_s": float(runs["seconds"].sum()),
        **(
            {
                "current_estimate_error_rms_after_30s_mps": _quantiles(
                    censored("current_estimate_error_rms_after_30s")
                ),
                "estimate_updates_skipped": int(runs["estimate_updates_skipped"].sum()),
            }
            if "current_estimate_error_rms_after_30s" in runs
            else {}
        ),
        **(path_summary(runs, o.current_speed) if "completed" in runs else {}),
        **(wave_summary(runs, hs_range) if "total_error_mean_after_30s" in runs else {}),
        "worst": worst,
    }


def _censored(runs: dict, key: str, inside=None) -> np.ndarray:
    """runs[key] with a lost run's value infinite (restricted to the runs `inside`)."""
    x = np.where(runs["lost"], np.inf, runs[key])
    return x if inside is None else x[inside]


def _quantiles_or_none(x: np.ndarray):
    return _quantiles(x) if x.size else None


def path_summary(runs: dict, speed_range, bins: int = SPEED_BINS) -> dict:
    """A path campaign's figures for one controller (module docstring)."""
    done = runs["completed"]
    edges, row = _speed_bins(runs, speed_range, bins)
    by_speed = []
    for i in range(bins):
        inside = row == i
        n = int(inside.sum())
        q = _quantiles_or_none(_censored(runs, "cross_track_error_mean_after_30s", inside))
        by_speed.append({
            "speed_m_s": [float(edges[i]), float(edges[i + 1])], "runs": n,
            "cross_track_error_mean_after_30s_m": q,
            "completed_fraction": float(done[inside].mean()) if n else None,
            "lost_fraction": float(runs["lost"][inside].mean()) if n else None,
            "nonfinite_runs": int(runs["nonfinite"][inside].sum()),
        })  # fmt: skip
    return {
        "cross_track_error_mean_after_30s_m": _quantiles(
            _censored(runs, "cross_track_error_mean_after_30s")
        ),
        "cross_track_error_max_after_30s_m": _quantiles(
            _censored(runs, "cross_track_error_max_after_30s")
        ),
        "cross_track_error_max_m": _quantiles(_censored(runs, "cross_track_error_max")),
        "completed": int(done.sum()),
        "completed_fraction": float(done.mean()),
        "completion_time_s": _quantiles_or_none(runs["completion_time"][done]),
        "along_track_speed_mean_mps": _quantiles_or_none(runs["along_track_speed_mean"][done]),
        "path_by_current_speed": by_speed,
    }


HS_BINS = 4  # equal bins of the drawn significant wave height


def wave_summary(runs: dict, hs_range, bins: int = HS_BINS) -> dict:
    """A campaign's figures in waves for one controller: the quantiles of the LF and total
    errors and of the actuator activity after 30 s, overall and in `bins` equal bins of H_s."""
    keys = {"position_error_lf_mean_after_30s_m": "error_mean_after_30s",
            "position_error_total_mean_after_30s_m": "total_error_mean_after_30s",
            "actuator_activity_rms_after_30s": "actuator_activity_rms_after_30s"}  # fmt: skip
    edges = np.linspace(hs_range[0], hs_range[1], bins + 1)
    row = np.clip(np.searchsorted(edges, runs["Hs"], side="right") - 1, 0, bins - 1)
    by_height = []
    for i in range(bins):
        inside = row == i
        by_height.append({
            "Hs_m": [float(edges[i]), float(edges[i + 1])], "runs": int(inside.sum()),
            **{out: _quantiles_or_none(_censored(runs, key, inside)) for out, key in keys.items()},
            "lost": int(runs["lost"][inside].sum()),
            "nonfinite_runs": int(runs["nonfinite"][inside].sum()),
        })  # fmt: skip
    return {**{out: _quantiles(_censored(runs, key)) for out, key in keys.items()},
            "by_wave_height": by_height}  # fmt: skip


def speed_figure(summary: dict):
    """The divergence and lost fractions against the current speed, per controller."""
    fig, ax = plotting.plt.subplots(figsize=(6.4, 3.8))
    for k, (name, s) in enumerate(summary.items()):
        bins = [b for b in s["divergence_by_current_speed"] if b["runs"]]
        mid = [0.5 * sum(b["speed_m_s"]) for b in bins]
        color = f"C{k}"
        ax.plot(mid, [b["divergence_fraction"] for b in bins], "o-", color=color,
                label=f"{name}: diverged (> {s['divergence_m']:g} m)")  # fmt: skip
        if s["lost_m"] is not None:
            ax.plot(mid, [b["lost_fraction"] for b in bins], "s--", color=color,
                    label=f"{name}: lost (> {s['lost_m']:g} m)")  # fmt: skip
    ax.set_xlabel("current speed [m/s]")
    ax.set_ylabel("fraction of runs")
    ax.set_ylim(-0.02, 1.02)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    return fig


def current_figure(summary: dict, key: str = "lost_fraction"):
    """Heat maps, one per controller, of `key` (lost or divergence fraction) over the current's
    speed × direction grid (`_by_current`)."""
    names = list(summary)
    fig, axes = plotting.plt.subplots(
        1, len(names), figsize=(3.0 * len(names) + 1.0, 3.2), squeeze=False, layout="constrained"
    )
    for ax, name in zip(axes[0], names):
        grid = summary[name]["by_current_speed_and_direction"]
        value = np.array([[np.nan if v is None else v for v in r] for r in grid[key]])
        edges, dirs = grid["speed_edges_m_s"], grid["direction_centres_deg"]
        im = ax.imshow(value, origin="lower", aspect="auto", vmin=0.0, vmax=1.0, cmap="viridis",
                       extent=(-22.5, 360 - 22.5, edges[0], edges[-1]))  # fmt: skip
        ax.set_xticks(dirs[::2], [f"{d:g}°" for d in dirs[::2]])
        ax.set_title(name, fontsize=9)
    axes[0][0].set_ylabel("current speed [m/s]")
    fig.supxlabel("direction the current flows towards (from north, through east)", fontsize=9)
    label = "lost fraction" if key == "lost_fraction" else "divergence fraction"
    fig.colorbar(im, ax=axes[0].tolist(), label=label)
    return fig


def histogram_figure(per: dict, bins: int):
    """Histograms of the mean and max position error per controller (log-spaced bins)."""
    fig, axes = plotting.plt.subplots(1, 2, figsize=(11.0, 3.8))
    for ax, key, title in zip(axes, ("error_mean", "error_max"), ("mean", "max")):
        kept = {n: r[key][np.isfinite(r[key]) & ~r["lost"]] for n, r in per.items()}
        values = np.concatenate([np.ones(1), *kept.values()])
        lo, hi = max(float(values.min()), 1e-3), max(float(values.max()), 1e-2)
        edges = np.geomspace(lo, hi * 1.0001, bins + 1) if hi > lo else bins
        for name, r in per.items():
            label = f"{name} ({int(r['lost'].sum())} lost, not shown)"
            ax.hist(kept[name], bins=edges, histtype="step", label=label)
        ax.set_xscale("log")
        ax.set_xlabel(f"{title} position error [m] (runs not lost)")
        ax.set_ylabel("runs")
        ax.legend()
    fig.tight_layout()
    return fig


COLUMNS = ["controller", "runs", "mean q50", "mean q95", "mean q99", "max q50", "max q95",
           "max q99", "diverged", "lost", "nonfinite", "budget_hits", "fallbacks",
           "iterations_mean"]  # fmt: skip


def table_rows(summary: dict) -> list[dict]:
    rows = []
    for name, s in summary.items():
        me, mx = s["position_error_mean_m"], s["position_error_max_m"]
        rows.append({
            "controller": name, "runs": s["runs"], "mean q50": me["q50"], "mean q95": me["q95"],
            "mean q99": me["q99"], "max q50": mx["q50"], "max q95": mx["q95"],
            "max q99": mx["q99"],
            "diverged": f"{s['diverged']} ({100 * s['divergence_fraction']:.2f} %)",
            "lost": f"{s['lost']} ({100 * s['lost_fraction']:.2f} %)",
            "nonfinite": s["nonfinite_runs"], "budget_hits": s["budget_hits"],
            "fallbacks": s["fallbacks"]["shifted"] + s["fallbacks"]["trim"],
            "iterations_mean": s["iterations_mean"],
        })  # fmt: skip
    return rows


PATH_COLUMNS = ["controller", "runs", "xte mean q50", "xte mean q95", "xte mean q99",
                "xte max q50", "xte max q95", "xte max q99", "completed", "lost", "nonfinite",
                "completion q50 [s]", "along-track speed q50"]  # fmt: skip


def _percent(count: int, fraction: float) -> str:
    return f"{count} ({100 * fraction:.2f} %)"


def path_table_rows(summary: dict) -> list[dict]:
    """Per controller: the cross-track error after 30 s (mean, max: q50/q95/q99 [m]), the
    completed, lost and non-finite runs, the median completion time and along-track speed."""
    rows = []
    for name, s in summary.items():
        me, mx = s["cross_track_error_mean_after_30s_m"], s["cross_track_error_max_after_30s_m"]
        t, v = s["completion_time_s"], s["along_track_speed_mean_mps"]
        rows.append({
            "controller": name, "runs": s["runs"], "xte mean q50": me["q50"],
            "xte mean q95": me["q95"], "xte mean q99": me["q99"], "xte max q50": mx["q50"],
            "xte max q95": mx["q95"], "xte max q99": mx["q99"],
            "completed": _percent(s["completed"], s["completed_fraction"]),
            "lost": _percent(s["lost"], s["lost_fraction"]), "nonfinite": s["nonfinite_runs"],
            "completion q50 [s]": None if t is None else t["q50"],
            "along-track speed q50": None if v is None else v["q50"],
        })  # fmt: skip
    return rows


PATH_SPEED_COLUMNS = ["controller", "current speed [m/s]", "runs", "xte mean q50",
                      "xte mean q95", "completed", "lost", "nonfinite"]  # fmt: skip


def path_speed_rows(summary: dict) -> list[dict]:
    """Per controller and current speed bin: the cross-track error after 30 s (mean: q50,
    q95 [m]) and the completed and lost fractions."""
    rows = []
    for name, s in summary.items():
        for b in s["path_by_current_speed"]:
            q, n = b["cross_track_error_mean_after_30s_m"], b["runs"]
            rows.append({
                "controller": name, "current speed [m/s]": "{:.2f}–{:.2f}".format(*b["speed_m_s"]),
                "runs": n, "xte mean q50": None if q is None else q["q50"],
                "xte mean q95": None if q is None else q["q95"],
                "completed": None if not n else f"{100 * b['completed_fraction']:.1f} %",
                "lost": None if not n else f"{100 * b['lost_fraction']:.1f} %",
                "nonfinite": b["nonfinite_runs"],
            })  # fmt: skip
    return rows


WAVE_COLUMNS = ["controller", "Hs [m]", "runs", "LF q50", "LF q95", "total q50", "total q95",
                "activity q50", "activity q95", "lost", "nonfinite"]  # fmt: skip


def wave_rows(summary: dict) -> list[dict]:
    """Per controller and H_s bin: the LF and total position error after 30 s (mean: q50, q95
    [m]), the actuator activity after 30 s (q50, q95 [rad/s per sample]), lost and non-finite
    runs."""
    rows = []
    for name, s in summary.items():
        for b in s["by_wave_height"]:
            q = lambda key, level, b=b: None if b[key] is None else b[key][level]  # noqa: E731
            lf, tot = "position_error_lf_mean_after_30s_m", "position_error_total_mean_after_30s_m"
            act = "actuator_activity_rms_after_30s"
            rows.append({
                "controller": name, "Hs [m]": "{:.2f}–{:.2f}".format(*b["Hs_m"]),
                "runs": b["runs"], "LF q50": q(lf, "q50"), "LF q95": q(lf, "q95"),
                "total q50": q(tot, "q50"), "total q95": q(tot, "q95"),
                "activity q50": q(act, "q50"), "activity q95": q(act, "q95"),
                "lost": b["lost"], "nonfinite": b["nonfinite_runs"],
            })  # fmt: skip
    return rows


def replay_figure(runs: dict, sample_time: float, title: str = ""):
    """One replayed run, every controller: the position error, then per controller its sent
    command n̄ = [n̄_c, n̄_d] (solid) and its decided, unsaturated n = [n_c, n_d] (dotted: for
    the NMPC the argument of the intrinsic saturation, whose slope vanishes far past a bound),
    with the samples whose current-aware window cannot be flown shaded (estimated runs) and
    those where a supervisor's recovery law was in charge in red (`Fallback.RECOVERY`); a
    lost run's panels end where it was stopped (dashed line)."""
    from nmpc_jax.analysis import plotting

    n = len(runs)
    fig, axes = plotting.plt.subplots(n + 1, 1, figsize=(8.0, 2.4 * (n + 1)), sharex=True)
    for i, (label, tr) in enumerate(runs.items()):
        t = np.asarray(tr.time)
        e = nj.position_error(tr)
        axes[0].plot(t, e, color=plotting.colour(label, i), lw=1.1, label=label)
        ax = axes[i + 1]
        stopped = np.asarray(tr.stopped, bool)
        end = int(np.argmax(stopped)) if stopped.any() else stopped.size  # a lost run's stop
        if end < stopped.size:
            axes[0].axvline(t[end], color=plotting.colour(label, i), ls="--", lw=0.8)
        tc = t[1:][:end]
        cmd, dec = np.asarray(tr.command)[:end], np.asarray(tr.decided)[:end]
        ax.plot(tc, cmd[:, 0], color="tab:blue", lw=1.1, label=r"$\bar n_c$ sent")
        ax.plot(tc, cmd[:, 1], color="tab:green", lw=1.1, label=r"$\bar n_d$ sent")
        ax.plot(tc, dec[:, 0], ":", color="tab:blue", lw=1.0, label="$n_c$ decided")
        ax.plot(tc, dec[:, 1], ":", color="tab:green", lw=1.0, label="$n_d$ decided")
        top = 1.25 * max(float(np.max(np.abs(cmd))), 10.0)  # the sent command's scale
        ax.set_ylim(-top, top)  # a decided value far past the bounds leaves the panel
        feasible = getattr(tr, "reference_feasible", None)
        if feasible is not None:
            bad = ~np.asarray(feasible, bool)[:end]
            lo, hi = ax.get_ylim()
            ax.fill_between(tc, lo, hi, where=bad, color="0.88", label="window not flyable")
            ax.set_ylim(lo, hi)
        recovering = np.asarray(tr.fallback)[:end] == nj.Fallback.RECOVERY
        if recovering.any():
            lo, hi = ax.get_ylim()
            ax.fill_between(
                tc, lo, hi, where=recovering, color="tab:red", alpha=0.12,
                label="LQR law in charge",
            )  # fmt: skip
            ax.set_ylim(lo, hi)
        ax.set_ylabel(f"{label}\n[rad/s]")
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right", fontsize=7, ncol=3)
    axes[0].set_ylabel("position error [m]")
    axes[0].grid(alpha=0.3)
    axes[0].legend(loc="upper left", fontsize=8)
    axes[0].set_title(title)
    axes[-1].set_xlabel("t [s]")
    fig.tight_layout()
    return fig
