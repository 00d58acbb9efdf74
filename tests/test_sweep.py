"""The batched sweep (experiments/sweep.py) against the same runs done one at a time."""

import dataclasses
import importlib
import json
import pathlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hydra import compose, initialize_config_dir

import nmpc_jax as nj

ROOT = pathlib.Path(__file__).resolve().parents[1]
# 2 currents x 2 horizons (padded to 6 and masked), tight solves, 6 s of the paper's run
TINY = [
    "current.grid_speeds=[0.2]",
    "current.grid_directions_deg=[0,90]",
    "sweep.horizons=[4,6]",
    "sweep.chunk_size=3",
    "scenario.duration=6",
    "solver=tight",
    "plots=true",
]


@pytest.fixture
def sweep():
    return importlib.import_module("experiments.sweep")


def typed(sweep, overrides):
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base=None):
        return sweep.config.to_object(compose(config_name="sweep", overrides=overrides))


@pytest.mark.slow
def test_batched_sweep_matches_runs_one_at_a_time(sweep, monkeypatch, tmp_path):
    cfg = typed(sweep, TINY)
    monkeypatch.chdir(tmp_path)
    metrics = sweep.run(cfg)
    rows = metrics["runs"]
    assert len(rows) == 4 + 2  # NMPC: currents x horizons; LQR: currents
    for name in ("sweep.csv", "sweep.md", "metrics.json", "heatmap_position_error_mean_m.png"):
        assert (tmp_path / name).stat().st_size > 0, name
    assert json.loads((tmp_path / "metrics.json").read_text())["timing"]["nmpc"]["runs"] == 4

    config, builders = sweep.config, sweep.builders
    vehicle = builders.build_vehicle(cfg.vehicle)
    keys = jax.random.split(jax.random.PRNGKey(cfg.seed), 4)
    for k, (row, run) in enumerate(zip(rows[:4], sweep.grid(cfg))):
        assert (row["controller"], row["case"], row["horizon"]) == (
            "nmpc",
            run.case.name,
            run.horizon,
        )
        # the same run alone, unpadded, with its own horizon
        one = dataclasses.replace(
            cfg, controller=dataclasses.replace(cfg.controller, horizon=run.horizon)
        )
        ref = builders.build_reference(one, vehicle, run.case)
        plant = builders.build_plant(one, vehicle, run.case)
        s0 = builders.build_initial_state(one, plant, ref)
        nmpc = builders.build_controllers(one, vehicle, run.case)["nmpc"]
        traj = nj.closed_loop(nmpc, plant, ref, s0, keys[k], steps=config.steps(one, ref))
        alone = nj.tracking_metrics(traj, cfg.sample_time)
        for metric in ("position_error_mean_m", "position_error_max_m", "control_effort"):
            np.testing.assert_allclose(row[metric], alone[metric], rtol=1e-6, err_msg=metric)


@pytest.mark.slow
def test_batched_path_sweep_matches_runs_one_at_a_time(sweep, monkeypatch, tmp_path):
    """task=path_following: the path NMPC (horizons padded and masked) and the ALOS over the
    grid equal the same runs flown alone by track.py's controllers, spec §11's metrics too."""
    cfg = typed(sweep, [*TINY, "task=path_following", "sweep.weight_scales=[1,2]"])
    monkeypatch.chdir(tmp_path)
    rows = sweep.run(cfg)["runs"]
    assert [r["controller"] for r in rows] == ["nmpc"] * 8 + ["alos"] * 4
    assert (tmp_path / "heatmap_cross_track_error_mean_after_30s_m.png").stat().st_size > 0
    builders = sweep.builders
    vehicle = builders.build_vehicle(cfg.vehicle)
    path = builders.build_path(cfg, vehicle)
    keys = jax.random.split(jax.random.PRNGKey(cfg.seed), 8)
    for k, (row, run) in enumerate(zip(rows[:8], sweep.grid(cfg))):
        assert (row["case"], row["horizon"], row["weight_scale"]) == (
            run.case.name, run.horizon, run.scale)  # fmt: skip
        one = dataclasses.replace(
            cfg, controller=dataclasses.replace(cfg.controller, horizon=run.horizon)
        )
        task = builders.build_path_task(one, vehicle, run.case)
        plant = builders.build_plant(one, vehicle, run.case)
        pose = jnp.asarray([run.pose[0], run.pose[1], np.radians(run.pose[2])])
        s0 = nj.plant_initial_state(plant, pose, jnp.asarray(cfg.scenario.initial.nu),
                                    task.start_input)  # fmt: skip
        nmpc = builders.build_path_nmpc(one, vehicle, path, run.scale)
        traj = nj.closed_loop(nmpc, plant, task, s0, keys[k], steps=builders.path_steps(one, task))
        alone = nj.path_metrics(traj.state[:, :2], cfg.sample_time, path)
        for metric in ("cross_track_error_mean_after_30s_m", "cross_track_error_max_after_30s_m"):
            # padded and masked, the tight solves agree to their tolerance, not bitwise
            np.testing.assert_allclose(row[metric], alone[metric], rtol=1e-4, err_msg=metric)
    # the weight scale acts: s = 2 flies differently from s = 1
    assert rows[0]["control_effort"] != rows[2]["control_effort"]
    # the ALOS rows are the track.py baseline's runs
    los = builders.build_los(cfg, vehicle)
    row, run = rows[8], sweep.grid(cfg)[0]
    task = builders.build_path_task(cfg, vehicle, run.case)
    plant = builders.build_plant(cfg, vehicle, run.case)
    pose = jnp.asarray([run.pose[0], run.pose[1], np.radians(run.pose[2])])
    s0 = nj.plant_initial_state(plant, pose, jnp.asarray(cfg.scenario.initial.nu),
                                task.start_input)  # fmt: skip
    lkeys = jax.random.split(jax.random.PRNGKey(cfg.seed), 4)
    traj = nj.closed_loop(los, plant, task, s0, lkeys[0], steps=builders.path_steps(cfg, task))
    alone = nj.path_metrics(traj.state[:, :2], cfg.sample_time, path)
    np.testing.assert_allclose(row["cross_track_error_mean_after_30s_m"],
                               alone["cross_track_error_mean_after_30s_m"], rtol=1e-9)  # fmt: skip


def test_bad_sweep_values_are_named(sweep):
    for override, key in [
        ("sweep.weight_scales=[0]", "sweep.weight_scales"),
        ("sweep.horizons=[0]", "sweep.horizons"),
        ("sweep.chunk_size=0", "sweep.chunk_size"),
        ("current.modes=[aware]", "current.modes"),
    ]:
        with pytest.raises(ValueError, match=f"^{key}"):
            sweep.validate(typed(sweep, [override]))
    with pytest.raises(ValueError, match="^path.speed"):
        sweep.validate(typed(sweep, ["task=path_following", "path.kind=waypoints"]))
