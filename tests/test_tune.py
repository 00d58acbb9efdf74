"""Smoke tests of experiments/tune.py and experiments/identify.py (tiny configs), the
non-finite-gradient stop of the training loop, and config errors."""

import importlib
import json
import math
import pathlib

import jax
import jax.numpy as jnp
import optax
import pytest
from hydra import compose, initialize_config_dir

ROOT = pathlib.Path(__file__).resolve().parents[1]
TINY = ["steps=2", "samples=4", "horizon=4", "plots=false", "train=[{}]",
        "heldout=[{current: [0.1, 0.0, 0.0]}]", "solver.grad_tol=1e-6"]  # fmt: skip


@pytest.fixture
def modules(monkeypatch):
    monkeypatch.syspath_prepend(str(ROOT / "experiments"))
    return importlib.import_module


def typed(modules, module, name, overrides):
    mod = modules(module)  # registers the schema
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base=None):
        cfg = compose(config_name=name, overrides=overrides)
    return mod, modules("config").to_object(cfg)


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


def test_nonfinite_gradient_in_a_run_keeps_the_last_good_weights_on_disk(
    modules, monkeypatch, tmp_path
):
    """The gradient of the third step is made NaN: the run stops naming the step and the
    file, weights_last_good.json holds step 1's SPD weights, loss_curve.csv the two steps."""
    tune, cfg = typed(modules, "tune", "tune", [*TINY, "steps=5", "samples=2", "horizon=3"])
    real = tune.optimise

    def poisoned(value_and_grad, params, optimizer, steps, on_step):
        calls = []

        def vg(p):
            calls.append(None)
            value, grads = value_and_grad(p)
            if len(calls) == 3:
                grads = jax.tree_util.tree_map(lambda a: a * jnp.nan, grads)
            return value, grads

        return real(vg, params, optimizer, steps, on_step)

    monkeypatch.setattr(tune, "optimise", poisoned)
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
