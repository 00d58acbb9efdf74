"""Smoke tests of the Hydra entry points experiments/track.py and experiments/sea_trial.py,
and of their config errors (composition and `config.validate`).

Every run uses the same tiny horizon, so the jitted pieces compile once per process.
"""

import importlib
import json
import os
import pathlib
import subprocess
import sys

import numpy as np
import pytest
from hydra import compose, initialize_config_dir
from hydra.errors import ConfigCompositionException
from omegaconf.errors import OmegaConfBaseException

ROOT = pathlib.Path(__file__).resolve().parents[1]
TINY = ["scenario.duration=4", "controller.horizon=5"]  # 20 samples, N = 5 everywhere

METRIC_KEYS = (
    "position_error_mean_m",
    "position_error_max_m",
    "position_error_mean_after_30s_m",
    "heading_error_mean_rad",
    "validity_violations",
    "control_effort",
)
SOLVER_KEYS = ("iterations_mean", "iterations_max", "budget_hits")
TIMING_KEYS = ("solve_time_mean_s", "solve_time_p99_s", "solve_time_max_s")


@pytest.fixture
def modules():
    """An importer of experiments/'s modules by name ("track" for experiments.track)."""
    return lambda name: importlib.import_module(f"experiments.{name}")


def compose_config(name, overrides):
    importlib.import_module("experiments.config")  # registers track_schema in the ConfigStore
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base=None):
        return compose(config_name=name, overrides=overrides)


def typed_config(name, overrides):
    return importlib.import_module("experiments.config").to_object(compose_config(name, overrides))


def check_nmpc(m, timed):
    for key in (*METRIC_KEYS, *SOLVER_KEYS):
        assert key in m, key
    assert m["validity_violations"] == 0
    assert m["iterations_max"] >= 1
    for key in TIMING_KEYS:  # tracking_metrics only has them where the steps were timed
        assert (key in m) == timed, key
    if timed:
        assert 0 < m["solve_time_mean_s"] <= m["solve_time_max_s"]
        assert m["solve_time_p99_s"] <= m["solve_time_max_s"]


def test_track_tiny_run(modules, monkeypatch, tmp_path):
    track = modules("track")
    cfg = typed_config(
        "track",
        [
            *TINY,
            "current=paper_pair",
            "current.modes=[blind]",
            "controller.realtime=false",
            "plots=false",
        ],
    )
    monkeypatch.chdir(tmp_path)  # output_dir() is the current folder outside @hydra.main
    metrics = track.run(cfg)

    for name in ("metrics.json", "summary.md", "summary.csv", "trajectories.npz"):
        assert (tmp_path / name).stat().st_size > 0, name
    assert not list(tmp_path.glob("*.png"))
    assert not list(tmp_path.glob(".*.tmp")), "a temporary file was left behind"
    saved = json.loads((tmp_path / "metrics.json").read_text())
    assert saved == json.loads(json.dumps(metrics))
    assert sorted(saved) == ["current", "no_current"]
    for runs in saved.values():
        assert sorted(runs) == ["lqr", "nmpc"]
        check_nmpc(runs["nmpc"], timed=False)
        for key in METRIC_KEYS:
            assert key in runs["lqr"], key
    assert (tmp_path / "summary.md").read_text().count("\n") == 2 + 4


def test_summary_rows_give_solve_times_in_ms(modules):
    track = modules("track")
    m = {"solve_time_median_s": 0.0012, "solve_time_max_s": None, "budget_hits": 3}
    row = track.summary_row(m, case="current", controller="nmpc")
    assert row["solve_time_median_ms"] == pytest.approx(1.2)
    assert "solve_time_max_ms" not in row  # no value: no column value
    assert row["solve_time_median_s"] == 0.0012 and row["budget_hits"] == 3
    assert list(row)[:2] == ["case", "controller"] and row["case"] == "current"


@pytest.mark.slow
def test_sea_trial_tiny_run(modules, monkeypatch, tmp_path):
    sea_trial = modules("sea_trial")
    cfg = typed_config("sea_trial", [*TINY, "controller.realtime=true", "plots=true"])
    assert cfg.controller.baseline is False and cfg.scenario.plant.mismatch == 0.1
    assert cfg.scenario.plant.motor_time_constant == 0.3 and cfg.scenario.name == "sea_trial"
    monkeypatch.chdir(tmp_path)
    metrics = sea_trial.run(cfg)

    names = ["metrics.json", "summary.md", "summary.csv", "trajectories.npz"]
    names += [f"sea_trial_{f}.png" for f in ("trajectory", "eta_error", "actuation", "solve_time")]
    for name in names:
        assert (tmp_path / name).stat().st_size > 0, name
    assert not list(tmp_path.glob(".*.tmp")), "a temporary file was left behind"
    saved = json.loads((tmp_path / "metrics.json").read_text())
    assert saved == json.loads(json.dumps(metrics))
    assert sorted(saved) == ["integral", "no_integral"]
    assert saved["integral"]["state_dim"] == 10 and saved["no_integral"]["state_dim"] == 8
    assert saved["integral"]["paper_position_error_max_m"] == 1.21
    assert saved["no_integral"]["paper_position_error_mean_m"] == 0.45
    for m in saved.values():
        check_nmpc(m, timed=True)
        assert m["x_e_max_abs_m"] <= m["position_error_max_m"] + 1e-12
        assert "cross_track_error_max_after_30s_m" in m  # spec §11's, on the paper's path
    # η_e = J(ψ)ᵀ(η − η_c) keeps the distance: ‖(x_e, y_e)‖ is the position error
    data = np.load(tmp_path / "trajectories.npz")
    eta_e, state, ref = data["integral/eta_error"], data["integral/state"], data["integral/eta_ref"]
    assert eta_e.shape == (21, 3)
    np.testing.assert_allclose(
        np.hypot(eta_e[:, 0], eta_e[:, 1]), np.hypot(*(state[:, :2] - ref[:, :2]).T), atol=1e-12
    )
    assert np.all(np.abs(eta_e[:, 2]) <= np.pi)


@pytest.mark.slow
def test_track_through_the_command_line(tmp_path):
    out = tmp_path / "run"
    # Strict promotion as in conftest.py, which a subprocess does not see.
    env = dict(os.environ, JAX_NUMPY_DTYPE_PROMOTION="strict", JAX_PLATFORMS="cpu")
    args = ["scenario.duration=2", "controller.horizon=5", "plots=false", "current=none"]
    proc = subprocess.run(
        [sys.executable, "experiments/track.py", *args, f"hydra.run.dir={out}"],
        cwd=ROOT, env=env, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-4000:]
    assert (out / "metrics.json").stat().st_size > 0
    assert sorted(json.loads((out / "metrics.json").read_text())) == ["no_current"]
    # the folder's marker, written last by track.main_guarded, lists what the run wrote
    assert "metrics.json" in json.loads((out / "complete.json").read_text())["files"]


@pytest.mark.parametrize("name", ["track", "sea_trial"])
def test_unknown_key_fails_at_composition(modules, name):
    with pytest.raises((ConfigCompositionException, OmegaConfBaseException)) as info:
        compose_config(name, ["controller.horizn=5"])
    text = str(info.value) + str(info.value.__cause__)
    assert "horizn" in text


@pytest.mark.parametrize("name", ["track", "sea_trial"])
@pytest.mark.parametrize(
    "override, key",
    [
        ("controller.horizon=0", "controller.horizon"),
        ("controller.abort_policy=hold", "controller.abort_policy"),
        ("controller.slowdown=0", "controller.slowdown"),
        ("controller.recovery.leave=20", "controller.recovery.leave"),
        ("controller.recovery.enter=-1", "controller.recovery.enter"),
        ("+bounds.state.cross=[-2,2,1]", "bounds.state.cross"),
        ("+bounds.state.y=[2,-2,1]", "bounds.state.y"),
        ("+bounds.input.n_d=[-1,1,-1]", "bounds.input.n_d"),
        ("current.modes=[nowhere]", "current.modes"),
        ("scenario.plant.mismatch=1.5", "scenario.plant.mismatch"),
        ("scenario.sections=[]", "scenario.sections"),
        ("solver.max_iterations=0", "solver.max_iterations"),
        ("controller.solver=newton", "controller.solver"),
        ("solver.iterations_per_sample=0", "solver.iterations_per_sample"),
        ("weights.eta=[1,1]", "weights.eta"),
    ],
)
def test_bad_value_is_named_by_validate(modules, name, override, key):
    config = modules("config")
    cfg = typed_config(name, [override])
    with pytest.raises(ValueError, match=f"^{key}:"):
        config.validate(cfg)


def test_sea_trial_rules(modules):
    sea_trial = modules("sea_trial")
    with pytest.raises(ValueError, match="^controller.baseline:"):
        sea_trial.check(typed_config("sea_trial", ["controller.baseline=true"]))
    with pytest.raises(ValueError, match="^current:"):
        sea_trial.check(typed_config("sea_trial", ["current=paper_pair"]))
    sea_trial.check(typed_config("sea_trial", ["task=path_following"]))  # the path NMPC
    with pytest.raises(ValueError, match="^controller.baseline:"):
        sea_trial.check(typed_config("sea_trial", ["task=path_following", "controller.kind=lqr"]))


@pytest.mark.slow
def test_sea_trial_on_the_path_tiny_run(modules, monkeypatch, tmp_path):
    """task=path_following: the path NMPC with and without integral action (error states 12
    and 10), spec §11's metrics in each run's, the path figure written, no LOS or tracking run."""
    sea_trial = modules("sea_trial")
    cfg = typed_config("sea_trial", [*TINY, "task=path_following", "controller.realtime=true"])
    monkeypatch.chdir(tmp_path)
    saved = sea_trial.run(cfg)
    assert sorted(saved) == ["integral", "no_integral"]
    assert saved["integral"]["state_dim"] == 12 and saved["no_integral"]["state_dim"] == 10
    for m in saved.values():
        check_nmpc(m, timed=True)
        for key in ("cross_track_error_max_after_30s_m", "completion_time_s", "lost"):
            assert key in m, key
        assert m["lost"] is False
    names = [f"sea_trial_{f}.png" for f in ("trajectory", "path_following", "solve_time")]
    for name in names:
        assert (tmp_path / name).stat().st_size > 0, name
    arrays = np.load(tmp_path / "trajectories.npz")
    assert "integral/progress" in arrays and "integral/completed" in arrays
    assert "cross_track_error_mean_after_30s_m" in (tmp_path / "summary.md").read_text()
