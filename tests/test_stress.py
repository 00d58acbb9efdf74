"""Smoke tests of the stress study experiments/stress.py (abort policies against the budget)
on a tiny case, and of its config errors."""

import importlib
import json
import os
import pathlib
import subprocess
import sys

import pytest
from hydra import compose, initialize_config_dir

ROOT = pathlib.Path(__file__).resolve().parents[1]
TINY = ["scenario.duration=4", "controller.horizon=5"]  # 20 samples, N = 5


@pytest.fixture
def stress():
    """experiments/stress.py."""
    return importlib.import_module("experiments.stress")


def typed_config(stress, overrides):
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base=None):
        return stress.config.to_object(compose(config_name="stress", overrides=overrides))


def test_defaults_sweep_every_policy_and_the_asked_budgets(stress):
    cfg = typed_config(stress, [])
    assert cfg.stress.budgets == [0.0005, 0.0007, 0.001, 0.002, 0.005, 0.01, 0.25]
    assert sorted(cfg.stress.policies) == sorted(["iterate", "keep_once", "keep"])
    assert [c.name for c in stress.config.cases(cfg)] == ["no_current", "current"]
    assert cfg.controller.baseline is False and cfg.controller.slowdown == 1.0
    stress.validate(cfg)


def test_stress_tiny_run(stress, monkeypatch, tmp_path):
    # a budget no solve fits (every solve needing a second chunk aborts) and one never hit
    overrides = [*TINY, "stress.budgets=[1e-9,1000.0]", "stress.policies=[keep,iterate]"]
    cfg = typed_config(stress, overrides)
    monkeypatch.chdir(tmp_path)  # output_dir() is the current folder outside @hydra.main
    metrics = stress.run(cfg)

    for name in ("metrics.json", "stress.md", "stress.csv", "stress.png"):
        assert (tmp_path / name).stat().st_size > 0, name
    assert not list(tmp_path.glob(".*.tmp")), "a temporary file was left behind"
    saved = json.loads((tmp_path / "metrics.json").read_text())
    assert saved == json.loads(json.dumps(metrics))
    assert saved["machine"]["cpus"] >= 1 and len(saved["machine"]["load_end"]) == 3
    runs = saved["runs"]
    assert len(runs) == 2 * 2 * 2  # cases × budgets × policies
    assert (tmp_path / "stress.md").read_text().count("\n") == 2 + len(runs)
    by = {(r["case"], r["policy"], "tight" if r["budget_ms"] < 1 else "loose"): r for r in runs}
    for case in ("no_current", "current"):
        tight = {p: by[(case, p, "tight")] for p in ("keep", "iterate")}
        loose = {p: by[(case, p, "loose")] for p in ("keep", "iterate")}
        # the tight budget aborts; keep keeps every time, iterate never
        assert tight["keep"]["aborts"] == tight["keep"]["aborts_kept"] > 0
        assert tight["iterate"]["aborts"] > 0 and tight["iterate"]["aborts_kept"] == 0
        # no abort: the policy changes nothing
        assert loose["keep"]["aborts"] == loose["iterate"]["aborts"] == 0
        for key in ("position_error_mean_after_30s_m", "position_error_max_m", "budget_hits"):
            assert loose["keep"][key] == loose["iterate"][key], key
        for r in (*tight.values(), *loose.values()):
            assert r["steps"] == 20 and r["validity_violations"] == 0 and r["finite"]
            assert r["command"].startswith("python experiments/track.py current=")
            assert f"controller.abort_policy={r['policy']}" in r["command"]
    assert "current=none " in by[("no_current", "keep", "loose")]["command"]
    assert "current=paper " in by[("current", "keep", "loose")]["command"]


@pytest.mark.slow
def test_stress_through_the_command_line(tmp_path):
    out = tmp_path / "run"
    env = dict(os.environ, JAX_NUMPY_DTYPE_PROMOTION="strict", JAX_PLATFORMS="cpu")
    args = ["scenario.duration=2", "controller.horizon=5", "plots=false", "current=none",
            "stress.budgets=[0.25]", "stress.policies=[iterate]",
            "controller.slowdown=3"]  # fmt: skip
    proc = subprocess.run(
        [sys.executable, "experiments/stress.py", *args, f"hydra.run.dir={out}"],
        cwd=ROOT, env=env, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-4000:]
    saved = json.loads((out / "metrics.json").read_text())
    (row,) = saved["runs"]
    assert row["slowdown"] == 3.0 and saved["machine"]["slowdown"] == 3.0
    # the matching track.py command carries the study's own overrides
    assert row["command"] == (
        "python experiments/track.py current=none controller.baseline=false "
        "controller.budget=0.25 controller.abort_policy=iterate scenario.duration=2 "
        "controller.horizon=5 plots=false controller.slowdown=3"
    )
    assert "metrics.json" in json.loads((out / "complete.json").read_text())["files"]
    # a bad value: one line naming the key, exit status 1, no marker
    bad = tmp_path / "bad"
    args = [a if a != "stress.policies=[iterate]" else "stress.policies=[hold]" for a in args]
    proc = subprocess.run(
        [sys.executable, "experiments/stress.py", *args, f"hydra.run.dir={bad}"],
        cwd=ROOT, env=env, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert proc.returncode == 1
    assert "error: stress.policies:" in proc.stderr
    assert not (bad / "complete.json").exists()


@pytest.mark.parametrize(
    "override, key",
    [
        ("stress.policies=[hold]", "stress.policies"),
        ("stress.policies=[keep,keep]", "stress.policies"),
        ("stress.policies=[]", "stress.policies"),
        ("stress.budgets=[]", "stress.budgets"),
        ("stress.budgets=[-0.001]", "stress.budgets"),
        ("controller.realtime=false", "controller.realtime"),
        ("controller.abort_policy=hold", "controller.abort_policy"),
        ("controller.slowdown=0", "controller.slowdown"),
        ("current.modes=[blind,told]", "current.modes"),
    ],
)
def test_bad_value_is_named_by_validate(stress, override, key):
    cfg = typed_config(stress, [override])
    with pytest.raises(ValueError, match=f"^{key}:"):
        stress.validate(cfg)
