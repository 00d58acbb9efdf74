"""Benchmark of batched closed loops (`nmpc_jax.batch.batched_closed_loop`): throughput of the
NMPC (N = 30) and of the LQR baseline for growing batch sizes, and the compile time of each.

    python benchmarks/batched.py                         # B = 1, 16, 256, 1024 (~3-4 min, 2 cores)
    python benchmarks/batched.py --quick                 # B = 1, 16, 64, 30 samples (~35 s)
    python benchmarks/batched.py --batches 1 64 --steps 100 --modes vmap
    python benchmarks/batched.py --start paper           # the paper's initial transient (slow)

Scenario: the paper's reference (`nj.paper_sections()`, T_s = 0.2 s, preview), the default
Bryson/Riccati weights, `nj.BFGSOptions()` (the paper's stop rule |ΔJ̄| < 1e-2), warm start,
anti-windup as in experiments/ (integral_limit 10 m s, integral_gate 2 m). Run k of a batch
of B has the plant current ν_f,k of a grid filling the disc ‖ν_f‖ ≤ 0.2 m/s evenly
(`current_grid`); the predictor is blind to it, as in the paper. All runs
start from the same state: on the reference (`--start reference`, default: zero initial error;
the current then pushes the craft off the path), or the paper's initial state
(`--start paper`: η0 = [0, −1, −π/4], ν0 = [0.6, 0, 0], a transient of ~40 BFGS iterations
per solve with a wide spread between runs, about 10× slower).

Modes of the NMPC: `vmap` (one vmapped program for the whole batch; its solver loops run
until the slowest run of the batch has converged, the others idle), `chunked` (the same in
chunks of `--chunk` runs, default 64, one executable for all chunks; only for B > chunk) and
`map` (`vectorize=1`: a `lax.map` over the runs, each at its own pace). The LQR is run in
`vmap` mode.

Figures per row: steps (samples per run), step-solves/s = B × steps / run time, BFGS
iterations/s = Σ iterations / run time (normalises for how hard the solves were), the mean
iterations per solve and the mean over steps of the largest count in the batch (what vmap
waits for), the run time and the compile time. The compile time is the sum of jax's own
trace, lowering and XLA compile durations (`jax.monitoring` events) during the first call; the
run time is a second call's wall time when the first call's run part took < 10 s, else the
first call's wall time minus its compile time (column "timed": 2nd / 1st − compile).

Steps: `--steps` (default 150, 30 s of the straight first section) for every batch size,
except that a batch runs at most `--max-solves` (default 80 000) step-solves, so B = 1024 runs
78 steps; the table says so. Writes outputs/benchmarks/batched.json (`batched_quick.json`
with --quick) and a .md with the table. float64.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import pathlib
import time

from machine import machine_info  # benchmarks/machine.py

ROOT = pathlib.Path(__file__).resolve().parents[1]
GRID_RADIUS = 0.2  # m/s
SECOND_CALL_BELOW_S = 10.0
COMPILE_EVENTS = (
    "/jax/core/compile/jaxpr_trace_duration",
    "/jax/core/compile/jaxpr_to_mlir_module_duration",
    "/jax/core/compile/backend_compile_duration",
)


class CompileClock:
    """Sums jax's compile-stage durations while `active`."""

    def __init__(self):
        import jax

        self.total = 0.0
        self.active = False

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
    """(size, 3) plant currents filling the disc ‖ν_f‖ ≤ 0.2 m/s evenly: a sunflower
    (Vogel) grid, point k at radius 0.2 √((k + ½)/B) and angle k × 137.5°. Deterministic,
    nonzero for every B (B = 1: 0.14 m/s along x)."""
    import numpy as np

    k = np.arange(size)
    radius = GRID_RADIUS * np.sqrt((k + 0.5) / size)
    angle = k * math.pi * (3.0 - math.sqrt(5.0))
    return np.stack([radius * np.cos(angle), radius * np.sin(angle), np.zeros(size)], axis=1)


def build(horizon: int, start: str):
    import jax.numpy as jnp
    import numpy as np

    import nmpc_jax as nj

    vehicle = nj.delfimx()
    sections = nj.paper_sections()
    ref = nj.piecewise_reference(vehicle, sections, 0.2, horizon=horizon)
    prob = nj.TrackingProblem(vehicle=vehicle, horizon=horizon, sample_time=0.2)
    anti_windup = dict(integral_limit=10.0, integral_gate=2.0)
    nmpc = nj.NMPC(prob, nj.BFGSOptions(), **anti_windup)
    lqr = nj.LQRSwitching.from_trims(prob, nj.section_trims(vehicle, sections), **anti_windup)
    plant = nj.Plant(vehicle)
    if start == "paper":
        eta0, nu0 = jnp.array([0.0, -1.0, -np.pi / 4]), jnp.array([0.6, 0.0, 0.0])
    else:
        eta0, nu0 = ref.eta[0], ref.nu[0]
    s0 = nj.plant_initial_state(plant, eta0, nu0, ref.n[0])
    return vehicle, ref, nmpc, lqr, s0


def bench_one(clock, controller, vehicle, ref, s0, size, steps, mode, chunk) -> dict:
    import jax.numpy as jnp
    import numpy as np

    import nmpc_jax as nj
    from nmpc_jax.batch import batched_closed_loop, stack_pytrees

    plants = stack_pytrees([nj.Plant(vehicle, current=jnp.asarray(c)) for c in current_grid(size)])
    s0b = jnp.broadcast_to(s0, (size, s0.shape[0]))
    vectorize = 1 if mode == "map" else None
    chunk_size = chunk if mode == "chunked" else None

    def call():
        return batched_closed_loop(
            controller, plants, ref, s0b, steps=steps, vectorize=vectorize, chunk_size=chunk_size
        )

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
    res = np.asarray(traj.result)
    pos_err = np.linalg.norm(
        np.asarray(traj.state)[:, 1:, :2] - np.asarray(traj.eta_ref)[:, 1:, :2], axis=-1
    )
    return {
        "batch": size,
        "steps": steps,
        "mode": mode if mode != "chunked" else f"chunked {chunk}",
        "first_call_s": first,
        "compile_s": compile_s,
        "run_s": run_s,
        "timed": timed,
        "step_solves_per_s": size * steps / run_s,
        "iterations_per_s": float(it.sum()) / run_s,
        "ms_per_step_solve": 1e3 * run_s / (size * steps),
        "iterations_mean": float(it.mean()),
        "iterations_batch_max_mean": float(it.max(axis=0).mean()),
        "not_converged": int(np.sum(res != nj.Result.CONVERGED)),
        "position_error_mean_m": float(pos_err.mean()),
    }


def _f(v, spec=".1f") -> str:
    return "—" if v is None or (isinstance(v, float) and math.isnan(v)) else format(v, spec)


def report(results: dict) -> str:
    header = ["controller", "mode", "B", "steps", "step-solves/s", "iterations/s",
              "ms/step-solve", "iter mean", "batch-max iter mean", "run [s]", "timed",
              "compile [s]"]  # fmt: skip
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    for r in results["rows"]:
        nmpc = r["controller"] == "nmpc"
        cells = [
            r["controller"], r["mode"], str(r["batch"]), str(r["steps"]),
            _f(r["step_solves_per_s"], ".0f"),
            _f(r["iterations_per_s"], ".0f") if nmpc else "—",
            _f(r["ms_per_step_solve"], ".3f"),
            _f(r["iterations_mean"], ".2f") if nmpc else "—",
            _f(r["iterations_batch_max_mean"], ".2f") if nmpc else "—",
            _f(r["run_s"], ".2f"), r["timed"], _f(r["compile_s"], ".1f"),
        ]  # fmt: skip
        lines.append("| " + " | ".join(cells) + " |")
    m = results["machine"]
    reduced = [r for r in results["rows"] if r["steps"] < results["steps"]]
    notes = [
        "",
        f"NMPC N = {results['horizon']}, start `{results['start']}`, float64; currents on a grid "
        f"filling ‖ν_f‖ ≤ {GRID_RADIUS} m/s. Machine: "
        f"{m['cpu_model'] or m['processor']}, {m['cpu_count']} CPUs, jax {m['jax']} "
        f"({m['jax_backend']}), {m['date']}; whole benchmark {results['wall_s']:.0f} s; 1-min "
        f"load average {results['loadavg_start']:.1f} at the start, "
        f"{results['loadavg_end']:.1f} at the end.",
    ]
    if reduced:
        sizes = sorted({r["batch"] for r in reduced})
        notes.append(
            f"Steps reduced from {results['steps']} to ≤ {results['max_solves']} / B step-solves "
            f"for B = {', '.join(map(str, sizes))} (--max-solves) to bound the runtime."
        )
    return "\n".join(lines + notes)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--batches", type=int, nargs="+", default=[1, 16, 256, 1024])
    parser.add_argument("--steps", type=int, default=150)
    parser.add_argument("--max-solves", type=int, default=80_000)
    parser.add_argument("--horizon", type=int, default=30)
    parser.add_argument(
        "--modes", nargs="+", default=["vmap", "chunked", "map"], choices=["vmap", "chunked", "map"]
    )
    parser.add_argument("--chunk", type=int, default=64, help="chunk size of mode `chunked`")
    parser.add_argument("--start", default="reference", choices=["reference", "paper"])
    parser.add_argument("--no-lqr", action="store_true")
    parser.add_argument("--quick", action="store_true", help="B = 1, 16, 64, 30 steps, chunk 16")
    parser.add_argument("--out", type=pathlib.Path, default=None)
    args = parser.parse_args()
    if args.quick:
        args.batches, args.steps, args.chunk = [1, 16, 64], 30, 16

    import jax

    jax.config.update("jax_enable_x64", True)
    t_start = time.perf_counter()
    load0 = os.getloadavg()[0]
    clock = CompileClock()
    vehicle, ref, nmpc, lqr, s0 = build(args.horizon, args.start)
    available = ref.time.shape[0] - 1 - args.horizon
    rows = []
    plan = [("nmpc", mode) for mode in args.modes] + ([] if args.no_lqr else [("lqr", "vmap")])
    for name, mode in plan:
        for size in args.batches:
            if mode == "chunked" and size <= args.chunk:
                continue  # one chunk: the same as `vmap`
            steps = min(args.steps, available)
            if name == "nmpc":
                steps = max(1, min(steps, args.max_solves // size))
            controller = nmpc if name == "nmpc" else lqr
            row = bench_one(clock, controller, vehicle, ref, s0, size, steps, mode, args.chunk)
            row["controller"] = name
            rows.append(row)
            print(
                f"{name:4s} {row['mode']:10s} B={size:5d} steps={steps:4d} "
                f"{row['step_solves_per_s']:10.0f} step-solves/s  compile {row['compile_s']:.1f} s"
                f"  run {row['run_s']:.2f} s",
                flush=True,
            )
    results = {
        "machine": machine_info(),
        "horizon": args.horizon,
        "start": args.start,
        "steps": args.steps,
        "max_solves": args.max_solves,
        "quick": args.quick,
        "rows": rows,
        "loadavg_start": load0,
        "loadavg_end": os.getloadavg()[0],
        "wall_s": time.perf_counter() - t_start,
    }
    md = report(results)
    results["table_md"] = md
    default = "batched_quick.json" if args.quick else "batched.json"
    out = args.out or ROOT / "outputs" / "benchmarks" / default
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(results, indent=2))
    out.with_suffix(".md").write_text(md + "\n")
    print()
    print(md)
    print(f"\nwritten: {out} and {out.with_suffix('.md')}")


if __name__ == "__main__":
    main()
