"""The main job: the paper's §IV simulations, NMPC against the LQR gain-switching baseline.

    python experiments/track.py                                  # both paper scenarios, N = 30
    python experiments/track.py controller.horizon=50 scenarios=[current]
    python experiments/track.py -m controller.horizon=10,20,30   # a Hydra multirun

For each scenario (`no_current`: ν_f = 0; `current`: ν_f = [−0.1, 0.2, 0] m/s, the predictor
blind to it as in the paper; `current_aware`: the same current with the trims recomputed for
the velocity through the water, see `nmpc_jax.reference`) it simulates the NMPC (with the
wall-clock runner, so the per-step solve times are real, unless `controller.realtime=false`)
and the LQR from the paper's initial state, prints a summary table and writes, in the run
folder: metrics.json (per scenario and controller, definitions in `nmpc_jax.metrics` and the
README), summary.md, trajectories.npz, and per scenario the figures
<scenario>_trajectory.png, <scenario>_position_error.png, <scenario>_actuation.png and
<scenario>_solve_time.png (like the paper's Fig. 2).
"""

from __future__ import annotations

import logging
import time

import common  # experiments/common.py
import config  # experiments/config.py: the structured configs and their builders
import hydra
import jax
import jax.numpy as jnp
import numpy as np
from omegaconf import DictConfig

log = logging.getLogger(__name__)


def simulate(cfg: config.TrackConfig, scenario: config.ScenarioConfig) -> dict:
    """Run NMPC and LQR on one scenario; return {"nmpc": (traj, metrics), "lqr": ...}."""
    import nmpc_jax as nj
    from nmpc_jax.metrics import tracking_metrics

    vehicle = config.build_vehicle(cfg.vehicle)
    ref = config.build_reference(cfg, vehicle, scenario)
    nmpc, lqr = config.build_controllers(cfg, vehicle, scenario)
    plant = config.build_plant(cfg, vehicle, scenario)
    s0 = nj.plant_initial_state(
        plant, jnp.asarray(cfg.initial.eta), jnp.asarray(cfg.initial.nu), ref.n[0]
    )
    key = jax.random.PRNGKey(cfg.seed)
    steps = config.steps(cfg, ref)
    out = {}
    t0 = time.perf_counter()
    if cfg.controller.realtime:
        # compile outside the timed loop: one warm-up step
        nj.run_realtime(nmpc, plant, ref, s0, key, steps=1, budget=cfg.controller.budget)
        traj = nj.run_realtime(
            nmpc,
            plant,
            ref,
            s0,
            key,
            steps=steps,
            budget=cfg.controller.budget,
            chunk=cfg.controller.chunk,
        )
    else:
        traj = nj.closed_loop(nmpc, plant, ref, s0, key, steps=steps)
    jax.block_until_ready(traj)
    log.info("%s: NMPC run %.1f s", scenario.name, time.perf_counter() - t0)
    out["nmpc"] = (traj, tracking_metrics(traj, cfg.sample_time))
    if lqr is not None:
        traj = nj.closed_loop(lqr, plant, ref, s0, key, steps=steps)
        out["lqr"] = (traj, tracking_metrics(traj, cfg.sample_time, solver=False))
    return out


def run(cfg: config.TrackConfig) -> dict:
    """The whole job; returns the metrics dict that is also written to metrics.json."""
    common.enable_x64()
    config.validate(cfg)
    from nmpc_jax import plotting

    outdir = common.output_dir()
    metrics, rows, arrays = {}, [], {}
    for scenario in config.selected_scenarios(cfg):
        results = simulate(cfg, scenario)
        metrics[scenario.name] = {name: m for name, (_, m) in results.items()}
        for name, (traj, m) in results.items():
            rows.append({"scenario": scenario.name, "controller": name, **m})
            for field in (
                "time",
                "state",
                "eta_ref",
                "command",
                "applied",
                "solve_time",
                "iterations",
            ):
                arrays[f"{scenario.name}/{name}/{field}"] = np.asarray(getattr(traj, field))
        common.write_json(outdir / "metrics.json", metrics)  # after each scenario: nothing lost
        if cfg.plots:
            runs = {name.upper(): traj for name, (traj, _) in results.items()}
            title = scenario.name.replace("_", " ")
            figures = {
                "trajectory": plotting.trajectories_figure(runs, f"2-D trajectory — {title}"),
                "position_error": plotting.position_error_figure(runs, f"Position error — {title}"),
                "actuation": plotting.actuation_figure(runs, f"Actuation — {title}"),
            }
            nmpc_traj = results["nmpc"][0]
            if np.all(np.isfinite(np.asarray(nmpc_traj.solve_time))):
                figures["solve_time"] = plotting.solve_time_figure(
                    nmpc_traj, cfg.sample_time, f"NMPC solve time — {title}"
                )
            for fname, fig in figures.items():
                common.write_figure(outdir / f"{scenario.name}_{fname}.png", fig, dpi=120)
                plotting.plt.close(fig)
    np.savez_compressed(outdir / "trajectories.npz", **arrays)
    columns = [
        "scenario",
        "controller",
        "position_error_mean_m",
        "position_error_max_m",
        "position_error_mean_after_30s_m",
        "heading_error_mean_rad",
        "validity_violations",
        "control_effort",
        "iterations_mean",
        "iterations_max",
        "budget_hits",
        "solve_time_median_s",
        "solve_time_p99_s",
        "solve_time_max_s",
    ]
    md = common.write_table(rows, outdir / "summary.csv", outdir / "summary.md", columns)
    print(md)
    log.info("results in %s", outdir)
    return metrics


@hydra.main(version_base=None, config_path="../conf", config_name="track")
def main(cfg: DictConfig) -> None:
    run(config.to_object(cfg))


if __name__ == "__main__":
    main()
