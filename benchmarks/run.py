"""The benchmark: our NMPC against its peers on the paper's problem, in one command.

    python benchmarks/run.py            # everything (~5 min on a quiet 2-core machine)
    python benchmarks/run.py --quick    # the same tables, fewer samples and sizes (~3 min)
    python benchmarks/run.py --only nmpc peers --out outputs/benchmarks
    python benchmarks/run.py --only path   # the path-following problem (not in the default set)

Sections (each runs in fresh worker processes, this script re-invoked with `--worker`, so
that compiled code, thread pools and x64 mode never leak between measurements):

- nmpc: per (N, dtype) the warm closed-loop step with the paper's stop rule |ΔJ̄| < 1e-2:
  `jit step` = one jitted call of the closed loop's step (measure, NMPC step, plant step),
  timed call by call with its dispatch (median/p90/p99/max); `scan` = the whole `closed_loop`
  scan divided by its samples (no dispatch; a mean); `runner` = `run_realtime`'s recorded
  per-step wall time. Cold solve from U = 0 at the paper's initial state to the paper's
  tolerance and to a tight one (cost_tol 0, grad_tol 1e-8), with the cost reached. Compile
  times: the closed-loop scan (first call − second call) and one solve (lower + compile).
- threads: the same for N = 30, float64 under `taskset -c 0` and under single-threaded XLA
  (`--xla_cpu_multi_thread_eigen=false`), against the environment as is; and the real-time
  iteration under `taskset -c 0`. Its table adds `host step`: the controller step alone
  through `nj.HostController` (measurement in, command out; plant and sensors outside the
  timer).
- gradients: one J̄ + ∂J̄/∂U evaluation, AD against the adjoint sweep, N = 30 … 200
  (per call including dispatch, and per evaluation inside a jitted loop).
- batched: `batched_closed_loop` throughput (step-solves/s) at B = 1, 64, 1024, from the
  reference (zero initial error), currents on a grid, for BFGS, Gauss–Newton and the
  real-time iteration (`RealTimeIteration`, one iteration a sample), in the modes of
  BATCH_MODES; a second worker runs with two host devices (one per core).
- peers: CasADi + IPOPT (exact Hessian, warm started from its shifted solution), scipy BFGS
  and optax L-BFGS on our cost and gradient, and our BFGS: a cold solve, and the closed loop's
  sequence of problems (x0_k, window_k of our closed loop, each solver warm started from its
  own shifted solution), per step time and cost gap to IPOPT's; as is, then again with every
  solver pinned to one core (`taskset -c 0`; IPOPT is single-threaded either way). Rows
  marked "host" call `nj.HostSolver` (problem and options compiled in, NumPy in, one array
  back), the way a deployed controller calls a code-generated solver.
- path (run with `--only path`; ~5 min a worker, as is and pinned): the path-following horizon
  problem (`nj.PathFollowingProblem`, task=path_following's path NMPC on the paper path)
  against CasADi + IPOPT (`benchmarks.peers.casadi_problem.CasadiPathProblem`): a cold solve
  and the closed loop's sequence of problems, BFGS and Gauss–Newton (the problem as an
  argument, and compiled into the program) warm started from their shifted solutions, per
  step time (median, p95) and cost gap to IPOPT's; and the warm closed-loop step of the path
  NMPC against the tracking NMPC's (the same solver, horizon and initial state).
- kernels (pinned to one core): the building blocks of a real-time-iteration step, each
  timed inside a jitted scan (window, linearisation, Riccati, a cost rollout, the adjoint,
  plant, measurement, one whole solve), and the cost per lane of a 10 × 10 product alone
  and batched (B = 64, 1024; batch leading as `vmap` lays it out, and batch-minor): what
  batching can buy on a CPU.

Writes outputs/benchmarks/benchmark.json (benchmark_quick.json with --quick) and a .md with
the tables; the JSON holds machine info, load averages, the config and every number.
See docs/benchmarks.md.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import pathlib
import shutil
import subprocess
import sys
import tempfile
import time

from benchmarks.machine import machine_info

ROOT = pathlib.Path(__file__).resolve().parents[1]
XLA_SINGLE = "--xla_cpu_multi_thread_eigen=false"
TIGHT = dict(cost_tol=0.0, grad_tol=1e-8, max_iterations=1000, max_evaluations=10000)
SECTIONS = ("nmpc", "threads", "gradients", "batched", "peers", "path", "kernels")
DEFAULT_SECTIONS = tuple(s for s in SECTIONS if s != "path")  # path: --only path


def _stats_ms(seconds) -> dict:
    import numpy as np

    a = 1e3 * np.asarray(seconds, dtype=float)
    return {"median": float(np.median(a)), "p90": float(np.percentile(a, 90)),
            "p95": float(np.percentile(a, 95)), "p99": float(np.percentile(a, 99)),
            "max": float(a.max()), "mean": float(a.mean()), "n": int(a.size)}  # fmt: skip


def _median_s(fn, repeats):
    import numpy as np

    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


# ------------------------------------------------------------------------------ workers


def default_config(horizon: int, extra=()):
    """The main job's default config (conf/track.yaml with its default groups, composed with
    Hydra's compose API and typed as `config.TrackConfig`), with controller.horizon = N, the
    blind paper cases only and no LQR baseline; `extra`: more overrides."""
    from hydra import compose, initialize_config_dir

    from experiments import config  # registers the schema

    overrides = [
        f"controller.horizon={horizon}",
        "controller.baseline=false",
        "current=paper_pair",
        "current.modes=[blind]",
        *extra,
    ]
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base=None):
        cfg = config.to_object(compose(config_name="track", overrides=overrides))
    config.validate(cfg)
    return cfg


def _setup(horizon: int):
    """(cfg, nmpc, plant, ref, s0) of the paper's no-current case, as experiments/track.py
    builds them."""
    cfg = default_config(horizon)
    from experiments import builders, config

    case = {c.name: c for c in config.cases(cfg)}["no_current"]
    vehicle = builders.build_vehicle(cfg.vehicle)
    ref = builders.build_reference(cfg, vehicle, case)
    nmpc = builders.build_controllers(cfg, vehicle, case)["nmpc"]
    plant = builders.build_plant(cfg, vehicle, case)
    return cfg, nmpc, plant, ref, builders.build_initial_state(cfg, plant, ref)


def _cast(tree, dtype):
    """Floating leaves of a pytree to dtype (float32 runs: the config builders make float64
    arrays only when x64 is on; this makes sure)."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    def cast(leaf):
        if isinstance(leaf, (jax.Array, np.ndarray)) and jnp.issubdtype(leaf.dtype, jnp.floating):
            return jnp.asarray(leaf, dtype)
        if isinstance(leaf, float):
            return jnp.asarray(leaf, dtype)
        return leaf

    return jax.tree_util.tree_map(cast, tree)


def _paper_solve_problem(nmpc, ref, s0):
    """(x0, window) that the controller sees at k = 0 from the paper's initial state."""
    import jax.numpy as jnp

    from nmpc_jax.control.controller import measured_error_state
    from nmpc_jax.ocp.reference import horizon_window

    state = nmpc.init(ref, None)
    x0, _ = measured_error_state(nmpc.problem.integral, state, s0[:6], ref, jnp.asarray(0))
    window = horizon_window(ref, 0, nmpc.problem.horizon, nmpc.problem.sample_time, nmpc.frozen)
    return x0, window


def _options(solver: str, iterations_per_sample=None):
    """(the NMPC's solver, the options of a cold solve, the jitted cold solve) of `solver`, a
    name of `nj.SOLVERS` (the defaults: the paper's stop rule |ΔJ̄| < 1e-2), with
    `iterations_per_sample` its real-time iteration (`nj.build_solver`). "rti":
    `nj.RealTimeIteration` (no linearisation after its last step; its cold solves are those
    of its `real_time_options`, the same iterates); "gauss_newton" with iterations_per_sample:
    `GaussNewtonOptions.real_time(k)` through the Gauss–Newton loop, which linearises after
    its last step (what the real-time iteration is measured against)."""
    import jax

    import nmpc_jax as nj

    if solver == "gauss_newton" and iterations_per_sample is not None:
        nmpc_options = nj.GaussNewtonOptions.real_time(iterations_per_sample)
    else:
        nmpc_options = nj.build_solver(solver, iterations_per_sample)
    options = nmpc_options
    if isinstance(nmpc_options, nj.RealTimeIteration):
        options = nmpc_options.real_time_options()
    solve = nj.bfgs_solve if isinstance(options, nj.BFGSOptions) else nj.gauss_newton_solve
    return nmpc_options, options, jax.jit(lambda prob, U, x, w, o: solve(prob, U, x, w, o))


def _solver_label(solver: str, iterations_per_sample=None) -> str:
    if solver == "bfgs":
        return "bfgs" if iterations_per_sample is None else f"bfgs, {iterations_per_sample} it"
    if solver == "rti":
        return f"RealTimeIteration {iterations_per_sample or 1}"
    if iterations_per_sample is None:
        return "gauss-newton"
    return f"gauss-newton RTI {iterations_per_sample}"


def _jit_step(controller, plant, ref, s0, acting, key, steps: int, ts) -> dict:
    """The closed loop's step (measure, controller step, plant step) as one jitted call per
    sample from Python, timed call by call with its dispatch, over `steps` samples from s0
    (`acting`: the command acting during the first sample; ref: a reference or a path task):
    {"ms": stats, "ms_warm": stats without the first 10 samples, "iterations_mean"}."""
    import jax
    import numpy as np

    from nmpc_jax.sim.plant import measure, plant_step
    from nmpc_jax.sim.realtime import device_leaves

    treedef, leaves = device_leaves((controller, plant, ref))

    @jax.jit
    def step(leaves, carry, k):
        controller_, plant_, ref_ = jax.tree_util.tree_unflatten(treedef, leaves)
        s, ctrl, acting_, key_ = carry
        key_, sub = jax.random.split(key_)
        y = measure(plant_, s, sub)
        ctrl, o = controller_.step(ctrl, y, ref_, k)
        nxt = plant_step(plant_, s, acting_, ts)
        return (nxt.state, ctrl, o.command, key_), o.iterations

    carry = (s0, controller.init(ref, None), acting, key)
    ks = [jax.device_put(np.int32(k)) for k in range(steps)]
    jax.block_until_ready(step(leaves, carry, ks[0]))
    times, iters = [], []
    for k in range(steps):
        t0 = time.perf_counter()
        carry, n_it = step(leaves, carry, ks[k])
        jax.block_until_ready(carry)
        times.append(time.perf_counter() - t0)
        iters.append(n_it)
    return {"ms": _stats_ms(times), "iterations_mean": float(np.mean(np.asarray(iters))),
            "ms_warm": _stats_ms(times[10:])}  # fmt: skip


def worker_nmpc(horizon: int, steps: int | None, cold_repeats: int, keep_hessian=False,
                solver="bfgs", iterations_per_sample=None) -> dict:  # fmt: skip
    import dataclasses

    import jax
    import jax.numpy as jnp
    import numpy as np

    import nmpc_jax as nj
    from nmpc_jax.analysis.metrics import budget_hit_codes
    from nmpc_jax.sim.plant import measure, plant_step

    # float32: built in float64 (the Riccati terminal weight needs it), then every floating
    # leaf cast to float32; x64 stays on, and the dtype of the results is recorded as a check
    dtype = jnp.float32 if os.environ.get("BENCH_FLOAT32") == "1" else jnp.float64
    cfg, nmpc, plant, ref, s0 = _setup(horizon)
    nmpc, plant, ref, s0 = _cast((nmpc, plant, ref, s0), dtype)
    if keep_hessian:  # warm start the BFGS matrix too (controller.keep_hessian=true)
        nmpc = dataclasses.replace(nmpc, keep_hessian=True)
    options, solve_options, solve = _options(solver, iterations_per_sample)
    fixed = options.fixed_iterations  # whether MAX_ITERATIONS is a budget hit
    nmpc = dataclasses.replace(nmpc, options=_cast(options, dtype))
    solve_options = _cast(solve_options, dtype)
    available = ref.time.shape[0] - 1 - horizon
    steps = available if steps is None else min(steps, available)
    out = {"horizon": horizon, "dtype": jnp.dtype(dtype).name, "steps": steps,
           "keep_hessian": bool(keep_hessian), "solver": solver,
           "iterations_per_sample": iterations_per_sample,
           "solver_label": _solver_label(solver, iterations_per_sample)}  # fmt: skip
    key = jax.random.PRNGKey(cfg.seed)

    # the closed-loop scan: compile (1st − 2nd call) and mean per step
    from nmpc_jax.sim.closed_loop import closed_loop_unchecked

    loop = jax.jit(closed_loop_unchecked, static_argnames="steps")
    ts = jnp.asarray(cfg.sample_time, dtype)
    t0 = time.perf_counter()
    traj = jax.block_until_ready(loop(nmpc, plant, ref, s0, key, steps, ts))
    first = time.perf_counter() - t0
    runs = [_median_s(lambda: jax.block_until_ready(loop(nmpc, plant, ref, s0, key, steps, ts)),
                      1) for _ in range(3)]  # fmt: skip
    it = np.asarray(traj.iterations)
    out["result_dtype"] = str(traj.cost.dtype)
    out["scan"] = {
        "mean_ms": 1e3 * min(runs) / steps,
        "compile_s": first - min(runs),
        "iterations_mean": float(it.mean()),
        "evaluations_mean": float(np.asarray(traj.evaluations).mean()),
        "not_converged": int(np.sum(np.asarray(traj.result) != nj.Result.CONVERGED)),
    }

    # the same step, one jitted call per sample, timed call by call
    out["jit_step"] = _jit_step(nmpc, plant, ref, s0, ref.n[0], key, steps, ts)

    # the controller step alone through nj.HostController (controller and reference compiled
    # in, its state kept on the device), the plant and the sensors simulated outside the timer
    host = nj.HostController(nmpc, ref)
    sense = jax.jit(lambda s, key_: measure(plant, s, key_))
    advance = jax.jit(lambda s, acting: plant_step(plant, s, acting, ts).state)
    s, acting, key_ = s0, ref.n[0], key
    times, iters = [], []
    for k in range(steps):
        key_, sub = jax.random.split(key_)
        y = np.asarray(sense(s, sub))
        t0 = time.perf_counter()
        o = host(y, k)
        times.append(time.perf_counter() - t0)
        iters.append(o.iterations)
        s, acting = advance(s, acting), jnp.asarray(o.command)
    out["host_step"] = {"ms": _stats_ms(times), "iterations_mean": float(np.mean(iters))}

    # the wall-clock runner
    budget, chunk = cfg.controller.budget, cfg.controller.chunk
    nj.run_realtime(nmpc, plant, ref, s0, key, steps=2, budget=budget, chunk=chunk)
    t0 = time.perf_counter()
    rt = nj.run_realtime(nmpc, plant, ref, s0, key, steps=steps, budget=budget, chunk=chunk)
    total = time.perf_counter() - t0
    st = np.asarray(rt.solve_time)
    out["runner"] = {
        "ms": _stats_ms(st),
        "ms_warm": _stats_ms(st[10:]),
        "loop_ms_per_step": 1e3 * total / steps,
        "iterations_mean": float(np.asarray(rt.iterations).mean()),
        "budget_hits": int(np.sum(np.isin(np.asarray(rt.result), budget_hit_codes(fixed)))),
        "chunk": chunk,
    }

    # cold solves from U = 0 at the paper's initial state
    x0, window = _paper_solve_problem(nmpc, ref, s0)
    U0 = jnp.zeros((horizon, 2), dtype)
    t0 = time.perf_counter()
    solve.lower(nmpc.problem, U0, x0, window, solve_options).compile()
    out["solve_compile_s"] = time.perf_counter() - t0
    cold = {}
    for name, opts in (("paper", solve_options), ("tight", solve_options._replace(**TIGHT))):
        sol = jax.block_until_ready(solve(nmpc.problem, U0, x0, window, opts))
        t = _median_s(lambda o=opts: jax.block_until_ready(
            solve(nmpc.problem, U0, x0, window, o)), cold_repeats)  # fmt: skip
        cold[name] = {"ms": 1e3 * t, "iterations": int(sol.iterations),
                      "evaluations": int(sol.stats.evaluations), "cost": float(sol.cost),
                      "grad_inf": float(jnp.max(jnp.abs(sol.grad))),
                      "result": nj.result_name(sol.result)}  # fmt: skip
    out["cold"] = cold
    return out


def worker_gradients(horizons, repeats: int) -> dict:
    import jax
    import jax.numpy as jnp

    from nmpc_jax.ocp.adjoint import adjoint_unchecked
    from nmpc_jax.ocp.rollout import cost_unchecked

    rows = []
    for n in horizons:
        _, nmpc, _, ref, s0 = _setup(n)
        x0, window = _paper_solve_problem(nmpc, ref, s0)
        prob = nmpc.problem
        U = 0.1 * jnp.ones((n, 2))
        fns = {
            "adjoint": lambda p, U, x, w: adjoint_unchecked(p, U, x, w),
            "ad": lambda p, U, x, w: jax.value_and_grad(cost_unchecked, argnums=1)(p, U, x, w),
        }
        row = {"horizon": n}
        operands = (prob, U, x0, window)
        for name, fn in fns.items():
            call = jax.jit(fn)
            jax.block_until_ready(call(*operands))
            row[f"{name}_call_us"] = 1e6 * _median_s(
                lambda c=call, a=operands: jax.block_until_ready(c(*a)), repeats
            )

            def loop(p, U, x, w, fn=fn):
                def body(i, acc):
                    _, g = fn(p, U + 1e-30 * acc, x, w)
                    return acc + g

                return jax.lax.fori_loop(0, 100, body, jnp.zeros_like(U))

            lj = jax.jit(loop)
            jax.block_until_ready(lj(*operands))
            row[f"{name}_loop_us"] = 1e4 * _median_s(  # 100 evaluations per call, in µs
                lambda c=lj, a=operands: jax.block_until_ready(c(*a)), max(3, repeats // 20)
            )
        rows.append(row)
    return {"rows": rows}


GRID_RADIUS = 0.2  # m/s: the batched runs' currents fill the disc ‖ν_f‖ ≤ 0.2 m/s
SECOND_CALL_BELOW_S = 10.0  # a batch whose first call ran < 10 s is timed by a second call
COMPILE_EVENTS = (
    "/jax/core/compile/jaxpr_trace_duration",
    "/jax/core/compile/jaxpr_to_mlir_module_duration",
    "/jax/core/compile/backend_compile_duration",
)


class CompileClock:
    """Sums jax's compile-stage durations while `active`."""

    def __init__(self):
        import jax

        self.total, self.active = 0.0, False

        def listener(event, duration, **_):
            if self.active and event in COMPILE_EVENTS:
                self.total += duration

        jax.monitoring.register_event_duration_secs_listener(listener)

    def start(self):
        self.total, self.active = 0.0, True

    def stop(self) -> float:
        self.active = False
        return self.total


def current_grid(size: int):
    """(size, 3) plant currents filling the disc ‖ν_f‖ ≤ GRID_RADIUS evenly: a sunflower (Vogel)
    grid, point k at radius R √((k + ½)/B) and angle k × 137.5°; deterministic, nonzero."""
    import numpy as np

    k = np.arange(size)
    radius = GRID_RADIUS * np.sqrt((k + 0.5) / size)
    angle = k * math.pi * (3.0 - math.sqrt(5.0))
    return np.stack([radius * np.cos(angle), radius * np.sin(angle), np.zeros(size)], axis=1)


# mode: (vectorize, devices) of `batched_closed_loop`. vmap: one vmap over the batch; map: each
# run at its own pace (`lax.map`); groups64: vmapped groups of 64 runs one after another (a
# vmapped group that fits the caches); "… devices": the batch sharded over every device
# (run with XLA_FLAGS=--xla_force_host_platform_device_count=2: one device per core).
BATCH_MODES = {"vmap": (None, None), "map": (1, None), "groups64": (64, None),
               "groups64, devices": (64, "all"), "map, devices": (1, "all")}  # fmt: skip
HOST_DEVICES = "--xla_force_host_platform_device_count=2"


def bench_batch(clock, nmpc, vehicle, ref, s0, size: int, steps: int, mode: str) -> dict:
    """Step-solves per second of `batched_closed_loop` for B = size runs (currents on the grid,
    start on the reference), in a `mode` of BATCH_MODES. The run time is a second call's when
    the first call's run part took < SECOND_CALL_BELOW_S, else the first call's wall time less
    its compile time."""
    import jax.numpy as jnp
    import numpy as np

    import nmpc_jax as nj

    plants = nj.stack_pytrees(
        [nj.Plant(vehicle, current=jnp.asarray(c)) for c in current_grid(size)]
    )
    s0b = jnp.broadcast_to(s0, (size, s0.shape[0]))
    vectorize, devices = BATCH_MODES[mode]

    def call():
        return nj.batched_closed_loop(nmpc, plants, ref, s0b, steps=steps, vectorize=vectorize,
                                      devices=devices)  # fmt: skip

    clock.start()
    t0 = time.perf_counter()
    traj = call()
    first = time.perf_counter() - t0
    compile_s = clock.stop()
    run_s, timed = first - compile_s, "1st − compile"
    if run_s < SECOND_CALL_BELOW_S:
        t0 = time.perf_counter()
        traj = call()
        run_s, timed = time.perf_counter() - t0, "2nd"
    it = np.asarray(traj.iterations)
    return {
        "batch": size,
        "steps": steps,
        "mode": mode,
        "first_call_s": first,
        "compile_s": compile_s,
        "run_s": run_s,
        "timed": timed,
        "step_solves_per_s": size * steps / run_s,
        "ms_per_step_solve": 1e3 * run_s / (size * steps),
        "iterations_mean": float(it.mean()),
        "iterations_batch_max_mean": float(it.max(axis=0).mean()),
        "not_converged": int(np.sum(np.asarray(traj.result) != nj.Result.CONVERGED)),
    }


def worker_batched(batches, steps: int, solvers=("bfgs",), modes=("vmap", "map")) -> dict:
    import jax

    import nmpc_jax as nj

    jax.config.update("jax_enable_x64", True)
    clock = CompileClock()
    vehicle = nj.delfimx()
    sections = nj.paper_sections()
    ref = nj.piecewise_reference(vehicle, sections, 0.2, horizon=30)
    prob = nj.TrackingProblem(vehicle=vehicle, horizon=30, sample_time=0.2)
    s0 = nj.plant_initial_state(nj.Plant(vehicle), ref.eta[0], ref.nu[0], ref.n[0])
    rows = []
    for solver in solvers:
        options, _, _ = _options(solver)
        nmpc = nj.NMPC(prob, options, integral_limit=10.0, integral_gate=2.0)
        for mode in modes:
            for size in batches:
                row = bench_batch(clock, nmpc, vehicle, ref, s0, size, steps, mode)
                row["solver"] = _solver_label(solver)
                row["devices"] = len(jax.devices()) if BATCH_MODES[mode][1] else 1
                rows.append(row)
                print(f"batched {solver} {mode} B={size}: {row['step_solves_per_s']:.0f}/s",
                      file=sys.stderr)  # fmt: skip
    return {"rows": rows, "steps": steps}


def _shift(U_prev, n_prev, n_next):
    """The warm start of every solver: the previous solution in absolute commands shifted by
    one stage (last repeated) and re-referenced to the new window's trims (NMPC._warm_start;
    U: (N, n_u), the trims n: (N + 1, 2) of the craft's inputs, a path problem's a_s column
    has no trim)."""
    import numpy as np

    U_prev = np.asarray(U_prev)
    extra = ((0, 0), (0, U_prev.shape[1] - 2))
    trims_prev, trims_next = (np.pad(np.asarray(n)[1:], extra) for n in (n_prev, n_next))
    commands = U_prev + trims_prev
    shifted = np.concatenate([commands[1:], commands[-1:]])
    return shifted - trims_next


def _problem_sequence(controller, plant_, ref_, s0_, acting, key, steps_, ts):
    """(x0_k: (K, n_x), window_k stacked: (K, N + 1, …)) of the closed loop's K problems from
    s0 (the controller's prepare, iterate and finish at every sample; ref_: a reference or a
    path task; `acting`: the command acting during the first sample). Jit it with
    static_argnames="steps_"."""
    import jax
    import jax.numpy as jnp

    from nmpc_jax.sim.plant import measure, plant_step

    ctrl0 = controller.init(ref_, None)

    def body(carry, k):
        s, ctrl, acting_, key_ = carry
        key_, sub = jax.random.split(key_)
        y = measure(plant_, s, sub)
        prepared = controller.prepare(ctrl, y, ref_, k)
        ctrl, o = controller.finish(ctrl, controller.iterate(prepared))
        nxt = plant_step(plant_, s, acting_, ts)
        return (nxt.state, ctrl, o.command, key_), prepared.args[1:]

    return jax.lax.scan(body, (s0_, ctrl0, acting, key), jnp.arange(steps_))[1]


def _race(solvers: dict, U0, x0s, windows, trims, cold_repeats: int, reference: str):
    """(cold, sequence) of each solver fn(U, x0, window) → (U, cost, iterations): a cold solve
    from U0 at the first problem (median of cold_repeats after one call that compiles or
    builds), then the K problems (x0s[k], windows[k]) in turn, each solver warm started from
    its own shifted solution (`_shift`, trims[k]: window k's n: (N + 1, 2)); the solvers take
    turns at every step, so that a change of machine load hits them alike. gap = (J − J_ref)
    / |J_ref| per step against the solver named `reference`."""
    import numpy as np

    cold = {}
    for name, fn in solvers.items():
        fn(U0, x0s[0], windows[0])  # compile / build
        t = _median_s(lambda fn=fn: fn(U0, x0s[0], windows[0]), cold_repeats)
        _, f, it = fn(U0, x0s[0], windows[0])
        cold[name] = {"ms": 1e3 * t, "cost": f, "iterations": it}
    seq = {name: {"times": [], "costs": [], "iterations": []} for name in solvers}
    current = dict.fromkeys(solvers, U0)
    for k in range(len(windows)):
        for name, fn in solvers.items():
            U = current[name]
            if k > 0:
                U = _shift(U, trims[k - 1], trims[k])
            t0 = time.perf_counter()
            U, f, it = fn(U, x0s[k], windows[k])
            seq[name]["times"].append(time.perf_counter() - t0)
            seq[name]["costs"].append(f)
            seq[name]["iterations"].append(it)
            current[name] = U
    ref_cost = np.asarray(seq[reference]["costs"])
    ref_cold = cold[reference]["cost"]
    for c in cold.values():
        c["gap"] = (c["cost"] - ref_cold) / abs(ref_cold)
    summary = {}
    for name, r in seq.items():
        gap = (np.asarray(r["costs"]) - ref_cost) / np.abs(ref_cost)
        summary[name] = {
            "ms": _stats_ms(r["times"]),
            "ms_warm": _stats_ms(r["times"][10:]),
            "iterations_mean": float(np.mean(r["iterations"])),
            "gap_median": float(np.median(gap)),
            "gap_max": float(gap.max()),
            "within_0p1pct": float(np.mean(gap <= 1e-3)),
            "cost_median": float(np.median(r["costs"])),
            "gaps": gap.tolist(),
        }
    return cold, summary


def _jax_runner(prob, solve, opts):
    """fn(U, x0, window) → (U, cost, iterations) of the jitted solve(prob, U, x0, window,
    opts), the problem and options as device arrays (not Python floats converted at every
    call), the results fetched in one transfer."""
    import jax
    import jax.numpy as jnp

    opts = jax.tree_util.tree_map(jax.device_put, opts)

    def fn(U, x, w):
        sol = solve(prob, jnp.asarray(U), jnp.asarray(x), w, opts)
        U, f, it = jax.device_get((sol.x, sol.cost, sol.iterations))
        return U, float(f), int(it)

    return fn


def _path_setup(horizon: int):
    """(cfg, path NMPC, plant, task, s0) of `task=path_following` on the paper path without
    current, as experiments/track.py's `simulate_path` builds them (the paper's initial
    state, the path NMPC's default weights and the paper's stop rule)."""
    import jax.numpy as jnp

    import nmpc_jax as nj

    cfg = default_config(horizon, ["task=path_following"])
    from experiments import builders, config

    case = {c.name: c for c in config.cases(cfg)}["no_current"]
    vehicle = builders.build_vehicle(cfg.vehicle)
    task = builders.build_path_task(cfg, vehicle, case)
    nmpc = builders.build_path_controllers(cfg, vehicle, case)["nmpc"]
    plant = builders.build_plant(cfg, vehicle, case)
    init = cfg.scenario.initial
    s0 = nj.plant_initial_state(plant, jnp.asarray(init.eta), jnp.asarray(init.nu),
                                task.start_input)  # fmt: skip
    return cfg, nmpc, plant, task, s0


def _scan_ms(controller, plant, ref, s0, key, steps: int, ts) -> dict:
    """The whole closed loop as one jitted `closed_loop` scan: compile (first call − second)
    and the fastest of three runs per step [ms]."""
    import jax

    from nmpc_jax.sim.closed_loop import closed_loop_unchecked

    loop = jax.jit(closed_loop_unchecked, static_argnames="steps")
    t0 = time.perf_counter()
    jax.block_until_ready(loop(controller, plant, ref, s0, key, steps, ts))
    first = time.perf_counter() - t0
    best = min(_median_s(lambda: jax.block_until_ready(
        loop(controller, plant, ref, s0, key, steps, ts)), 1) for _ in range(3))  # fmt: skip
    return {"mean_ms": 1e3 * best / steps, "compile_s": first - best}


def worker_path(horizon: int, steps: int, cold_repeats: int, loop_steps: int | None) -> dict:
    """The path-following horizon problem against CasADi + IPOPT on the paper path, and the
    path NMPC's closed-loop step against the tracking NMPC's (docs/benchmarks.md)."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    import nmpc_jax as nj
    from benchmarks.peers.casadi_problem import IpoptSolver

    cfg, nmpc, plant, task, s0 = _path_setup(horizon)
    prob = nmpc.problem
    ts = cfg.sample_time
    key = jax.random.PRNGKey(cfg.seed)
    out = {"horizon": horizon, "steps": steps}

    # the sequence of problems of the path NMPC's closed loop (paper's stop rule)
    record = jax.jit(_problem_sequence, static_argnames="steps_")
    x0s, stacked = record(nmpc, plant, task, s0, task.start_input, key, steps, ts)
    x0s = np.asarray(x0s)
    wnp = [nj.PathStages(*(np.asarray(a[k]) for a in stacked)) for k in range(steps)]
    windows = [jax.tree_util.tree_map(jnp.asarray, w) for w in wnp]
    out["progress"] = [float(w.progress[0]) for w in wnp]  # the target's s at each problem

    ipopt = IpoptSolver(prob)
    statuses = []

    def run_ipopt(U, x, w):
        U, f, it, status = ipopt.solve(U, x, *(np.asarray(a) for a in w))
        statuses.append(status)
        return U, f, it

    device_prob = jax.tree_util.tree_map(jax.device_put, prob)
    solve_bfgs = jax.jit(lambda p, U, x, w, o: nj.bfgs_solve(p, U, x, w, o))
    _, _, solve_gn = _options("gauss_newton")
    paper, gn = nmpc.options, nj.GaussNewtonOptions()

    def compiled_in(solve, opts):
        # the problem and the options constants of the program: only U, x0 and the window
        # cross at a call (`nj.HostSolver` takes tracking problems only)
        inner = jax.jit(lambda U, x, w: solve(prob, U, x, w, opts))
        return _jax_runner(None, lambda _, U, x, w, o: inner(U, x, w), None)

    solvers = {
        "bfgs (paper rule)": _jax_runner(device_prob, solve_bfgs, paper),
        "bfgs (tight)": _jax_runner(device_prob, solve_bfgs, paper._replace(**TIGHT)),
        "gauss-newton (paper rule)": _jax_runner(device_prob, solve_gn, gn),
        "gauss-newton (tight)": _jax_runner(device_prob, solve_gn, gn._replace(**TIGHT)),
        "bfgs (paper rule), compiled in": compiled_in(nj.bfgs_solve, paper),
        "gauss-newton (paper rule), compiled in": compiled_in(nj.gauss_newton_solve, gn),
        "casadi+ipopt": run_ipopt,
    }
    U0 = np.zeros((horizon, prob.input_dim))
    trims = [w.n for w in wnp]
    out["cold"], out["sequence"] = _race(solvers, U0, x0s, windows, trims, cold_repeats,
                                         "casadi+ipopt")  # fmt: skip
    names, counts = np.unique(statuses, return_counts=True)
    out["ipopt_status"] = {str(n): int(c) for n, c in zip(names, counts)}

    # the warm closed-loop step: the path NMPC against the tracking NMPC (the same solver,
    # horizon, plant and initial state), over the same number of samples
    _, tracking, plant_t, ref, s0_t = _setup(horizon)
    available = min(ref.time.shape[0] - 1 - horizon, task.time.shape[0] - 1)
    n_loop = available if loop_steps is None else min(loop_steps, available)
    out["loop_steps"] = n_loop
    out["closed_loop"] = {
        "tracking": _jit_step(tracking, plant_t, ref, s0_t, ref.n[0], key, n_loop, ts)
        | {"scan": _scan_ms(tracking, plant_t, ref, s0_t, key, n_loop, ts)},
        "path": _jit_step(nmpc, plant, task, s0, task.start_input, key, n_loop, ts)
        | {"scan": _scan_ms(nmpc, plant, task, s0, key, n_loop, ts)},
    }
    return out


def worker_peers(horizon: int, steps: int, cold_repeats: int) -> dict:
    import jax
    import jax.numpy as jnp
    import numpy as np

    import nmpc_jax as nj
    from benchmarks.peers.casadi_problem import IpoptSolver
    from benchmarks.peers.jax_peers import optax_lbfgs, scipy_bfgs
    from nmpc_jax.ocp.reference import horizon_window

    cfg, nmpc, plant, ref, s0 = _setup(horizon)
    prob = nmpc.problem
    out = {"horizon": horizon, "steps": steps}

    # the sequence of problems of our closed loop (paper's stop rule): x0_k and window_k
    record = jax.jit(_problem_sequence, static_argnames="steps_")
    x0s = np.asarray(record(nmpc, plant, ref, s0, ref.n[0], jax.random.PRNGKey(cfg.seed), steps,
                            cfg.sample_time)[0])  # fmt: skip
    windows = [horizon_window(ref, k, horizon, prob.sample_time, False) for k in range(steps)]
    windows = [jax.tree_util.tree_map(jnp.asarray, w) for w in windows]
    wnp = [(np.asarray(w.nu), np.asarray(w.n), np.asarray(w.psi)) for w in windows]

    ipopt = IpoptSolver(prob)
    # every JAX solver gets the problem as device arrays (not Python floats converted at every
    # call) and fetches its results in one transfer: the harness should not time dispatch
    prob = jax.tree_util.tree_map(jax.device_put, prob)
    solve = jax.jit(lambda p, U, x, w, o: nj.bfgs_solve(p, U, x, w, o))
    paper, tight = nmpc.options, nmpc.options._replace(**TIGHT)
    U0 = np.zeros((horizon, 2))

    _, _, solve_gn = _options("gauss_newton")

    def run_ours(opts, solve=solve):
        return _jax_runner(prob, solve, opts)

    def run_ipopt(U, x, w):
        U, f, it, _ = ipopt.solve(U, x, *(np.asarray(a) for a in w))
        return U, f, it

    def run_scipy(U, x, w):
        U, f, it, _ = scipy_bfgs(prob, jnp.asarray(U), jnp.asarray(x), w)
        return U, f, it

    def run_optax(gtol):
        def fn(U, x, w):
            U, f, it = optax_lbfgs(prob, jnp.asarray(U), jnp.asarray(x), w, gtol, 1000)
            U, f, it = jax.device_get((U, f, it))
            return U, float(f), int(it)

        return fn

    windows_np = {id(w): nj.StageReference(*a) for w, a in zip(windows, wnp)}

    def run_host(solver):
        # nj.HostSolver: the problem and options compiled in, NumPy in, one array back
        host = nj.HostSolver(nmpc.problem, solver).compile()

        def fn(U, x, w):
            sol = host(U, x, windows_np[id(w)])
            return sol.U, sol.cost, sol.iterations

        return fn

    solvers = {
        "ours (paper rule)": run_ours(paper),
        "ours (cost_tol 1e-4)": run_ours(paper._replace(cost_tol=1e-4)),
        "ours (tight)": run_ours(tight),
        "gauss-newton (paper rule)": run_ours(nj.GaussNewtonOptions(), solve_gn),
        "gauss-newton (tight)": run_ours(nj.GaussNewtonOptions(**TIGHT), solve_gn),
        "gauss-newton RTI 1": run_ours(nj.GaussNewtonOptions.real_time(1), solve_gn),
        "ours (paper rule), host": run_host(paper),
        "gauss-newton (paper rule), host": run_host(nj.GaussNewtonOptions()),
        "RealTimeIteration 1, host": run_host(nj.RealTimeIteration(nj.GaussNewtonOptions(), 1)),
        "casadi+ipopt": run_ipopt,
        "scipy bfgs": run_scipy,
        "optax lbfgs": run_optax(1e-5),
    }
    # cold: from U = 0 at the paper's initial state (the first problem of the sequence); then
    # the closed loop's sequence, warm started from each solver's own shifted solution
    trims = [n for _, n, _ in wnp]
    out["cold"], out["sequence"] = _race(solvers, U0, x0s, windows, trims, cold_repeats,
                                         "casadi+ipopt")  # fmt: skip
    return out


def _per_iteration_s(body, carry, length, repeats=7):
    """Seconds per iteration of `carry = body(carry, k)` inside one jitted `lax.scan` of
    `length` iterations (the carry chains the iterations, so nothing is hoisted); median of
    `repeats` runs after a compile."""
    import jax
    import jax.numpy as jnp

    def loop(c):
        return jax.lax.scan(lambda c, k: (body(c, k), None), c, jnp.arange(length))[0]

    f = jax.jit(loop)
    jax.block_until_ready(f(carry))
    return _median_s(lambda: jax.block_until_ready(f(carry)), repeats) / length


def worker_kernels(horizon: int, length: int, batches) -> dict:
    """Where a real-time-iteration step's time goes on a CPU, and what batching buys.

    pieces: one call of each building block of a step at N = `horizon` (the paper's
    no-current window), inside a jitted scan, µs. products: one (10, 10) @ (10, 10) product
    per lane, ns: one problem (the fused broadcast-and-sum of `nmpc_jax.solvers.riccati`, and a
    `dot`), and B lanes (batched `dot` with the batch leading, as `vmap` makes it, and a
    batch-minor layout (10, 10, B) by `einsum`), each inside a scan over 30 stages."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    import nmpc_jax as nj
    from nmpc_jax.ocp.adjoint import adjoint_unchecked
    from nmpc_jax.ocp.linearisation import tracking_model
    from nmpc_jax.ocp.rollout import cost_unchecked
    from nmpc_jax.ocp.stage_model import fused_matmul
    from nmpc_jax.sim.plant import measure, plant_step
    from nmpc_jax.solvers.riccati import riccati_direction

    cfg, nmpc, plant, ref, s0 = _setup(horizon)
    prob, n, ts = nmpc.problem, horizon, cfg.sample_time
    window = nj.horizon_window(ref, 10, n, prob.sample_time, False)
    U = jnp.zeros((n, 2)) + 0.5
    x0 = jnp.zeros(prob.state_dim).at[3].set(0.5)
    _, _, model = tracking_model(prob, U, x0, window)
    rti = nj.RealTimeIteration(nj.GaussNewtonOptions(), 1)
    args = (prob, x0, window)
    eps = 1e-12
    key = jax.random.PRNGKey(0)
    command = ref.n[0]

    def rti_solve(c, k):
        st = rti.init(None, U + eps * c, args)
        return c + rti.solution(rti.run(None, st, args)).cost * eps

    def perturbed(c):
        return jax.tree_util.tree_map(lambda a: a + eps * c, model)

    def noise(k):
        return jax.tree_util.tree_leaves(measure(plant, s0, jax.random.fold_in(key, k)))[0]

    def window_sum(w):  # every entry of a window, so that none of it is left uncomputed
        return jnp.sum(w.nu) + jnp.sum(w.n) + jnp.sum(w.psi)

    def window_at(k):
        return window_sum(nj.horizon_window(ref, k, n, ts, False))

    bodies = {
        "horizon window": lambda c, k: c + eps * window_at(k),
        "linearisation (tracking_model)": lambda c, k: c
        + eps * tracking_model(prob, U + eps * c, x0, window)[0],
        "Riccati direction": lambda c, k: c + eps * riccati_direction(perturbed(c))[0, 0],
        "cost rollout (line-search trial)": lambda c, k: c
        + eps * cost_unchecked(prob, U + eps * c, x0, window),
        "adjoint cost + gradient": lambda c, k: c
        + eps * adjoint_unchecked(prob, U + eps * c, x0, window)[0],
        "plant step": lambda s, k: plant_step(plant, s, command, ts).state,
        "measurement": lambda c, k: c + eps * noise(k).sum(),
        "RealTimeIteration(1) solve": rti_solve,
    }  # fmt: skip
    # the estimated controller's extra work: the EKF and the window re-trimmed online
    ekf = nj.CurrentEKF(vehicle=prob.vehicle, sample_time=ts)
    y0 = jnp.asarray([0.0, -1.0, -0.7, 0.6, 0.0, 0.0])

    def ekf_step(state, k):
        posterior, _ = ekf.update(state, y0 + 1e-3 * jnp.sin(k))
        return ekf.predict(posterior, command)

    current = jnp.asarray([0.3, -0.2, 0.0])

    def aware_window(c, k):
        aware, _ = nj.current_aware_reference(prob.vehicle, ref, k, n, current + eps * c)
        return c + eps * window_sum(nj.horizon_window(aware, k, n, ts, False))

    bodies["EKF update + predict"] = ekf_step
    bodies["current-aware window (N + 1 trims)"] = aware_window
    start = {"plant step": s0, "EKF update + predict": ekf.init(y0)}
    pieces = {name: 1e6 * _per_iteration_s(b, start.get(name, 0.0), length)
              for name, b in bodies.items()}  # fmt: skip

    rng = np.random.default_rng(0)
    stages = 30

    def chain(op, A):
        return lambda P, k: jax.lax.scan(lambda P, a: (op(a, P) * 0.5 + 0.1, None), P, A)[0]

    products = {}
    A1 = jnp.asarray(rng.random((stages, 10, 10)) * 0.1)
    for name, op in (
        ("one problem, fused (fused_matmul)", fused_matmul),
        ("one problem, dot", jnp.matmul),
    ):
        t = _per_iteration_s(chain(op, A1), jnp.eye(10), max(1, length // 10))
        products[name] = 1e9 * t / stages
    for b in batches:
        major = jnp.asarray(rng.random((stages, b, 10, 10)) * 0.1)
        minor = jnp.asarray(rng.random((stages, 10, 10, b)) * 0.1)
        einsum = lambda X, Y: jnp.einsum("ikb,kjb->ijb", X, Y)  # noqa: E731
        reps = max(1, length // (10 * b) + 2)
        t = _per_iteration_s(chain(jnp.matmul, major), jnp.ones((b, 10, 10)), reps)
        products[f"B = {b}, batched dot (batch leading)"] = 1e9 * t / stages / b
        t = _per_iteration_s(chain(einsum, minor), jnp.ones((10, 10, b)), reps)
        products[f"B = {b}, batch-minor einsum"] = 1e9 * t / stages / b
    return {"horizon": horizon, "pieces_us": pieces, "products_ns": products}


WORKERS = {"nmpc": worker_nmpc, "gradients": worker_gradients, "batched": worker_batched,
           "peers": worker_peers, "path": worker_path, "kernels": worker_kernels}  # fmt: skip


def run_worker(name: str, kwargs: dict, out_file: str) -> None:
    import jax

    jax.config.update("jax_enable_x64", True)
    load0 = os.getloadavg()[0]
    t0 = time.perf_counter()
    result = WORKERS[name](**kwargs)
    result["worker"] = {"name": name, "kwargs": kwargs, "wall_s": time.perf_counter() - t0,
                        "loadavg_start": load0, "loadavg_end": os.getloadavg()[0],
                        "XLA_FLAGS": os.environ.get("XLA_FLAGS", ""),
                        "affinity": len(os.sched_getaffinity(0)),
                        "x64": bool(jax.config.jax_enable_x64)}  # fmt: skip
    pathlib.Path(out_file).write_text(json.dumps(result))


# ------------------------------------------------------------------------------- parent


def spawn(name, kwargs, env_extra=None, prefix=(), label=""):
    """Run one worker in a fresh process; returns its result dict (or {"error": …})."""
    env = dict(os.environ)
    env.update(env_extra or {})
    with tempfile.NamedTemporaryFile(suffix=".json", delete=False) as f:
        path = f.name
    cmd = [*prefix, sys.executable, __file__, "--worker", name, "--kwargs", json.dumps(kwargs),
           "--result", path]  # fmt: skip
    t0 = time.perf_counter()
    print(f"[{time.strftime('%H:%M:%S')}] {label or name} ...", flush=True)
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True)
    if proc.returncode != 0:
        print(proc.stderr[-3000:], file=sys.stderr)
        return {"error": proc.stderr[-3000:], "label": label}
    result = json.loads(pathlib.Path(path).read_text())
    os.unlink(path)
    result["label"] = label or name
    print(f"    done in {time.perf_counter() - t0:.0f} s", flush=True)
    return result


def plan(quick: bool, only):
    steps = 300 if quick else None
    jobs = []
    if "nmpc" in only:
        for dtype in ("float64", "float32"):
            env = {"BENCH_FLOAT32": "1"} if dtype == "float32" else {}
            for n in (30,) if quick else (30, 50):
                jobs.append(("nmpc", {"horizon": n, "steps": steps, "cold_repeats": 20}, env, (),
                             f"nmpc N={n} {dtype}"))  # fmt: skip
        kw = {"horizon": 30, "steps": steps, "cold_repeats": 20, "keep_hessian": True}
        jobs.append(("nmpc", kw, {}, (), "nmpc N=30 float64 keep_hessian"))
        for solver, k in (("gauss_newton", None), ("gauss_newton", 1), ("rti", 1)):
            kw = {"horizon": 30, "steps": steps, "cold_repeats": 20, "solver": solver,
                  "iterations_per_sample": k}  # fmt: skip
            jobs.append(("nmpc", kw, {}, (), f"nmpc N=30 float64 {_solver_label(solver, k)}"))
    if "threads" in only:
        kw = {"horizon": 30, "steps": 300 if quick else 800, "cold_repeats": 20}
        jobs.append(("nmpc", kw, {}, (), "threads: as is"))
        if shutil.which("taskset"):
            jobs.append(("nmpc", kw, {}, ("taskset", "-c", "0"), "threads: taskset -c 0"))
        flags = (os.environ.get("XLA_FLAGS", "") + " " + XLA_SINGLE).strip()
        jobs.append(("nmpc", kw, {"XLA_FLAGS": flags}, (), "threads: single-thread XLA"))
        # the real-time iteration pinned too: its in-scan step is the benchmark's ≤ 0.1 ms figure
        kw = {**kw, "solver": "rti", "iterations_per_sample": 1}
        if shutil.which("taskset"):
            jobs.append(("nmpc", kw, {}, ("taskset", "-c", "0"), "threads: taskset -c 0"))
    if "gradients" in only:
        hs = [30, 100] if quick else [30, 50, 100, 200]
        jobs.append(("gradients", {"horizons": hs, "repeats": 200}, {}, (), "gradients"))
    if "batched" in only:
        b = [1, 64, 256] if quick else [1, 64, 1024]
        steps_b = 20 if quick else 40
        kw = {"batches": b, "steps": steps_b, "solvers": ["bfgs", "gauss_newton", "rti"]}
        jobs.append(("batched", kw, {}, (), "batched"))
        kw = {"batches": b[1:], "steps": steps_b, "solvers": ["bfgs", "rti"],
              "modes": ["groups64, devices", "map, devices"]}  # fmt: skip
        flags = (os.environ.get("XLA_FLAGS", "") + " " + HOST_DEVICES).strip()
        jobs.append(("batched", kw, {"XLA_FLAGS": flags}, (), "batched: 2 host devices"))
    if "peers" in only:
        kw = {"horizon": 30, "steps": 60 if quick else 300, "cold_repeats": 5 if quick else 10}
        jobs.append(("peers", kw, {}, (), "peers"))
        if shutil.which("taskset"):  # every solver on one core, as a real-time process runs
            jobs.append(("peers", kw, {}, ("taskset", "-c", "0"), "peers: taskset -c 0"))
    if "path" in only:
        # 600 samples: the target passes both joins of the paper path (s = 72, 117 m)
        kw = {"horizon": 30, "steps": 60 if quick else 600, "cold_repeats": 5 if quick else 10,
              "loop_steps": 300 if quick else None}  # fmt: skip
        jobs.append(("path", kw, {}, (), "path"))
        if shutil.which("taskset"):
            jobs.append(("path", kw, {}, ("taskset", "-c", "0"), "path: taskset -c 0"))
    if "kernels" in only:
        kw = {"horizon": 30, "length": 200 if quick else 1000, "batches": [64, 1024]}
        prefix = ("taskset", "-c", "0") if shutil.which("taskset") else ()
        jobs.append(("kernels", kw, {}, prefix, "kernels: taskset -c 0" if prefix else "kernels"))
    return jobs


def _f(v, spec=".3f"):
    return "—" if v is None else format(v, spec)


def _path_report(r: dict) -> list[str]:
    """The tables of one `path` worker."""
    ip = r["sequence"]["casadi+ipopt"]["ms"]["median"]
    ipc = r["cold"]["casadi+ipopt"]["ms"]
    pinned = r["label"].partition(": ")[2]
    progress = r["progress"]
    status = ", ".join(f"{n} {c}" for n, c in r["ipopt_status"].items())
    lines = ["", f"### The path-following problem against CasADi + IPOPT (N = {r['horizon']}, "
             f"float64{', ' + pinned if pinned else ''})", "",
             f"Closed-loop sequence: the {r['steps']} problems (x0_k, window_k) of the path "
             f"NMPC's closed loop on the paper path from the paper's initial state (the target "
             f"from s = {progress[0]:.1f} to {progress[-1]:.1f} m), each solver warm started "
             "from its own shifted solution; gap = (J − J_IPOPT) / |J_IPOPT|; cold: from "
             f"U = 0 at the first problem. IPOPT's returns (warm and cold calls): {status}.", "",
             "| solver | warm median [ms] | p95 | IPOPT / this (median) | iter/step | gap median "
             "| gap max | steps within 0.1 % | cold [ms] | cold gap | IPOPT / this (cold) |",
             "|" + "---|" * 11]  # fmt: skip
    for name, s in r["sequence"].items():
        c = r["cold"][name]
        lines.append(
            f"| {name} | {s['ms']['median']:.3f} | {s['ms']['p95']:.3f} | "
            f"{ip / s['ms']['median']:.1f} | {s['iterations_mean']:.1f} | "
            f"{s['gap_median']:.1e} | {s['gap_max']:.1e} | {100 * s['within_0p1pct']:.1f} % | "
            f"{c['ms']:.2f} | {c['gap']:.1e} | {ipc / c['ms']:.1f} |"
        )
    loop = r["closed_loop"]
    base = loop["tracking"]
    lines += ["", f"Warm closed-loop step, ms: the path NMPC against the tracking NMPC (BFGS, "
              f"paper's rule, N = {r['horizon']}, the paper's initial state, {r['loop_steps']} "
              "samples each; jit step: one jitted call a sample from Python; scan: one "
              "`closed_loop` scan per sample)", "",
              "| controller | jit step median | p95 | p99 | scan mean | iter/step | "
              "median / tracking's | scan / tracking's |", "|" + "---|" * 8]  # fmt: skip
    for name, c in loop.items():
        lines.append(
            f"| {name} | {c['ms']['median']:.3f} | {c['ms']['p95']:.3f} | {c['ms']['p99']:.3f} "
            f"| {c['scan']['mean_ms']:.3f} | {c['iterations_mean']:.2f} | "
            f"{c['ms']['median'] / base['ms']['median']:.2f} | "
            f"{c['scan']['mean_ms'] / base['scan']['mean_ms']:.2f} |"
        )
    return lines


def report(results: dict) -> str:
    lines = []

    def by(name):
        return [r for r in results["workers"]
                if r.get("worker", {}).get("name") == name and "error" not in r]  # fmt: skip

    nm = [r for r in by("nmpc") if not r["label"].startswith("threads")]
    if nm:
        lines += ["### Warm closed-loop step (paper's stop rule), ms", "",
                  "| N | solver | dtype | jit step median | p90 | p99 | max | scan mean | runner "
                  "median | p90 | p99 | max | iter/step |", "|" + "---|" * 13]  # fmt: skip
        for r in nm:
            j, s, w = r["jit_step"]["ms"], r["scan"], r["runner"]["ms"]
            lines.append(
                f"| {r['horizon']}{' (keep_hessian)' if r.get('keep_hessian') else ''} | "
                f"{r.get('solver_label', 'bfgs')} | "
                f"{r['dtype']} | {j['median']:.3f} | {j['p90']:.3f} | "
                f"{j['p99']:.3f} | {j['max']:.3f} | {s['mean_ms']:.3f} | {w['median']:.3f} | "
                f"{w['p90']:.3f} | {w['p99']:.3f} | {w['max']:.3f} | {s['iterations_mean']:.2f} |"
            )
        lines += ["", "### Cold solve from U = 0 (paper's initial state) and compile times", "",
                  "| N | solver | dtype | tolerance | ms | iterations | evaluations | cost | ‖g‖∞ "
                  "| result | compile: solve [s] | compile: closed loop [s] |",
                  "|" + "---|" * 12]  # fmt: skip
        for r in nm:
            if r.get("keep_hessian"):  # a cold solve has no inverse Hessian to keep: a repeat
                continue
            for tol, c in r["cold"].items():
                lines.append(
                    f"| {r['horizon']} | {r.get('solver_label', 'bfgs')} | {r['dtype']} | {tol} "
                    f"| {c['ms']:.3f} | {c['iterations']} "
                    f"| {c['evaluations']} | {c['cost']:.6g} | {c['grad_inf']:.2g} | "
                    f"{c['result']} | {r['solve_compile_s']:.2f} | {r['scan']['compile_s']:.2f} |"
                )
    th = [r for r in by("nmpc") if r["label"].startswith("threads")]
    if th:
        lines += ["", "### Thread setting (N = 30, float64), ms", "",
                  "| setting | solver | jit step median | host step median | host p99 | scan mean "
                  "| runner median | runner p99 | cold (paper) | load start→end |",
                  "|" + "---|" * 10]  # fmt: skip
        for r in th:
            w, h = r["worker"], r["host_step"]["ms"]
            lines.append(
                f"| {r['label'].split(': ')[1]} | {r.get('solver_label', 'bfgs')} | "
                f"{r['jit_step']['ms']['median']:.3f} | {h['median']:.3f} | {h['p99']:.3f} | "
                f"{r['scan']['mean_ms']:.3f} | {r['runner']['ms']['median']:.3f} | "
                f"{r['runner']['ms']['p99']:.3f} | {r['cold']['paper']['ms']:.3f} | "
                f"{w['loadavg_start']:.1f}→{w['loadavg_end']:.1f} |"
            )
    for r in by("gradients"):
        lines += ["", "### One cost + gradient evaluation, µs (float64)", "",
                  "| N | adjoint: call | AD: call | adjoint: in loop | AD: in loop | AD / adjoint "
                  "(loop) |", "|" + "---|" * 6]  # fmt: skip
        for g in r["rows"]:
            lines.append(
                f"| {g['horizon']} | {g['adjoint_call_us']:.1f} | {g['ad_call_us']:.1f} | "
                f"{g['adjoint_loop_us']:.1f} | {g['ad_loop_us']:.1f} | "
                f"{g['ad_loop_us'] / g['adjoint_loop_us']:.1f} |"
            )
    for r in by("batched"):
        lines += ["", f"### Batched closed loop (N = 30, float64, {r['steps']} steps from the "
                  f"reference; {r['label']})", "", "| solver | mode | devices | B | "
                  "step-solves/s | ms/step-solve | iter mean | batch-max iter mean | compile [s] "
                  "|", "|" + "---|" * 9]  # fmt: skip
        for b in r["rows"]:
            lines.append(
                f"| {b.get('solver', 'bfgs')} | {b['mode']} | {b.get('devices', 1)} | "
                f"{b['batch']} | "
                f"{b['step_solves_per_s']:.0f} | "
                f"{b['ms_per_step_solve']:.4f} | {b['iterations_mean']:.2f} | "
                f"{b['iterations_batch_max_mean']:.2f} | {b['compile_s']:.1f} |"
            )
    for r in by("peers"):
        ip = r["sequence"]["casadi+ipopt"]["ms"]["median"]
        ipc = r["cold"]["casadi+ipopt"]["ms"]
        pinned = r["label"].partition(": ")[2]
        lines += ["", f"### Peers on the same problem (N = {r['horizon']}, float64"
                  f"{', ' + pinned if pinned else ''})", "",
                  f"Closed-loop sequence: the {r['steps']} problems (x0_k, window_k) of our closed "
                  "loop from the paper's initial state, each solver warm started from its own "
                  "shifted solution; gap = (J − J_IPOPT) / |J_IPOPT| per step.", "",
                  "| solver | step median [ms] | p90 | p99 | max | IPOPT / this (median) | "
                  "iter/step | gap median | gap max | steps within 0.1 % | cold [ms] | cold cost "
                  "| IPOPT / this (cold) |", "|" + "---|" * 13]  # fmt: skip
        for name, s in r["sequence"].items():
            c = r["cold"][name]
            lines.append(
                f"| {name} | {s['ms']['median']:.3f} | {s['ms']['p90']:.3f} | "
                f"{s['ms']['p99']:.3f} | {s['ms']['max']:.3f} | {ip / s['ms']['median']:.1f} | "
                f"{s['iterations_mean']:.1f} | {s['gap_median']:.1e} | {s['gap_max']:.1e} | "
                f"{100 * s['within_0p1pct']:.0f} % | {c['ms']:.2f} | {c['cost']:.6g} | "
                f"{ipc / c['ms']:.1f} |"
            )
    for r in by("path"):
        lines += _path_report(r)
    for r in by("kernels"):
        pinned = r["label"].partition(": ")[2]
        lines += ["", f"### Where a real-time-iteration step goes (N = {r['horizon']}, float64"
                  f"{', ' + pinned if pinned else ''}), µs per call inside a jitted scan", "",
                  "| piece | µs |", "|---|---|"]  # fmt: skip
        lines += [f"| {k} | {v:.1f} |" for k, v in r["pieces_us"].items()]
        lines += ["", "One (10, 10) @ (10, 10) product inside a scan over 30 stages, ns per "
                  "product and lane:", "", "| layout | ns |", "|---|---|"]  # fmt: skip
        lines += [f"| {k} | {v:.0f} |" for k, v in r["products_ns"].items()]
    m = results["machine"]
    loads = [f"{r['label']}: {r['worker']['loadavg_start']:.1f}→{r['worker']['loadavg_end']:.1f}"
             for r in results["workers"] if "worker" in r]  # fmt: skip
    lines += ["", f"Machine: {m['cpu_model'] or m['processor']}, {m['cpu_count']} CPUs "
              f"(affinity {m['affinity']}), jax {m['jax']} ({m['jax_backend']}), {m['date']}; "
              f"{'quick' if results['quick'] else 'full'} run, {results['wall_s']:.0f} s. "
              f"1-min load average per worker (start→end): {'; '.join(loads)}."]  # fmt: skip
    failed = [r["label"] for r in results["workers"] if "error" in r]
    if failed:
        lines.append(f"FAILED workers: {', '.join(failed)} (see the JSON).")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--only", nargs="+", choices=SECTIONS, default=list(DEFAULT_SECTIONS))
    parser.add_argument("--out", type=pathlib.Path, default=ROOT / "outputs" / "benchmarks")
    parser.add_argument("--worker", help=argparse.SUPPRESS)
    parser.add_argument("--kwargs", help=argparse.SUPPRESS)
    parser.add_argument("--result", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker:
        run_worker(args.worker, json.loads(args.kwargs), args.result)
        return
    t0 = time.perf_counter()
    workers = [spawn(*job) for job in plan(args.quick, args.only)]
    try:
        import casadi

        peers_version = casadi.__version__
    except ImportError:
        peers_version = None
    import jax

    results = {
        "machine": machine_info(),
        "loadavg": os.getloadavg(),
        "quick": args.quick,
        "only": args.only,
        "command": " ".join(["python", "benchmarks/run.py", *sys.argv[1:]]),
        "config": {
            "scenario": "paper (conf/track.yaml defaults), no current",
            "tight": TIGHT,
            "casadi": peers_version,
            "jax": jax.__version__,
        },
        "workers": workers,
        "wall_s": time.perf_counter() - t0,
    }
    md = report(results)
    results["table_md"] = md
    name = "benchmark_quick" if args.quick else "benchmark"
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / f"{name}.json").write_text(json.dumps(results, indent=2))
    (args.out / f"{name}.md").write_text(md + "\n")
    print()
    print(md)
    print(f"\nwritten: {args.out / name}.json and .md")


if __name__ == "__main__":
    main()
