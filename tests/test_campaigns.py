"""Campaigns beyond one process: the Monte Carlo's shard jobs through Hydra launchers
(`monte_carlo.shards`, experiments/monte_carlo.py), the summary claimed by one shard, and JAX's
persistent compilation cache of the entry points (`compile_cache`, experiments/common.py)."""

import importlib
import json
import os
import pathlib
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hydra import compose, initialize_config_dir

from experiments import common

ROOT = pathlib.Path(__file__).resolve().parents[1]
# 8 runs of an NMPC with N = 5 in chunks of 2 (one chunk per shard of 4), 2 s each
SMALL = [
    "monte_carlo.runs=8",
    "monte_carlo.chunk_size=2",
    "monte_carlo.controllers=[nmpc]",
    "monte_carlo.worst=2",
    "scenario.duration=2",
    "controller.horizon=5",
    "plots=false",
]
# Hydra 1.3's note on conf/hydra/launcher/<plugin's name>.yaml (see the comments there).
SAME_NAME_WARNING = (
    "ignore:(?s).*validated against ConfigStore schema with the same name:UserWarning"
)


@pytest.fixture
def mc():
    return importlib.import_module("experiments.monte_carlo")


def composed(overrides=(), hydra=False):
    importlib.import_module("experiments.monte_carlo")  # the schema and the resolvers
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base=None):
        return compose(
            config_name="monte_carlo", overrides=list(overrides), return_hydra_config=hydra
        )


def typed(mc, overrides=()):
    return mc.config.to_object(composed(overrides))


# ------------------------------------------------------------------ the sweep of the shards


def test_shards_become_one_sweep_job_each_writing_into_the_sweep_folder():
    cfg = composed(["monte_carlo.shards=3"], hydra=True)
    assert dict(cfg.hydra.sweeper.params) == {"monte_carlo.shard": "[0,3],[1,3],[2,3]"}
    cfg.hydra.job.num = 2
    assert cfg.hydra.sweep.subdir == "."  # the campaign folder is hydra.sweep.dir itself
    plain = composed(hydra=True)
    assert dict(plain.hydra.sweeper.params) == {}  # any other multirun: no sweep added
    plain.hydra.job.num = 2
    assert plain.hydra.sweep.subdir == "2"


def test_a_shards_log_goes_to_its_own_folder(mc, tmp_path):
    assert mc.log_file(tmp_path, None, "monte_carlo") == str(tmp_path / "monte_carlo.log")
    log = mc.log_file(tmp_path, [1, 4], "monte_carlo")
    assert log == str(tmp_path / "shards" / "1_of_4" / "monte_carlo.log")
    assert (tmp_path / "shards" / "1_of_4").is_dir()  # Hydra opens the file before its folders


@pytest.mark.parametrize(
    "overrides, key",
    [
        (["monte_carlo.shards=0"], "monte_carlo.shards"),
        (["monte_carlo.shards=4", "monte_carlo.shard=[0,2]"], "monte_carlo.shard"),
    ],
)
def test_bad_shards_are_named(mc, overrides, key):
    with pytest.raises(ValueError, match=f"^{key}: "):
        mc.validate(typed(mc, overrides))


def test_new_keys_leave_the_fingerprints_alone(mc, tmp_path):
    base = typed(mc)
    other = typed(mc, ["monte_carlo.shards=64", "monte_carlo.shard=[3,64]",
                       f"compile_cache={tmp_path}"])  # fmt: skip
    for name in mc.CONTROLLERS:
        assert mc.fingerprint(other, name) == mc.fingerprint(base, name), name


def test_one_process_claims_a_file(tmp_path):
    path = tmp_path / "a" / "x.claim"
    assert common.claim(path, "first\n")
    assert not common.claim(path, "second\n")
    assert path.read_text() == "first\n"


def test_the_summary_is_claimed_once_per_set_of_chunks(mc, tmp_path):
    cfg = typed(mc, ["monte_carlo.runs=3", "monte_carlo.chunk_size=2", "monte_carlo.shards=2",
                     "monte_carlo.shard=[1,2]", "monte_carlo.controllers=[lqr]"])  # fmt: skip
    paths = [mc.chunk_path(tmp_path, "lqr", a, b) for a, b in mc.chunk_ranges(cfg.monte_carlo)]
    for p in paths:
        common.write_text(p, p.name)
    first = mc.claim_summary(cfg, tmp_path)
    assert first is not None and first.parent == tmp_path / "shards"
    assert json.loads(first.read_text())["shard"] == [1, 2]
    assert mc.claim_summary(cfg, tmp_path) is None  # another shard, same chunks: not it
    os.utime(paths[1], ns=(1, 1))  # a chunk computed again: a new set, summed up once more
    second = mc.claim_summary(cfg, tmp_path)
    assert second is not None and second != first
    assert mc.claim_summary(cfg, tmp_path) is None


# --------------------------------------------------------------- a campaign through launchers


def launch(folder, launcher, *extra):
    """The campaign's one command: `-m hydra/launcher=<launcher> monte_carlo.shards=4`."""
    env = dict(os.environ, JAX_NUMPY_DTYPE_PROMOTION="strict", JAX_PLATFORMS="cpu")
    proc = subprocess.run(
        [sys.executable, "experiments/monte_carlo.py", "-m", f"hydra/launcher={launcher}",
         "monte_carlo.shards=4", *SMALL, *extra, f"hydra.run.dir={folder}",
         f"hydra.sweep.dir={folder}"],
        cwd=ROOT, env=env, capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-4000:]


def chunks(folder):
    return {p.name: p for p in sorted((folder / "chunks").glob("*.npz"))}


def untimed(folder):
    """The folder's metrics.json less what measures this machine (the timing, each compute_s),
    the folder's path (in the replay commands) written <campaign>."""
    text = (folder / "metrics.json").read_text().replace(str(folder), "<campaign>")
    metrics = json.loads(text)
    out = {k: v for k, v in metrics.items() if k != "timing"}
    out["controllers"] = {
        name: {k: v for k, v in s.items() if k != "compute_s"}
        for name, s in metrics["controllers"].items()
    }
    return out


def assert_same_chunks(a, b):
    with np.load(a) as x, np.load(b) as y:
        assert sorted(x.files) == sorted(y.files), a.name
        for k in x.files:
            if k != "seconds":  # the chunk's wall time
                np.testing.assert_array_equal(x[k], y[k], err_msg=f"{a.name}: {k}")


@pytest.mark.slow
@pytest.mark.filterwarnings(SAME_NAME_WARNING)
def test_sharded_campaign_equals_one_process_and_resumes(mc, monkeypatch, tmp_path):
    pytest.importorskip("hydra_plugins.hydra_submitit_launcher", reason="no submitit launcher")
    pytest.importorskip("hydra_plugins.hydra_joblib_launcher", reason="no joblib launcher")
    one = tmp_path / "one"
    one.mkdir()
    monkeypatch.chdir(one)
    mc.run(typed(mc, SMALL))  # the one-process campaign (and the compile cache the jobs read)
    shared = tmp_path / "campaign"
    launch(shared, "submitit_local")
    files = chunks(shared)
    assert list(files) == list(chunks(one)) and len(files) == 4
    for name, path in files.items():
        assert_same_chunks(path, one / "chunks" / name)
    metrics = untimed(shared)
    assert metrics == untimed(one)
    assert len(list((shared / "shards").glob("summary_*.claim"))) == 1  # one shard summed up
    assert common.is_complete(shared)
    for k in range(4):  # every shard ended cleanly, its log and Hydra files apart
        side = shared / "shards" / f"{k}_of_4"
        assert common.is_complete(side) and (side / ".hydra" / "overrides.yaml").is_file()
        assert (side / "monte_carlo.log").is_file()
    assert list((shared / ".submitit").glob("*/*_log.out")), "submitit wrote no job log"

    # the same campaign again, through joblib, after losing one chunk: only that one is computed
    lost = files.pop("nmpc_000002-000003.npz")
    lost.unlink()
    before = {name: p.stat().st_mtime_ns for name, p in files.items()}
    summary_before = (shared / "metrics.json").stat().st_mtime_ns
    launch(shared, "joblib", "hydra.launcher.n_jobs=2")
    assert {name: p.stat().st_mtime_ns for name, p in files.items()} == before
    assert_same_chunks(lost, one / "chunks" / lost.name)
    assert (shared / "metrics.json").stat().st_mtime_ns > summary_before  # summed up again
    assert untimed(shared) == metrics
    assert len(list((shared / "shards").glob("summary_*.claim"))) == 2  # once more, by one


# --------------------------------------------------------------------- the compile cache


def test_the_default_folder_and_the_switch(monkeypatch):
    monkeypatch.delenv(common.COMPILE_CACHE_ENV, raising=False)
    assert common.default_compile_cache() == common.DEFAULT_COMPILE_CACHE
    monkeypatch.setenv(common.COMPILE_CACHE_ENV, "off")
    assert common.default_compile_cache() is None
    assert composed().compile_cache is None  # the config's default follows it
    monkeypatch.setenv(common.COMPILE_CACHE_ENV, "/some/folder")
    assert composed().compile_cache == "/some/folder"
    assert composed(["compile_cache=null"]).compile_cache is None  # the command line wins


def test_a_compiled_program_is_written_and_read_back(tmp_path):
    events = []

    def listen(event, **kwargs):
        events.append(event)

    before = jax.config.jax_compilation_cache_dir
    jax.monitoring.register_event_listener(listen)
    try:
        folder = common.compile_cache(tmp_path / "cache")
        assert folder == tmp_path / "cache" and jax.config.jax_compilation_cache_dir == str(folder)

        def f(x):  # a program no other test compiles
            return jnp.cumsum(jnp.sin(x) * 0.123456789)

        x = jnp.arange(7.0)
        want = jax.jit(f)(x)
        assert len(list(folder.glob("*-cache"))) >= 1
        jax.clear_caches()  # as a new process: nothing compiled in memory
        hits = events.count("/jax/compilation_cache/cache_hits")
        np.testing.assert_array_equal(jax.jit(f)(x), want)
        assert events.count("/jax/compilation_cache/cache_hits") > hits
        assert common.compile_cache(None) is None
        assert jax.config.jax_compilation_cache_dir is None
    finally:
        jax.monitoring.unregister_event_listener(listen)
        common.compile_cache(before)
