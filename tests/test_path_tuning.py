"""Tuning the path-following NMPC: the path loss against closed forms on a line and an arc,
the differentiable path NMPC's forward step against `PathNMPC.step`, the closed-loop path
objective's gradients against central differences, and experiments/tune.py task=path_following
(end to end, its refusals, and the tracking runs' unchanged fingerprints)."""

import importlib
import json
import math
import pathlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import closed_loop_directional
from hydra import compose, initialize_config_dir

import nmpc_jax as nj
from nmpc_jax.control.path_nmpc import PathNMPC
from nmpc_jax.learning.differentiable import DifferentiableNMPC, UnrolledOptions
from nmpc_jax.learning.tuning import (
    Scenarios,
    stack_tasks,
)

ROOT = pathlib.Path(__file__).resolve().parents[1]
TS = 0.2
DELTA = 1e-3  # the smoothed norm's δ [m]


def record(positions, psi, target_s, target_psi, command, trim):
    """A Trajectory of K samples with these states (u = 1 m/s), targets and commands."""
    K = command.shape[0]
    state = jnp.zeros((K + 1, 8)).at[:, :2].set(positions).at[:, 2].set(psi).at[:, 3].set(1.0)
    eta_ref = jnp.zeros((K + 1, 3)).at[:, 2].set(target_psi)
    zeros = jnp.zeros(K)
    return nj.Trajectory(
        time=TS * jnp.arange(K + 1.0), state=state, eta_ref=eta_ref, trim_n=trim,
        measured=jnp.zeros((K, 6)), command=command, decided=command, applied=command,
        iterations=zeros, result=zeros, evaluations=zeros, cost=zeros, solve_time=zeros,
        fallback=zeros, abort=zeros, stopped=zeros > 0, progress=target_s,
        completed=zeros > 0,
    )  # fmt: skip


def commands(K, seed):
    key1, key2 = jax.random.split(jax.random.PRNGKey(seed))
    return jax.random.normal(key1, (K, 2)), 10.0 + jax.random.normal(key2, (K + 1, 2))


def test_path_loss_on_a_line_by_hand():
    """A 40 m line along x at 0.8 m/s: cross-track |y_k|, heading ψ_k (no crab), effort, and
    the lag (x_0 + V t_k − x_k)/(V t_K), each from the settle sample on."""
    V, K, k0 = 0.8, 20, 3
    path = nj.line_arc_path([40.0], [0.0], speeds=[V])
    t = TS * np.arange(K + 1)
    x = 2.0 + 0.7 * V * t + 0.1 * np.sin(t)  # slower than the schedule
    y = 0.4 * np.cos(1.3 * t)
    psi = 0.05 * np.sin(2.0 * t)
    cmd, trim = commands(K, 0)
    traj = record(jnp.stack([x, y], 1), psi, jnp.asarray(x + 0.3), 0.0, cmd, trim)
    loss = nj.LossWeights(heading=0.7, effort=0.01, settle=k0, position="norm", progress=5.0)
    rho = np.sqrt(y[k0:] ** 2 + DELTA**2) - DELTA
    effort = np.mean(np.sum((cmd[k0:] - trim[k0 + 1 :]) ** 2, axis=1))
    lag = (x[0] + V * t - x) / (V * t[-1])
    want = np.mean(rho + 0.7 * psi[k0:] ** 2) + 0.01 * effort + 5.0 * np.mean(lag[k0:] ** 2)
    np.testing.assert_allclose(nj.path_loss(traj, path, loss), want, rtol=1e-12)
    # the squared term and its derivative 2 y_k / (K + 1 − k0) in the positions, on the path too
    plain = nj.LossWeights(heading=0.0, effort=0.0, settle=k0)
    y0 = jnp.asarray(y).at[k0 + 2].set(0.0)
    traj0 = traj._replace(state=traj.state.at[:, 1].set(y0))
    np.testing.assert_allclose(nj.path_loss(traj0, path, plain), np.mean(y0[k0:] ** 2), rtol=1e-12)
    g = jax.grad(lambda s: nj.path_loss(traj0._replace(state=s), path, plain))(traj0.state)
    want_g = np.zeros(K + 1)
    want_g[k0:] = 2 * y0[k0:] / (K + 1 - k0)
    np.testing.assert_allclose(g[:, 1], want_g, atol=1e-15)
    np.testing.assert_allclose(g[:, 0], 0.0, atol=1e-15)


def test_path_loss_on_an_arc_by_hand():
    """A starboard arc of radius R = 30 m from the origin (centre (0, R)): a point at the
    swept angle θ and radius ρ is |ρ − R| off the path at s = R θ, course θ; the target's crab
    β (its heading χ(σ) − β) is taken off the heading error; the lag is against s*_0 + V t."""
    R, V, K, k0, beta = 30.0, 1.2, 25, 5, 0.04
    path = nj.line_arc_path([60.0], [1.0 / R], speeds=[V])
    t = TS * np.arange(K + 1)
    theta = (0.3 + 1.1 * V * t) / R
    rho = R + 0.5 * np.sin(t)
    positions = np.stack([rho * np.sin(theta), R - rho * np.cos(theta)], 1)
    psi = theta - beta + 0.03 * np.cos(3 * t)
    sigma = R * theta + 0.2
    cmd, trim = commands(K, 1)
    traj = record(jnp.asarray(positions), psi, jnp.asarray(sigma), sigma / R - beta, cmd, trim)
    loss = nj.LossWeights(heading=2.0, effort=0.0, settle=k0, position="squared", progress=3.0)
    s = R * theta
    lag = (s[0] + V * t - s) / (V * t[-1])
    head = psi - (theta - beta)
    want = np.mean((rho - R)[k0:] ** 2 + 2.0 * head[k0:] ** 2) + 3.0 * np.mean(lag[k0:] ** 2)
    np.testing.assert_allclose(nj.path_loss(traj, path, loss), want, rtol=1e-10)


@pytest.fixture(scope="module")
def path_case():
    """A 6 m line into a 20 m-radius arc at 1 m/s, the catamaran, a tight BFGS path NMPC (N = 4),
    and two scenarios (off the path, the second under a current) on paths of their own."""
    vehicle = nj.delfimx()
    path = nj.line_arc_path([6.0, 20.0], [0.0, 1 / 20.0], speeds=[1.0, 1.0])
    task = nj.path_task(vehicle, path, TS)
    bend = nj.line_arc_path([8.0, 20.0], [0.0, -1 / 25.0], speeds=[1.1, 1.1])
    other = nj.path_task(vehicle, bend, TS, current=[0.1, -0.1])
    plant = nj.Plant(vehicle)
    tight = nj.BFGSOptions(grad_tol=1e-10, cost_tol=0.0, max_iterations=400, max_evaluations=4000)
    prob = nj.PathFollowingProblem(vehicle, path, horizon=4, sample_time=TS)
    nmpc = PathNMPC(prob, tight, integral_limit=10.0, integral_gate=2.0)
    s0 = jnp.stack([
        nj.plant_initial_state(plant, jnp.asarray(eta), jnp.asarray([0.9, 0.0, 0.0]),
                               task.start_input)
        for eta in ([0.0, -0.5, 0.1], [0.3, 0.4, -0.1])
    ])  # fmt: skip
    currents = jnp.asarray([[0.0, 0.0, 0.0], [0.1, -0.1, 0.0]])
    return nmpc, plant, task, Scenarios(currents, s0, stack_tasks([task, other], 7))


@pytest.mark.slow
def test_implicit_forward_is_the_path_nmpc_step(path_case):
    """In implicit mode the differentiable controller's step is `PathNMPC.step`, bit for bit."""
    nmpc, _, task, sc = path_case
    y = jnp.concatenate([sc.s0[0, :3], sc.s0[0, 3:6]])
    state = nmpc.init(task)
    a = jax.jit(nmpc.step)(state, y, task, 0)
    b = jax.jit(DifferentiableNMPC(nmpc, "implicit").step)(state, y, task, 0)
    for u, v in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)):
        np.testing.assert_array_equal(u, v)
    assert int(a[1].iterations) > 0


def gradient_against_differences(case, ctrl, samples):
    """(∇ℓ·v, central difference of ℓ along v) for ℓ(θ) of the two loops of `samples` samples,
    θ the 27 log-diagonals of Q, R, P, v a random direction, the differences (step 1e-4) of
    the plain path NMPC solved to ‖g‖ < 1e-10."""
    nmpc, plant, task, sc = case
    loss = nj.LossWeights(heading=1.0, effort=1e-4, position="norm", progress=10.0)
    fd, along = closed_loop_directional(nmpc, plant, task, sc, samples, loss)
    return along(ctrl), fd


@pytest.mark.slow
def test_closed_loop_path_implicit_gradient_matches_finite_differences(path_case):
    """Two 6-sample loops on their own paths (N = 4): the implicit gradient to rtol 1e-5."""
    grad, fd = gradient_against_differences(path_case, DifferentiableNMPC(path_case[0]), 6)
    assert abs(fd) > 1e-4  # a direction that matters
    np.testing.assert_allclose(grad, fd, rtol=1e-5)


@pytest.mark.slow
def test_closed_loop_path_unrolled_gradient_matches_finite_differences(path_case):
    """Two 3-sample loops: the unrolled gradient (60 iterations, BFGS matrix held fixed) to
    rtol 5e-2, as the tracking NMPC's (its derivative lags the iterate)."""
    ctrl = DifferentiableNMPC(path_case[0], "unrolled", UnrolledOptions(iterations=60))
    grad, fd = gradient_against_differences(path_case, ctrl, 3)
    assert abs(fd) > 1e-4
    np.testing.assert_allclose(grad, fd, rtol=5e-2)


# ------------------------------------------------------------------------ experiments/tune.py

TINY = ["study=path_following", "steps=2", "samples=6", "horizon=4", "plots=false",
        "track_runs=[]", "loss.settle=0.4",
        "train=[{eta: [0.0, 0.5, 0.1]}, {current: [0.1, 0.0, 0.0], mode: aware}]",
        "heldout=[{current: [0.0, 0.1, 0.0], eta: [0.2, 0.5, 0.1]}]",
        "sections=[{speed: 1.0, yaw_rate_deg: 0.0, duration: 5.0, start: [0.0, 0.0, 0.0]},"
        " {speed: 1.0, yaw_rate_deg: 2.0, duration: 10.0}]"]  # fmt: skip


def typed(overrides):
    tune = importlib.import_module("experiments.tune")  # registers the schema
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base=None):
        cfg = compose(config_name="tune", overrides=overrides)
    return tune, importlib.import_module("experiments.config").to_object(cfg)


def test_the_tracking_runs_keep_their_fingerprints():
    """task and path not set: the fingerprints of main's conf/tune.yaml and its preset."""
    tune, cfg = typed([])
    assert tune.fingerprint(cfg) == (
        "54c27874b59cdfa6b4b2d7acb35877c641f48405ccc2eb77dc6bd97485ea6cb7"
    )
    tune, cfg = typed(["study=short_horizon"])
    assert tune.fingerprint(cfg) == (
        "7751b629962b0d18c0a7c075bfc507580cd8e3464981272eebbfbed71ed520fc"
    )
    _, path_cfg = typed(TINY)
    assert tune.fingerprint(path_cfg) != tune.fingerprint(cfg)


@pytest.mark.parametrize(
    "overrides, match",
    [
        (["task=steering"], "task: unknown option"),
        (["loss.progress=1.0"], "loss.progress: only task=path_following"),
        (["path.speed=1.0"], "path: only task=path_following"),
        ([*TINY, "path.kind=waypoints"], "path.kind: tune.py flies"),
        ([*TINY, "loss.progress=-1.0"], "loss.progress: must be a finite number ≥ 0"),
    ],
)
def test_bad_path_options_are_refused_by_name(overrides, match):
    tune, cfg = typed(overrides)
    with pytest.raises(ValueError, match=match):
        tune.validate(cfg)


@pytest.mark.slow
def test_tune_path_following_tiny_run(monkeypatch, tmp_path):
    """Two steps on two 6-sample loops and one held-out loop: the outputs are written, the
    held-out evaluation has the path NMPC's and the ALOS's spec §11 metrics, the weights
    files hold the path problem's 12 × 12 Q, P and 3 × 3 R, and track.py can load them."""
    tune, cfg = typed(TINY)
    monkeypatch.chdir(tmp_path)
    with jax.numpy_dtype_promotion("standard"):  # optax mixes int32 counts with floats
        summary = tune.run(cfg)
    for name in (
        "loss_curve.csv",
        "weights_before.json",
        "weights_after.json",
        "weights_last_good.json",
        "heldout.json",
        "heldout.md",
        "summary.json",
    ):
        assert (tmp_path / name).is_file(), name  # fmt: skip
    heldout = json.loads((tmp_path / "heldout.json").read_text())
    for when in ("before", "after"):
        for ctrl in ("nmpc", "alos"):
            m = heldout[when][ctrl]
            assert math.isfinite(m["objective"]) and m["cross_track_error_mean_after_30s_m"] >= 0
    after = json.loads((tmp_path / "weights_after.json").read_text())
    assert np.shape(after["Q"]) == (12, 12) and np.shape(after["R"]) == (3, 3)
    assert after["state_order"][-2:] == ["s_e", "v_e"] and after["task"] == "path_following"
    assert summary["steps"] == 2 and math.isfinite(summary["heldout_nmpc_after"])
    builders = importlib.import_module("experiments.builders")
    weights = builders.load_weights_file(str(tmp_path / "weights_after.json"), 12, 3)
    np.testing.assert_array_equal(weights.P, after["P"])
