"""Batched closed loops (`nmpc_jax.sim.batch`) against one `nj.closed_loop` per run.

Solver options: the comparisons use solves converged to the gradient (cost_tol = 0,
grad_tol = 1e-10). With the paper's stop rule |ΔJ̄| < 1e-2 a solve ends far from the
minimiser, where its iterate depends on rounding, and vmap orders some floating-point sums
differently from the unbatched program (differences of 1e-13 at the first step); a flipped
stop decision later sends the closed loop down another, equally valid path (seen: costs
apart by tens after 6 steps of the paper's initial transient). Converged solves remove that
sensitivity, and the runs then agree to ~1e-12.
"""

import dataclasses
import itertools
import json
import os
import pathlib
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import nmpc_jax as nj
from nmpc_jax.extend import frozen_pytree
from nmpc_jax.sim.batch import Batched, batched_closed_loop, broadcast, stack_pytrees

V = nj.delfimx()
N = 5
STEPS = 20
B = 5
TIGHT = nj.BFGSOptions(cost_tol=0.0, grad_tol=1e-10, max_iterations=300)
FLOATS = ("time", "state", "eta_ref", "trim_n", "measured", "command", "decided", "applied")
ROOT = pathlib.Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def ref():
    return nj.piecewise_reference(V, nj.paper_sections(), 0.2, horizon=8)


def make_nmpc(horizon=N, active=None, weights=None):
    prob = nj.TrackingProblem(vehicle=V, horizon=horizon, active_horizon=active, weights=weights)
    return nj.NMPC(prob, TIGHT, integral_limit=10.0, integral_gate=2.0)


def plants_and_states(ref, size=B):
    plants = [nj.Plant(V, current=jnp.array([-0.05 * k, 0.04 * k, 0.0])) for k in range(size)]
    s0 = jnp.stack(
        [
            nj.plant_initial_state(
                plants[k],
                jnp.array([0.0, -1.0 + 0.4 * k, -np.pi / 4 + 0.15 * k]),
                jnp.array([0.6, 0.0, 0.0]),
                ref.n[0],
            )
            for k in range(size)
        ]
    )
    return plants, s0


def assert_runs_match(batched, runs, atol=1e-10):
    for field in nj.Trajectory._fields:
        if getattr(batched, field) is None:  # an estimator's record, absent without one
            assert all(getattr(run, field) is None for run in runs), field
            continue
        got = np.asarray(getattr(batched, field))
        assert got.shape[0] == len(runs), field
        for k, run in enumerate(runs):
            want = np.asarray(getattr(run, field))
            if field == "solve_time":
                assert np.all(np.isnan(got[k])) and np.all(np.isnan(want))
            elif field in FLOATS or field == "cost":
                scale = max(1.0, float(np.max(np.abs(want))))
                np.testing.assert_allclose(got[k], want, rtol=0, atol=atol * scale, err_msg=field)
            elif field == "result":
                np.testing.assert_array_equal(got[k], want, err_msg=field)


WEIGHT_SCALES = (1.0, 0.5, 3.0, 1.0, 2.0)


@pytest.fixture(scope="module")
def nmpc_runs(ref):
    """B runs of the NMPC with different plant currents, initial states and weights (Q and P
    scaled), one `nj.closed_loop` at a time (one compile: the weights are leaves)."""
    base = nj.TrackingProblem(vehicle=V, horizon=N).weights
    nmpcs = [make_nmpc(weights=nj.Weights(c * base.Q, base.R, c * base.P)) for c in WEIGHT_SCALES]
    plants, s0 = plants_and_states(ref)
    keys = jax.random.split(jax.random.PRNGKey(7), B)
    runs = [nj.closed_loop(nmpcs[k], plants[k], ref, s0[k], keys[k], steps=STEPS) for k in range(B)]
    return nmpcs, plants, s0, keys, runs


@pytest.fixture(scope="module")
def nmpc_batched(ref, nmpc_runs):
    nmpcs, plants, s0, keys, _ = nmpc_runs
    return batched_closed_loop(
        stack_pytrees(nmpcs), stack_pytrees(plants), ref, s0, keys, steps=STEPS
    )


@pytest.mark.slow
def test_nmpc_batch_equals_a_loop_of_closed_loops(nmpc_runs, nmpc_batched):
    nmpcs, _, _, _, runs = nmpc_runs
    assert isinstance(nmpc_batched.state, np.ndarray)
    assert nmpc_batched.state.shape == (B, STEPS + 1, 8)
    assert_runs_match(nmpc_batched, runs)
    assert np.all(nmpc_batched.result == nj.Result.CONVERGED)
    # each run stopped on its own: the iteration counts differ between runs
    assert len({tuple(r.iterations.tolist()) for r in runs}) == B
    assert np.ptp(nmpc_batched.state[:, -1, 1]) > 0.1  # the runs really differ
    # only the weights Q and P vary among the controllers; the rest stays one shared leaf
    batch = stack_pytrees(nmpcs)
    assert sum(batch.batched) == 2 and batch.size == B


TRACES = []


@frozen_pytree
@dataclasses.dataclass(frozen=True)
class TracedNMPC:
    """An NMPC that counts the traces of the closed loop that holds it (in `TRACES`): the loop
    calls `init` once per trace, and a jitted program is traced once per compile. A pytree
    type of its own, so its programs are compiled afresh."""

    nmpc: nj.NMPC

    @property
    def problem(self):
        return self.nmpc.problem

    def init(self, ref, previous=None):
        TRACES.append(1)
        return self.nmpc.init(ref, previous)

    def step(self, state, y, ref, k, active=True):
        return self.nmpc.step(state, y, ref, k, active)


@pytest.mark.slow
def test_chunks_equal_one_chunk_and_compile_once(ref, nmpc_runs, nmpc_batched):
    nmpcs, plants, s0, keys, _ = nmpc_runs
    calls, traces = [], len(TRACES)
    chunked = batched_closed_loop(
        stack_pytrees([TracedNMPC(c) for c in nmpcs]),
        stack_pytrees(plants),
        ref,
        s0,
        jax.random.wrap_key_data(keys),  # typed keys: the same streams as their raw data
        steps=STEPS,
        chunk_size=2,
        progress=lambda done, total, seconds: calls.append((done, total, seconds)),
    )
    assert len(TRACES) == traces + 1  # three chunks (the last padded), one compile
    assert [c[:2] for c in calls] == [(2, B), (4, B), (5, B)]
    assert all(b[2] >= a[2] >= 0 for a, b in itertools.pairwise(calls))
    for field in nj.Trajectory._fields:
        a, b = getattr(chunked, field), getattr(nmpc_batched, field)
        if a is None or b is None:  # an estimator's record, absent without one
            assert a is None and b is None, field
            continue
        assert a.shape == b.shape, field
        if field in FLOATS or field == "cost":
            np.testing.assert_allclose(a, b, rtol=0, atol=1e-10 * max(1, np.abs(b).max()))
        elif field != "solve_time":
            np.testing.assert_array_equal(a, b)


def test_lqr_batch_equals_a_loop(ref):
    prob = nj.TrackingProblem(vehicle=V, horizon=N)
    lqr = nj.LQRSwitching.from_trims(
        prob, nj.section_trims(V, nj.paper_sections()), integral_limit=10.0, integral_gate=2.0
    )
    plants, s0 = plants_and_states(ref)
    noisy = [nj.Plant(V, current=p.current, pose_noise=jnp.full(3, 0.01)) for p in plants]
    keys = jax.random.split(jax.random.PRNGKey(3), B)
    got = batched_closed_loop(lqr, stack_pytrees(noisy), ref, s0, keys, steps=STEPS)
    runs = [nj.closed_loop(lqr, noisy[k], ref, s0[k], keys[k], steps=STEPS) for k in range(B)]
    assert_runs_match(got, runs, atol=1e-12)


@pytest.mark.slow
def test_padded_horizons_equal_separate_runs(ref):
    """One compiled NMPC with horizon 8 and active_horizon 4 or 8 (vmapped) against the
    unpadded NMPCs of horizon 4 and 8: the warm start shifts the padded arrays."""
    actives = (4, 8)
    padded = stack_pytrees([make_nmpc(horizon=8, active=a) for a in actives])
    assert padded.size == 2 and sum(padded.batched) == 1  # only active_horizon varies
    plant = nj.Plant(V, current=jnp.array([-0.1, 0.2, 0.0]))
    _, s0 = plants_and_states(ref, 1)
    got = batched_closed_loop(padded, plant, ref, s0[0], steps=STEPS)
    runs = [nj.closed_loop(make_nmpc(horizon=a), plant, ref, s0[0], steps=STEPS) for a in actives]
    assert_runs_match(got, runs)
    assert np.abs(got.command[0] - got.command[1]).max() > 1e-3  # the horizons differ


def test_bad_inputs_are_named(ref, nmpc_runs):
    nmpc, plants, s0 = nmpc_runs[0][0], nmpc_runs[1], nmpc_runs[2]
    with pytest.raises(ValueError, match="batch sizes differ"):
        batched_closed_loop(nmpc, stack_pytrees(plants[:3]), ref, s0, steps=STEPS)
    with pytest.raises(ValueError, match="nothing is batched"):
        batched_closed_loop(nmpc, plants[0], ref, s0[0], steps=STEPS)
    with pytest.raises(ValueError, match="s0: expected an array with 2 axes"):
        batched_closed_loop(nmpc, plants[0], ref, s0[None], steps=STEPS)
    with pytest.raises(ValueError, match=r"trees\[1\]: its structure differs"):
        stack_pytrees([make_nmpc(horizon=5), make_nmpc(horizon=6)])
    with pytest.raises(ValueError, match="chunk_size"):
        batched_closed_loop(nmpc, plants[0], ref, s0, steps=STEPS, chunk_size=0)
    with pytest.raises(ValueError, match="steps"):
        batched_closed_loop(nmpc, plants[0], ref, s0, steps=10**6)
    with pytest.raises(ValueError, match="devices"):
        batched_closed_loop(nmpc, plants[0], ref, s0, steps=STEPS, devices="some")
    shared = broadcast(plants[0])
    assert isinstance(shared, Batched) and shared.size is None
    assert stack_pytrees(plants).run(3).current.tolist() == plants[3].current.tolist()


CHILD = textwrap.dedent(
    """
    import json
    import jax
    jax.config.update("jax_enable_x64", True)
    jax.config.update("jax_numpy_dtype_promotion", "strict")
    import jax.numpy as jnp
    import numpy as np
    import nmpc_jax as nj
    from nmpc_jax.sim.batch import batched_closed_loop, stack_pytrees

    V = nj.delfimx()
    ref = nj.piecewise_reference(V, nj.paper_sections(), 0.2, horizon=5)
    prob = nj.TrackingProblem(vehicle=V, horizon=5)
    opts = nj.BFGSOptions(cost_tol=0.0, grad_tol=1e-10, max_iterations=300)
    nmpc = nj.NMPC(prob, opts, integral_limit=10.0, integral_gate=2.0)
    plants = [nj.Plant(V, current=jnp.array([-0.05 * k, 0.04 * k, 0.0])) for k in range(4)]
    s0 = jnp.stack([nj.plant_initial_state(plants[k], jnp.array([0.0, -1.0 + 0.4 * k, -0.5]),
                    jnp.array([0.6, 0.0, 0.0]), ref.n[0]) for k in range(4)])
    args = (nmpc, stack_pytrees(plants), ref, s0)
    plain = batched_closed_loop(*args, steps=10)
    # one chunk of 4 over 2 devices, kept on the devices
    sharded = batched_closed_loop(*args, steps=10, devices="all", output="jax")
    # chunks of 3 runs, each padded to 4 (a multiple of 2 devices): the same executable
    chunked = batched_closed_loop(*args, steps=10, devices=jax.devices(), chunk_size=3)

    def diff(a, b):  # every record (an estimator's are None here), as floats
        return max(float(np.max(np.abs(np.asarray(x, float) - np.asarray(y, float))))
                   for x, y in zip(a, b) if x is not None)

    print(json.dumps(dict(
        devices=len(jax.devices()),
        sharding_devices=len(sharded.state.sharding.device_set),
        sharding_spec=str(getattr(sharded.state.sharding, "spec", None)),
        diff=diff(plain, sharded), diff_chunked=diff(plain, chunked),
        shape=list(chunked.state.shape),
        iterations=np.asarray(chunked.iterations).sum(axis=1).tolist())))
    """
)


SHARDED_TEST = "test_sharded_over_two_host_devices_equals_unsharded"


@pytest.fixture(scope="module", autouse=True)
def sharded_child(request):
    """The sharded run needs 2 host devices, i.e. XLA_FLAGS before jax starts: a child
    process, started with the module so that it runs while the other tests do — only when
    the sharded test is among the selected ones (not under a `-k` that leaves it out)."""
    if not any(item.name == SHARDED_TEST for item in request.session.items):
        yield None
        return
    env = dict(os.environ)
    flags = env.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=2"
    env.update(XLA_FLAGS=flags.strip(), JAX_PLATFORMS="cpu")
    proc = subprocess.Popen(
        [sys.executable, "-c", CHILD],
        env=env,
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    yield proc
    if proc.poll() is None:
        proc.kill()
        proc.communicate()


@pytest.mark.slow
def test_sharded_over_two_host_devices_equals_unsharded(sharded_child):
    stdout, stderr = sharded_child.communicate(timeout=600)
    assert sharded_child.returncode == 0, stderr[-4000:]
    res = json.loads(stdout.strip().splitlines()[-1])
    assert res["devices"] == 2
    assert res["sharding_devices"] == 2 and "batch" in res["sharding_spec"]
    assert res["shape"] == [4, 11, 8]
    assert res["diff"] < 1e-9 and res["diff_chunked"] < 1e-9
    assert len(set(res["iterations"])) > 1  # the runs took their own iteration counts


@pytest.mark.slow
def test_the_stop_rule_ends_lost_runs_and_leaves_the_others_alone(ref, nmpc_runs):
    """stop_error between the runs' largest errors: the runs that never exceed it are the
    ungated runs; each other run is the ungated one up to its first sample k_s beyond it,
    then stopped (solves SKIPPED with no iteration, plant held) — in a batch and alone."""
    nmpcs, plants, s0, keys, runs = nmpc_runs
    errors = [nj.position_error(r) for r in runs]
    peaks = sorted(float(e.max()) for e in errors)
    stop = 0.5 * (peaks[2] + peaks[3])  # two runs stop, three fly to the end
    got = batched_closed_loop(
        stack_pytrees(nmpcs), stack_pytrees(plants), ref, s0, keys, steps=STEPS, stop_error=stop
    )
    stopped_runs = 0
    for k, (run, e) in enumerate(zip(runs, errors)):
        one = jax.tree_util.tree_map(lambda a, k=k: a[k], got)
        if e.max() <= stop:
            assert not one.stopped.any()
            assert_runs_match(jax.tree_util.tree_map(lambda a: a[None], one), [run])
            continue
        stopped_runs += 1
        k_s = int(np.argmax(e > stop))
        np.testing.assert_array_equal(one.stopped, np.arange(STEPS) >= k_s)
        np.testing.assert_allclose(one.state[: k_s + 1], run.state[: k_s + 1], atol=1e-10)
        np.testing.assert_array_equal(one.state[k_s + 1 :], np.repeat(one.state[k_s : k_s + 1],
                                      STEPS - k_s, axis=0))  # fmt: skip
        assert np.all(one.result[k_s:] == nj.Result.SKIPPED) and np.all(one.iterations[k_s:] == 0)
        assert np.all(one.applied[k_s:] == 0) and np.all(one.result[:k_s] == nj.Result.CONVERGED)
        m = nj.tracking_metrics(one, 0.2)
        assert m["stopped_at_s"] == pytest.approx(0.2 * k_s)
        assert m["position_error_max_m"] == pytest.approx(float(e[: k_s + 1].max()), abs=1e-9)
        alone = nj.closed_loop(nmpcs[k], plants[k], ref, s0[k], keys[k], STEPS, stop_error=stop)
        np.testing.assert_array_equal(np.asarray(alone.stopped), one.stopped)
        np.testing.assert_allclose(np.asarray(alone.state), one.state, atol=1e-10)
    assert stopped_runs == 2
    # the LQR accepts the rule too (nothing to skip: its plant is held)
    lqr = nj.LQRSwitching.from_trims(nmpcs[0].problem, nj.section_trims(V, nj.paper_sections()))
    held = batched_closed_loop(lqr, plants[0], ref, s0, steps=STEPS, stop_error=1e-3)
    assert np.all(held.stopped) and np.all(held.state == held.state[:, :1])
    for bad in (0.0, -1.0, True, "1", float("nan")):
        with pytest.raises(ValueError, match="^stop_error: must be None or"):
            batched_closed_loop(nmpcs[0], plants[0], ref, s0, steps=STEPS, stop_error=bad)


def test_the_options_are_checked_before_any_work():
    """`check_batch_arguments`, the batched loop's own options (experiments/sweep.py and
    experiments/monte_carlo.py check their config with it)."""
    from nmpc_jax.sim.batch import check_batch_arguments

    assert check_batch_arguments(64, "all", 4, 50) == 50.0
    for kw, key in [(dict(chunk_size=0), "chunk_size"), (dict(vectorize=1.5), "vectorize"),
                    (dict(devices=[]), "devices"), (dict(devices="gpu"), "devices"),
                    (dict(stop_error=-1.0), "stop_error")]:  # fmt: skip
        with pytest.raises(ValueError, match=f"^{key}: "):
            check_batch_arguments(**kw)
