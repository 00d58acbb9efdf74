"""Smoke test of experiments/compare_gradients.py (the Hydra entry point) and its helpers."""

import csv
import importlib
import json
import os
import pathlib
import subprocess
import sys

import pytest
from hydra import compose, initialize_config_dir
from hydra.errors import ConfigCompositionException

ROOT = pathlib.Path(__file__).resolve().parents[1]
TINY = ["horizons=[3,5]", "n_samples=1", "dtypes=[float64,float32]", "integral=[true]"]
FAST = ["repeats=3", "warmup=1"]


@pytest.fixture
def experiment():
    """The experiment module, experiments/compare_gradients.py."""
    return importlib.import_module("experiments.compare_gradients")


@pytest.fixture
def common():
    return importlib.import_module("experiments.common")


def compose_config(overrides):
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        return compose(config_name="compare_gradients", overrides=overrides)


@pytest.mark.slow
def test_tiny_run_through_the_command_line(tmp_path):
    out = tmp_path / "run"
    # Strict promotion as in conftest.py, which a subprocess does not see.
    env = dict(os.environ, JAX_NUMPY_DTYPE_PROMOTION="strict", JAX_PLATFORMS="cpu")
    proc = subprocess.run(
        [sys.executable, "experiments/compare_gradients.py", f"hydra.run.dir={out}", *TINY, *FAST],
        cwd=ROOT, env=env, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-4000:]
    for name in ("gradients.csv", "gradients.md", "gradients.png", "metrics.json"):
        assert (out / name).stat().st_size > 0, name
    assert (out / ".hydra" / "config.yaml").exists()
    assert not list(out.glob(".*.tmp")), "a temporary file was left behind"

    with open(out / "gradients.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    cases = sorted((int(r["horizon"]), r["dtype"], r["integral"]) for r in rows)
    assert cases == [(n, d, "True") for n in (3, 5) for d in ("float32", "float64")]
    for r in rows:
        if r["dtype"] == "float64":
            assert float(r["err_ad_adjoint"]) < 1e-10
            assert float(r["err_ad_fd"]) < 1e-6
            assert float(r["err_adjoint_fd"]) < 1e-6
            assert r["err_adjoint_f64"] == ""  # no float64 truth for the float64 rows
        else:
            assert float(r["err_adjoint_f64"]) < 1e-4
            assert float(r["err_ad_f64"]) < 1e-4
        for key in ("compile_ad_s", "run_ad_median_ms", "run_adjoint_p90_ms", "adjoint_over_ad"):
            assert float(r[key]) > 0

    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["environment"]["dtype_promotion"] == "strict"
    assert metrics["config"]["horizons"] == [3, 5]
    assert len(metrics["rows"]) == 4 and len(metrics["samples"]) == 4
    md = (out / "gradients.md").read_text()
    assert md.count("\n") == 2 + 4 and md.startswith("| horizon | dtype |")
    assert md in proc.stdout  # the table is printed at the end


@pytest.mark.parametrize(
    "override, message",
    [
        ("horizons=[0]", r"horizons: every entry must be an integer ≥ 1, got 0"),
        ("horizons=[]", r"horizons: must list at least one horizon"),
        ("dtypes=[float16]", r"dtypes: unknown dtype 'float16', allowed: float32, float64"),
        ("integral=[true,true]", r"integral: entries must be distinct"),
        ("n_samples=0", r"n_samples: must be ≥ 1, got 0"),
        ("repeats=0", r"repeats: must be ≥ 1"),
        ("sample_time=-0.2", r"sample_time: must be a finite number > 0"),
        ("predictor_current=[0.1,0.2]", r"predictor_current: must be 3 finite numbers"),
        ("reference.speed_2=9.0", r"reference.speed_2, reference.yaw_rate_2_deg: trim"),
    ],
)
def test_bad_values_name_the_key(experiment, tmp_path, override, message):
    cfg = compose_config([*TINY, override])
    with pytest.raises(ValueError, match=message):
        experiment.run(cfg, out_dir=tmp_path)
    assert not any(tmp_path.iterdir())  # nothing was written


def test_bad_types_are_caught_by_the_schema(experiment):
    with pytest.raises(ConfigCompositionException, match="horizons"):
        compose_config(["horizons=[ten]"])
    with pytest.raises(ConfigCompositionException, match="n_samples"):
        compose_config(["n_samples=1.5"])


def test_the_yaml_matches_the_schema_defaults(experiment):
    cfg = experiment.as_config(compose_config([]))
    assert cfg == experiment.CompareGradientsConfig()


def test_table_and_json_helpers(common, tmp_path):
    rows = [dict(a=1, b=0.5, c=None), dict(a=2, b=float("nan"), c="x|y")]
    md = common.write_table(rows, tmp_path / "t.csv", tmp_path / "t.md", formats={"b": ".2f"})
    assert md == (tmp_path / "t.md").read_text()
    assert md.splitlines() == [
        "| a | b | c |",
        "| ---: | ---: | :--- |",
        "| 1 | 0.50 | – |",
        "| 2 | – | x\\|y |",
    ]
    assert (tmp_path / "t.csv").read_text().splitlines() == ["a,b,c", "1,0.5,", "2,nan,x|y"]
    common.write_json(tmp_path / "sub" / "m.json", dict(x=float("inf"), y=(1, 2)))
    assert json.loads((tmp_path / "sub" / "m.json").read_text()) == dict(x=None, y=[1, 2])
    assert sorted(p.name for p in tmp_path.rglob("*")) == ["m.json", "sub", "t.csv", "t.md"]
    assert common.output_dir() == pathlib.Path.cwd()  # outside a Hydra app
