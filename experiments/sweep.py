"""Batched parameter sweeps in one process: the closed loop for a whole grid as one jitted vmap.

    python experiments/sweep.py                                   # currents: 6 speeds × 8 dirs
    python experiments/sweep.py sweep.weight_scales=[0.5,1,2] sweep.horizons=[10,20,30]
    python experiments/sweep.py sweep.devices=all                 # shard over all devices

The grid is the product of the `current` group's cases (blind predictor; default
`current=grid`, speeds × directions), `sweep.weight_scales` (Q scaled by s, R fixed, P the
Riccati solution for the scaled Q), `sweep.initial_poses` ([x, y, ψ in deg] start poses) and,
for the NMPC, `sweep.horizons`. Horizons of different lengths share one compiled program: the
problem is padded to the largest horizon and its `active_horizon` masks the stages beyond
each run's own (`nmpc_jax.TrackingProblem.active_horizon`; tested to give the unpadded
solution). The runs go through `nmpc_jax.batched_closed_loop` in chunks of
`sweep.chunk_size` (bounded memory, a progress line per chunk), optionally sharded over
devices. Outputs in the run folder: sweep.csv / sweep.md (one row per run and controller),
metrics.json, heatmaps of the mean and max position error against current speed and
direction (NMPC and LQR side by side, at the first weight scale, pose and horizon), and the
wall time per closed-loop run.

With `task=path_following` (docs/path_following.md) the grid flies the path (`path.*`): the
path NMPC (`nmpc_jax.PathNMPC`, its state weights scaled by s, the path's horizons padded and
masked alike) and, with `sweep.lqr`, the LOS baseline of `los` in place of the LQR, on one
`PathTask` (the predictor blind to the current); every row gets spec §11's metrics too, and
the heatmaps are of the cross-track error after 30 s.

    python experiments/sweep.py task=path_following current.grid_speeds=[0.2,0.4,0.6]
"""

from __future__ import annotations

import dataclasses
import itertools
import logging
import math
import time

import hydra
import jax
import jax.numpy as jnp
import numpy as np
from hydra.core.config_store import ConfigStore
from omegaconf import DictConfig

import nmpc_jax as nj
from experiments import builders, common, config, track
from nmpc_jax.analysis import plotting
from nmpc_jax.extend import require as need
from nmpc_jax.sim.batch import check_batch_arguments

log = logging.getLogger(__name__)


@dataclasses.dataclass
class SweepOptions:
    weight_scales: list[float] = dataclasses.field(default_factory=lambda: [1.0])
    initial_poses: list[list[float]] = dataclasses.field(
        default_factory=lambda: [[0.0, -1.0, -45.0]]
    )  # [x, y [m], ψ [deg]]
    horizons: list[int] = dataclasses.field(default_factory=list)  # empty: controller.horizon
    chunk_size: int = 64  # runs per jitted call
    devices: str | None = None  # null: the default device; all: shard over jax.devices()
    lqr: bool = True  # also sweep the baseline: the LQR (on a path, the LOS of `los`)


@dataclasses.dataclass
class SweepConfig(config.TrackConfig):
    sweep: SweepOptions = dataclasses.field(default_factory=SweepOptions)


ConfigStore.instance().store(name="sweep_schema", node=SweepConfig)


@dataclasses.dataclass(frozen=True)
class Run:
    case: config.Case
    scale: float
    pose: tuple[float, float, float]
    horizon: int


def validate(cfg: SweepConfig) -> None:
    """`config.validate` plus the sweep's own keys; the library checks the horizons (the
    problem's) and the batched loop's options. ValueError naming the key."""
    prob = config.validate(cfg)["problem"]
    s = cfg.sweep
    ok = len(s.weight_scales) > 0 and all(v > 0 for v in s.weight_scales)
    need(ok, "sweep.weight_scales", "a non-empty list of numbers > 0", s.weight_scales)
    ok = len(s.initial_poses) > 0 and all(len(p) == 3 for p in s.initial_poses)
    need(ok, "sweep.initial_poses", "a non-empty list of [x, y, ψ_deg]", s.initial_poses)
    keys = {"horizon": "sweep.horizons"} | {k: f"sweep.{k}" for k in ("chunk_size", "devices")}
    with config.named(keys):
        for horizon in s.horizons:
            prob.replace(horizon=horizon)
        check_batch_arguments(s.chunk_size, s.devices)
    if cfg.task == "path_following":
        builders.build_path(cfg, builders.build_vehicle(cfg.vehicle))
    need(all(c.mode == "blind" for c in config.cases(cfg)), "current.modes",
         "the batched sweep shares one reference, so only [blind]", cfg.current.modes)  # fmt: skip


def scaled_weights(cfg: SweepConfig, scale: float) -> config.WeightsConfig:
    """Bryson scales divided by √s: Q multiplied by s (R unchanged)."""
    w, r = cfg.weights, 1.0 / math.sqrt(scale)
    return dataclasses.replace(
        w, nu=[v * r for v in w.nu], eta=[v * r for v in w.eta],
        integral=[v * r for v in w.integral], delay=[v * r for v in w.delay],
    )  # fmt: skip


def grid(cfg: SweepConfig) -> list[Run]:
    s = cfg.sweep
    horizons = s.horizons or [cfg.controller.horizon]
    return [
        Run(case, scale, tuple(pose), h)
        for case, scale, pose, h in itertools.product(
            config.cases(cfg), s.weight_scales, s.initial_poses, horizons
        )
    ]


def build_path_batch(cfg: SweepConfig, runs: list[Run], kind: str):
    """`build_batch` on the path: (controllers, plants, s0) batched over the runs, and the
    shared `PathTask`."""
    vehicle = builders.build_vehicle(cfg.vehicle)
    path = builders.build_path(cfg, vehicle)
    task = builders.build_path_task(cfg, vehicle, runs[0].case)
    n_max = max(r.horizon for r in runs) or cfg.controller.horizon
    padded = kind == "nmpc" and len({r.horizon for r in runs}) > 1
    cache, controllers, plants, states = {}, [], [], []
    for r in runs:
        key = (r.scale, r.horizon)
        if key not in cache:
            if kind == "nmpc":
                cache[key] = builders.build_path_nmpc(
                    cfg, vehicle, path, r.scale, (n_max, r.horizon) if padded else None
                )
            else:
                cache[key] = builders.build_los(cfg, vehicle)
        controllers.append(cache[key])
        plant = builders.build_plant(cfg, vehicle, r.case)
        plants.append(plant)
        pose = jnp.asarray([r.pose[0], r.pose[1], math.radians(r.pose[2])])
        states.append(nj.plant_initial_state(plant, pose, jnp.asarray(cfg.scenario.initial.nu),
                                             task.start_input))  # fmt: skip
    return nj.stack_pytrees(controllers), nj.stack_pytrees(plants), jnp.stack(states), task


def build_batch(cfg: SweepConfig, runs: list[Run], kind: str):
    """(controllers, plants, s0) batched over the runs, and the shared reference (on a path:
    `build_path_batch`)."""
    if cfg.task == "path_following":
        return build_path_batch(cfg, runs, kind)
    vehicle = builders.build_vehicle(cfg.vehicle)
    n_max = max(r.horizon for r in runs) or cfg.controller.horizon  # the LQR's runs carry 0
    base = dataclasses.replace(cfg, controller=dataclasses.replace(cfg.controller, horizon=n_max))
    ref = builders.build_reference(base, vehicle, runs[0].case)
    trims = nj.section_trims(vehicle, builders.build_sections(base))
    padded = kind == "nmpc" and len({r.horizon for r in runs}) > 1
    cache, controllers, plants, states = {}, [], [], []
    for r in runs:
        key = (r.scale, r.horizon)
        if key not in cache:
            scaled = dataclasses.replace(base, weights=scaled_weights(cfg, r.scale))
            prob = builders.build_problem(scaled, vehicle, r.case, trims)
            if padded:  # every run masked, so that all share one pytree structure
                prob = prob.replace(active_horizon=jnp.asarray(r.horizon, jnp.int32))
            if kind == "nmpc":
                cache[key] = builders.build_nmpc(cfg, prob, trims)
            else:
                cache[key] = builders.build_lqr(cfg, prob, trims)
        controllers.append(cache[key])
        plant = builders.build_plant(cfg, vehicle, r.case)
        plants.append(plant)
        pose = jnp.asarray([r.pose[0], r.pose[1], math.radians(r.pose[2])])
        states.append(
            nj.plant_initial_state(plant, pose, jnp.asarray(cfg.scenario.initial.nu), ref.n[0])
        )
    return nj.stack_pytrees(controllers), nj.stack_pytrees(plants), jnp.stack(states), ref


def sweep(cfg: SweepConfig, runs: list[Run], kind: str) -> tuple[list[dict], float]:
    """Run every run of the grid for one controller kind; (rows of metrics, wall seconds)."""
    ctrl, plants, s0, ref = build_batch(cfg, runs, kind)
    vehicle = builders.build_vehicle(cfg.vehicle)  # its `invalid_commands`: validity violations
    base = dataclasses.replace(
        cfg.controller, horizon=max(r.horizon for r in runs) or cfg.controller.horizon
    )
    on_path = cfg.task == "path_following"
    if on_path:
        steps = builders.path_steps(cfg, ref)
    else:
        steps = config.steps(dataclasses.replace(cfg, controller=base), ref)
    keys = jax.random.split(jax.random.PRNGKey(cfg.seed), len(runs))

    def progress(done, total, seconds):
        log.info("%s: %d/%d runs, %.1f s", kind, done, total, seconds)

    t0 = time.perf_counter()
    traj = nj.batched_closed_loop(
        ctrl, plants, ref, s0, keys, steps=steps, chunk_size=cfg.sweep.chunk_size,
        devices=cfg.sweep.devices, progress=progress,
    )  # fmt: skip
    wall = time.perf_counter() - t0
    fixed = builders.build_options(cfg).fixed_iterations  # for the budget hits
    rows = []
    for k, r in enumerate(runs):
        one = jax.tree_util.tree_map(lambda a, k=k: a[k], traj)
        if on_path:  # the tracking metrics over the record up to completion, as track.py's
            held = one._replace(stopped=one.stopped | one.completed)
            m = nj.tracking_metrics(held, cfg.sample_time, solver=kind == "nmpc",
                                    vehicle=vehicle, fixed_iterations=fixed)  # fmt: skip
            m |= nj.path_metrics(one.state[:, :2], cfg.sample_time, ref.path)
        else:
            m = nj.tracking_metrics(one, cfg.sample_time, solver=kind == "nmpc",
                                    vehicle=vehicle, fixed_iterations=fixed)  # fmt: skip
        vx, vy = r.case.current[0], r.case.current[1]
        rows.append({
            "controller": kind, "case": r.case.name, "current_speed": math.hypot(vx, vy),
            "current_direction_deg": (
                math.degrees(math.atan2(vy, vx)) % 360.0 if math.hypot(vx, vy) > 0 else None
            ),
            "weight_scale": r.scale, "x0": r.pose[0], "y0": r.pose[1], "psi0_deg": r.pose[2],
            "horizon": r.horizon if kind == "nmpc" else None, **m,
        })  # fmt: skip
    return rows, wall


def heatmaps(cfg: SweepConfig, rows: list[dict], outdir) -> None:
    """Mean and max position error against current speed × direction, per controller."""
    speeds, dirs = cfg.current.grid_speeds, cfg.current.grid_directions_deg
    if not speeds:
        return
    first = rows[0]
    pick = [r for r in rows if r["weight_scale"] == first["weight_scale"]
            and (r["x0"], r["y0"], r["psi0_deg"]) == (first["x0"], first["y0"], first["psi0_deg"])
            and r["horizon"] in (None, first["horizon"])]  # fmt: skip
    kinds = sorted({r["controller"] for r in pick}, key=lambda k: k != "nmpc")
    metrics = (("cross_track_error_mean_after_30s_m", "cross_track_error_max_after_30s_m")
               if cfg.task == "path_following" else
               ("position_error_mean_m", "position_error_max_m"))  # fmt: skip
    for metric in metrics:
        grids = {}
        for kind in kinds:
            z = np.full((len(speeds), len(dirs)), np.nan)
            for r in pick:
                if r["controller"] != kind or not r["case"].startswith("v"):
                    continue
                i = int(np.argmin(np.abs(np.asarray(speeds) - r["current_speed"])))
                j = int(
                    np.argmin(np.abs((np.asarray(dirs) - float(r["case"][-3:]) + 180) % 360 - 180))
                )
                z[i, j] = r[metric]
            grids[kind.upper()] = z
        fig = plotting.heatmaps_figure(grids, speeds, dirs, metric.replace("_", " "))
        common.write_figure(outdir / f"heatmap_{metric}.png", fig, dpi=120)
        plotting.plt.close(fig)


COLUMNS = ["controller", "case", "current_speed", "current_direction_deg", "weight_scale",
           "psi0_deg", "horizon", "position_error_mean_m", "position_error_max_m",
           "validity_violations", "control_effort", "iterations_mean", "budget_hits"]  # fmt: skip
PATH_COLUMNS = [*COLUMNS[:7], "cross_track_error_mean_after_30s_m",
                "cross_track_error_max_after_30s_m", "completion_time_s", "lost",
                *COLUMNS[9:]]  # fmt: skip


def run(cfg: SweepConfig) -> dict:
    common.enable_x64()
    validate(cfg)
    outdir = common.output_dir()
    runs = grid(cfg)
    log.info("%d runs per controller", len(runs))
    baseline = cfg.los.mode if cfg.task == "path_following" else "lqr"
    kinds = ["nmpc"] + ([baseline] if cfg.sweep.lqr else [])
    rows, timing = [], {}
    for kind in kinds:
        kind_runs = (
            runs
            if kind == "nmpc"
            else list({dataclasses.replace(r, horizon=0): None for r in runs})
        )
        got, wall = sweep(cfg, kind_runs, kind)
        rows += got
        timing[kind] = {
            "runs": len(kind_runs),
            "wall_s": wall,
            "wall_per_run_s": wall / len(kind_runs),
        }
        log.info(
            "%s: %d runs in %.1f s (%.3f s per run)",
            kind,
            len(kind_runs),
            wall,
            wall / len(kind_runs),
        )
    metrics = {"timing": timing, "runs": rows}
    common.write_json(outdir / "metrics.json", metrics)
    columns = PATH_COLUMNS if cfg.task == "path_following" else COLUMNS
    md = common.write_table(rows, outdir / "sweep.csv", outdir / "sweep.md", columns)
    if cfg.plots:
        heatmaps(cfg, rows, outdir)
    print(md if len(rows) <= 40 else f"{len(rows)} rows: see {outdir / 'sweep.md'}")
    for kind, t in timing.items():
        print(f"{kind}: {t['runs']} runs, {t['wall_s']:.1f} s, {t['wall_per_run_s']:.3f} s per run")
    return metrics


@hydra.main(version_base=None, config_path="../conf", config_name="sweep")
def main(cfg: DictConfig) -> None:
    track.main_guarded(run, cfg)


if __name__ == "__main__":
    main()
