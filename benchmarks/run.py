"""The benchmark: our NMPC against its peers on the paper's problem, in one command.

    python benchmarks/run.py            # everything (~5 min on a quiet 2-core machine)
    python benchmarks/run.py --quick    # the same tables, fewer samples and sizes (~3 min)
    python benchmarks/run.py --only nmpc peers --out outputs/benchmarks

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
  (`--xla_cpu_multi_thread_eigen=false`), against the environment as is.
- gradients: one J̄ + ∂J̄/∂U evaluation, AD against the adjoint sweep, N = 30 … 200
  (per call including dispatch, and per evaluation inside a jitted loop).
- batched: `batched_closed_loop` throughput (step-solves/s) at B = 1, 64, 1024, from the
  reference (zero initial error), currents on a grid (benchmarks/batched.py).
- peers: CasADi + IPOPT (exact Hessian, warm started from its shifted solution), scipy BFGS
  and optax L-BFGS on our cost and gradient, and our BFGS: a cold solve, and the closed loop's
  sequence of problems (x0_k, window_k of our closed loop, each solver warm started from its
  own shifted solution), per step time and cost gap to IPOPT's.

Writes outputs/benchmarks/benchmark.json (benchmark_quick.json with --quick) and a .md with
the tables; the JSON holds machine info, load averages, the config and every number.
See docs/benchmarks.md.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import shutil
import subprocess
import sys
import tempfile
import time

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
from machine import machine_info  # benchmarks/machine.py

ROOT = pathlib.Path(__file__).resolve().parents[1]
XLA_SINGLE = "--xla_cpu_multi_thread_eigen=false"
TIGHT = dict(cost_tol=0.0, grad_tol=1e-8, max_iterations=1000, max_evaluations=10000)
SECTIONS = ("nmpc", "threads", "gradients", "batched", "peers")


def _stats_ms(seconds) -> dict:
    import numpy as np

    a = 1e3 * np.asarray(seconds, dtype=float)
    return {"median": float(np.median(a)), "p90": float(np.percentile(a, 90)),
            "p99": float(np.percentile(a, 99)), "max": float(a.max()), "mean": float(a.mean()),
            "n": int(a.size)}  # fmt: skip


def _median_s(fn, repeats):
    import numpy as np

    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


# ------------------------------------------------------------------------------ workers


def _setup(horizon: int):
    """(cfg, nmpc, plant, ref, s0) of the paper's no-current case, as experiments/track.py
    builds them (benchmarks/closed_loop.py's default config)."""
    sys.path.insert(0, str(ROOT / "experiments"))
    import closed_loop as cl  # benchmarks/closed_loop.py

    return cl._setup(horizon, "no_current")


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

    from nmpc_jax.controller import measured_error_state
    from nmpc_jax.reference import horizon_window

    state = nmpc.init(ref, None)
    x0, _ = measured_error_state(nmpc.problem.integral, state, s0[:6], ref, jnp.asarray(0))
    window = horizon_window(ref, 0, nmpc.problem.horizon, nmpc.problem.sample_time, nmpc.frozen)
    return x0, window


def worker_nmpc(horizon: int, steps: int | None, cold_repeats: int, keep_hessian=False) -> dict:
    import dataclasses

    import jax
    import jax.numpy as jnp
    import numpy as np

    import nmpc_jax as nj
    from nmpc_jax.plant import measure, plant_step
    from nmpc_jax.realtime import device_leaves

    # float32: built in float64 (the Riccati terminal weight needs it), then every floating
    # leaf cast to float32; x64 stays on, and the dtype of the results is recorded as a check
    dtype = jnp.float32 if os.environ.get("BENCH_FLOAT32") == "1" else jnp.float64
    cfg, nmpc, plant, ref, s0 = _setup(horizon)
    nmpc, plant, ref, s0 = _cast((nmpc, plant, ref, s0), dtype)
    if keep_hessian:  # warm start the BFGS matrix too (controller.keep_hessian=true)
        nmpc = dataclasses.replace(nmpc, keep_hessian=True)
    available = ref.time.shape[0] - 1 - horizon
    steps = available if steps is None else min(steps, available)
    out = {"horizon": horizon, "dtype": jnp.dtype(dtype).name, "steps": steps,
           "keep_hessian": bool(keep_hessian)}  # fmt: skip
    key = jax.random.PRNGKey(cfg.seed)

    # the closed-loop scan: compile (1st − 2nd call) and mean per step
    from nmpc_jax.closed_loop import closed_loop_unchecked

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
    treedef, leaves = device_leaves((nmpc, plant, ref))

    @jax.jit
    def step(leaves, carry, k):
        controller, plant_, ref_ = jax.tree_util.tree_unflatten(treedef, leaves)
        s, ctrl, acting, key_ = carry
        key_, sub = jax.random.split(key_)
        y = measure(plant_, s, sub)
        ctrl, o = controller.step(ctrl, y, ref_, k)
        nxt = plant_step(plant_, s, acting, ts)
        return (nxt.state, ctrl, o.command, key_), (o.iterations, o.cost)

    carry = (s0, nmpc.init(ref, None), ref.n[0], key)
    ks = [jax.device_put(np.int32(k)) for k in range(steps)]
    jax.block_until_ready(step(leaves, carry, ks[0]))
    times, iters, costs = [], [], []
    for k in range(steps):
        t0 = time.perf_counter()
        carry, (n_it, cost) = step(leaves, carry, ks[k])
        jax.block_until_ready(carry)
        times.append(time.perf_counter() - t0)
        iters.append(n_it)
        costs.append(cost)
    out["jit_step"] = {"ms": _stats_ms(times),
                       "iterations_mean": float(np.mean(np.asarray(iters)))}  # fmt: skip
    out["jit_step"]["ms_warm"] = _stats_ms(times[10:])  # without the first 2 s (transient)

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
        "budget_hits": int(np.sum(np.asarray(rt.result) != nj.Result.CONVERGED)),
        "chunk": chunk,
    }

    # cold solves from U = 0 at the paper's initial state
    x0, window = _paper_solve_problem(nmpc, ref, s0)
    U0 = jnp.zeros((horizon, 2), dtype)
    solve = jax.jit(lambda prob, U, x, w, o: nj.bfgs_solve(prob, U, x, w, o))
    t0 = time.perf_counter()
    solve.lower(nmpc.problem, U0, x0, window, nmpc.options).compile()
    out["solve_compile_s"] = time.perf_counter() - t0
    cold = {}
    for name, opts in (("paper", nmpc.options), ("tight", nmpc.options._replace(**TIGHT))):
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

    from nmpc_jax.adjoint import adjoint_unchecked
    from nmpc_jax.rollout import cost_unchecked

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


def worker_batched(batches, steps: int) -> dict:
    import batched as bt  # benchmarks/batched.py
    import jax

    jax.config.update("jax_enable_x64", True)
    clock = bt.CompileClock()
    vehicle, ref, nmpc, _, s0 = bt.build(30, "reference")
    rows = []
    for mode in ("vmap", "map"):
        for size in batches:
            row = bt.bench_one(clock, nmpc, vehicle, ref, s0, size, steps, mode, 64)
            rows.append(row)
            print(f"batched {mode} B={size}: {row['step_solves_per_s']:.0f}/s", file=sys.stderr)
    return {"rows": rows, "steps": steps}


def _shift(U_prev, n_prev, n_next):
    """The warm start of every solver: the previous solution in absolute commands shifted by
    one stage (last repeated) and re-referenced to the new window's trims (NMPC._warm_start)."""
    import numpy as np

    commands = np.asarray(U_prev) + np.asarray(n_prev)[1:]
    shifted = np.concatenate([commands[1:], commands[-1:]])
    return shifted - np.asarray(n_next)[1:]


def worker_peers(horizon: int, steps: int, cold_repeats: int) -> dict:
    import jax
    import jax.numpy as jnp
    import numpy as np
    from peers.casadi_problem import IpoptSolver
    from peers.jax_peers import optax_lbfgs, scipy_bfgs

    import nmpc_jax as nj
    from nmpc_jax.plant import measure, plant_step
    from nmpc_jax.reference import horizon_window

    cfg, nmpc, plant, ref, s0 = _setup(horizon)
    prob = nmpc.problem
    out = {"horizon": horizon, "steps": steps}

    # the sequence of problems of our closed loop (paper's stop rule): x0_k and window_k
    def record(controller, plant_, ref_, s0_, key, steps_, ts):
        ctrl0 = controller.init(ref_, None)

        def body(carry, k):
            s, ctrl, acting, key_ = carry
            key_, sub = jax.random.split(key_)
            y = measure(plant_, s, sub)
            prepared = controller.prepare(ctrl, y, ref_, k)
            ctrl, o = controller.finish(ctrl, controller.iterate(prepared))
            nxt = plant_step(plant_, s, acting, ts)
            return (nxt.state, ctrl, o.command, key_), prepared.args[1]

        return jax.lax.scan(body, (s0_, ctrl0, ref_.n[0], key), jnp.arange(steps_))[1]

    x0s = np.asarray(jax.jit(record, static_argnames="steps_")(
        nmpc, plant, ref, s0, jax.random.PRNGKey(cfg.seed), steps, cfg.sample_time))  # fmt: skip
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

    def run_ours(opts):
        opts = jax.tree_util.tree_map(jax.device_put, opts)

        def fn(U, x, w):
            sol = solve(prob, jnp.asarray(U), jnp.asarray(x), w, opts)
            U, f, it = jax.device_get((sol.x, sol.cost, sol.iterations))
            return U, float(f), int(it)

        return fn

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

    solvers = {
        "ours (paper rule)": run_ours(paper),
        "ours (cost_tol 1e-4)": run_ours(paper._replace(cost_tol=1e-4)),
        "ours (tight)": run_ours(tight),
        "casadi+ipopt": run_ipopt,
        "scipy bfgs": run_scipy,
        "optax lbfgs": run_optax(1e-5),
    }
    # cold: from U = 0 at the paper's initial state (the first problem of the sequence)
    cold = {}
    for name, fn in solvers.items():
        fn(U0, x0s[0], windows[0])  # compile / build
        t = _median_s(lambda fn=fn: fn(U0, x0s[0], windows[0]), cold_repeats)
        _, f, it = fn(U0, x0s[0], windows[0])
        cold[name] = {"ms": 1e3 * t, "cost": f, "iterations": it}
    out["cold"] = cold
    # the closed loop's sequence, warm started from each solver's own shifted solution; the
    # solvers take turns at every step, so that a change of machine load hits them alike
    seq = {name: {"times": [], "costs": [], "iterations": []} for name in solvers}
    current = dict.fromkeys(solvers, U0)
    for k in range(steps):
        for name, fn in solvers.items():
            U = current[name]
            if k > 0:
                U = _shift(U, wnp[k - 1][1], wnp[k][1])
            t0 = time.perf_counter()
            U, f, it = fn(U, x0s[k], windows[k])
            seq[name]["times"].append(time.perf_counter() - t0)
            seq[name]["costs"].append(f)
            seq[name]["iterations"].append(it)
            current[name] = U
    ref_cost = np.asarray(seq["casadi+ipopt"]["costs"])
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
        }
    out["sequence"] = summary
    return out


WORKERS = {"nmpc": worker_nmpc, "gradients": worker_gradients, "batched": worker_batched,
           "peers": worker_peers}  # fmt: skip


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
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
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
    if "threads" in only:
        kw = {"horizon": 30, "steps": 300 if quick else 800, "cold_repeats": 20}
        jobs.append(("nmpc", kw, {}, (), "threads: as is"))
        if shutil.which("taskset"):
            jobs.append(("nmpc", kw, {}, ("taskset", "-c", "0"), "threads: taskset -c 0"))
        flags = (os.environ.get("XLA_FLAGS", "") + " " + XLA_SINGLE).strip()
        jobs.append(("nmpc", kw, {"XLA_FLAGS": flags}, (), "threads: single-thread XLA"))
    if "gradients" in only:
        hs = [30, 100] if quick else [30, 50, 100, 200]
        jobs.append(("gradients", {"horizons": hs, "repeats": 200}, {}, (), "gradients"))
    if "batched" in only:
        b = [1, 64, 256] if quick else [1, 64, 1024]
        jobs.append(("batched", {"batches": b, "steps": 20 if quick else 40}, {}, (), "batched"))
    if "peers" in only:
        kw = {"horizon": 30, "steps": 60 if quick else 300, "cold_repeats": 5 if quick else 10}
        jobs.append(("peers", kw, {}, (), "peers"))
    return jobs


def _f(v, spec=".3f"):
    return "—" if v is None else format(v, spec)


def report(results: dict) -> str:
    lines = []

    def by(name):
        return [r for r in results["workers"]
                if r.get("worker", {}).get("name") == name and "error" not in r]  # fmt: skip

    nm = [r for r in by("nmpc") if not r["label"].startswith("threads")]
    if nm:
        lines += ["### Warm closed-loop step (paper's stop rule), ms", "",
                  "| N | dtype | jit step median | p90 | p99 | max | scan mean | runner median "
                  "| p90 | p99 | max | iter/step |", "|" + "---|" * 12]  # fmt: skip
        for r in nm:
            j, s, w = r["jit_step"]["ms"], r["scan"], r["runner"]["ms"]
            lines.append(
                f"| {r['horizon']}{' (keep_hessian)' if r.get('keep_hessian') else ''} | "
                f"{r['dtype']} | {j['median']:.3f} | {j['p90']:.3f} | "
                f"{j['p99']:.3f} | {j['max']:.3f} | {s['mean_ms']:.3f} | {w['median']:.3f} | "
                f"{w['p90']:.3f} | {w['p99']:.3f} | {w['max']:.3f} | {s['iterations_mean']:.2f} |"
            )
        lines += ["", "### Cold solve from U = 0 (paper's initial state) and compile times", "",
                  "| N | dtype | tolerance | ms | iterations | evaluations | cost | ‖g‖∞ "
                  "| result | compile: solve [s] | compile: closed loop [s] |",
                  "|" + "---|" * 11]  # fmt: skip
        for r in nm:
            if r.get("keep_hessian"):  # a cold solve has no inverse Hessian to keep: a repeat
                continue
            for tol, c in r["cold"].items():
                lines.append(
                    f"| {r['horizon']} | {r['dtype']} | {tol} | {c['ms']:.3f} | {c['iterations']} "
                    f"| {c['evaluations']} | {c['cost']:.6g} | {c['grad_inf']:.2g} | "
                    f"{c['result']} | {r['solve_compile_s']:.2f} | {r['scan']['compile_s']:.2f} |"
                )
    th = [r for r in by("nmpc") if r["label"].startswith("threads")]
    if th:
        lines += ["", "### Thread setting (N = 30, float64), ms", "",
                  "| setting | jit step median | scan mean | runner median | runner p99 | "
                  "cold (paper) | load start→end |", "|" + "---|" * 7]  # fmt: skip
        for r in th:
            w = r["worker"]
            lines.append(
                f"| {r['label'].split(': ')[1]} | {r['jit_step']['ms']['median']:.3f} | "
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
                  "reference)", "", "| mode | B | step-solves/s | ms/step-solve | iter mean | "
                  "batch-max iter mean | compile [s] |", "|" + "---|" * 7]  # fmt: skip
        for b in r["rows"]:
            lines.append(
                f"| {b['mode']} | {b['batch']} | {b['step_solves_per_s']:.0f} | "
                f"{b['ms_per_step_solve']:.4f} | {b['iterations_mean']:.2f} | "
                f"{b['iterations_batch_max_mean']:.2f} | {b['compile_s']:.1f} |"
            )
    for r in by("peers"):
        ip = r["sequence"]["casadi+ipopt"]["ms"]["median"]
        ipc = r["cold"]["casadi+ipopt"]["ms"]
        lines += ["", f"### Peers on the same problem (N = {r['horizon']}, float64)", "",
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
    parser.add_argument("--only", nargs="+", choices=SECTIONS, default=list(SECTIONS))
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
