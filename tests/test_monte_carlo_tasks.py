"""The Monte Carlo campaign's path-following task and random sea states
(experiments/monte_carlo.py, `task=path_following`, `monte_carlo.waves`): a run of the campaign
equals the run replayed alone, the per-run metrics against the library's, the draws, the
config errors, and calm water leaving the tracking campaign's fingerprints as they were."""

import importlib
import json
import math
import pathlib

import jax
import numpy as np
import pytest
from hydra import compose, initialize_config_dir

import nmpc_jax as nj
from nmpc_jax.analysis.metrics import actuator_activity, settle_index, total_position_error

ROOT = pathlib.Path(__file__).resolve().parents[1]
# 3 runs in chunks of 2 (the last padded), vmapped in pairs (a replay is one pair of copies:
# the campaign's program); 4 s of the paper's path, N = 5
PATH = [
    "task=path_following",
    "monte_carlo.runs=3",
    "monte_carlo.chunk_size=2",
    "monte_carlo.vectorize=2",
    "scenario.duration=4",
    "controller.horizon=5",
    "plots=false",
]
SEA = "monte_carlo.waves={Hs:[0.5,1.5],Tp:[3.0,6.0],direction_deg:[-90.0,90.0]}"
# 34 s of the paper's run (4 s after the 30 s settling) with the estimated LQR, filtering waves
WAVES = [
    SEA,
    "estimator.waves=true",
    "sensors=gnss",
    "monte_carlo.controllers=[lqr_estimated]",
    "monte_carlo.runs=2",
    "monte_carlo.chunk_size=2",
    "monte_carlo.vectorize=2",
    "scenario.duration=34",
    "plots=false",
]
# the default campaign's fingerprints (calm water, task=tracking), as before sea states and
# the path task were added
DEFAULT_FINGERPRINTS = {
    "nmpc": "f2e82ba78d9f4480",
    "nmpc_integral": "97ba824e8004471e",
    "lqr": "8ee549968de1a5a6",
    "nmpc_integral_estimated": "9ab45d91c8b252ef",
}


@pytest.fixture(scope="module")
def mc():
    return importlib.import_module("experiments.monte_carlo")


def typed(mc, overrides=()):
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base=None):
        return mc.config.to_object(compose(config_name="monte_carlo", overrides=list(overrides)))


def test_calm_water_keeps_the_tracking_fingerprints(mc):
    cfg = typed(mc)
    assert cfg.monte_carlo.waves is None and cfg.task == "tracking"
    for name, fp in DEFAULT_FINGERPRINTS.items():
        assert mc.fingerprint(cfg, name) == fp, name
    sea = typed(mc, [SEA])
    assert all(mc.fingerprint(sea, n) != fp for n, fp in DEFAULT_FINGERPRINTS.items())
    # the defaults of the sea states count as given: the same campaign, the same fingerprint
    full = typed(mc, [SEA[:-1] + ",gamma:3.3,components:64}"])
    assert mc.fingerprint(full, "lqr") == mc.fingerprint(sea, "lqr")
    # on a path: the path's keys enter every controller's, the LOS's only the LOS's
    path = typed(mc, ["task=path_following"])
    longer = typed(mc, ["task=path_following", "path.time_factor=2.0"])
    lookahead = typed(mc, ["task=path_following", "los.lookahead=12.0"])
    for name in ("nmpc_path", "alos_estimated"):
        assert mc.fingerprint(longer, name) != mc.fingerprint(path, name), name
    assert mc.fingerprint(lookahead, "nmpc_path") == mc.fingerprint(path, "nmpc_path")
    assert mc.fingerprint(lookahead, "alos") != mc.fingerprint(path, "alos")
    assert mc.fingerprint(path, "alos") != mc.fingerprint(path, "ilos")


def test_the_sea_states_are_drawn_per_run_in_range(mc):
    o = typed(mc, [SEA]).monte_carlo
    calm = typed(mc).monte_carlo
    d = mc.draw(o, range(8), seed=3)
    base = mc.draw(calm, range(8), seed=3)
    assert set(d) - set(base) == {"Hs", "Tp", "wave_direction_deg", "wave_key"}
    for key, value in base.items():  # the other draws do not move
        np.testing.assert_array_equal(d[key], value, err_msg=key)
    assert np.all((0.5 <= d["Hs"]) & (d["Hs"] < 1.5)) and np.ptp(d["Hs"]) > 0.3
    assert np.all((3.0 <= d["Tp"]) & (d["Tp"] < 6.0))
    assert np.all((-90.0 <= d["wave_direction_deg"]) & (d["wave_direction_deg"] < 90.0))
    assert len({tuple(k) for k in d["wave_key"].tolist()}) == 8  # its own phases per run
    for i in (0, 5):  # a run's draws depend on its index alone
        alone = mc.draw(o, [i], seed=3)
        for key, value in alone.items():
            np.testing.assert_array_equal(value[0], d[key][i], err_msg=key)
    # the plant's realisation: wave_components of the drawn sea state with the run's key
    w = mc.sea_states(o)
    comp = mc.sea_components(w, d, 5)
    sea = nj.SeaState(d["Hs"][5], d["Tp"][5], math.radians(d["wave_direction_deg"][5]))
    ref = nj.wave_components(sea, jax.numpy.asarray(d["wave_key"][5]))
    for a, b in zip(comp, ref):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert float(comp.mean_direction) == pytest.approx(math.radians(d["wave_direction_deg"][5]))


@pytest.mark.parametrize(
    "overrides, key",
    [
        (["task=path_following"], "monte_carlo.controllers"),  # the tracking defaults
        (["task=path_following", "monte_carlo.controllers=[nmpc_path,lqr]"],
         "monte_carlo.controllers"),
        (["monte_carlo.controllers=[nmpc_path]"], "monte_carlo.controllers"),
        (["task=path_following", "monte_carlo.controllers=[alos]", "sensors=gnss"],
         "monte_carlo.controllers"),  # the blind LOS reads ν_r
        (["waves.name=moderate", "waves.Hs=1.0"], "waves.name"),
        (["estimator.waves=true"], "estimator.waves"),
        (["monte_carlo.waves={Hs:[1.0,0.5]}"], "monte_carlo.waves.Hs"),
        (["monte_carlo.waves={Tp:[0.0,3.0]}"], "monte_carlo.waves.Tp"),
        (["monte_carlo.waves={height:[0.0,1.0]}"], "monte_carlo.waves.height"),
        (["monte_carlo.waves={gamma:0.5}"], "monte_carlo.waves.gamma"),
        (["monte_carlo.waves=1.0"], "monte_carlo.waves"),
    ],
)  # fmt: skip
def test_bad_task_and_sea_values_are_named(mc, overrides, key):
    with pytest.raises(ValueError, match=f"^{key}:"):
        mc.validate(typed(mc, overrides))


@pytest.mark.slow
def test_a_path_campaign_run_is_the_run_replayed(mc, monkeypatch, tmp_path):
    """The path NMPC and the estimated ALOS on the paper path: per-run metrics against the
    library's (`nj.path_metrics` of the run alone, the cross-track error of the start), the
    same draws as the tracking campaign, and a replay with the chunk's numbers, bitwise."""
    monkeypatch.chdir(tmp_path)
    cfg = typed(mc, [*PATH, "monte_carlo.controllers=[nmpc_path,alos_estimated]"])
    out = mc.run(cfg)
    assert (tmp_path / "path_summary.md").is_file()
    assert (tmp_path / "path_by_current_speed.md").is_file()
    s = mc.setup(cfg)
    path = s.ref.path
    track = typed(mc, [p for p in PATH if not p.startswith("task")])
    for name in ("nmpc_path", "alos_estimated"):
        summary = out["controllers"][name]
        assert summary["runs"] == 3 and summary["nonfinite_runs"] == 0, name
        assert summary["completed"] == 0 and summary["completion_time_s"] is None, name
        assert sum(b["runs"] for b in summary["path_by_current_speed"]) == 3, name
        runs = mc.gather(cfg, tmp_path, name)
        for key in ("current", "factors", "motor_time_constant", "offset", "noise_key"):
            np.testing.assert_array_equal(runs[key], mc.draw(track.monte_carlo, range(3), 0)[key])
        traj, d = mc.simulate(cfg, s, name, [1, 1])  # run 1, as the replay runs it
        start = path.point(0.0)
        eta0 = np.asarray([*np.asarray(start.position), float(start.course)]) + d["offset"][0]
        np.testing.assert_array_equal(traj.state[0, 0, :3], eta0)
        spec = nj.path_metrics(traj.state[0, :, :2], cfg.sample_time, path)
        assert (
            runs["cross_track_error_max_after_30s"][1] == spec["cross_track_error_max_after_30s_m"]
        )
        e0 = float(nj.cross_track_error(path, traj.state[0, 0, :2]))
        assert runs["cross_track_error_max"][1] >= e0 > 0
        assert not runs["lost"].any() and not runs["diverged"].any()
    replayed = mc.run(typed(mc, [*PATH, "monte_carlo.controllers=[nmpc_path,alos_estimated]",
                                 "monte_carlo.replay=2"]))  # fmt: skip
    for name, entry in replayed.items():
        assert entry["equal"], (name, entry["max_abs_difference"])
        assert entry["campaign_chunk"] == f"chunks/{name}_000002-000002.npz"
    saved = json.loads((tmp_path / "replay" / "run_000002.json").read_text())
    assert saved["alos_estimated"]["metrics"]["completion_time"] is None  # NaN: not completed


@pytest.mark.slow
def test_a_campaign_in_random_seas(mc, monkeypatch, tmp_path):
    """The estimated LQR filtering the waves of each run's sea state: docs/waves.md's metrics
    per run against `nmpc_jax.analysis.metrics`, every run finite, the table by H_s, and a
    replay equal to the chunk."""
    monkeypatch.chdir(tmp_path)
    cfg = typed(mc, WAVES)
    out = mc.run(cfg)["controllers"]["lqr_estimated"]
    assert out["nonfinite_runs"] == 0 and out["lost"] == 0
    assert sum(b["runs"] for b in out["by_wave_height"]) == 2 and len(out["by_wave_height"]) == 4
    assert (tmp_path / "by_wave_height.md").is_file()
    runs = mc.gather(cfg, tmp_path, "lqr_estimated")
    s = mc.setup(cfg)
    traj, d = mc.simulate(cfg, s, "lqr_estimated", [0, 1])
    np.testing.assert_array_equal(d["Hs"], runs["Hs"])
    settle = settle_index(30.0, cfg.sample_time, traj.time.shape[1])
    for b in range(2):
        one = jax.tree_util.tree_map(lambda a, b=b: a[b], traj)
        assert np.ptp(one.wave_motion[:, 0]) > 0.05  # a seaway of H_s ≥ 0.5 m moves the craft
        total = total_position_error(one)[settle:].mean()
        assert runs["total_error_mean_after_30s"][b] == pytest.approx(total, rel=1e-12)
        activity = actuator_activity(one.applied, settle)
        assert runs["actuator_activity_rms_after_30s"][b] == pytest.approx(activity, rel=1e-12)
    # each run's filter has the wave model of its own T_p
    _, est = mc.run_observer(cfg, s, "lqr_estimated", d)
    assert float(est.run(1).waves.frequency) == pytest.approx(2 * math.pi / d["Tp"][1])
    replayed = mc.run(typed(mc, [*WAVES, "monte_carlo.replay=1"]))
    entry = replayed["lqr_estimated"]
    assert entry["equal"], entry["max_abs_difference"]
