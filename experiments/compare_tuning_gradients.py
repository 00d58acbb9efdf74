"""Unrolled and implicit gradients of the closed-loop tuning objective against central finite
differences, as the solver tolerance changes.

    python experiments/compare_tuning_gradients.py [OUT_DIR]     # default outputs/compare_tuning

Short closed loops (K = 20 samples, N = 8, two scenarios: no current and the paper's current,
each from its own initial error), float64. θ: the 22 log-diagonals of Q, R, P (the project's
default weights). Reference: central differences of ℓ(θ) with the NMPC solved to
‖g‖_∞ < 1e-10 (cost_tol 0), step h = 1e-4 in each log-diagonal (a relative change of 1e-4 of
one weight): the truncation error is O(h²) ≈ 1e-8 relative, and a solver error δℓ ≲ 1e-10
becomes ≲ 1e-6 after division by 2h. For each grad_tol in the table, with cost_tol = 0:
- implicit: the NMPC's own solve stopped at ‖g‖_∞ < grad_tol, the IFT at that iterate;
- unrolled: `iterations` BFGS iterations (frozen once ‖g‖_∞ < grad_tol), reverse-mode AD
  through them and through the warm start across samples.
Prints the table of relative errors ‖a − b‖ / ‖b‖ and writes it to OUT_DIR/gradients.json.
"""

from __future__ import annotations

import dataclasses
import math
import pathlib
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

import nmpc_jax as nj
from experiments import common
from nmpc_jax.learning.differentiable import DifferentiableNMPC, UnrolledOptions
from nmpc_jax.learning.tuning import (
    Scenarios,
    closed_loop_objective,
    weight_params,
    weights_from_params,
    with_weights,
)

TOLERANCES = (1e-4, 1e-6, 1e-8, 1e-10)
HORIZON, STEPS, SAMPLE_TIME, FD_STEP, ITERATIONS = 8, 20, 0.2, 1e-4, 150


def setup(horizon=HORIZON, grad_tol=1e-10):
    """(nmpc, plant, ref, scenarios): a line then a gentle turn, two scenarios."""
    vehicle = nj.delfimx()
    sections = [nj.Section(1.0, 0.0, 10.0), nj.Section(1.0, math.radians(1.6), 10.0)]
    ref = nj.piecewise_reference(vehicle, sections, SAMPLE_TIME, horizon)
    prob = nj.TrackingProblem(vehicle, horizon=horizon, sample_time=SAMPLE_TIME, integral=True)
    options = nj.BFGSOptions(cost_tol=0.0, grad_tol=grad_tol, max_iterations=400,
                             max_evaluations=4000)  # fmt: skip
    nmpc = nj.NMPC(prob, options, integral_limit=10.0, integral_gate=2.0)
    plant = nj.Plant(vehicle)
    s0 = jnp.stack(
        [
            nj.plant_initial_state(plant, jnp.array([0.0, -1.0, -0.3]), jnp.array([0.8, 0, 0]),
                                   ref.n[0]),
            nj.plant_initial_state(plant, jnp.array([0.0, 0.5, 0.2]), jnp.array([1.0, 0, 0]),
                                   ref.n[0]),
        ]
    )  # fmt: skip
    scenarios = Scenarios(jnp.array([[0.0, 0.0, 0.0], [-0.1, 0.2, 0.0]]), s0)
    return nmpc, plant, ref, scenarios


def objective(controller, basis, plant, ref, scenarios, steps=STEPS):
    """ℓ(θ) for a controller (θ: WeightParams), jitted."""

    @jax.jit
    def f(params):
        ctrl = with_weights(controller, weights_from_params(params, basis))
        return closed_loop_objective(ctrl, plant, ref, scenarios, steps)[0]

    return f


def flat(tree):
    return np.concatenate([np.ravel(np.asarray(a)) for a in jax.tree_util.tree_leaves(tree)])


def central_differences(f, params, h=FD_STEP):
    """∂ℓ/∂θ_j ≈ (ℓ(θ + h e_j) − ℓ(θ − h e_j)) / 2h for every entry: (n_θ,)."""
    leaves, treedef = jax.tree_util.tree_flatten(params)
    out = []
    for i, leaf in enumerate(leaves):
        for j in range(leaf.size):

            def shifted(sign, i=i, j=j, leaf=leaf):
                new = list(leaves)
                new[i] = leaf.reshape(-1).at[j].add(sign * h).reshape(leaf.shape)
                return f(jax.tree_util.tree_unflatten(treedef, new))

            out.append(float((shifted(1.0) - shifted(-1.0)) / (2 * h)))
    return np.asarray(out)


def rel(a, b):
    return float(np.linalg.norm(a - b) / np.linalg.norm(b))


def run(outdir: pathlib.Path, tolerances=TOLERANCES, iterations=ITERATIONS) -> list[dict]:
    common.enable_x64()
    nmpc, plant, ref, scenarios = setup()
    params, basis = weight_params(nmpc.problem.weights)
    t0 = time.perf_counter()
    fd = central_differences(objective(nmpc, basis, plant, ref, scenarios), params)
    fd_time = time.perf_counter() - t0
    rows = []
    implicit_grad = None
    for tol in tolerances:
        options = nmpc.options._replace(grad_tol=tol)
        base = dataclasses.replace(nmpc, options=options)
        implicit = DifferentiableNMPC(base, "implicit")
        unrolled = DifferentiableNMPC(
            base, "unrolled", UnrolledOptions(iterations=iterations, grad_tol=tol)
        )
        grads, times = {}, {}
        for name, ctrl in (("implicit", implicit), ("unrolled", unrolled)):
            g = jax.jit(jax.grad(objective(ctrl, basis, plant, ref, scenarios)))
            jax.block_until_ready(g(params))  # compile
            t = time.perf_counter()
            grads[name] = flat(jax.block_until_ready(g(params)))
            times[name] = time.perf_counter() - t
        implicit_grad = grads["implicit"]
        rows.append(
            {
                "grad_tol": tol,
                "unrolled_vs_fd": rel(grads["unrolled"], fd),
                "implicit_vs_fd": rel(grads["implicit"], fd),
                "unrolled_vs_implicit": rel(grads["unrolled"], grads["implicit"]),
                "implicit_time_s": times["implicit"],
                "unrolled_time_s": times["unrolled"],
            }
        )
        print(common.markdown_table(rows[-1:]), flush=True)
    md = common.markdown_table(rows, formats={"grad_tol": ".0e"})
    print(md)
    common.write_json(
        outdir / "gradients.json",
        {
            "setup": {"horizon": HORIZON, "steps": STEPS, "scenarios": 2, "fd_step": FD_STEP,
                      "fd_reference_grad_tol": 1e-10, "unrolled_iterations": iterations,
                      "parameters": "log-diagonals of Q, R, P (22)", "fd_time_s": fd_time},
            "rows": rows,
            "fd_gradient": fd,
            "implicit_gradient_at_last_tol": implicit_grad,
        },
    )  # fmt: skip
    common.write_text(outdir / "gradients.md", md)
    return rows


if __name__ == "__main__":
    out = pathlib.Path(sys.argv[1] if len(sys.argv) > 1 else "outputs/compare_tuning")
    run(out)
