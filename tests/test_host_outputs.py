"""`nj.HostController`'s own bookkeeping, against a stub controller whose every output is a
known function of its state and inputs (so each field of `HostOutput` is pinned by a value
computed here, not by the same code): a reset with a given previous command, the `cost`,
`evaluations` and `abort` fields (each a distinct number, so two swapped fields fail), and the
last admissible sample index S − 1 − N (admitted; one more refused)."""

from __future__ import annotations

import types
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np
import pytest

import nmpc_jax as nj

N = 3  # the stub's preview horizon
TS = 0.2


class StubState(NamedTuple):
    previous: jnp.ndarray
    steps: jnp.ndarray


class Stub:
    """A `Controller`: command = previous + y[:2], decided = 2 previous, and the scalar outputs
    distinct functions of the sample index, the step count and the measurement (its sum)."""

    problem = types.SimpleNamespace(horizon=N)

    def init(self, ref, previous=None):
        previous = ref.n[0] if previous is None else jnp.asarray(previous)
        return StubState(previous, jnp.zeros((), jnp.int32))

    def step(self, state, y, ref, k, active=True):
        k = jnp.asarray(k, jnp.int32)
        out = nj.ControlOutput(
            command=state.previous + y[:2],
            decided=2.0 * state.previous,
            iterations=k + 1,
            result=jnp.asarray(nj.Result.MAX_ITERATIONS, jnp.int32),
            evaluations=10 * k + 7 + state.steps,
            cost=0.5 + 0.25 * k.astype(y.dtype) + jnp.sum(y),  # y: exactly the (6,) given
            fallback=jnp.asarray(nj.Fallback.SHIFTED, jnp.int32),
            abort=jnp.asarray(nj.Abort.ITERATE, jnp.int32),
        )
        return StubState(out.command, state.steps + 1), out


@pytest.fixture(scope="module")
def host():
    vehicle = nj.delfimx()
    ref = nj.piecewise_reference(vehicle, nj.paper_sections()[:1], TS, N)
    return nj.HostController(Stub(), ref), ref


def test_reset_with_a_given_previous_command(host):
    h, ref = host
    y = np.asarray([0.25, -0.5, 0.0, 1.0, 0.0, 0.0])
    previous = np.asarray([30.0, -4.0])
    out = h.reset(previous)(y, 0)
    np.testing.assert_array_equal(h.state.previous, previous + y[:2])  # the state moved on
    np.testing.assert_array_equal(out.command, previous + y[:2])
    np.testing.assert_array_equal(out.decided, 2.0 * previous)
    # the default previous command is the reference's first input
    out = h.reset()(y, 0)
    np.testing.assert_array_equal(out.decided, 2.0 * np.asarray(ref.n[0]))
    assert not np.allclose(np.asarray(ref.n[0]), previous)


def test_every_scalar_output_is_its_own_field(host):
    h, _ = host
    y = np.zeros(6)  # the cost's Σy is 0: what it sums is the measurement alone
    h.reset(np.zeros(2))
    for k, steps in ((4, 0), (9, 1)):
        out = h(y, k)
        assert type(out.cost) is float and out.cost == 0.5 + 0.25 * k
        assert type(out.evaluations) is int and out.evaluations == 10 * k + 7 + steps
        assert type(out.abort) is int and out.abort == nj.Abort.ITERATE
        assert out.iterations == k + 1
        assert out.result == nj.Result.MAX_ITERATIONS
        assert out.fallback == nj.Fallback.SHIFTED


def test_the_last_admissible_sample(host):
    h, ref = host
    last = ref.time.shape[0] - 1 - N  # the stub reads k … k + N
    y = np.zeros(6)
    assert h(y, last).iterations == last + 1  # admitted
    assert h(y, np.int64(last)).iterations == last + 1
    with pytest.raises(ValueError, match=rf"k: must be in \[0, {last}\]"):
        h(y, last + 1)
    # a controller without a preview horizon may step at every sample but the last
    bare = type("Bare", (), {"init": Stub.init, "step": Stub.step})()
    hb = nj.HostController(bare, ref)
    assert hb(y, ref.time.shape[0] - 1).iterations == ref.time.shape[0]
    with pytest.raises(ValueError, match=r"k: must be in \[0, "):
        hb(y, ref.time.shape[0])
