"""The wall-clock runner's default budget, 1.25 T_s (the vehicle's rule), under a fake clock
that advances 0.03 s per reading: a solve that never converges runs its first chunk, then one
more chunk at each reading still within the budget — floor(0.25 / 0.03) = 8 — so 9
iterations of one each; the default gives what budget = 1.25 T_s gives, and not what T_s or
1.5 T_s give."""

from __future__ import annotations

import itertools

import jax.numpy as jnp
import numpy as np
import pytest

import nmpc_jax as nj

N = 4
TS = 0.2
TICK = 0.03  # seconds per clock reading


@pytest.fixture(scope="module")
def setup():
    vehicle = nj.delfimx()
    ref = nj.piecewise_reference(vehicle, nj.paper_sections(), TS, N)
    options = nj.BFGSOptions(cost_tol=0.0, grad_tol=0.0, max_iterations=30)
    ctrl = nj.NMPC(nj.TrackingProblem(vehicle=vehicle, horizon=N, sample_time=TS), options)
    plant = nj.Plant(vehicle)
    # the paper's initial error: a solve with no convergence test runs to the budget
    s0 = nj.plant_initial_state(plant, jnp.array([0.0, -1.0, -jnp.pi / 4]),
                                jnp.array([0.6, 0.0, 0.0]), ref.n[0])  # fmt: skip
    return ctrl, plant, ref, s0


def iterations(setup, budget):
    ctrl, plant, ref, s0 = setup
    ticks = itertools.count()
    clock = lambda: TICK * next(ticks)
    rt = nj.run_realtime(ctrl, plant, ref, s0, steps=1, budget=budget, chunk=1, clock=clock)
    return np.asarray(rt.iterations).tolist()


def test_the_default_budget_is_five_quarters_of_a_sample(setup):
    chunks = int(1.25 * TS / TICK)  # the readings within the budget after the start
    assert chunks == 8
    assert iterations(setup, None) == [1 + chunks]
    assert iterations(setup, 1.25 * TS) == [1 + chunks]
    assert iterations(setup, TS) != [1 + chunks]
    assert iterations(setup, 1.5 * TS) != [1 + chunks]
