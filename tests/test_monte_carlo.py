"""The Monte Carlo campaign (experiments/monte_carlo.py): chunk files, resume, replay of a run
alone with the campaign's exact numbers, the summary, and its config errors."""

import importlib
import json
import pathlib

import numpy as np
import pytest
from hydra import compose, initialize_config_dir

import nmpc_jax as nj

ROOT = pathlib.Path(__file__).resolve().parents[1]
# 5 runs in chunks of 2 (the last padded), vmapped in pairs; 4 s of the paper's run, N = 5
TINY = [
    "monte_carlo.runs=5",
    "monte_carlo.chunk_size=2",
    "monte_carlo.vectorize=2",
    "monte_carlo.worst=3",
    "scenario.duration=2",
    "controller.horizon=5",
]
TWO = "monte_carlo.controllers=[nmpc_integral,lqr]"  # one NMPC compile is enough here
# thresholds within these runs' errors (0.9 … 3.1 m): run 1 diverges (peak 1.79 m) and flies
# on, run 3 is lost (stopped) at step 7 and run 4 at step 1, for both controllers
LOSSES = ["monte_carlo.divergence_m=1.5", "monte_carlo.lost_m=1.85"]


@pytest.fixture
def mc():
    return importlib.import_module("experiments.monte_carlo")


def typed(mc, overrides):
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base=None):
        return mc.config.to_object(compose(config_name="monte_carlo", overrides=overrides))


@pytest.mark.slow
def test_campaign_resume_and_replay(mc, monkeypatch, tmp_path):
    monkeypatch.chdir(tmp_path)
    cfg = typed(mc, [*TINY, TWO, *LOSSES, "plots=true"])
    first = mc.run(cfg)
    chunks = sorted(p.name for p in (tmp_path / "chunks").glob("*.npz"))
    assert len(chunks) == 2 * 3 and "lqr_000004-000004.npz" in chunks
    for name in (
        "metrics.json",
        "summary.md",
        "summary.csv",
        "histograms.png",
        "by_current_speed.png",
        "lost_by_current.png",
    ):
        assert (tmp_path / name).stat().st_size > 0, name
    assert not list(tmp_path.rglob("*.tmp"))
    saved = json.loads((tmp_path / "metrics.json").read_text())
    assert saved == mc.common.jsonable(first)  # infinite quantiles are written as null
    for name, s in saved["controllers"].items():
        assert s["runs"] == 5 and s["steps_per_run"] == 10, name
        assert s["compute_s"] > 0 and len(s["divergence_by_current_speed"]) == 6, name
        assert s["nonfinite_runs"] == 0 and s["fallbacks"] == {"shifted": 0, "trim": 0}, name
        assert sum(s["result_codes"].values()) == 5 * 10, name
        # the one budget-hit rule of the metrics (BFGS: MAX_ITERATIONS and MAX_EVALUATIONS)
        codes = s["result_codes"]
        assert s["budget_hits"] == codes["MAX_ITERATIONS"] + codes["MAX_EVALUATIONS"], name
        assert s["solve_failures"] == codes["LINE_SEARCH_FAILED"] + codes["NONFINITE"], name
        # lost runs first (the earliest loss first), then the largest max error
        assert [(w["run"], w["lost"]) for w in s["worst"]] == [(4, True), (3, True), (1, False)]
        assert [w["lost_at_s"] for w in s["worst"]] == [0.2, pytest.approx(1.4), None]
        assert 1.85 < s["worst"][1]["error_max_m"] < 1.9  # censored at the stop
        assert s["lost"] == 2 and s["diverged"] == 3 and s["lost_m"] == 1.85, name
        grid = s["by_current_speed_and_direction"]
        assert np.sum(grid["runs"]) == 5 and len(grid["runs"]) == 6 and len(grid["runs"][0]) == 8
        lost = [v for r in grid["lost_fraction"] for v in r if v is not None]
        assert sum(n * f for n, f in zip(np.ravel(grid["runs"])[np.ravel(grid["runs"]) > 0],
                                         lost)) == pytest.approx(2)  # fmt: skip
        # a lost run is an infinite error in the quantiles: the median is run 1's peak
        assert first["controllers"][name]["position_error_max_m"]["max"] == np.inf
        assert s["position_error_max_m"]["max"] is None  # inf in metrics.json
        assert s["position_error_max_m"]["q50"] == s["worst"][2]["error_max_m"]
        assert s["position_error_mean_m"]["q50"] <= s["position_error_max_m"]["q50"]
    assert saved["controllers"]["lqr"]["iterations_mean"] == 0
    codes = saved["controllers"]["nmpc_integral"]["result_codes"]
    assert codes["CONVERGED"] > 0 and codes["SKIPPED"] == (10 - 7) + (10 - 1)
    assert all(t["runs_computed"] == 5 for t in saved["timing"].values())

    # resume: only the missing chunk is computed, and the summary is the same
    (tmp_path / "chunks" / "nmpc_integral_000002-000003.npz").unlink()
    again = mc.run(cfg)
    computed = {k: t["runs_computed"] for k, t in again["timing"].items()}
    assert computed == {"nmpc_integral": 2, "lqr": 0}
    strip = lambda m: {k: {**s, "compute_s": None} for k, s in m["controllers"].items()}
    assert strip(again) == strip(first)  # the same numbers (the chunk's seconds differ)

    # a truncated chunk file is named, set aside and computed again, not a raw zip error
    path = tmp_path / "chunks" / "lqr_000000-000001.npz"
    path.write_bytes(path.read_bytes()[:100])
    fp = mc.fingerprint(cfg, "lqr")
    with pytest.raises(mc.CorruptChunkError, match=r"^hydra.run.dir: .*lqr_000000-000001.npz"):
        mc.load_chunk(path, fp)
    mended = mc.run(cfg)
    assert {k: t["runs_computed"] for k, t in mended["timing"].items()} == {
        "nmpc_integral": 0, "lqr": 2,
    }  # fmt: skip
    assert (tmp_path / "chunks" / "lqr_000000-000001.npz.corrupt").is_file()
    assert strip(mended) == strip(first)

    # replay run 3 (lost) alone (a pair of copies: one vmapped group): the same numbers, bitwise
    out = mc.run(typed(mc, [*TINY, TWO, *LOSSES, "monte_carlo.replay=3", "plots=false"]))
    for name, entry in out.items():
        assert entry["equal"], (name, entry["max_abs_difference"])
        assert entry["campaign_chunk"] == f"chunks/{name}_000002-000003.npz"
    assert (tmp_path / "replay" / "run_000003.json").is_file()

    # a folder written with another config is refused, naming the folder key
    with pytest.raises(ValueError, match="^hydra.run.dir: .*another config"):
        mc.run(typed(mc, [*TINY, TWO, *LOSSES, "seed=1"]))


def test_shards_split_the_chunks_and_a_plain_run_sums_up(mc, monkeypatch, tmp_path):
    """Two shards compute the chunks j ≡ 0, 1 (mod 2) and write no summary; a run without a
    shard then computes nothing and gives the summary of an unsharded campaign."""
    lqr = [*TINY, "monte_carlo.controllers=[lqr]", "plots=false"]
    monkeypatch.chdir(tmp_path)
    plain = mc.run(typed(mc, lqr))
    for k in (0, 1):
        sharded = tmp_path / "sharded"
        sharded.mkdir(exist_ok=True)
        monkeypatch.chdir(sharded)
        out = mc.run(typed(mc, [*lqr, f"monte_carlo.shard=[{k},2]"]))
        assert out["timing"]["lqr"]["runs_computed"] == (2 + 1 if k == 0 else 2)
        assert out["chunks_missing"] == (1 if k == 0 else 0)
        assert not (sharded / "metrics.json").exists()
    assert mc.marker_subfolder(typed(mc, [*lqr, "monte_carlo.shard=[1,2]"])) == "shards/1_of_2"
    summed = mc.run(typed(mc, lqr))
    assert summed["timing"]["lqr"]["runs_computed"] == 0
    strip = lambda m: {k: {**s, "compute_s": None} for k, s in m["controllers"].items()}
    assert strip(summed) == json.loads(json.dumps(strip(plain)).replace(
        str(tmp_path), str(tmp_path / "sharded")))  # fmt: skip


@pytest.mark.slow
def test_replay_alone_through_closed_loop(mc, monkeypatch, tmp_path):
    """With vectorize = 1 the campaign runs each run unbatched (lax.map), and the replay is a
    plain `closed_loop` of the run: bitwise the same."""
    monkeypatch.chdir(tmp_path)
    over = [*TINY[:-1], "controller.horizon=4", "monte_carlo.runs=3", "monte_carlo.vectorize=1",
            "monte_carlo.controllers=[nmpc_integral]", "plots=false"]  # fmt: skip
    mc.run(typed(mc, over))
    out = mc.run(typed(mc, [*over, "monte_carlo.replay=1"]))
    assert out["nmpc_integral"]["equal"], out["nmpc_integral"]["max_abs_difference"]


def test_draws_depend_only_on_the_run_index(mc):
    o = typed(mc, TINY).monte_carlo
    all_runs = mc.draw(o, range(6), seed=7)
    for i in (0, 4):
        alone = mc.draw(o, [i], seed=7)
        for key, value in alone.items():
            np.testing.assert_array_equal(value[0], all_runs[key][i], err_msg=key)
    speed = np.hypot(all_runs["current"][:, 0], all_runs["current"][:, 1])
    assert np.all((speed >= 0) & (speed <= 0.6))
    assert np.all(np.abs(all_runs["factors"] - 1) <= 0.2)
    assert np.all(np.hypot(*all_runs["offset"][:, :2].T) <= 2.0)
    assert not np.array_equal(all_runs["current"][0], all_runs["current"][1])


def test_draws_follow_the_crafts_coefficients(mc):
    """6 + K uniforms for a craft of K model coefficients: the factors take u_2 … u_{K+1},
    the lag, offset and heading the next four; K = 10 (both crafts) is the 16 of before."""
    o = typed(mc, TINY).monte_carlo
    assert len(mc.campaign_fields(nj.otter())) == len(mc.MISMATCH_FIELDS) == 10
    three = mc.draw(o, range(3), seed=7, fields=("a", "b", "c"))
    u, _ = mc._uniforms_and_noise_keys(mc.run_keys(7, range(3)), 9)
    u = np.asarray(u)
    np.testing.assert_array_equal(three["factors"], 1.0 + 0.2 * (2.0 * u[:, 2:5] - 1.0))
    t_lo, t_hi = o.motor_time_constant
    np.testing.assert_array_equal(three["motor_time_constant"], t_lo + (t_hi - t_lo) * u[:, 5])
    ten = mc.draw(o, range(3), seed=7, fields=mc.campaign_fields(nj.otter()))
    u16, _ = mc._uniforms_and_noise_keys(mc.run_keys(7, range(3)), 16)
    np.testing.assert_array_equal(ten["factors"], mc.draw(o, range(3), seed=7)["factors"])
    np.testing.assert_array_equal(ten["motor_time_constant"],
                                  t_lo + (t_hi - t_lo) * np.asarray(u16)[:, 12])  # fmt: skip


def test_an_otter_campaign_perturbs_the_otters_coefficients(mc, monkeypatch, tmp_path):
    """vehicle=otter scenario=otter: each run's plant is the Otter with its own coefficients
    × the run's factors, and the summary names them."""
    monkeypatch.chdir(tmp_path)
    cfg = typed(mc, [*TINY, "vehicle=otter", "scenario=otter", "monte_carlo.controllers=[lqr]",
                     "plots=false"])  # fmt: skip
    s = mc.setup(cfg)
    fields = mc.campaign_fields(nj.otter())
    assert isinstance(s.vehicle, nj.Otter) and s.fields == fields
    d = mc.draw(cfg.monte_carlo, [0, 1], cfg.seed, s.fields)
    plants, _ = mc.plants_and_states(cfg, s, d)
    for b in range(2):
        true = plants.run(b).vehicle
        for j, name in enumerate(fields):
            assert float(getattr(true, name)) == getattr(s.vehicle, name) * d["factors"][b, j]
        assert float(true.m) == s.vehicle.m
    out = mc.run(cfg)["controllers"]["lqr"]
    assert out["runs"] == 5 and out["nonfinite_runs"] == 0
    assert list(out["worst"][0]["factors"]) == list(fields)


def test_the_default_campaign(mc):
    o = typed(mc, []).monte_carlo
    assert o.runs == 10_000
    assert o.controllers == ["nmpc", "nmpc_integral", "lqr", "nmpc_integral_estimated"]
    assert o.estimated_terminal == "riccati_split"
    assert o.current_speed == [0.0, 0.6] and o.mismatch == 0.2 and o.divergence_m == 10.0
    assert o.lost_m == 50.0
    mc.validate(typed(mc, []))


@pytest.mark.parametrize(
    "override, key",
    [
        ("monte_carlo.runs=0", "monte_carlo.runs"),
        ("monte_carlo.vectorize=3", "monte_carlo.vectorize"),  # does not divide 64
        ("monte_carlo.controllers=[mpc]", "monte_carlo.controllers"),
        ("monte_carlo.current_speed=[0.5,0.1]", "monte_carlo.current_speed"),
        ("monte_carlo.mismatch=1.0", "monte_carlo.mismatch"),
        ("monte_carlo.motor_time_constant=[-1,0]", "monte_carlo.motor_time_constant"),
        ("monte_carlo.pose_noise=[0,0]", "monte_carlo.pose_noise"),
        ("monte_carlo.divergence_m=0", "monte_carlo.divergence_m"),
        ("monte_carlo.lost_m=5", "monte_carlo.lost_m"),  # below divergence_m
        ("monte_carlo.replay=10000", "monte_carlo.replay"),
        ("monte_carlo.shard=[2,2]", "monte_carlo.shard"),
        ("monte_carlo.shard=[0]", "monte_carlo.shard"),
        ("monte_carlo.estimated_terminal=riccati_dare", "monte_carlo.estimated_terminal"),
        ("sensors=gnss", "monte_carlo.controllers"),  # the blind ones read ν_r
    ],
)
def test_bad_campaign_values_are_named(mc, override, key):
    with pytest.raises(ValueError, match=f"^{key}:"):
        mc.validate(typed(mc, [override]))


def test_a_nonfinite_run_is_an_infinite_error_not_a_nan(mc):
    """One run with a NaN state: its errors are inf (it counts as diverged and non-finite),
    the others' are untouched, so the campaign's quantiles stay numbers."""
    import nmpc_jax as nj
    from experiments.monte_carlo_summary import run_metrics

    B, K = 3, 10
    rng = np.random.default_rng(0)
    fields = {name: np.zeros((B, 1)) for name in nj.Trajectory._fields}
    fields.update(
        state=rng.normal(size=(B, K + 1, 8)), eta_ref=rng.normal(size=(B, K + 1, 3)),
        trim_n=np.full((B, K + 1, 2), 50.0), measured=np.zeros((B, K, 6)),
        command=np.full((B, K, 2), 50.0), decided=np.zeros((B, K, 2)),
        applied=np.zeros((B, K, 2)), cost=np.zeros((B, K)),
        result=np.zeros((B, K), int), fallback=np.zeros((B, K), int),
        iterations=np.ones((B, K), int), stopped=np.zeros((B, K), bool),
    )  # fmt: skip
    fields["state"][1, K, 0] = np.nan  # at the last sample: in every statistic's window
    m = run_metrics(nj.Trajectory(**fields), 0.2, 10.0)
    assert list(m["nonfinite"]) == [False, True, False]
    assert list(m["diverged"]) == [False, True, False]
    assert not m["lost"].any() and np.all(m["stop_step"] == -1)
    for key in ("error_mean", "error_max", "error_final", "error_mean_after_30s"):
        assert m[key][1] == np.inf and np.all(np.isfinite(m[key][[0, 2]])), key
    # run 2 stopped at step 4: its record is samples 0 … 4, its steps 0 … 3
    fields["stopped"][2, 4:] = True
    fields["iterations"][2, 4:] = 0
    fields["state"][2, 5:] = 1e6  # held states are outside the record: never counted
    lost = run_metrics(nj.Trajectory(**fields), 0.2, 10.0)
    e = np.hypot(*(fields["state"][2, :5, :2] - fields["eta_ref"][2, :5, :2]).T)
    assert lost["lost"][2] and lost["stop_step"][2] == 4 and not lost["diverged"][2]
    assert lost["error_max"][2] == e.max() and lost["error_final"][2] == e[-1]
    assert lost["error_mean"][2] == pytest.approx(e.mean()) and lost["iterations_mean"][2] == 1
    from experiments.monte_carlo_summary import _quantiles

    q = _quantiles(m["error_mean"])
    assert q["q50"] == np.quantile(m["error_mean"][[0, 2]], 1.0)  # the larger finite one
    assert q["max"] == np.inf and not any(np.isnan(v) for v in q.values())


def test_a_replay_never_touches_the_campaign_marker(mc, monkeypatch, tmp_path):
    """A replay's complete.json goes to replay/: a finished campaign keeps its marker even
    when the replay fails, and an interrupted one (no marker) is not marked complete."""
    from experiments import track

    monkeypatch.chdir(tmp_path)  # outside Hydra the run folder is the working folder
    assert mc.marker_subfolder(typed(mc, ["monte_carlo.replay=3"])) == "replay"
    assert mc.marker_subfolder(typed(mc, [])) is None
    (tmp_path / "complete.json").write_text("{}")

    def failing(cfg):
        raise ValueError("monte_carlo.replay: no chunk holds run 3")

    with pytest.raises(SystemExit):
        track.main_guarded(failing, compose_cfg(), "replay")
    assert (tmp_path / "complete.json").read_text() == "{}"
    (tmp_path / "complete.json").unlink()
    track.main_guarded(lambda cfg: None, compose_cfg(), "replay")
    assert (tmp_path / "replay" / "complete.json").is_file()
    assert not (tmp_path / "complete.json").exists()


def compose_cfg():
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base=None):
        return compose(config_name="track")


@pytest.mark.parametrize(
    "overrides, subdir",
    [([], ".hydra"), (["monte_carlo.replay=3"], "replay/.hydra"),
     (["monte_carlo.shard=[1,2]"], "shards/1_of_2/.hydra")],
)  # fmt: skip
def test_a_replay_or_a_shard_keeps_its_hydra_files_apart(mc, overrides, subdir):
    """Hydra's config/overrides of a replay or a shard never overwrite the campaign's."""
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base=None):
        cfg = compose("monte_carlo", overrides=overrides, return_hydra_config=True)
    assert cfg.hydra.output_subdir == subdir


def test_an_estimated_campaign_with_gnss_sensors(mc, monkeypatch, tmp_path):
    """sensors=gnss with the estimated LQR: the filter runs in every run of the batch, the
    summary has the current estimate's error, and a replay gives the chunk's numbers."""
    monkeypatch.chdir(tmp_path)
    est = ["sensors=gnss", "monte_carlo.controllers=[lqr_estimated]", "plots=false"]
    cfg = typed(mc, [*TINY, *est])
    s = mc.run(cfg)["controllers"]["lqr_estimated"]
    q = s["current_estimate_error_rms_after_30s_mps"]
    assert 0 < q["q50"] <= q["max"] < 1.0 and s["estimate_updates_skipped"] == 0
    assert s["nonfinite_runs"] == 0
    # the fingerprint follows the sensors of an estimated controller, not of a blind one
    paper = typed(mc, [*TINY, "monte_carlo.controllers=[lqr_estimated]"])
    assert mc.fingerprint(cfg, "lqr_estimated") != mc.fingerprint(paper, "lqr_estimated")
    assert mc.fingerprint(cfg, "lqr") == mc.fingerprint(paper, "lqr")
    out = mc.run(typed(mc, [*TINY, *est, "monte_carlo.replay=3"]))
    assert out["lqr_estimated"]["equal"], out["lqr_estimated"]["max_abs_difference"]
