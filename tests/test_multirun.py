"""Hydra multiruns of experiments/track.py through the launchers of conf/hydra/launcher/, and
experiments/collect.py on their output.

Three tiny runs in all (N = 5 or 4, 2 s, no plots, NMPC only): a basic-launcher sweep of two
horizons, shared by the collect tests, and one submitit-local job. JAX compiling dominates.
"""

import csv
import importlib
import json
import os
import pathlib
import shutil
import subprocess
import sys

import pytest
from hydra import compose, initialize_config_dir

ROOT = pathlib.Path(__file__).resolve().parents[1]
TINY = [
    "scenario.duration=2",
    "plots=false",
    "controller.realtime=false",
    "current=none",
    "controller.baseline=false",
]
# Hydra 1.3's note on conf/hydra/launcher/<plugin's name>.yaml (see the comments there).
SAME_NAME_WARNING = (
    "ignore:(?s).*validated against ConfigStore schema with the same name:UserWarning"
)


def env():
    # Strict promotion as in conftest.py, which a subprocess does not see. No PYTHONPATH: a
    # submitit job unpickles the task in a fresh interpreter, which imports the `experiments`
    # package (experiments.config, experiments.common) from the installed project.
    return dict(os.environ, JAX_NUMPY_DTYPE_PROMOTION="strict", JAX_PLATFORMS="cpu")


def multirun(sweep_dir, *overrides):
    proc = subprocess.run(
        [sys.executable, "experiments/track.py", "-m", *TINY, *overrides,
         f"hydra.sweep.dir={sweep_dir}"],
        cwd=ROOT, env=env(), capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-4000:]
    return proc


@pytest.fixture
def collect():
    """experiments/collect.py as a module."""
    return importlib.import_module("experiments.collect")


@pytest.fixture(scope="module")
def basic_sweep(tmp_path_factory):
    """A two-job sweep over the horizon with Hydra's default (basic) launcher."""
    sweep = tmp_path_factory.mktemp("basic") / "sweep"
    multirun(sweep, "controller.horizon=4,5")
    return sweep


def read_csv(path):
    with open(path, newline="", encoding="utf-8") as f:
        return list(csv.DictReader(f))


def expected_rows(run_dir):
    """(case, controller) pairs of a track run's metrics.json."""
    metrics = json.loads((run_dir / "metrics.json").read_text())
    return {(case, ctrl) for case, ctrls in metrics.items() for ctrl in ctrls}


@pytest.mark.slow
def test_basic_multirun_one_folder_per_run(basic_sweep):
    assert (basic_sweep / "multirun.yaml").is_file()
    for num, horizon in (("0", 4), ("1", 5)):
        run = basic_sweep / num
        assert (run / ".hydra" / "config.yaml").is_file()
        assert f"controller.horizon={horizon}" in (run / ".hydra" / "overrides.yaml").read_text()
        assert expected_rows(run) == {("no_current", "nmpc")}
        assert (run / "summary.md").is_file()


@pytest.mark.slow
def test_collect_gives_one_row_per_run_case_controller(basic_sweep, collect, tmp_path, capsys):
    out = tmp_path / "collected"
    assert collect.main([str(basic_sweep), "--out", str(out)]) == 0
    rows = read_csv(out / "collected.csv")
    want = {(n, *pair) for n in ("0", "1") for pair in expected_rows(basic_sweep / n)}
    assert len(rows) == len(want)
    assert {(r["run"], r["case"], r["controller"]) for r in rows} == want
    assert {r["run"]: r["controller.horizon"] for r in rows} == {"0": "4", "1": "5"}
    assert {r["current"] for r in rows} == {"none"}
    for r in rows:  # every metric of metrics.json is a column, at full precision
        m = json.loads((basic_sweep / r["run"] / "metrics.json").read_text())["no_current"]["nmpc"]
        assert float(r["position_error_mean_m"]) == m["position_error_mean_m"]
        assert int(r["iterations_max"]) == m["iterations_max"]
    md = (out / "collected.md").read_text()
    assert md.splitlines()[0].startswith("| run | ") and "controller.horizon" in md
    assert md.count("\n") == 2 + len(rows)
    for metric in ("position_error_mean_m", "position_error_max_m", "control_effort"):
        assert (out / f"collected_{metric}.png").stat().st_size > 0, metric
    assert not (out / "collected_solve_time_median_s.png").exists()  # not timed: realtime=false
    assert not list(out.glob(".*.tmp")), "a temporary file was left behind"
    assert "skipped run" not in capsys.readouterr().err


@pytest.mark.slow
def test_collect_skips_a_broken_run(basic_sweep, collect, tmp_path, capsys):
    sweep = tmp_path / "sweep"
    shutil.copytree(basic_sweep, sweep)
    (sweep / "1" / "metrics.json").write_text('{"no_current": {"nmpc": {"position_err')
    assert collect.main([str(sweep), "--metric", "control_effort"]) == 0
    err = capsys.readouterr().err
    assert "skipped run 1: metrics.json does not parse" in err
    rows = read_csv(sweep / "collected.csv")
    assert {r["run"] for r in rows} == {"0"}
    # one run left: nothing is swept, so there is nothing to plot against
    assert "no plots: nothing was swept" in err

    (sweep / "0" / "metrics.json").unlink()  # no run left: an error, exit status 1
    assert collect.main([str(sweep)]) == 1
    assert "skipped run 0: no metrics.json" in capsys.readouterr().err


@pytest.mark.filterwarnings(SAME_NAME_WARNING)
@pytest.mark.slow
def test_submitit_local_launcher(tmp_path, collect):
    pytest.importorskip(
        "hydra_plugins.hydra_submitit_launcher",
        reason="hydra-submitit-launcher is not installed (pip install -e '.[cluster]')",
    )
    sweep = tmp_path / "sweep"
    multirun(sweep, "hydra/launcher=submitit_local", "controller.horizon=5")
    run = sweep / "0"
    assert (run / ".hydra" / "config.yaml").is_file()
    assert expected_rows(run) == {("no_current", "nmpc")}
    logs = list((sweep / ".submitit").glob("*/*_log.out"))
    assert logs, "submitit wrote no job log under .submitit/"
    assert collect.main([str(sweep), "--no-plots"]) == 0
    assert [r["run"] for r in read_csv(sweep / "collected.csv")] == ["0"]  # .submitit skipped


def launcher_config(name, overrides=()):
    importlib.import_module("experiments.config")  # registers track_schema in the ConfigStore
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base=None):
        cfg = compose(
            config_name="track",
            overrides=[f"hydra/launcher={name}", *overrides],
            return_hydra_config=True,
        )
    return cfg.hydra.launcher


@pytest.mark.filterwarnings(SAME_NAME_WARNING)
def test_launcher_configs_compose():
    pytest.importorskip("hydra_plugins.hydra_joblib_launcher", reason="no hydra-joblib-launcher")
    pytest.importorskip("hydra_plugins.hydra_submitit_launcher", reason="no submitit launcher")
    joblib = launcher_config("joblib")
    assert joblib._target_.endswith("JoblibLauncher")
    assert joblib.n_jobs == 2 and joblib.prefer == "processes"  # ours, and the plugin's
    assert launcher_config("joblib", ["hydra.launcher.n_jobs=4"]).n_jobs == 4
    local = launcher_config("submitit_local")
    assert local._target_.endswith("submitit_launcher.LocalLauncher")
    assert local.timeout_min == 60 and local.gpus_per_node == 0 and local.nodes == 1
    slurm = launcher_config("submitit_slurm", ["hydra.launcher.partition=cpu"])
    assert slurm._target_.endswith("submitit_launcher.SlurmLauncher")
    assert slurm.partition == "cpu" and slurm.cpus_per_task == 2 and slurm.mem_gb == 4
    assert slurm.max_num_timeout == 0  # a key of the plugin's config that the file leaves alone


# ------------------------------------------------- collect.py on hand-made folders (no JAX)


def fake_run(folder, overrides, metrics, finished=True):
    (folder / ".hydra").mkdir(parents=True)
    (folder / ".hydra" / "overrides.yaml").write_text("".join(f"- {o}\n" for o in overrides))
    (folder / "metrics.json").write_text(json.dumps(metrics))
    if finished:
        (folder / "summary.md").write_text("| a |\n")


def test_collect_sea_trial_layout(collect, tmp_path, capsys):
    for seed in (0, 1, 2):
        m = {
            name: {"position_error_mean_m": 0.1 * (seed + 1) + k, "control_effort": 3.0}
            for k, name in enumerate(("integral", "no_integral"))
        }
        fake_run(tmp_path / str(seed), [f"seed={seed}", "plots=False"], m)
    fake_run(tmp_path / "3", ["seed=3"], {"integral": {"position_error_mean_m": 1}}, False)
    assert collect.main([str(tmp_path)]) == 0
    rows = read_csv(tmp_path / "collected.csv")
    assert [(r["run"], r["seed"], r["controller"]) for r in rows] == [
        (str(s), str(s), c) for s in range(3) for c in ("integral", "no_integral")
    ]
    assert "case" not in rows[0]
    assert "skipped run 3: unfinished" in capsys.readouterr().err
    assert (tmp_path / "collected_position_error_mean_m.png").stat().st_size > 0
    assert (tmp_path / "collected_control_effort.png").stat().st_size > 0


def test_collect_compare_gradients_layout_and_typed_overrides(collect, tmp_path):
    for seed in (0, 1):
        rows = [
            {"horizon": n, "dtype": "float64", "integral": True, "run_adjoint_median_ms": n / 10}
            for n in (10, 30)
        ]
        fake_run(
            tmp_path / "mr" / str(seed),
            [f"seed={seed}", "integral=[true]", "+solver.c1=1e-3"],
            {"config": {"seed": seed}, "rows": rows, "wall_time_s": 1.0},
        )
    col = collect.collect([tmp_path / "mr"])
    assert col.override_keys == ["seed", "integral", "solver.c1"]
    assert col.label_keys == ["horizon", "dtype", "metrics.integral"]  # renamed: an override
    assert col.metric_keys == ["run_adjoint_median_ms"]
    assert [(r["seed"], r["horizon"]) for r in col.rows] == [(0, 10), (0, 30), (1, 10), (1, 30)]
    assert col.rows[0]["solver.c1"] == 1e-3 and col.rows[0]["integral"] == "[true]"
    assert collect.plot_keys(col, None) == (["seed", "horizon"], "")
    assert collect.main([str(tmp_path / "mr"), "--metric", "run_adjoint_median_ms"]) == 0
    assert (tmp_path / "mr" / "collected_run_adjoint_median_ms.png").stat().st_size > 0
