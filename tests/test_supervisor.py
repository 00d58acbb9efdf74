"""The recovery supervisor (nmpc_jax/supervisor.py): the hysteresis rule replayed from the
record, the recovery law's command sent (and the primary's solve skipped) while recovering,
the hand-back, the wall-clock runner equal to the jitted loop, and bad thresholds named."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import nmpc_jax as nj

N = 5
TS = 0.2
ENTER, LEAVE = 4.0, 1.5


@pytest.fixture(scope="module")
def setup():
    vehicle = nj.delfimx()
    sections = nj.paper_sections()
    ref = nj.piecewise_reference(vehicle, sections, TS, N)
    prob = nj.TrackingProblem(vehicle=vehicle, horizon=N, sample_time=TS)
    nmpc = nj.NMPC(prob, nj.BFGSOptions(max_iterations=20))
    lqr = nj.LQRSwitching.from_trims(prob, nj.section_trims(vehicle, sections))
    sup = nj.RecoverySupervisor(nmpc, lqr, enter=ENTER, leave=LEAVE)
    plant = nj.Plant(vehicle)
    # 6 m to starboard of the start: beyond `enter`, so the LQR law starts in charge
    s0 = nj.plant_initial_state(plant, jnp.array([0.0, 6.0, 0.0]), ref.nu[0], ref.n[0])
    traj = nj.closed_loop(sup, plant, ref, s0, steps=150)
    return sup, plant, ref, s0, traj


@pytest.fixture(scope="module")
def step(setup):
    """One jitted supervisor step at sample k (an eager step would run op by op)."""
    sup, _, ref, _, _ = setup
    return jax.jit(lambda state, y, k: sup.step(state, y, ref, k))


def expected_modes(measured, ref_eta):
    """The module's rule replayed on the record's measurements."""
    e = np.linalg.norm(measured[:, :2] - ref_eta[: measured.shape[0], :2], axis=1)
    modes, mode = [], nj.Mode.TRACK
    for ek in e:
        if mode == nj.Mode.RECOVER:
            mode = nj.Mode.RECOVER if ek >= LEAVE else nj.Mode.TRACK
        else:
            mode = nj.Mode.RECOVER if ek > ENTER else nj.Mode.TRACK
        modes.append(mode)
    return np.asarray(modes)


def test_modes_follow_the_hysteresis_and_hand_back(setup):
    _, _, ref, _, traj = setup
    recover = np.asarray(traj.fallback) == nj.Fallback.RECOVERY
    measured = np.asarray(traj.measured)[: recover.size]
    np.testing.assert_array_equal(
        recover, expected_modes(measured, np.asarray(ref.eta)) == nj.Mode.RECOVER
    )
    assert recover[0] and not np.all(recover)  # starts recovering, hands back
    # while recovering the primary does not solve; in charge again, it does
    result = np.asarray(traj.result)
    assert np.all(result[recover] == nj.Result.SKIPPED)
    assert np.all(np.asarray(traj.iterations)[recover] == 0)
    assert np.all(result[~recover] != nj.Result.SKIPPED)
    assert np.all(np.isfinite(np.asarray(traj.state)))


def test_recovering_sends_the_recovery_law_and_both_states_follow_it(setup, step):
    sup, _, ref, _, traj = setup
    y0 = jnp.asarray(traj.measured[0])
    state = sup.init(ref)
    new, out = step(state, y0, 0)
    _, lqr_out = sup.recovery.step(sup.recovery.init(ref), y0, ref, 0)
    # sent as the actuators deliver it: each propeller clipped into [0, n_max]
    props = np.clip(np.asarray(nj.propeller_speeds(lqr_out.command)), 0.0, 120.0)
    np.testing.assert_allclose(nj.propeller_speeds(out.command), props, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(np.asarray(traj.command[0]), np.asarray(out.command))
    assert abs(float(out.command[1])) <= float(out.command[0])  # a valid command
    assert int(new.mode) == nj.Mode.RECOVER and int(out.fallback) == nj.Fallback.RECOVERY
    # the primary predicts from the command that acts and holds it as its plan; the LQR keeps
    # its own decided command
    np.testing.assert_array_equal(new.primary.previous, out.command)
    np.testing.assert_array_equal(new.primary.commands, jnp.broadcast_to(out.command, (N, 2)))
    np.testing.assert_array_equal(new.recovery.previous, lqr_out.decided)
    np.testing.assert_array_equal(new.primary.integral, new.recovery.integral)


@pytest.mark.slow
def test_the_wall_clock_runner_equals_the_jitted_loop(setup):
    sup, plant, ref, s0, traj = setup
    steps = 60  # past the hand-back
    rt = nj.run_realtime(sup, plant, ref, s0, steps=steps, budget=1e3, chunk=20)
    np.testing.assert_array_equal(np.asarray(rt.fallback), np.asarray(traj.fallback)[:steps])
    np.testing.assert_allclose(
        np.asarray(rt.command), np.asarray(traj.command)[:steps], rtol=1e-7, atol=1e-9
    )
    assert np.any(np.asarray(rt.fallback) == nj.Fallback.RECOVERY)
    assert np.any(np.asarray(rt.fallback) == nj.Fallback.NONE)


@pytest.mark.parametrize(
    "enter, leave, key",
    [
        (-1.0, 0.5, "controller.recovery.enter"),
        (3.0, 0.0, "controller.recovery.leave"),
        (3.0, 3.0, "controller.recovery.leave"),
    ],
)
def test_bad_thresholds_name_the_field(setup, enter, leave, key):
    sup = setup[0]
    with pytest.raises(ValueError, match=f"^{key}"):
        nj.RecoverySupervisor(sup.primary, sup.recovery, enter=enter, leave=leave)


def test_thresholds_are_compared_only_when_both_are_numbers(setup):
    """A batch of supervisors that differ in `enter` only stacks `enter` and shares `leave`, so
    one threshold can be a tracer beside a number: the leave < enter rule is then not checked
    (and raises nothing); two numbers are checked."""
    sup = setup[0]
    enter = jax.jit(lambda e: nj.RecoverySupervisor(sup.primary, sup.recovery, enter=e,
                                                    leave=LEAVE).enter)(4.0)  # fmt: skip
    assert float(enter) == 4.0
    leave = jax.jit(lambda le: nj.RecoverySupervisor(sup.primary, sup.recovery, enter=ENTER,
                                                     leave=le).leave)(0.5)  # fmt: skip
    assert float(leave) == 0.5


def test_a_nan_measurement_keeps_the_mode(setup, step):
    sup, _, ref, _, _ = setup
    state = sup.init(ref)._replace(mode=jnp.asarray(nj.Mode.RECOVER, jnp.int32))
    y = jnp.full(6, jnp.nan)
    new, out = step(state, y, 3)
    assert int(new.mode) == nj.Mode.RECOVER
    assert np.all(np.isfinite(np.asarray(out.command)))
