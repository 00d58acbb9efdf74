"""Whose integral state the recovery supervisor keeps when its two controllers integrate
differently: the NMPC clips x_i to ±0.01 m s, the LQR law does not clip. While the LQR is in
charge both keep the LQR's own update (the law stepped alone), and while the NMPC is in
charge both keep the NMPC's, the same update clipped here by hand."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import nmpc_jax as nj

N = 4
TS = 0.2
LIMIT = 0.01  # the NMPC's anti-windup clip [m s]; the LQR's is inf


@pytest.fixture(scope="module")
def setup():
    vehicle = nj.delfimx()
    sections = nj.paper_sections()
    ref = nj.piecewise_reference(vehicle, sections, TS, N)
    prob = nj.TrackingProblem(vehicle=vehicle, horizon=N, sample_time=TS, integral=True)
    nmpc = nj.NMPC(prob, nj.RealTimeIteration(nj.GaussNewtonOptions(), 1), integral_limit=LIMIT)
    lqr = nj.LQRSwitching.from_trims(prob, nj.section_trims(vehicle, sections))
    sup = nj.RecoverySupervisor(nmpc, lqr, enter=4.0, leave=1.5)
    step = jax.jit(lambda state, y, k: sup.step(state, y, ref, k))
    alone = jax.jit(lambda state, y, k: lqr.step(state, y, ref, k))
    return sup, ref, step, alone


def measurement(ref, k, offset):
    eta = np.asarray(ref.eta[k]) + np.asarray([0.0, offset, 0.05])
    return jnp.asarray(np.concatenate([eta, np.asarray(ref.nu[k])]))


@pytest.mark.parametrize("offset, mode", [(6.0, nj.Mode.RECOVER), (2.0, nj.Mode.TRACK)])
def test_the_integral_kept_is_the_one_in_charge(setup, offset, mode):
    sup, ref, step, alone = setup
    k = 3
    y = measurement(ref, k, offset)
    state = sup.init(ref)
    new, _ = step(state, y, k)
    assert int(new.mode) == mode
    lqr_state, _ = alone(sup.recovery.init(ref), y, k)
    unclipped = np.asarray(lqr_state.integral)  # T_s Π η_e from x_i = 0
    assert np.abs(unclipped).max() > 10 * LIMIT  # the two rules differ here
    want = unclipped if mode == nj.Mode.RECOVER else np.clip(unclipped, -LIMIT, LIMIT)
    np.testing.assert_allclose(np.asarray(new.primary.integral), want, rtol=0, atol=1e-15)
    np.testing.assert_allclose(np.asarray(new.recovery.integral), want, rtol=0, atol=1e-15)
