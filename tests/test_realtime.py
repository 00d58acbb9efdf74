"""The wall-clock runner (nmpc_jax/realtime.py): its call structure (a solve done within the
first chunk costs one jitted call per sample, and a second run compiles nothing new) and its
abort policies, under a fake clock that aborts solves after several chunks (what each policy
sends, that the next sample resumes from the aborted iterate, a non-finite previous command,
the slowed clock, bad names). (Its results against the jitted closed loop are checked in
tests/test_closed_loop.py.)"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import nmpc_jax as nj
from nmpc_jax.sim import realtime
from nmpc_jax.solvers.bfgs import bfgs_solution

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


@pytest.mark.slow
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


# ------------------------------------------------------------------------------ abort policies
# A fake clock makes every abort deterministic: each reading advances it by the current step's
# speed (time units per reading), and the budget is 3.5 units, so a step at speed 1 reads
# start = t, then t + 1, t + 2, t + 3 (each within budget: one more chunk of one iteration)
# and t + 4 (over budget: abort). A solve that never converges (cost_tol = 0) is thus aborted
# after 4 chunks, 4 iterations; at speed 0 it runs to its iteration budget and is not aborted.

BUDGET = 3.5
CHUNKS = 4  # chunks, of one iteration each, that fit in BUDGET at speed 1
STEPS = 6


class Recorder:
    """Wraps the runner's jitted pieces (monkeypatch): counts the steps (calls of `_start`,
    the first being the untimed warm-up) and records the arguments and results of `_start`
    and `_end`, so a test sees the NMPC state each step starts from, the prepared solve it
    aborted and what `finish` made of it."""

    def __init__(self, monkeypatch, speeds=()):
        self.starts, self.ends, self.speeds, self.t = [], [], list(speeds), 0.0
        start, end = realtime._start, realtime._end

        def recorded_start(treedef, leaves, state, *args):
            self.starts.append(state)
            return start(treedef, leaves, state, *args)

        def recorded_end(treedef, leaves, state, prepared, abort, *args):
            out = end(treedef, leaves, state, prepared, abort, *args)
            self.ends.append((len(self.starts) - 2, state, prepared, int(abort), out))
            return out

        monkeypatch.setattr(realtime, "_start", recorded_start)
        monkeypatch.setattr(realtime, "_end", recorded_end)

    def clock(self) -> float:
        step = len(self.starts) - 2  # the warm-up is call 1: step 0 is the second call
        self.t += (self.speeds[step] if step < len(self.speeds) else 1.0) if step >= 0 else 0.0
        return self.t

    def ended(self):
        """(k, state the step started from, prepared solve, code asked for, (new state,
        ControlOutput)) of every step that ended with `_end` (all but those done within
        their first chunk; the warm-up call left out)."""
        return [(k, st, pr, code, (new, out)) for k, st, pr, code, (new, out, _) in self.ends
                if k >= 0]  # fmt: skip


@pytest.fixture(scope="module")
def hard(setup):
    """The setup's controller with a solve that never converges (cost_tol = 0): only the
    budgets stop it."""
    ctrl, plant, ref, s0 = setup
    options = nj.BFGSOptions(cost_tol=0.0, grad_tol=0.0, max_iterations=20)
    return nj.NMPC(ctrl.problem, options), plant, ref, s0


def run_with(monkeypatch, hard, policy, speeds=(), clock=None, budget=BUDGET):
    ctrl, plant, ref, s0 = hard
    rec = Recorder(monkeypatch, speeds)
    rt = nj.run_realtime(ctrl, plant, ref, s0, steps=STEPS, budget=budget, chunk=1,
                         clock=clock or rec.clock, abort_policy=policy)  # fmt: skip
    return rt, rec


def iterate_commands(ctrl, prepared):
    """n_c + U of the prepared solve's current iterate: (N, 2) absolute commands."""
    _, _, window = prepared.args
    return bfgs_solution(prepared.solver).x + window.n[1:]


def check_resumes_from_the_aborted_iterate(ctrl, rec):
    """Each aborted step stores its iterate, and the next step starts from that state."""
    for k, _, prepared, code, (new, _) in rec.ended():
        if code == nj.Abort.NONE:
            continue
        np.testing.assert_array_equal(new.commands, iterate_commands(ctrl, prepared))
        if k + 2 < len(rec.starts):
            nxt = rec.starts[k + 2]  # the state step k + 1 was prepared from
            np.testing.assert_array_equal(nxt.commands, new.commands)
            np.testing.assert_array_equal(nxt.previous, new.previous)


def test_keep_sends_the_previous_command_and_resumes_from_the_aborted_iterate(hard, monkeypatch):
    ctrl, _, ref, _ = hard
    rt, rec = run_with(monkeypatch, hard, "keep")
    np.testing.assert_array_equal(rt.iterations, np.full(STEPS, CHUNKS))  # several chunks
    np.testing.assert_array_equal(rt.result, np.full(STEPS, nj.Result.MAX_ITERATIONS))
    np.testing.assert_array_equal(rt.abort, np.full(STEPS, nj.Abort.KEEP))
    aborted = rec.ended()
    assert [k for k, *_ in aborted] == list(range(STEPS))
    moved = []
    for _, state, prepared, code, (new, out) in aborted:
        assert code == nj.Abort.KEEP
        np.testing.assert_array_equal(out.decided, state.previous)  # the previous command
        np.testing.assert_array_equal(new.previous, state.previous)
        moved.append(float(jnp.max(jnp.abs(iterate_commands(ctrl, prepared)[0] - out.decided))))
    assert min(moved) > 1e-3  # the iterate's command differs: keeping is a real choice
    # so the command never moves from the one acting in the first sample
    np.testing.assert_array_equal(rt.decided, np.broadcast_to(ref.n[0], (STEPS, 2)))
    check_resumes_from_the_aborted_iterate(ctrl, rec)
    m = nj.tracking_metrics(rt, TS)
    assert m["aborts"] == m["aborts_kept"] == STEPS


def test_iterate_sends_the_aborted_iterate_as_finish_without_abort_would(hard, monkeypatch):
    ctrl, _, _, _ = hard
    rt, rec = run_with(monkeypatch, hard, "iterate")
    np.testing.assert_array_equal(rt.iterations, np.full(STEPS, CHUNKS))
    np.testing.assert_array_equal(rt.result, np.full(STEPS, nj.Result.MAX_ITERATIONS))
    np.testing.assert_array_equal(rt.abort, np.full(STEPS, nj.Abort.ITERATE))
    finish = jax.jit(ctrl.finish)
    for k, state, prepared, code, (new, out) in rec.ended():
        assert code == nj.Abort.ITERATE
        plain_state, plain = finish(state, prepared, nj.Abort.NONE)
        assert int(plain.result) == nj.Result.RUNNING  # unfinished: the abort is the budget's
        # the same numbers up to rounding (another jitted program: ≤ 1 ulp seen)
        for name in ("command", "decided", "cost"):
            np.testing.assert_allclose(getattr(out, name), getattr(plain, name), rtol=0,
                                       atol=1e-12, err_msg=name)  # fmt: skip
        for name in ("iterations", "fallback"):
            np.testing.assert_array_equal(getattr(out, name), getattr(plain, name), err_msg=name)
        for name, a, b in zip(nj.NMPCState._fields, new, plain_state):
            np.testing.assert_allclose(a, b, rtol=0, atol=1e-12, err_msg=name)
        np.testing.assert_array_equal(out.decided, iterate_commands(ctrl, prepared)[0])
        np.testing.assert_array_equal(rt.decided[k], out.decided)
    check_resumes_from_the_aborted_iterate(ctrl, rec)
    m = nj.tracking_metrics(rt, TS)
    assert m["aborts"] == STEPS and m["aborts_kept"] == 0


def test_the_policy_decides_what_an_abort_sends(hard, monkeypatch):
    """Steps at speed 0 finish (no abort, and they reset the count of aborts in a row):
    keep_once keeps on the first abort of each run of aborts and sends the iterate after."""
    speeds = [1, 1, 0, 1, 0, 1, 1, 1]
    codes = {}
    runs = {}
    for policy in nj.ABORT_POLICIES:
        rt, rec = run_with(monkeypatch, hard, policy, speeds=speeds[:STEPS])
        codes[policy] = np.asarray(rt.abort).tolist()
        runs[policy] = rt
        # what the runner asked `finish` for is what it applied (the previous is finite)
        asked = {k: code for k, _, _, code, _ in rec.ended()}
        assert [asked.get(k, nj.Abort.NONE) for k in range(STEPS)] == codes[policy]
    N, K, I = nj.Abort.NONE, nj.Abort.KEEP, nj.Abort.ITERATE
    assert codes == {
        "keep": [K, K, N, K, N, K],
        "keep_once": [K, I, N, K, N, K],
        "iterate": [I, I, N, I, N, I],
    }
    fast = np.asarray(speeds[:STEPS]) == 0
    for rt in runs.values():
        assert np.all(np.asarray(rt.result)[fast] == nj.Result.MAX_ITERATIONS)  # its own budget
        assert np.all(np.asarray(rt.iterations)[fast] == 20)
    # keep and keep_once agree up to the second abort in a row, then the command differs
    np.testing.assert_array_equal(runs["keep"].decided[0], runs["keep_once"].decided[0])
    assert np.max(np.abs(runs["keep"].decided[1] - runs["keep_once"].decided[1])) > 1e-3
    assert np.max(np.abs(runs["keep"].decided[0] - runs["iterate"].decided[0])) > 1e-3


@pytest.mark.parametrize(
    "policy, codes",
    [("keep", [1, 1, 1, 1]), ("keep_once", [1, 2, 2, 2]), ("iterate", [2, 2, 2, 2])],
)
def test_abort_code_by_policy_and_aborts_in_a_row(policy, codes):
    assert [realtime.abort_code(policy, n) for n in (1, 2, 3, 100)] == codes


@pytest.mark.slow
def test_a_non_finite_previous_command_is_never_kept(hard):
    ctrl, _, ref, s0 = hard
    state = ctrl.init(ref, None)
    prepared = ctrl.iterate(ctrl.prepare(state, s0[:6], ref, 0), 3)
    _, plain = ctrl.finish(state, prepared, nj.Abort.NONE)
    for bad in (jnp.nan, jnp.inf):
        broken = state._replace(previous=state.previous.at[1].set(bad))
        for code in (nj.Abort.KEEP, True):  # True is KEEP (the old boolean abort)
            new, out = ctrl.finish(broken, prepared, code)
            assert int(out.abort) == nj.Abort.ITERATE
            assert int(out.result) == nj.Result.MAX_ITERATIONS
            np.testing.assert_array_equal(out.decided, plain.decided)
            assert np.all(np.isfinite(np.asarray(new.previous)))
    # with a finite previous command KEEP keeps it, and False is NONE
    _, kept = ctrl.finish(state, prepared, True)
    assert int(kept.abort) == nj.Abort.KEEP
    np.testing.assert_array_equal(kept.decided, state.previous)
    _, none = ctrl.finish(state, prepared, False)
    assert int(none.abort) == nj.Abort.NONE and int(none.result) == int(plain.result)


def test_a_slowed_clock_is_a_smaller_budget(hard, monkeypatch):
    """slowdown × the measured times: budget B at slowdown S aborts as budget B / S does."""
    ticks = iter(range(10**6))
    slowed = nj.slowed_clock(2.0, lambda: float(next(ticks)))
    assert [slowed() for _ in range(3)] == [0.0, 2.0, 4.0]
    rt, _ = run_with(monkeypatch, hard, "iterate", clock=slowed, budget=2 * BUDGET)
    ref_rt, _ = run_with(monkeypatch, hard, "iterate")
    np.testing.assert_array_equal(rt.iterations, np.full(STEPS, CHUNKS))
    np.testing.assert_array_equal(rt.decided, ref_rt.decided)
    np.testing.assert_array_equal(rt.solve_time, 2 * np.asarray(ref_rt.solve_time))
    clock = lambda: 1.0
    assert nj.slowed_clock(1, clock) is clock


def test_a_controller_without_phases_is_refused_by_name(setup):
    """The runner needs prepare/iterate/finish (`nj.PhasedController`): the NMPC and the
    supervisor have them, the LQR (init/step only) is refused before anything runs."""
    ctrl, plant, ref, s0 = setup
    prob = ctrl.problem
    lqr = nj.LQRSwitching.from_trims(prob, nj.section_trims(prob.vehicle, nj.paper_sections()))
    assert isinstance(ctrl, nj.PhasedController)
    assert isinstance(nj.RecoverySupervisor(ctrl, lqr), nj.PhasedController)
    assert isinstance(lqr, nj.Controller) and not isinstance(lqr, nj.PhasedController)
    with pytest.raises(ValueError, match=r"^controller: .*PhasedController.*, got LQRSwitching$"):
        nj.run_realtime(lqr, plant, ref, s0, steps=2)


def test_bad_policy_and_slowdown_name_the_field(setup):
    ctrl, plant, ref, s0 = setup
    allowed = r"\['iterate', 'keep_once', 'keep'\]"
    for bad in ("hold", "Keep", None, 1):
        with pytest.raises(
            ValueError, match=rf"^abort_policy: unknown option .*; allowed: {allowed}"
        ):
            nj.run_realtime(ctrl, plant, ref, s0, steps=2, abort_policy=bad)
        with pytest.raises(ValueError, match=r"^abort_policy: "):
            realtime.abort_code(bad, 1)
    with pytest.raises(ValueError, match=r"^overruns: "):
        realtime.abort_code("keep", 0)
    for bad in (0, -1.0, float("inf"), float("nan"), True, "2"):
        with pytest.raises(ValueError, match=r"^slowdown: must be a finite number > 0"):
            nj.slowed_clock(bad)
    for budget in (-1.0, float("inf"), float("nan"), "1"):
        with pytest.raises(ValueError, match=r"^budget: must be None or a finite number ≥ 0"):
            realtime.check_runner_arguments(budget, 2, "iterate")
    with pytest.raises(ValueError, match=r"^chunk: must be an integer ≥ 1"):
        realtime.check_runner_arguments(None, 0, "iterate")


@pytest.mark.slow
def test_an_estimator_runs_inside_the_timed_step_as_in_closed_loop(setup):
    """With gnss sensors and the current EKF, a generous budget: the same filter records,
    window references and commands as the jitted closed loop (to rounding: two compiled
    programs), and a gnss suite without an estimator is refused with its field named.

    The solves converge (cost_tol = 0): an iterate stopped at a budget or at the paper's
    |ΔJ̄| rule depends on rounding, and the two programs' differences of 1e-13 then grow to
    ~1e-6 in the commands of a few samples later; converged ones agree to ~1e-14."""
    ctrl, plant, ref, s0 = setup
    ctrl = nj.NMPC(ctrl.problem, nj.BFGSOptions(cost_tol=0.0, grad_tol=1e-10, max_iterations=200))
    noise = jnp.asarray([0.1, 0.1, 0.01, 0.02, 0.02, 0.005])
    plant = nj.Plant(plant.vehicle, current=jnp.asarray([-0.1, 0.2, 0.0]))
    sensors = nj.Sensors(noise, suite="gnss")
    ekf = nj.CurrentEKF(plant.vehicle, TS, measurement_noise=noise, suite="gnss")
    key = jax.random.PRNGKey(2)
    kw = dict(sensors=sensors, estimator=ekf)
    rt = nj.run_realtime(ctrl, plant, ref, s0, key, steps=6, budget=1e3, chunk=200, **kw)
    cl = nj.closed_loop(ctrl, plant, ref, s0, key, steps=6, **kw)
    for field in ("estimate", "estimate_var", "skipped", "reference_feasible", "eta_ref",
                  "trim_n", "command", "state"):  # fmt: skip
        np.testing.assert_allclose(
            np.asarray(getattr(rt, field), float), np.asarray(getattr(cl, field), float),
            rtol=1e-7, atol=1e-9, err_msg=field,
        )  # fmt: skip
    assert np.all(np.isfinite(np.asarray(rt.solve_time)))
    with pytest.raises(ValueError, match="sensors.suite"):
        nj.run_realtime(ctrl, plant, ref, s0, steps=2, sensors=sensors)


def test_the_default_budget_is_five_quarters_of_a_sample(hard):
    """budget=None is 1.25 T_s: under a clock that advances 0.03 s per reading, a solve that
    never converges runs its first chunk and one more at each reading within the budget,
    floor(0.25 / 0.03) = 8, so 9 iterations; as budget = 1.25 T_s, unlike T_s or 1.5 T_s."""
    ctrl, plant, ref, s0 = hard

    def iterations(budget):
        ticks = iter(range(10**6))
        clock = lambda: 0.03 * next(ticks)
        rt = nj.run_realtime(ctrl, plant, ref, s0, steps=1, budget=budget, chunk=1, clock=clock)
        return int(rt.iterations[0])

    chunks = int(1.25 * TS / 0.03)
    assert chunks == 8
    assert iterations(None) == iterations(1.25 * TS) == 1 + chunks
    assert iterations(TS) != 1 + chunks and iterations(1.5 * TS) != 1 + chunks
