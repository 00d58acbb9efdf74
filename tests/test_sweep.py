"""The batched sweep (experiments/sweep.py) against the same runs done one at a time."""

import dataclasses
import importlib
import json
import pathlib

import jax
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


def test_bad_sweep_values_are_named(sweep):
    for override, key in [
        ("sweep.weight_scales=[0]", "sweep.weight_scales"),
        ("sweep.horizons=[0]", "sweep.horizons"),
        ("sweep.chunk_size=0", "sweep.chunk_size"),
        ("current.modes=[aware]", "current.modes"),
        ("task=path_following", "task"),
    ]:
        with pytest.raises(ValueError, match=f"^{key}"):
            sweep.validate(typed(sweep, [override]))
