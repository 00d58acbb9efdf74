"""Every option of every config group composes, validates and builds its objects."""

import dataclasses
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


def typed_track(config, overrides):
    with initialize_config_dir(config_dir=str(CONF), version_base=None):
        return config.to_object(compose(config_name="track", overrides=overrides))


def test_every_solver_key_reaches_the_solver(config):
    """The solver group is `BFGSOptions` field by field: each key, set to a value of its own,
    arrives in the NMPC's options; `solver=tight` is what its file says, not the default."""
    import nmpc_jax as nj

    assert [f.name for f in dataclasses.fields(config.SolverConfig)] == list(nj.BFGSOptions._fields)
    values = dict(cost_tol=0.5, grad_tol=1e-3, max_iterations=7, max_evaluations=70, c1=1e-3,
                  c2=0.8, max_linesearch_steps=9, first_step=0.25, approx_wolfe=10.0)  # fmt: skip
    cfg = typed_track(config, [f"solver.{k}={v}" for k, v in values.items()])
    vehicle = config.build_vehicle(cfg.vehicle)
    nmpc = config.build_controllers(cfg, vehicle, config.cases(cfg)[0])["nmpc"]
    assert nmpc.options == nj.BFGSOptions(**values)
    tight = config.build_options(typed_track(config, ["solver=tight"]))
    assert (tight.cost_tol, tight.max_iterations, tight.max_evaluations) == (0.0, 500, 5000)
    assert config.build_options(typed_track(config, [])) == nj.BFGSOptions()


@pytest.mark.parametrize(
    "mode, predictor_current, current_aware",
    [("blind", (0.0, 0.0), False), ("aware", (0.0, 0.0), True), ("told", (-0.1, 0.2), False)],
)
def test_each_current_mode_builds_what_it_claims(config, mode, predictor_current, current_aware):
    """blind: the predictor knows no current; aware: the trims are recomputed for the current
    (the heading reference crabs into it), the error model still blind; told: the error model
    is told the current, the trims stay those of no current."""
    import numpy as np

    cfg = typed_track(config, ["current=paper", f"current.modes=[{mode}]"])
    vehicle = config.build_vehicle(cfg.vehicle)
    (case,) = config.cases(cfg)
    nmpc = config.build_controllers(cfg, vehicle, case)["nmpc"]
    np.testing.assert_allclose(np.asarray(nmpc.problem.current)[:2], predictor_current)
    ref = config.build_reference(cfg, vehicle, case)
    crab = float(ref.eta[0, 2])  # the first line points north: ψ_c = 0 without the crab angle
    assert (abs(crab) > 0.1) == current_aware
