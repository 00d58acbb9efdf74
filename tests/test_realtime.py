"""The wall-clock runner's call structure (nmpc_jax/realtime.py): a solve done within the first
chunk costs one jitted call per sample, and a second run compiles nothing new. (Its results
against the jitted closed loop are checked in tests/test_closed_loop.py.)"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest

import nmpc_jax as nj
from nmpc_jax import realtime

N = 5
TS = 0.2


@pytest.fixture(scope="module")
def setup():
    vehicle = nj.delfimx()
    ref = nj.piecewise_reference(vehicle, nj.paper_sections(), TS, N)
    ctrl = nj.NMPC(nj.TrackingProblem(vehicle=vehicle, horizon=N, sample_time=TS),
                   nj.BFGSOptions(max_iterations=20))  # fmt: skip
    plant = nj.Plant(vehicle)
    # the paper's initial error: every solve of the first samples takes several iterations
    eta0, nu0 = jnp.array([0.0, -1.0, -jnp.pi / 4]), jnp.array([0.6, 0.0, 0.0])
    s0 = nj.plant_initial_state(plant, eta0, nu0, ref.n[0])
    return ctrl, plant, ref, s0


def test_a_solve_within_the_first_chunk_costs_one_call(setup, monkeypatch):
    ctrl, plant, ref, s0 = setup
    calls = {"start": 0, "iterate": 0, "end": 0}
    for name in calls:
        fn = getattr(realtime, f"_{name}")

        def counted(*args, _fn=fn, _name=name, **kwargs):
            calls[_name] += 1
            return _fn(*args, **kwargs)

        monkeypatch.setattr(realtime, f"_{name}", counted)
    # chunk = the iteration budget: every solve is done after the first call
    rt = nj.run_realtime(ctrl, plant, ref, s0, steps=4, budget=1e3, chunk=20)
    assert calls == {"start": 4, "iterate": 0, "end": 0}
    assert np.all(np.asarray(rt.iterations) > 1)
    # chunk = 1 with several iterations per solve: the extra chunks go through _iterate
    calls.update(start=0, iterate=0, end=0)
    rt = nj.run_realtime(ctrl, plant, ref, s0, steps=4, budget=1e3, chunk=1)
    assert calls["start"] == 4 and calls["end"] == 4  # each solve needed more than a chunk
    it = np.asarray(rt.iterations)
    # one iteration per call; a call may also just find the budget spent (no iteration)
    assert int(np.sum(it - 1)) <= calls["iterate"] <= int(np.sum(it))


def test_second_run_does_not_recompile(setup):
    ctrl, plant, ref, s0 = setup
    nj.run_realtime(ctrl, plant, ref, s0, steps=2, budget=1e3, chunk=1)
    sizes = [f._cache_size() for f in (realtime._start, realtime._iterate, realtime._end)]
    # new numbers in the plant and the initial state, another length: the same executables
    other = nj.Plant(nj.delfimx(), current=jnp.asarray([0.1, -0.1, 0.0]))
    nj.run_realtime(ctrl, other, ref, s0 + 0.01, steps=3, budget=1e3, chunk=1)
    assert [f._cache_size() for f in (realtime._start, realtime._iterate, realtime._end)] == sizes
