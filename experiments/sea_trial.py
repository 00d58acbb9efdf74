"""The paper's sea-trial comparison in simulation (§IV, Fig. 3): integral action on or off.

    python experiments/sea_trial.py                                # N = 50, the whole reference
    python experiments/sea_trial.py scenario.duration=60 scenario.plant.mismatch=0.2
    python experiments/sea_trial.py -m seed=0,1,2                  # a Hydra multirun
    python experiments/sea_trial.py task=path_following            # the path NMPC instead

On the paper's trajectory, under the paper's current ν_f = [−0.1, 0.2, 0] m/s (the predictor
blind to it), a plant that differs from the model (`scenario.plant.mismatch`, via
`nmpc_jax.perturb_vehicle`), a first-order motor lag and measurement noise (seeded by `seed`),
it runs the NMPC twice from the same initial state and noise, with integral action
(`integral`, error state of 10) and without (`no_integral`, 8), using the wall-clock runner
unless `controller.realtime=false`. The config is a `TrackConfig` (experiments/config.py)
with the defaults of conf/sea_trial.yaml; each run is `track.measured` on it with
`controller.integral` replaced.

With `task=path_following` the same trial flies the path NMPC (`nmpc_jax.PathNMPC`, the
`path` group: the paper path by default) instead, with and without its integral action (error
state 12 and 10), until it completes the path or the task's time limit (`scenario.duration`
caps it); η_e is then the error to the target the controller chose. Both tasks report spec
§11's path metrics where there is a path (`track.measured`).

Outputs in the run folder: metrics.json ({"integral": {...}, "no_integral": {...}}, the
`nmpc_jax.tracking_metrics` of each run plus the body-frame error statistics, the run's wall
time and the paper's (trajectory-tracking) numbers for reference), summary.md / summary.csv
(also printed), trajectories.npz, and the figures of Fig. 3: <scenario>_trajectory.png (a;
with the path on a path), <scenario>_eta_error.png (b, η_e = J(ψ)ᵀ(η − η_c), heading wrapped),
<scenario>_actuation.png (c, with the validity region |n_d| ≤ n_c) and
<scenario>_solve_time.png (d, with 1.25 T_s); on a path also <scenario>_path_following.png
(the cross-track error, the progress against the schedule, the speed along the path).
"""

from __future__ import annotations

import dataclasses
import logging
import time

import hydra
import jax
import jax.numpy as jnp
import numpy as np
from omegaconf import DictConfig

from experiments import common, config, track

log = logging.getLogger(__name__)

# run name → integral action; and the label of each run in the figures
RUNS = {"integral": True, "no_integral": False}
LABELS = {"integral": "NMPC", "no_integral": "NMPC w/o integral"}

# The paper's sea-trial numbers (§IV) for reference: position error [m].
PAPER = {
    "integral": {"paper_position_error_max_m": 1.21, "paper_position_error_mean_m": 0.26},
    "no_integral": {"paper_position_error_max_m": 0.85, "paper_position_error_mean_m": 0.45},
}

COLUMNS = [
    "run",
    "state_dim",
    "position_error_mean_m",
    "paper_position_error_mean_m",
    "position_error_max_m",
    "paper_position_error_max_m",
    "position_error_mean_after_30s_m",
    "heading_error_mean_rad",
    "x_e_mean_abs_m",
    "y_e_mean_abs_m",
    "validity_violations",
    "control_effort",
    "iterations_mean",
    "iterations_max",
    "budget_hits",
    "solve_time_median_ms",
    "solve_time_p99_ms",
    "solve_time_max_ms",
    "run_wall_time_s",
]


def check(cfg: config.TrackConfig) -> None:
    """`config.validate` plus this job's own rules; raises ValueError naming the key."""
    config.validate(cfg)
    if cfg.controller.baseline or cfg.controller.kind != "nmpc":
        raise ValueError(
            "controller.baseline: the sea trial compares the NMPC with and without integral "
            "action; needs controller.kind=nmpc and controller.baseline=false"
        )
    cases = config.cases(cfg)
    if len(cases) != 1:
        names = [c.name for c in cases]
        raise ValueError(f"current: the sea trial runs exactly one current case, got {names}")


def generalized_error(traj) -> np.ndarray:
    """η_e = J(ψ)ᵀ(η − η_c), heading entry wrapped to (−π, π]: (K + 1, 3)."""
    import nmpc_jax as nj

    s = jnp.asarray(traj.state)
    zeros = jnp.zeros_like(s[:, 3:6])
    _, eta_e = jax.vmap(nj.tracking_error)(s[:, :3], s[:, 3:6], jnp.asarray(traj.eta_ref), zeros)
    return np.asarray(eta_e)


def body_error_metrics(eta_e: np.ndarray) -> dict:
    """Along-track x_e and cross-track y_e statistics [m]."""
    a = np.abs(eta_e[:, :2])
    return {
        "x_e_mean_abs_m": float(a[:, 0].mean()),
        "x_e_max_abs_m": float(a[:, 0].max()),
        "y_e_mean_abs_m": float(a[:, 1].mean()),
        "y_e_max_abs_m": float(a[:, 1].max()),
    }


def with_integral(cfg: config.TrackConfig, integral: bool) -> config.TrackConfig:
    return dataclasses.replace(
        cfg, controller=dataclasses.replace(cfg.controller, integral=integral)
    )


def figures(cfg: config.TrackConfig, scenario, trajs: dict, errors: dict) -> dict:
    """name → Figure of the paper's Fig. 3 panels (d only where solve times were measured);
    on a path, the path in (a) and the path-following figure."""
    from experiments import builders, sea_trial_plots
    from nmpc_jax.analysis import plotting

    runs = {LABELS[name]: traj for name, traj in trajs.items()}
    title = f"{scenario.name.replace('_', ' ')}, N = {cfg.controller.horizon}"
    first = next(iter(trajs.values()))
    path_xy, path_figures = None, {}
    if cfg.task == "path_following":
        path = builders.build_path(cfg, builders.build_vehicle(cfg.vehicle))
        path_xy, path_figures = track.path_following_figures(cfg, path, runs, title)
    out = {
        "trajectory": plotting.trajectories_figure(runs, f"(a) 2-D trajectory — {title}", path_xy),
        "eta_error": sea_trial_plots.eta_error_figure(
            first.time,
            {LABELS[name]: e for name, e in errors.items()},
            rf"(b) generalized position error $\eta_e$ — {title}",
        ),
        "actuation": plotting.actuation_figure(runs, f"(c) actuation — {title}"),
    }
    if all(np.all(np.isfinite(np.asarray(tr.solve_time))) for tr in trajs.values()):
        out["solve_time"] = sea_trial_plots.solve_times_figure(
            runs, cfg.sample_time, f"(d) solve time per step — {title}"
        )
    return out | path_figures


def run(cfg: config.TrackConfig) -> dict:
    """The whole job; returns the metrics dict that is also written to metrics.json."""
    common.enable_x64()
    check(cfg)
    import nmpc_jax as nj

    outdir = common.output_dir()
    (case,) = config.cases(cfg)
    scenario = cfg.scenario
    metrics, rows, arrays, trajs, errors = {}, [], {}, {}, {}
    for name, integral in RUNS.items():
        t0 = time.perf_counter()
        traj, m = track.measured(with_integral(cfg, integral), case)["nmpc"]
        wall = time.perf_counter() - t0
        eta_e = generalized_error(traj)
        dim = nj.path_state_dim if cfg.task == "path_following" else nj.state_dim
        m = {
            "state_dim": dim(integral),
            **m,
            **body_error_metrics(eta_e),
            "run_wall_time_s": wall,
            **PAPER[name],
        }
        log.info("%s: %.1f s (with compiles)", name, wall)
        metrics[name], trajs[name], errors[name] = m, traj, eta_e
        rows.append(track.summary_row(m, run=name))
        fields = ("time", "state", "eta_ref", "command", "applied", "solve_time", "iterations",
                  "progress", "completed")  # fmt: skip
        for field in fields:
            if getattr(traj, field) is not None:
                arrays[f"{name}/{field}"] = np.asarray(getattr(traj, field))
        arrays[f"{name}/eta_error"] = eta_e
        common.write_json(outdir / "metrics.json", metrics)  # after each run: nothing lost
    np.savez_compressed(outdir / "trajectories.npz", **arrays)
    if cfg.plots:
        from nmpc_jax.analysis import plotting

        for fname, fig in figures(cfg, scenario, trajs, errors).items():
            common.write_figure(outdir / f"{scenario.name}_{fname}.png", fig, dpi=120)
            plotting.plt.close(fig)
    # and, where there is a path (the paper's sections, or a path task), spec §11's metrics
    columns = COLUMNS + [c for c in track.PATH_COLUMNS if c in metrics["integral"]]
    md = common.write_table(rows, outdir / "summary.csv", outdir / "summary.md", columns)
    print(md)
    log.info("results in %s", outdir)
    return metrics


@hydra.main(version_base=None, config_path="../conf", config_name="sea_trial")
def main(cfg: DictConfig) -> None:
    track.main_guarded(run, cfg)


if __name__ == "__main__":
    main()
