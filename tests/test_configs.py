"""Every option of every config group composes, validates and builds its objects."""

import importlib
import pathlib

import pytest
from hydra import compose, initialize_config_dir

ROOT = pathlib.Path(__file__).resolve().parents[1]
CONF = ROOT / "conf"
GROUPS = ["vehicle", "scenario", "controller", "solver", "weights", "current", "experiment"]
OPTIONS = [(g, p.stem) for g in GROUPS for p in sorted((CONF / g).glob("*.yaml"))]


@pytest.fixture
def config(monkeypatch):
    monkeypatch.syspath_prepend(str(ROOT / "experiments"))
    return importlib.import_module("config")


def test_every_group_has_options():
    for group in GROUPS:
        assert any(g == group for g, _ in OPTIONS), group


@pytest.mark.parametrize("group, option", OPTIONS)
def test_option_composes_and_builds(config, group, option):
    with initialize_config_dir(config_dir=str(CONF), version_base=None):
        cfg = compose(config_name="track", overrides=[f"{group}={option}", "controller.horizon=5"])
    typed = config.to_object(cfg)
    config.validate(typed)
    vehicle = config.build_vehicle(typed.vehicle)
    cases = config.cases(typed)
    assert cases
    case = cases[-1]
    ref = config.build_reference(typed, vehicle, case)
    controllers = config.build_controllers(typed, vehicle, case)
    assert set(controllers) <= {"nmpc", "lqr"} and controllers
    plant = config.build_plant(typed, vehicle, case)
    s0 = config.build_initial_state(typed, plant, ref)
    assert s0.shape == (8,)
    assert 1 <= config.steps(typed, ref) <= ref.time.shape[0]


def test_grid_current_expands_speed_by_direction(config):
    with initialize_config_dir(config_dir=str(CONF), version_base=None):
        cfg = config.to_object(compose(config_name="track", overrides=["current=grid"]))
    cases = config.cases(cfg)
    speeds, directions = cfg.current.grid_speeds, cfg.current.grid_directions_deg
    assert len(cases) == len(speeds) * len(directions)
    east = next(c for c in cases if c.name == "v0.20_d090")
    assert east.current == pytest.approx((0.0, 0.2, 0.0), abs=1e-12)


def test_paper_pair_gives_the_four_documented_cases(config):
    with initialize_config_dir(config_dir=str(CONF), version_base=None):
        cfg = config.to_object(compose(config_name="track"))
    names = [c.name for c in config.cases(cfg)]
    assert names == ["no_current", "current", "current_aware", "current_told"]
