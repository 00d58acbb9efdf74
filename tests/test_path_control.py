"""Path-following controllers in the closed loops: PathNMPC and LOSGuidance on a PathTask.

Short lines and horizons: each check against a closed form (a craft on a line on schedule, the
hold after completion) or an independent run (the scan against the batched loop and the
wall-clock runner)."""

import jax.numpy as jnp
import numpy as np
import pytest

import nmpc_jax as nj
from experiments import builders
from nmpc_jax.control.los import LOSGuidance
from nmpc_jax.control.path_nmpc import PathNMPC
from nmpc_jax.ocp.path_task import path_task

TS = 0.2
SPEED = 1.0


@pytest.fixture(scope="module")
def line():
    """A 30 m line along x at 1 m/s, the catamaran, its task (1.5 × 30 s) and plant."""
    vehicle = nj.delfimx()
    path = nj.line_arc_path([30.0], [0.0], speeds=[SPEED])
    task = path_task(vehicle, path, TS)
    return vehicle, path, task, nj.Plant(vehicle)


def start(plant, task, eta):
    return nj.plant_initial_state(
        plant, jnp.asarray(eta, float), jnp.asarray([SPEED, 0.0, 0.0]), task.start_input
    )


@pytest.fixture(scope="module")
def path_nmpc(line):
    vehicle, path, _, _ = line
    weights = nj.path_weights(True, speed=0.1, vehicle=vehicle, sample_time=TS)
    prob = nj.PathFollowingProblem(vehicle, path, horizon=5, sample_time=TS, weights=weights)
    return PathNMPC(prob, integral_limit=10.0, integral_gate=2.0)


@pytest.mark.slow
def test_on_the_line_on_schedule_no_iteration_and_completion_holds(line, path_nmpc):
    """From the path's start at its trim, the target rides with the craft (x = V t, y = 0, no
    iteration); at s* ≥ S − 0.5 m (t = 29.5 s) the run is held: the state stays, applied 0,
    and the target stays that of the last active sample."""
    _, path, task, plant = line
    traj = nj.closed_loop(path_nmpc, plant, task, start(plant, task, [0.0, 0.0, 0.0]))
    x = np.asarray(traj.state)
    t = np.asarray(traj.time)
    done = np.asarray(traj.completed)
    first = int(np.argmax(done))
    assert first == round(29.5 / TS)
    live = slice(0, first + 1)
    np.testing.assert_allclose(x[live, 0], SPEED * t[live], atol=1e-9)
    np.testing.assert_allclose(x[live, 1:3], 0.0, atol=1e-9)
    progress = np.asarray(traj.progress)
    np.testing.assert_allclose(progress[:first], SPEED * t[:first], atol=1e-9)
    np.testing.assert_array_equal(progress[first:-1], progress[first - 1])
    assert np.all(np.asarray(traj.iterations)[:first] == 0)
    assert np.all(done[first:])
    np.testing.assert_array_equal(x[first + 1 :], np.broadcast_to(x[first], x[first + 1 :].shape))
    np.testing.assert_array_equal(np.asarray(traj.applied)[first:], 0.0)
    m = nj.path_metrics(traj.state[:, :2], TS, path)
    assert m["completion_time_s"] == pytest.approx(29.6) and not m["lost"]


@pytest.mark.slow
def test_path_nmpc_joins_the_line_and_the_loops_agree(line, path_nmpc):
    """From 1 m to port the path NMPC joins the line (cross-track < 0.3 m after 20 s, never
    worse than the start), and the batched loop gives the scan's records (to rounding: the
    vmapped program's)."""
    _, _, task, plant = line
    s0 = start(plant, task, [0.0, -1.0, 0.0])
    traj = nj.closed_loop(path_nmpc, plant, task, s0, steps=100)
    e = np.abs(np.asarray(traj.state)[:, 1])
    assert e.max() <= 1.0 + 1e-9 and e[-1] < 0.3
    assert np.all(np.asarray(traj.fallback) == nj.Fallback.NONE)
    both = nj.batched_closed_loop(
        nj.broadcast(path_nmpc), nj.broadcast(plant), nj.broadcast(task),
        jnp.stack([s0, start(plant, task, [0.0, 0.5, 0.0])]), steps=100,
    )  # fmt: skip
    np.testing.assert_allclose(np.asarray(both.state[0]), np.asarray(traj.state), atol=1e-9)
    np.testing.assert_allclose(np.asarray(both.progress[0]), np.asarray(traj.progress), atol=1e-9)


@pytest.mark.slow
def test_wall_clock_runner_equals_the_scan(line, path_nmpc):
    """With an unbounded budget the wall-clock runner decides what the scan decides."""
    _, _, task, plant = line
    s0 = start(plant, task, [0.0, -1.0, 0.1])
    scan = nj.closed_loop(path_nmpc, plant, task, s0, steps=8)
    timed = nj.run_realtime(path_nmpc, plant, task, s0, steps=8, budget=1e6, chunk=100)
    np.testing.assert_allclose(np.asarray(timed.command), np.asarray(scan.command), atol=1e-10)
    np.testing.assert_allclose(np.asarray(timed.progress), np.asarray(scan.progress), atol=1e-10)


@pytest.mark.slow
def test_alos_crab_estimate_cancels_a_cross_current(line):
    """On the line in a 0.2 m/s cross current the ALOS joins the path and its crab estimate
    β̂ settles at χ − ψ, the heading offset that holds the line (y_e → 0, ψ_d = χ − β̂)."""
    vehicle = line[0]
    plant = nj.Plant(vehicle, current=jnp.asarray([0.0, 0.2, 0.0]))
    long = path_task(vehicle, nj.line_arc_path([400.0], [0.0], speeds=[SPEED]), TS)
    los = LOSGuidance(vehicle, sample_time=TS)
    traj = nj.closed_loop(los, plant, long, start(plant, long, [0.0, 0.0, 0.0]), steps=1500)
    x = np.asarray(traj.state)
    assert np.abs(x[-250:, 1]).max() < 0.05
    psi_d = np.asarray(traj.eta_ref)[-1, 2]
    np.testing.assert_allclose(psi_d, x[-1, 2], atol=2e-3)
    assert psi_d < -0.1  # crabbed to port, into the current from port
    assert not nj.path_metrics(traj.state[:, :2], TS, long.path)["lost"]


def test_controller_and_task_must_fit(line, path_nmpc):
    vehicle, _, task, plant = line
    ref = nj.piecewise_reference(vehicle, nj.paper_sections(), TS, 5)
    s0 = start(plant, task, [0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="ref: PathNMPC flies a nmpc_jax.PathTask"):
        nj.closed_loop(path_nmpc, plant, ref, s0, steps=2)
    tracking = nj.NMPC(nj.TrackingProblem(vehicle=vehicle, horizon=5, sample_time=TS))
    with pytest.raises(ValueError, match="ref: NMPC flies a nmpc_jax.Reference"):
        nj.closed_loop(tracking, plant, task, s0, steps=2)
    other = path_task(vehicle, nj.line_arc_path([20.0], [0.0], speeds=[SPEED]), TS)
    with pytest.raises(ValueError, match="ref.path: must be the controller's path"):
        nj.closed_loop(path_nmpc, plant, other, s0, steps=2)
    with pytest.raises(ValueError, match="controller.mode: unknown option"):
        LOSGuidance(vehicle, mode="los")
    with pytest.raises(ValueError, match="controller.lookahead: must be a finite number > 0"):
        LOSGuidance(vehicle, lookahead=0.0)
    with pytest.raises(ValueError, match="controller.frozen"):
        PathNMPC(path_nmpc.problem, frozen=True)


def test_a_step_stores_the_plan_of_its_timing_law(line, path_nmpc):
    """After a step from 1 m off the line at 0.8 m/s (so that the solution moves a_s), the stored
    plan is the path states' dynamics on the chosen a_s column: v_0 the target's speed at this
    sample, v_{i+1} = v_i + 0.01 T_s a_s,i, s_{i+1} = s_i + T_s v_i; a skipped step keeps it."""
    _, _, task, _ = line
    state = path_nmpc.init(task)
    y = jnp.asarray([2.0, 1.0, 0.1, 0.8, 0.0, 0.0])
    new, out = path_nmpc.step(state, y, task, 0)
    a_s = np.asarray(new.commands)[:, 2]
    assert np.max(np.abs(a_s)) > 1e-3  # the timing law is used
    v, s = np.asarray(new.speed), np.asarray(new.progress)
    np.testing.assert_allclose(v[1:], v[0] + 0.01 * TS * np.cumsum(a_s), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(s[1:], s[0] + TS * np.cumsum(v[:-1]), rtol=1e-12, atol=1e-12)
    assert float(s[0]) == pytest.approx(float(out.target.progress[0]), abs=1e-12)
    held, _ = path_nmpc.step(new, y, task, 1, active=False)
    for a, b in zip(held, new):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def compose_track(*overrides):
    import importlib
    import pathlib

    from hydra import compose, initialize_config_dir

    config = importlib.import_module("experiments.config")
    conf = pathlib.Path(__file__).resolve().parents[1] / "conf"
    with initialize_config_dir(config_dir=str(conf), version_base=None):
        return config, config.to_object(compose(config_name="track", overrides=list(overrides)))


def test_config_task_path_builds_the_path_controllers():
    """task=path_following on the paper path: the sections' path (342 m), a PathNMPC and the
    ALOS; the waypoint path; the keys named in the errors."""
    config, cfg = compose_track("task=path_following", "controller.horizon=5")
    assert cfg.task == "path_following" and compose_track()[1].task == "tracking"
    vehicle = builders.build_vehicle(cfg.vehicle)
    built = builders.build_path_controllers(cfg, vehicle, config.cases(cfg)[0])
    assert isinstance(built["nmpc"], PathNMPC) and isinstance(built["alos"], LOSGuidance)
    assert float(builders.build_path(cfg, vehicle).length) == pytest.approx(342.0)
    points = "path.points=[[0.0,0.0],[100.0,0.0],[100.0,150.0]]"
    _, cfg = compose_track("task=path_following", "path.kind=waypoints", points, "path.speed=1.0",
                           "los.mode=ilos")  # fmt: skip
    path = builders.build_path(cfg, vehicle)
    assert float(path.length) == pytest.approx(250.0 - 20.0 + 10.0 * np.pi / 2)
    assert "ilos" in builders.build_path_controllers(cfg, vehicle, config.cases(cfg)[0])
    WAY = "path.kind=waypoints"
    for overrides, message in [
        (["task=paths"], "task: unknown option"),
        ([WAY, "path.points=[[0.0,0.0],[10.0,0.0]]"], "path.speed: a "),
        ([WAY, "path.points=[[0.0,0.0],[0.0,0.0]]", "path.speed=1.0"], "path.points"),
        (["task=path_following", "los.lookahead=-1"], "los.lookahead: must be"),
    ]:  # fmt: skip
        _, bad = compose_track(
            *(["task=path_following"] if overrides[0] == WAY else []), *overrides
        )
        with pytest.raises(ValueError, match=message):
            config.validate(bad)
