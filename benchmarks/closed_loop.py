"""Benchmark of the NMPC on the paper's scenario: per-step solve times in closed loop, the
jitted closed loop, a cold solve, and the effect of the CPU thread setting.

    python benchmarks/closed_loop.py                       # N = 30 and 50, both scenarios
    python benchmarks/closed_loop.py --horizons 30 --quick # N = 30, no_current, 300 samples
    python benchmarks/closed_loop.py --out outputs/benchmarks/closed_loop.json

The scenario, weights and solver options are those `experiments/config.py` builds from the
default config (conf/track.yaml composed with Hydra's compose API, no Hydra command line):
reference `nj.paper_sections()`, η0 = [0, −1, −π/4], ν0 = [0.6, 0, 0], the stop rule
|ΔJ̄| < 1e-2, warm start; only the horizon is set to each N.

Every measurement runs in a fresh worker process (this script re-invoked with `--worker`):
one per horizon with the environment as is, and, for the first horizon, one per thread setting
(`taskset -c 0`, and XLA_FLAGS without Eigen's thread pool), which repeat the wall-clock runner
and the cold solve (and the jitted scan for the first scenario). The parent collects the
workers' results, prints Markdown tables and writes one JSON file.
See docs/benchmarks.md for what each figure means.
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

from machine import machine_info  # benchmarks/machine.py

ROOT = pathlib.Path(__file__).resolve().parents[1]
SCENARIOS = ("no_current", "current")
QUICK_STEPS = 300
COLD_REPEATS = 20
LOOP_REPEATS = 3
DISPATCH_REPEATS = 200
# the brief's single-thread environment; XLA ignores the token without leading dashes
XLA_SINGLE_THREAD = "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"


# ---------------------------------------------------------------------------------- worker


def default_config(horizon: int):
    """The experiments' default config (conf/track.yaml with its default groups, composed
    with Hydra's compose API and typed as `config.TrackConfig`), with controller.horizon = N.
    Only the two paper cases are used, blind predictor; the LQR baseline is not built."""
    import config  # experiments/config.py (registers the schema)
    from hydra import compose, initialize_config_dir

    overrides = [
        f"controller.horizon={horizon}",
        "controller.baseline=false",
        "current=paper_pair",
        "current.modes=[blind]",
    ]
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base=None):
        cfg = config.to_object(compose(config_name="track", overrides=overrides))
    config.validate(cfg)
    return cfg


_SETUPS: dict = {}


def _setup(horizon: int, scenario_name: str):
    """(cfg, nmpc, plant, ref, s0) as experiments/track.py builds them for the case."""
    if (horizon, scenario_name) in _SETUPS:
        return _SETUPS[horizon, scenario_name]
    import config  # experiments/config.py

    cfg = default_config(horizon)
    case = {c.name: c for c in config.cases(cfg)}[scenario_name]
    vehicle = config.build_vehicle(cfg.vehicle)
    ref = config.build_reference(cfg, vehicle, case)
    nmpc = config.build_controllers(cfg, vehicle, case)["nmpc"]
    plant = config.build_plant(cfg, vehicle, case)
    s0 = config.build_initial_state(cfg, plant, ref)
    _SETUPS[horizon, scenario_name] = (cfg, nmpc, plant, ref, s0)
    return _SETUPS[horizon, scenario_name]


def _ms(seconds) -> float:
    return 1e3 * float(seconds)


def _median_time(fn, repeats: int) -> tuple[float, list[float]]:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    times.sort()
    return times[len(times) // 2], times


def bench_realtime(horizon: int, scenario: str, steps: int | None) -> dict:
    """(1): the wall-clock runner, warm start, the paper's stop rule; per-step wall times."""
    import jax
    import numpy as np

    import nmpc_jax as nj
    from nmpc_jax.bfgs import Result

    cfg, nmpc, plant, ref, s0 = _setup(horizon, scenario)
    key = jax.random.PRNGKey(cfg.seed)
    available = ref.time.shape[0] - 1 - horizon
    steps = available if steps is None else min(steps, available)
    budget, chunk = cfg.controller.budget, cfg.controller.chunk
    t0 = time.perf_counter()
    nj.run_realtime(nmpc, plant, ref, s0, key, steps=2, budget=budget, chunk=chunk)
    warmup = time.perf_counter() - t0
    t0 = time.perf_counter()
    traj = nj.run_realtime(nmpc, plant, ref, s0, key, steps=steps, budget=budget, chunk=chunk)
    jax.block_until_ready(traj)
    total = time.perf_counter() - t0
    st = np.asarray(traj.solve_time)
    it = np.asarray(traj.iterations)
    ev = np.asarray(traj.evaluations)
    res = np.asarray(traj.result)
    budget_s = 1.25 * cfg.sample_time if budget is None else budget
    # the runner makes ceil(iterations / chunk) chunk calls per step (the first fused with the
    # measurement, warm start and, when it finishes the solve, the decision and plant step; one
    # more call decides otherwise): a least-squares line through (chunk calls, wall time)
    # separates the per-chunk cost from the fixed one
    calls = np.maximum(1, np.ceil(it / chunk))
    slope, intercept = np.polyfit(calls, st, 1) if np.ptp(calls) > 0 else (math.nan, math.nan)
    return {
        "horizon": horizon,
        "scenario": scenario,
        "steps": int(steps),
        "warmup_s": warmup,
        "run_s": total,
        "solve_time_ms": {
            "median": _ms(np.median(st)),
            "mean": _ms(st.mean()),
            "p90": _ms(np.percentile(st, 90)),
            "p99": _ms(np.percentile(st, 99)),
            "max": _ms(st.max()),
            "sum_s": float(st.sum()),
        },
        "iterations_mean": float(it.mean()),
        "iterations_max": int(it.max()),
        "evaluations_mean": float(ev.mean()),
        "budget_hits": int(np.sum(res != Result.CONVERGED)),
        "over_wall_budget": int(np.sum(st > budget_s)),
        "wall_budget_s": budget_s,
        "chunk": chunk,
        "chunk_calls_mean": float(calls.mean()),
        "fit_fixed_ms": _ms(intercept),
        "fit_per_chunk_call_ms": _ms(slope),
    }


def bench_dispatch(horizon: int) -> dict:
    """Cost of the runner's jitted calls when they do (almost) no work: the dispatch floor.

    The calls of the former runner (the controller and a Prepared pytree as arguments, each
    flattened in Python at every call): `iterate` with 0 iterations plus the `bool(done)` sync,
    `prepare`, `finish`. `nmpc_jax.realtime` now passes flat device arrays and fuses the
    pieces; `benchmarks/run.py` measures that runner."""
    import jax
    import jax.numpy as jnp

    _, nmpc, _, ref, s0 = _setup(horizon, "no_current")
    prepare = jax.jit(lambda c, state, y, ref, k: c.prepare(state, y, ref, k))
    iterate = jax.jit(lambda c, prepared, n: c.iterate(prepared, n))
    finish = jax.jit(lambda c, state, prepared, abort: c.finish(state, prepared, abort))
    state = nmpc.init(ref, None)
    y = s0[:6]
    k = jnp.asarray(0)
    zero = jnp.asarray(0, jnp.int32)
    abort = jnp.asarray(False)
    prepared = prepare(nmpc, state, y, ref, k)
    bool(iterate(nmpc, prepared, zero).solver.done)
    jax.block_until_ready(finish(nmpc, state, prepared, abort))
    t_iter, _ = _median_time(
        lambda: bool(iterate(nmpc, prepared, zero).solver.done), DISPATCH_REPEATS
    )
    t_prep, _ = _median_time(
        lambda: jax.block_until_ready(prepare(nmpc, state, y, ref, k)), DISPATCH_REPEATS
    )
    t_fin, _ = _median_time(
        lambda: jax.block_until_ready(finish(nmpc, state, prepared, abort)), DISPATCH_REPEATS
    )
    noop = jax.jit(lambda x: x + 1.0)
    x = jnp.zeros(())
    jax.block_until_ready(noop(x))
    t_noop, _ = _median_time(lambda: jax.block_until_ready(noop(x)), DISPATCH_REPEATS)
    return {
        "horizon": horizon,
        "iterate0_ms": _ms(t_iter),
        "prepare_ms": _ms(t_prep),
        "finish_ms": _ms(t_fin),
        "trivial_jit_call_ms": _ms(t_noop),
    }


def bench_closed_loop(horizon: int, scenario: str, steps: int | None) -> dict:
    """(2): the fully jitted `nj.closed_loop` (one lax.scan): compile time and time per step."""
    import functools

    import jax
    import numpy as np

    import nmpc_jax as nj
    from nmpc_jax.bfgs import Result

    cfg, nmpc, plant, ref, s0 = _setup(horizon, scenario)
    key = jax.random.PRNGKey(cfg.seed)
    available = ref.time.shape[0] - 1 - horizon
    steps = available if steps is None else min(steps, available)
    # A fresh jit around the public function, so that no executable is reused from another
    # scenario. Compile time = first call − second call: `jax.jit(...).lower()` cannot be used
    # because `Plant.__post_init__` rejects the placeholder leaves that lower() unflattens.
    fn = jax.jit(functools.partial(nj.closed_loop, steps=steps))
    t0 = time.perf_counter()
    traj = jax.block_until_ready(fn(nmpc, plant, ref, s0, key))
    first = time.perf_counter() - t0
    runs = []
    for _ in range(LOOP_REPEATS):
        t0r = time.perf_counter()
        jax.block_until_ready(fn(nmpc, plant, ref, s0, key))
        runs.append(time.perf_counter() - t0r)
    best = min(runs)
    it = np.asarray(traj.iterations)
    res = np.asarray(traj.result)
    return {
        "horizon": horizon,
        "scenario": scenario,
        "steps": int(steps),
        "first_call_s": first,
        "compile_s": first - runs[0],
        "run_s": runs,
        "per_step_ms": _ms(best / steps),
        "iterations_mean": float(it.mean()),
        "iterations_max": int(it.max()),
        "evaluations_mean": float(np.asarray(traj.evaluations).mean()),
        "budget_hits": int(np.sum(res != Result.CONVERGED)),
        "per_iteration_ms": _ms(best / max(1, int(it.sum()))),
    }


def bench_cold(horizon: int) -> dict:
    """(3): one solve from U0 = 0 at the paper's initial error state and the window at k = 0."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    import nmpc_jax as nj
    from nmpc_jax.controller import measured_error_state

    # the predictor is blind to the current, so the problem is the same in both scenarios
    _, nmpc, _, ref, s0 = _setup(horizon, "no_current")
    prob = nmpc.problem
    state = nmpc.init(ref, None)
    x0, _ = measured_error_state(prob.integral, state, s0[:6], ref, 0)
    window = nj.horizon_window(ref, 0, prob.horizon, prob.sample_time, nmpc.frozen)
    U0 = jnp.zeros((prob.horizon, 2))
    paper = nmpc.options
    tight = nmpc.options._replace(cost_tol=0.0, grad_tol=1e-8, max_iterations=1000)
    # options are traced (a pytree), so one executable serves both tolerances
    solve = jax.jit(lambda p, u, x, w, o: nj.bfgs_solve(p, u, x, w, o, gradient=nmpc.gradient))
    t0 = time.perf_counter()
    compiled = solve.lower(prob, U0, x0, window, paper).compile()
    compile_s = time.perf_counter() - t0
    out = {"horizon": horizon, "compile_s": compile_s, "x0": np.asarray(x0).tolist()}
    for name, options in (("paper", paper), ("tight", tight)):
        sol = jax.block_until_ready(compiled(prob, U0, x0, window, options))
        med, times = _median_time(
            lambda o=options: jax.block_until_ready(compiled(prob, U0, x0, window, o)),
            COLD_REPEATS,
        )
        out[name] = {
            "options": {k: float(v) for k, v in options._asdict().items()},
            "time_ms": _ms(med),
            "time_min_ms": _ms(times[0]),
            "iterations": int(sol.iterations),
            "evaluations": int(sol.stats.evaluations),
            "cost": float(sol.cost),
            "grad_inf": float(jnp.max(jnp.abs(sol.grad))),
            "result": nj.result_name(sol.result),
        }
    return out


def worker(args) -> None:
    import jax

    jax.config.update("jax_enable_x64", True)
    sys.path.insert(0, str(ROOT / "experiments"))
    steps = QUICK_STEPS if args.quick else None
    scenarios = ["no_current"] if args.quick else list(SCENARIOS)
    horizon = args.horizons[0]
    result = {
        "horizon": horizon,
        "setting": args.setting,
        "affinity": sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None,
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
        "realtime": [],
        "closed_loop": [],
    }
    import dataclasses

    import config  # experiments/config.py

    import nmpc_jax as nj

    cfg = default_config(horizon)
    result["config"] = dataclasses.asdict(cfg)
    result["reference_is_paper_sections"] = config.build_sections(cfg) == nj.paper_sections()
    result["loadavg_start"] = os.getloadavg()
    t_start = time.perf_counter()
    # order: runner first (the figure that matters on the vehicle), then the cold solve
    for scenario in scenarios:
        result["realtime"].append(bench_realtime(horizon, scenario, steps))
        print(f"  [{args.setting} N={horizon}] runner {scenario} done", file=sys.stderr)
    result["cold"] = bench_cold(horizon)
    result["dispatch"] = bench_dispatch(horizon)
    # a thread-setting worker runs the jitted loop on the first scenario only (to save time)
    for scenario in scenarios[:1] if args.loop_first_only else scenarios:
        result["closed_loop"].append(bench_closed_loop(horizon, scenario, steps))
        print(f"  [{args.setting} N={horizon}] jit loop {scenario} done", file=sys.stderr)
    result["worker_s"] = time.perf_counter() - t_start
    result["loadavg_end"] = os.getloadavg()
    pathlib.Path(args.worker).write_text(json.dumps(result))


# ---------------------------------------------------------------------------------- parent


def _thread_settings() -> list[tuple[str, list[str], dict]]:
    """(name, command prefix, extra environment) of the single-thread settings to compare."""
    settings = []
    if shutil.which("taskset"):
        settings.append(("taskset -c 0", ["taskset", "-c", "0"], {}))
    settings.append(("XLA_FLAGS single-thread", [], {"XLA_FLAGS": XLA_SINGLE_THREAD}))
    return settings


def _run_worker(horizon, setting, prefix, env_extra, quick, loop_first_only) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        out = pathlib.Path(tmp) / "result.json"
        cmd = [*prefix, sys.executable, str(pathlib.Path(__file__).resolve())]
        cmd += ["--worker", str(out), "--setting", setting, "--horizons", str(horizon)]
        cmd += ["--quick"] if quick else []
        cmd += ["--loop-first-only"] if loop_first_only else []
        env = {**os.environ, **env_extra}
        t0 = time.perf_counter()
        print(f"worker: N={horizon}, setting={setting} ...", file=sys.stderr, flush=True)
        proc = subprocess.run(cmd, env=env, cwd=ROOT, check=False)
        if proc.returncode != 0:
            return {"horizon": horizon, "setting": setting, "error": f"rc={proc.returncode}"}
        result = json.loads(out.read_text())
        result["process_s"] = time.perf_counter() - t0
        return result


def _f(v, spec=".2f") -> str:
    return "—" if v is None or (isinstance(v, float) and math.isnan(v)) else format(v, spec)


def _table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def report(results: dict) -> str:
    workers = [w for w in results["workers"] if "error" not in w]
    main = [w for w in workers if w["setting"] == "as is"]
    out = []

    out.append("### Closed loop: wall-clock runner vs jitted scan (per step, ms)\n")
    rows = []
    for w in main:
        loops = {c["scenario"]: c for c in w["closed_loop"]}
        for r in w["realtime"]:
            s, c = r["solve_time_ms"], loops.get(r["scenario"], {})
            rows.append(
                [
                    str(r["horizon"]),
                    r["scenario"],
                    str(r["steps"]),
                    _f(s["median"]),
                    _f(s["p90"]),
                    _f(s["p99"]),
                    _f(s["max"]),
                    _f(s["mean"]),
                    _f(_ms(r["run_s"] / r["steps"])),
                    _f(c.get("per_step_ms")),
                    f"{r['iterations_mean']:.2f} / {r['iterations_max']}",
                    _f(r["evaluations_mean"], ".1f"),
                    str(r["budget_hits"]),
                    f"{_f(c.get('iterations_mean'))} / {c.get('iterations_max', '—')}",
                    str(c.get("budget_hits", "—")),
                    _f(c.get("compile_s"), ".1f"),
                ]
            )
    out.append(
        _table(
            [
                "N",
                "scenario",
                "steps",
                "runner median",
                "p90",
                "p99",
                "max",
                "runner mean",
                "runner loop/step",
                "in-jit mean",
                "iter mean/max",
                "fevals mean",
                "budget hits",
                "jit iter mean/max",
                "jit budget hits",
                "jit compile [s]",
            ],
            rows,
        )
    )

    out.append("\n### Cold solve from U = 0 at the paper's initial state (k = 0)\n")
    rows = []
    for w in main:
        c = w["cold"]
        for name in ("paper", "tight"):
            r = c[name]
            rows.append(
                [
                    str(c["horizon"]),
                    name,
                    _f(r["time_ms"]),
                    str(r["iterations"]),
                    str(r["evaluations"]),
                    f"{r['cost']:.6g}",
                    f"{r['grad_inf']:.1e}",
                    r["result"],
                    _f(c["compile_s"], ".1f"),
                ]
            )
    out.append(
        _table(
            [
                "N",
                "tolerance",
                "time median [ms]",
                "iterations",
                "fevals",
                "cost",
                "‖g‖∞",
                "result",
                "compile [s]",
            ],
            rows,
        )
    )

    out.append("\n### Where the runner's per-step time goes (ms)\n")
    rows = []
    for w in workers:
        d = w.get("dispatch")
        loops = {c["scenario"]: c for c in w["closed_loop"]}
        for r in w["realtime"]:
            c = loops.get(r["scenario"])
            if d is None or c is None:
                continue
            floor = d["prepare_ms"] + d["finish_ms"] + r["chunk_calls_mean"] * d["iterate0_ms"]
            rows.append(
                [
                    w["setting"],
                    str(r["horizon"]),
                    r["scenario"],
                    _f(r["solve_time_ms"]["mean"]),
                    _f(c["per_step_ms"]),
                    _f(r["solve_time_ms"]["mean"] - c["per_step_ms"]),
                    _f(r["chunk_calls_mean"]),
                    _f(d["iterate0_ms"], ".3f"),
                    f"{_f(d['prepare_ms'], '.3f')} / {_f(d['finish_ms'], '.3f')}",
                    _f(floor),
                    f"{_f(r['fit_fixed_ms'])} + {_f(r['fit_per_chunk_call_ms'])}·calls",
                    _f(2 * c["per_iteration_ms"], ".3f"),
                ]
            )
    out.append(
        _table(
            [
                "setting",
                "N",
                "scenario",
                "runner mean",
                "in-jit mean",
                "difference",
                "iterate calls/step",
                "iterate(0) call",
                "prepare / finish call",
                "dispatch floor/step",
                "fit: fixed + per call",
                "in-jit 2 iterations",
            ],
            rows,
        )
    )

    thread = [w for w in workers if w["horizon"] == results["thread_horizon"]]
    if len({w["setting"] for w in thread}) > 1:
        out.append(f"\n### Thread setting, N = {results['thread_horizon']} (fresh processes)\n")
        rows = []
        for w in thread:
            loops = {c["scenario"]: c for c in w["closed_loop"]}
            for r in w["realtime"]:
                s = r["solve_time_ms"]
                c = loops.get(r["scenario"], {})
                rows.append(
                    [
                        w["setting"],
                        r["scenario"],
                        _f(s["median"]),
                        _f(s["p90"]),
                        _f(s["p99"]),
                        _f(s["max"]),
                        _f(s["mean"]),
                        _f(c.get("per_step_ms")),
                        f"{r['iterations_mean']:.2f}",
                        str(r["budget_hits"]),
                        _f(w["cold"]["paper"]["time_ms"]),
                        _f(w["cold"]["tight"]["time_ms"]),
                        _f(w["cold"]["compile_s"], ".1f"),
                    ]
                )
        out.append(
            _table(
                [
                    "setting",
                    "scenario",
                    "runner median",
                    "p90",
                    "p99",
                    "max",
                    "mean",
                    "in-jit mean",
                    "iter mean",
                    "budget hits",
                    "cold paper [ms]",
                    "cold tight [ms]",
                    "cold compile [s]",
                ],
                rows,
            )
        )
    failed = [w for w in results["workers"] if "error" in w]
    for w in failed:
        out.append(f"\nworker N={w['horizon']} setting={w['setting']} failed: {w['error']}")
    m = results["machine"]
    loads = [w["loadavg_start"][0] for w in workers] + [w["loadavg_end"][0] for w in workers]
    out.append(
        f"\nMachine: {m['cpu_model'] or m['processor']}, {m['cpu_count']} CPUs, jax {m['jax']}"
        f" ({m['jax_backend']}), {m['date']}; whole benchmark {results['wall_s']:.0f} s."
    )
    if workers:
        w0 = workers[0]
        out.append(
            f"Config: conf/track.yaml as composed (weights {w0['config']['weights']}, solver"
            f" {w0['config']['solver']}); reference sections = nj.paper_sections():"
            f" {w0['reference_is_paper_sections']}."
        )
    if loads:
        out.append(
            f"1-min load average at the workers' start/end: {min(loads):.1f} … {max(loads):.1f}"
            f" (on {m['cpu_count']} CPUs; above ~0.5 the timings are disturbed by other work)."
        )
    return "\n".join(out)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--horizons", type=int, nargs="+", default=[30, 50])
    parser.add_argument(
        "--quick", action="store_true", help=f"N = 30, no_current, {QUICK_STEPS} samples"
    )
    parser.add_argument("--out", type=pathlib.Path, default=None)
    parser.add_argument(
        "--no-threads", action="store_true", help="skip the single-thread comparison"
    )
    parser.add_argument("--worker", help=argparse.SUPPRESS)
    parser.add_argument("--setting", default="as is", help=argparse.SUPPRESS)
    parser.add_argument("--loop-first-only", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker:
        worker(args)
        return

    import jax

    jax.config.update("jax_enable_x64", True)
    t0 = time.perf_counter()
    horizons = [30] if args.quick else args.horizons
    default_out = "closed_loop_quick.json" if args.quick else "closed_loop.json"
    out_path = args.out or ROOT / "outputs" / "benchmarks" / default_out
    workers = [_run_worker(n, "as is", [], {}, args.quick, False) for n in horizons]
    thread_horizon = horizons[0]
    if not args.no_threads:
        for name, prefix, env in _thread_settings():
            workers.append(_run_worker(thread_horizon, name, prefix, env, args.quick, True))
    results = {
        "machine": machine_info(),
        "quick": args.quick,
        "horizons": horizons,
        "thread_horizon": thread_horizon,
        "workers": workers,
        "wall_s": time.perf_counter() - t0,
    }
    if all("error" in w for w in workers):
        sys.exit(f"every worker failed; {out_path} left as it was")
    md = report(results)
    results["table_md"] = md
    out_path.parent.mkdir(parents=True, exist_ok=True)
    out_path.write_text(json.dumps(results, indent=2))
    out_path.with_suffix(".md").write_text(md + "\n")
    print(md)
    print(f"\nwritten: {out_path} and {out_path.with_suffix('.md')}")
    if any("error" in w for w in workers):
        sys.exit("some workers failed (see above)")


if __name__ == "__main__":
    main()
