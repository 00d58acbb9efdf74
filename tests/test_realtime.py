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
    # one untimed warm-up call of each piece, then one call per sample
    assert calls == {"start": 1 + 4, "iterate": 1, "end": 1}
    assert np.all(np.asarray(rt.iterations) > 1)
    # chunk = 1 with several iterations per solve: the extra chunks go through _iterate
    calls.update(start=0, iterate=0, end=0)
    rt = nj.run_realtime(ctrl, plant, ref, s0, steps=4, budget=1e3, chunk=1)
    # each solve needed more than a chunk (after the warm-up's call of each piece)
    assert calls["start"] == 1 + 4 and calls["end"] == 1 + 4
    it = np.asarray(rt.iterations)
    # one iteration per call; a call may also just find the budget spent (no iteration)
    assert int(np.sum(it - 1)) <= calls["iterate"] - 1 <= int(np.sum(it))


def test_everything_is_compiled_before_the_clock_starts(setup):
    """No compile inside a timed step: the jitted pieces' caches do not grow once the runner
    first reads its clock (a new controller structure, so they must compile in this run)."""
    ctrl, plant, ref, s0 = setup
    ctrl = nj.NMPC(ctrl.problem, ctrl.options, tail="trim")  # a new static: new executables
    pieces = (realtime._start, realtime._iterate, realtime._end)
    seen = []

    def clock():
        if not seen:
            seen.append([f._cache_size() for f in pieces])
        return 0.0

    nj.run_realtime(ctrl, plant, ref, s0, steps=3, budget=1e3, chunk=1, clock=clock)
    assert seen[0] == [f._cache_size() for f in pieces]


def test_second_run_does_not_recompile(setup):
    ctrl, plant, ref, s0 = setup
    nj.run_realtime(ctrl, plant, ref, s0, steps=2, budget=1e3, chunk=1)
    sizes = [f._cache_size() for f in (realtime._start, realtime._iterate, realtime._end)]
    # new numbers in the plant and the initial state, another length: the same executables
    other = nj.Plant(nj.delfimx(), current=jnp.asarray([0.1, -0.1, 0.0]))
    nj.run_realtime(ctrl, other, ref, s0 + 0.01, steps=3, budget=1e3, chunk=1)
    assert [f._cache_size() for f in (realtime._start, realtime._iterate, realtime._end)] == sizes
