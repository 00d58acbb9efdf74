"""Smoke tests of experiments/tune.py and experiments/identify.py (tiny configs), the
non-finite-gradient stop of the training loop, and config errors."""

import importlib
import json
import math
import pathlib

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
from hydra import compose, initialize_config_dir

import nmpc_jax as nj

ROOT = pathlib.Path(__file__).resolve().parents[1]
TINY = ["steps=2", "samples=4", "horizon=4", "plots=false", "train=[{}]",
        "heldout=[{current: [0.1, 0.0, 0.0]}]", "solver.grad_tol=1e-6"]  # fmt: skip


@pytest.fixture
def modules():
    """An importer of experiments/'s modules by name ("tune" for experiments.tune)."""
    return lambda name: importlib.import_module(f"experiments.{name}")


def typed(modules, module, name, overrides):
    mod = modules(module)  # registers the schema
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base=None):
        cfg = compose(config_name=name, overrides=overrides)
    return mod, modules("config").to_object(cfg)


@pytest.mark.slow
def test_tune_tiny_run(modules, monkeypatch, tmp_path):
    tune, cfg = typed(modules, "tune", "tune", TINY)
    monkeypatch.chdir(tmp_path)
    with jax.numpy_dtype_promotion("standard"):  # optax mixes int32 counts with floats
        summary = tune.run(cfg)
    names = ("loss_curve.csv", "weights_before.json", "weights_after.json",
             "weights_last_good.json", "heldout.json", "heldout.md", "summary.json")  # fmt: skip
    for name in names:
        assert (tmp_path / name).is_file(), name
    heldout = json.loads((tmp_path / "heldout.json").read_text())
    for when in ("before", "after"):
        for ctrl in ("nmpc", "lqr"):
            assert math.isfinite(heldout[when][ctrl]["objective"])
    after = json.loads((tmp_path / "weights_after.json").read_text())
    for name in ("Q", "R", "P"):
        assert after["spd"][name]["min_eigenvalue"] > 0
    assert summary["gradient"] == "implicit" and summary["steps"] == 2
    assert len((tmp_path / "loss_curve.csv").read_text().splitlines()) == 3  # header + 2


def test_nonfinite_gradient_stops_and_keeps_the_last_good_weights(modules, tmp_path):
    tune = modules("tune")
    calls = []

    def value_and_grad(p):
        calls.append(p)
        bad = len(calls) == 3
        return (jnp.sum(p**2), jnp.where(bad, jnp.nan, 2 * p))

    written = []
    with jax.numpy_dtype_promotion("standard"):
        with pytest.raises(tune.NonFiniteGradient, match="step 2: non-finite gradient"):
            tune.optimise(value_and_grad, jnp.ones(3), optax.sgd(0.1), 10,
                          lambda step, p, loss, g: written.append((step, p)))  # fmt: skip
    assert [s for s, _ in written] == [0, 1]  # the NaN step's params were never recorded


@pytest.mark.slow
def test_nonfinite_gradient_in_a_run_keeps_the_last_good_weights_on_disk(
    modules, monkeypatch, tmp_path
):
    """The gradient of the third step is made NaN: the run stops naming the step and the
    file, weights_last_good.json holds step 1's SPD weights, loss_curve.csv the two steps."""
    tune, cfg = typed(modules, "tune", "tune", [*TINY, "steps=5", "samples=2", "horizon=3"])
    _poison_from(tune, monkeypatch, 3)
    monkeypatch.chdir(tmp_path)
    with jax.numpy_dtype_promotion("standard"):
        with pytest.raises(tune.NonFiniteGradient, match="step 2: non-finite gradient.*last_good"):
            tune.run(cfg)
    good = json.loads((tmp_path / "weights_last_good.json").read_text())
    assert good["step"] == 1
    assert all(good["spd"][k]["min_eigenvalue"] > 0 for k in ("Q", "R", "P"))
    assert len((tmp_path / "loss_curve.csv").read_text().splitlines()) == 3
    assert not (tmp_path / "weights_after.json").exists()


def test_tune_config_errors(modules):
    tune, cfg = typed(modules, "tune", "tune", [*TINY, "gradient=backprop"])
    with pytest.raises(ValueError, match="gradient: unknown option"):
        tune.validate(cfg)
    tune, cfg = typed(modules, "tune", "tune", [*TINY, "heldout=[]"])
    with pytest.raises(ValueError, match="heldout"):
        tune.validate(cfg)
    tune, cfg = typed(modules, "tune", "tune", [*TINY, "train=[{mode: told}]"])
    with pytest.raises(ValueError, match=r"train\[0\]\.mode: unknown option"):
        tune.validate(cfg)
    tune, cfg = typed(modules, "tune", "tune", [*TINY, "loss.position=cube"])
    with pytest.raises(ValueError, match="loss.position: unknown option"):
        tune.validate(cfg)


@pytest.mark.slow
def test_identify_tiny_run(modules, monkeypatch, tmp_path):
    identify, cfg = typed(
        modules, "identify", "identify", ["duration=6", "steps=150", "plots=false"]
    )
    monkeypatch.chdir(tmp_path)
    with jax.numpy_dtype_promotion("standard"):
        out = identify.run(cfg)
    assert (tmp_path / "identify.json").is_file()
    assert out["loss_final"] < 1e-3 * out["loss_initial"]
    for row in out["coefficients"]:
        assert row["relative_error"] < 1e-2, row


# ------------------------------------------------------------------- checkpoint and resume


def _poison_from(tune, monkeypatch, bad_call):
    """Make the gradient of the `bad_call`-th evaluation NaN: the run stops there, as a run
    killed after its last checkpoint."""
    real = tune.optimise

    def poisoned(value_and_grad, params, optimizer, steps, on_step, **kwargs):
        calls = []

        def vg(p):
            calls.append(None)
            value, grads = value_and_grad(p)
            if len(calls) == bad_call:
                grads = jax.tree_util.tree_map(lambda a: a * jnp.nan, grads)
            return value, grads

        return real(vg, params, optimizer, steps, on_step, **kwargs)

    monkeypatch.setattr(tune, "optimise", poisoned)
    return real


def _curve(folder):
    """(step, loss, gradient norm) of each row of loss_curve.csv (the wall times differ)."""
    lines = (folder / "loss_curve.csv").read_text().splitlines()[1:]
    return [tuple(float(v) for v in line.split(",")[:3]) for line in lines]


@pytest.mark.slow
def test_a_resumed_run_equals_an_uninterrupted_one(modules, monkeypatch, tmp_path):
    """Three steps straight through, against a run stopped after its second step (its third
    gradient NaN) and rerun in the same folder: same loss curve, same weights, bit for bit."""
    tune, cfg = typed(modules, "tune", "tune", [*TINY, "steps=3"])  # compiled as the tiny run
    straight, resumed = tmp_path / "straight", tmp_path / "resumed"
    straight.mkdir()
    resumed.mkdir()
    with jax.numpy_dtype_promotion("standard"):
        monkeypatch.chdir(straight)
        tune.run(cfg)
        monkeypatch.chdir(resumed)
        real = _poison_from(tune, monkeypatch, bad_call=3)
        with pytest.raises(tune.NonFiniteGradient, match="step 2"):
            tune.run(cfg)
        assert len(_curve(resumed)) == 2
        monkeypatch.setattr(tune, "optimise", real)
        summary = tune.run(cfg)
    assert _curve(resumed) == _curve(straight)
    a = json.loads((straight / "weights_after.json").read_text())
    b = json.loads((resumed / "weights_after.json").read_text())
    for name in ("Q", "R", "P"):
        np.testing.assert_array_equal(np.asarray(b[name]), np.asarray(a[name]))
    assert summary["steps"] == 3 and summary["train_loss_best"] == a["train_loss"]


@pytest.mark.slow
def test_resume_extends_a_finished_run_and_refuses_another_config(modules, monkeypatch, tmp_path):
    tune, cfg = typed(modules, "tune", "tune", [*TINY, "steps=1"])
    monkeypatch.chdir(tmp_path)
    with jax.numpy_dtype_promotion("standard"):
        tune.run(cfg)
        _, more = typed(modules, "tune", "tune", [*TINY, "steps=2"])
        tune.run(more)
        assert [row[0] for row in _curve(tmp_path)] == [0.0, 1.0]
        _, other = typed(modules, "tune", "tune", [*TINY, "steps=2", "clip=0.5"])
        with pytest.raises(ValueError, match="resume: .*another configuration"):
            tune.run(other)
        _, fresh = typed(modules, "tune", "tune", [*TINY, "steps=1", "clip=0.5", "resume=false"])
        tune.run(fresh)
    assert len(_curve(tmp_path)) == 1


def test_optimise_from_a_train_state_continues_the_same_iterates(modules):
    tune = modules("tune")

    def vg(p):
        return jnp.sum((p - 1.0) ** 4), 4 * (p - 1.0) ** 3

    states = []
    opt = optax.adam(0.1)
    with jax.numpy_dtype_promotion("standard"):
        full = tune.optimise(vg, jnp.zeros(3), opt, 5, on_update=states.append)
        rest = tune.optimise(vg, None, opt, 5, start=states[1])
    assert [h[:2] for h in rest[0]] == [h[:2] for h in full[0]]
    np.testing.assert_array_equal(rest[1], full[1])


# ---------------------------------------------------------------- the short-horizon preset


def test_the_short_horizon_preset_composes_and_never_trains_on_the_paper(modules, tmp_path):
    tune, cfg = typed(modules, "tune", "tune", ["study=short_horizon"])
    tune.validate(cfg)
    assert (cfg.horizon, cfg.cholesky, cfg.scaled, cfg.gradient) == (10, True, True, "implicit")
    assert cfg.heldout == [] and len(cfg.track_runs) >= 3
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base=None):
        track_cfg = modules("config").to_object(compose(config_name="track"))
    paper = {(s.speed, s.yaw_rate_deg) for s in track_cfg.scenario.sections}
    modes = set()
    for i, sc in enumerate(cfg.train):
        trims = [(s.speed, s.yaw_rate_deg) for s in sc.sections]
        assert not paper & set(trims), f"train[{i}] flies a section of the paper's"
        # every loop crosses at least one section join within its K samples
        assert sc.sections[0].duration < cfg.samples * cfg.sample_time, i
        modes.add((sc.mode, any(sc.current)))
    assert modes == {("blind", False), ("aware", True)}
    # the held-out runs are valid track.py configurations
    weights = tmp_path / "w.json"
    weights.write_text(json.dumps({k: np.asarray(v).tolist() for k, v in
                                   zip("QRP", nj.default_weights())}))  # fmt: skip
    for r in cfg.track_runs:
        args = [a.replace("{weights}", str(weights)) for a in r.args]
        with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base=None):
            typed_run = modules("config").to_object(compose(config_name="track", overrides=args))
        modules("config").validate(typed_run)


def test_the_preset_builds_its_batch_of_references(modules):
    tune, cfg = typed(modules, "tune", "tune", ["study=short_horizon", "samples=50",
                                                "loss.settle=1"])  # fmt: skip
    parts = tune.build(cfg)
    B, S = len(cfg.train), cfg.samples + cfg.horizon + 1
    assert parts["train"].ref.eta.shape == (B, S, 3)
    assert parts["train"].s0.shape == (B, 8)
    # the starting point is track.py's default: the Riccati P at the 1 m/s line trim
    want = nj.default_weights(True, nj.delfimx())
    np.testing.assert_allclose(parts["weights"].P, want.P, rtol=1e-10, atol=1e-12)
