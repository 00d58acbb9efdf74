"""Time and memory of one tuning step of the short-horizon study against the window length.

    python benchmarks/tune_step.py                       # K = 75, 150, 300 samples, implicit
    python benchmarks/tune_step.py --samples 150 --gradient unrolled --repeats 2

The problem is conf/study/short_horizon.yaml's (N = 10, the 8 training scenarios batched by
vmap, Q, R, P as full SPD factors) at its starting point, the default weights, cut to K
samples per loop. For each K: the compile time of the jitted loss-and-gradient
(`tune.objective_and_grad`; trace, lowering and XLA compile, from the first call's wall time
less a second call's), the fastest and the median wall time of `--repeats` calls (one
optimisation step's gradient, the optax update is negligible) and of the plain NMPC's
closed loops alone (forward, no backward pass; in unrolled mode the training forward is the
unrolled solver's, so that column is the implicit mode's forward only), and XLA's memory
analysis of the compiled gradient program (temporary buffers: what the backward pass keeps). Writes
outputs/benchmarks/tune_step.json and prints a Markdown table; float64.
"""

from __future__ import annotations

import argparse
import os
import pathlib
import statistics
import sys
import time

import jax
from hydra import compose, initialize_config_dir

from nmpc_jax.learning.differentiable import DifferentiableNMPC, UnrolledOptions
from nmpc_jax.learning.tuning import (
    LossWeights,
    closed_loop_objective,
    weight_params,
    weights_from_params,
    with_weights,
)

ROOT = pathlib.Path(__file__).resolve().parents[1]


def _timed(fn, repeats):
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - t0)
    return times


def measure(samples: int, gradient: str, repeats: int) -> dict:
    from experiments import config, tune

    overrides = ["study=short_horizon", f"samples={samples}", f"gradient={gradient}",
                 f"loss.settle={min(10.0, samples * 0.2 / 2)}"]  # fmt: skip
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base=None):
        cfg = config.to_object(compose(config_name="tune", overrides=overrides))
    parts = tune.build(cfg)
    settle = int(round(cfg.loss.settle / cfg.sample_time))
    loss = LossWeights(cfg.loss.heading, cfg.loss.effort, settle, cfg.loss.position)
    params, basis = weight_params(parts["weights"], cholesky=cfg.cholesky, scaled=cfg.scaled)
    options = UnrolledOptions(cfg.unrolled.iterations, cfg.unrolled.trials)
    ctrl = DifferentiableNMPC(parts["nmpc"], cfg.gradient, options)
    args = (basis, ctrl, parts["plant"], parts["ref"], parts["train"])

    def grad():
        return tune.objective_and_grad(params, *args, cfg.samples, loss)

    forward_jit = jax.jit(
        lambda p: closed_loop_objective(
            with_weights(parts["nmpc"], weights_from_params(p, basis)), parts["plant"],
            parts["ref"], parts["train"], cfg.samples, loss,
        )[0]
    )  # fmt: skip
    first = _timed(grad, 1)[0]
    times = _timed(grad, repeats)
    forward_first = _timed(lambda: forward_jit(params), 1)[0]
    forward = _timed(lambda: forward_jit(params), repeats)
    lowered = tune.objective_and_grad.lower(params, *args, cfg.samples, loss)
    mem = lowered.compile().memory_analysis()
    temp = getattr(mem, "temp_size_in_bytes", None) if mem is not None else None
    return {
        "samples": samples,
        "seconds_of_closed_loop": samples * cfg.sample_time,
        "scenarios": len(cfg.train),
        "gradient": gradient,
        "compile_s": first - min(times),
        "step_min_s": min(times),
        "step_median_s": statistics.median(times),
        "forward_min_s": min(forward),
        "forward_compile_s": forward_first - min(forward),
        "backward_share": 1.0 - min(forward) / min(times),
        "temp_buffers_mb": None if temp is None else temp / 2**20,
        "load_1min": os.getloadavg()[0],
    }


def main() -> None:
    from experiments import common

    common.enable_x64()
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, nargs="+", default=[75, 150, 300])
    ap.add_argument("--gradient", default="implicit", choices=["implicit", "unrolled"])
    ap.add_argument("--repeats", type=int, default=4)
    a = ap.parse_args()
    rows = [measure(k, a.gradient, a.repeats) for k in a.samples]
    out = ROOT / "outputs" / "benchmarks"
    suffix = "" if a.gradient == "implicit" else f"_{a.gradient}"
    common.write_json(out / f"tune_step{suffix}.json", {"argv": sys.argv, "rows": rows})
    print(common.markdown_table(rows, formats={"compile_s": ".1f", "load_1min": ".1f"}))


if __name__ == "__main__":
    main()
