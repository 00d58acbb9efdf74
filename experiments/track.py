"""The main job: the paper's §IV simulations, NMPC against the LQR gain-switching baseline.

    python experiments/track.py                                  # both paper scenarios, N = 30
    python experiments/track.py controller.horizon=50 current=paper
    python experiments/track.py experiment=paper                 # exactly the paper's two
    python experiments/track.py -m controller.horizon=10,20,30   # a Hydra multirun

For each case of the `current` group (default `paper_pair`: `no_current`; `current`,
ν_f = [−0.1, 0.2, 0] m/s with the predictor blind to it as in the paper; `current_aware`, the
trims recomputed for the current; `current_told`, the error model told it;
`current_estimated`, with `current.modes` including `estimated`: a current EKF on the
`sensors` suite, `paper` or `gnss`, and trims recomputed online for its estimate) it
simulates the NMPC (with the wall-clock runner, so the per-step solve times are real, unless
`controller.realtime=false`) and the LQR from the scenario's initial state, prints a summary
table and writes, in the run folder: metrics.json (per case and controller, definitions in
`nmpc_jax.analysis.metrics` and docs/design.md), summary.md/.csv, trajectories.npz, and per case
the figures <case>_trajectory.png, <case>_position_error.png, <case>_actuation.png and
<case>_solve_time.png (like the paper's Fig. 2). In a seaway (`waves=calm|moderate|rough`,
docs/waves.md; `estimator.waves=true` filters the wave motion out) also the figures of
`wave_figures`.

    python experiments/track.py waves=moderate current=paper current.modes=[estimated] sensors=gnss
"""

from __future__ import annotations

import dataclasses
import logging
import sys
import time

import hydra
import jax
import jax.numpy as jnp
import numpy as np
from omegaconf import DictConfig

import nmpc_jax as nj
from experiments import builders, common, config
from nmpc_jax.analysis import plotting

log = logging.getLogger(__name__)


def simulate(cfg: config.TrackConfig, case: config.Case) -> dict:
    """Run the selected controllers on one case; return {"nmpc": (traj, metrics), ...}. With
    `task=path_following`, `simulate_path`'s."""
    if cfg.task == "path_following":
        return simulate_path(cfg, case)
    vehicle = builders.build_vehicle(cfg.vehicle)
    ref = builders.build_reference(cfg, vehicle, case)
    plant = builders.build_plant(cfg, vehicle, case)
    s0 = builders.build_initial_state(cfg, plant, ref)
    key = jax.random.PRNGKey(cfg.seed)
    steps = config.steps(cfg, ref)
    sensors = builders.build_sensors(cfg)
    estimator = builders.build_estimator(cfg, vehicle, case)
    observe = dict(sensors=sensors, estimator=estimator)
    out = {}
    for name, controller in builders.build_controllers(cfg, vehicle, case).items():
        traj = fly(cfg, case, name, controller, plant, ref, s0, key, steps, observe)
        metrics = nj.tracking_metrics(
            traj, cfg.sample_time, solver=name == "nmpc", current=case.current, vehicle=vehicle,
            fixed_iterations=builders.build_options(cfg).fixed_iterations)  # fmt: skip
        out[name] = (traj, metrics)
    return out


def fly(cfg, case, name, controller, plant, ref, s0, key, steps, observe):
    """One closed loop of `controller` on `ref` (a reference or a `PathTask`): the NMPC under
    the wall-clock runner with `controller.realtime` (one untimed warm-up step first, so that
    nothing compiles inside the timed loop), anything else in the jitted loop; logs its time."""
    c = cfg.controller
    t0 = time.perf_counter()
    if name == "nmpc" and c.realtime:
        timed = dict(budget=c.budget, chunk=c.chunk, abort_policy=c.abort_policy,
                     clock=nj.slowed_clock(c.slowdown), **observe)  # fmt: skip
        nj.run_realtime(controller, plant, ref, s0, key, steps=1, **timed)
        traj = nj.run_realtime(controller, plant, ref, s0, key, steps=steps, **timed)
    else:
        traj = nj.closed_loop(controller, plant, ref, s0, key, steps=steps, **observe)
    jax.block_until_ready(traj)
    log.info("%s / %s: %.1f s", case.name, name, time.perf_counter() - t0)
    return traj


def simulate_path(cfg: config.TrackConfig, case: config.Case) -> dict:
    """`task=path_following`: the path-following NMPC ("nmpc") and the LOS baseline ("alos" |
    "ilos") on the path's `PathTask`, and on the paper path the trajectory-tracking runs of
    `task=tracking` ("nmpc_tracking", "lqr") on its timed reference, all measured with spec
    §11's metrics (`nmpc_jax.path_metrics`) besides the tracking metrics (about the reference
    or, on a path, the target the controller chose). `controller.baseline=false` (with
    kind=nmpc): the path NMPC alone."""
    vehicle = builders.build_vehicle(cfg.vehicle)
    task = builders.build_path_task(cfg, vehicle, case)
    plant = builders.build_plant(cfg, vehicle, case)
    init = cfg.scenario.initial
    s0 = nj.plant_initial_state(plant, np.asarray(init.eta), np.asarray(init.nu), task.start_input)
    key = jax.random.PRNGKey(cfg.seed)
    steps = builders.path_steps(cfg, task)
    observe = dict(sensors=builders.build_sensors(cfg), estimator=builders.build_estimator(
        cfg, vehicle, case))  # fmt: skip
    out = {}
    for name, controller in builders.build_path_controllers(cfg, vehicle, case).items():
        traj = fly(cfg, case, name, controller, plant, task, s0, key, steps, observe)
        # the tracking metrics (about the target) over the record up to completion, as over
        # a stopped run's; `stopped_at_s` is the stop rule's alone
        stopped = np.asarray(traj.stopped)
        held = traj._replace(stopped=traj.stopped | traj.completed)
        metrics = nj.tracking_metrics(
            held, cfg.sample_time, solver=name == "nmpc", current=case.current, vehicle=vehicle,
            fixed_iterations=builders.build_options(cfg).fixed_iterations)  # fmt: skip
        metrics["stopped_at_s"] = (
            float(np.asarray(traj.time)[np.argmax(stopped)]) if stopped.any() else None
        )
        out[name] = (traj, metrics | nj.path_metrics(traj.state[:, :2], cfg.sample_time,
                                                     task.path))  # fmt: skip
    if cfg.path.kind == "paper" and (cfg.controller.kind == "lqr" or cfg.controller.baseline):
        tracking = dataclasses.replace(builders.tracking_weights(cfg), task="tracking")
        for name, (traj, metrics) in with_path_metrics(cfg, simulate(tracking, case)).items():
            key_name = "nmpc_tracking" if name == "nmpc" else name
            out[key_name] = (traj, metrics)
    return out


def measured(cfg: config.TrackConfig, case: config.Case) -> dict:
    """`simulate`'s results, every run with spec §11's path metrics where there is a path (a
    path task, or a tracking run on the paper's sections)."""
    results = simulate(cfg, case)
    if cfg.task == "tracking" and cfg.path.kind == "paper":
        results = with_path_metrics(cfg, results)
    return results


def with_path_metrics(cfg: config.TrackConfig, results: dict) -> dict:
    """The results with spec §11's path metrics added to each tracking run's (the paper's
    sections as the path)."""
    path = builders.build_path(cfg, builders.build_vehicle(cfg.vehicle))
    return {name: (traj, m | nj.path_metrics(traj.state[:, :2], cfg.sample_time, path))
            for name, (traj, m) in results.items()}  # fmt: skip


# spec §11's path metrics, the last columns of every summary that has them (sea_trial.py too)
PATH_COLUMNS = ["cross_track_error_mean_after_30s_m", "cross_track_error_max_after_30s_m",
                "completion_time_s", "along_track_speed_mean_mps", "lost"]  # fmt: skip
COLUMNS = ["case", "controller", "position_error_mean_m", "position_error_max_m",
           "position_error_mean_after_30s_m", "heading_error_mean_rad", "validity_violations",
           "control_effort", "iterations_mean", "iterations_max", "budget_hits",
           "recovery_steps", "aborts",
           "aborts_kept", "solve_time_median_ms", "solve_time_p99_ms",
           "solve_time_max_ms", "current_estimate_error_rms_after_30s_mps",
           "position_error_total_mean_after_30s_m", "actuator_activity_rms_after_30s",
           *PATH_COLUMNS]  # fmt: skip
# the summary table's solve times in milliseconds (metrics.json keeps seconds, as its keys say)
MS_FIELDS = ("solve_time_mean_s", "solve_time_median_s", "solve_time_p99_s", "solve_time_max_s")


def summary_row(metrics: dict, **labels) -> dict:
    """One row of a summary.md/.csv: the labels (e.g. case=…, controller=…), the metrics, and
    the solve times in ms (`*_ms`)."""
    ms = {f[:-2] + "_ms": 1e3 * metrics[f] for f in MS_FIELDS if metrics.get(f) is not None}
    return {**labels, **metrics, **ms}


def run(cfg: config.TrackConfig) -> dict:
    """The whole job; returns the metrics dict that is also written to metrics.json."""
    common.enable_x64()
    config.validate(cfg)
    outdir = common.output_dir()
    metrics, rows, arrays = {}, [], {}
    for case in config.cases(cfg):
        results = measured(cfg, case)
        metrics[case.name] = {name: m for name, (_, m) in results.items()}
        for name, (traj, m) in results.items():
            rows.append(summary_row(m, case=case.name, controller=name))
            for field in ("time", "state", "eta_ref", "command", "applied", "solve_time",
                          "fallback", "estimate", "estimate_var", "skipped", "measured",
                          "wave_motion", "progress", "completed"):  # fmt: skip
                if getattr(traj, field) is not None:
                    arrays[f"{case.name}/{name}/{field}"] = np.asarray(getattr(traj, field))
        common.write_json(outdir / "metrics.json", metrics)  # after each case: nothing lost
        if cfg.plots:
            write_figures(cfg, case, results, outdir)
    np.savez_compressed(outdir / "trajectories.npz", **arrays)
    md = common.write_table(rows, outdir / "summary.csv", outdir / "summary.md", COLUMNS)
    print(md)
    log.info("results in %s", outdir)
    return metrics


def write_figures(cfg: config.TrackConfig, case: config.Case, results: dict, outdir) -> None:
    """The paper's Fig. 2 panels for one case."""
    runs = {name.upper(): traj for name, (traj, _) in results.items()}
    title = case.name.replace("_", " ")
    path_xy, path_figures = None, {}
    if cfg.task == "path_following":
        path = builders.build_path(cfg, builders.build_vehicle(cfg.vehicle))
        path_xy, path_figures = path_following_figures(cfg, path, runs, title)
    figures = {
        "trajectory": plotting.trajectories_figure(runs, f"2-D trajectory — {title}", path_xy),
        "position_error": plotting.position_error_figure(runs, f"Position error — {title}"),
        "actuation": plotting.actuation_figure(
            runs, f"Actuation — {title}", builders.build_vehicle(cfg.vehicle)
        ),
    }
    if "nmpc" in results and np.all(np.isfinite(np.asarray(results["nmpc"][0].solve_time))):
        figures["solve_time"] = plotting.solve_time_figure(
            results["nmpc"][0], cfg.sample_time, f"NMPC solve time — {title}"
        )
    figures |= path_figures
    if cfg.waves.name != "none":
        figures |= wave_figures(cfg, runs, title)
    for fname, fig in figures.items():
        common.write_figure(outdir / f"{case.name}_{fname}.png", fig, dpi=120)
        plotting.plt.close(fig)


def path_following_figures(cfg: config.TrackConfig, path, runs: dict, title: str):
    """On a path: its points (M, 2) for the trajectory figure, and <case>_path_following.png
    (the cross-track error, the progress against the schedule, the speed along the path of
    every run, `nmpc_jax.path_records`)."""
    s = np.linspace(0.0, float(path.length), 600)
    xy = np.asarray(jax.vmap(path.point)(jnp.asarray(s)).position)
    records = {}
    for label, traj in runs.items():
        e, progress = nj.path_records(np.asarray(traj.state)[:, :2], path)
        records[label] = (np.asarray(traj.time), e, progress)
    schedule = (np.asarray(jax.vmap(path.scheduled_time)(jnp.asarray(s))), s)
    fig = plotting.path_following_figure(records, schedule, f"Path following — {title}")
    return xy, {"path_following": fig}


#: the time window [s] of the figures in waves
WAVE_WINDOW = (40.0, 70.0)


def wave_figures(cfg: config.TrackConfig, runs: dict, title: str) -> dict:
    """In waves: per controller the measured, LF, total and estimated position over
    `WAVE_WINDOW` (<case>_waves_position_<controller>.png), and the PSD of every run's applied
    inputs after 30 s with the wave band [0.5 ω_0, 3 ω_0] marked (<case>_input_psd.png)."""
    w0 = 2.0 * np.pi / cfg.waves.Tp
    settle = int(round(30.0 / cfg.sample_time))
    figures = {
        f"waves_position_{label.lower()}": plotting.wave_position_figure(
            traj, WAVE_WINDOW, f"{label} in the {cfg.waves.name} sea — {title}"
        )
        for label, traj in runs.items()
    }
    figures["input_psd"] = plotting.input_psd_figure(
        runs, cfg.sample_time, (0.5 * w0, 3.0 * w0), settle, f"Applied inputs — {title}"
    )
    return figures


def main_guarded(run_fn, cfg: DictConfig, subfolder: str | None = None) -> None:
    """Run, turning a ValueError (a bad config value) into a one-line error and exit code 1.
    The run folder (or its `subfolder`, for a run that writes only there) gets its
    `complete.json` marker last, only when the run ends cleanly (`common.run_folder`). JAX's
    persistent compilation cache goes to the config's `compile_cache` (null: off) first."""
    folder = common.output_dir() if subfolder is None else common.output_dir() / subfolder
    common.compile_cache(cfg.compile_cache)
    try:
        with common.run_folder(folder):
            run_fn(config.to_object(cfg))
    except ValueError as err:
        sys.exit(f"error: {err}")


@hydra.main(version_base=None, config_path="../conf", config_name="track")
def main(cfg: DictConfig) -> None:
    main_guarded(run, cfg)


if __name__ == "__main__":
    main()
