"""Tune the NMPC weights Q, R, P by gradient descent through the closed loop (optax).

    python experiments/tune.py                                     # defaults: conf/tune.yaml
    python experiments/tune.py gradient=unrolled steps=10
    python experiments/tune.py optimizer._target_=optax.sgd optimizer.learning_rate=0.02

θ: the log-diagonals of the LDLᵀ factors of Q, R and P (and with `cholesky=true` the strictly
lower entries of the unit factors; `nmpc_jax.tuning`), started from the configured weights
(default: the project's default weights). Each step evaluates the closed-loop objective
ℓ(θ) — mean squared position and heading error plus `loss.effort` × the actuation effort —
over the training scenarios (batched with vmap) and its gradient, implicit (IFT at each
solve) or unrolled (`nmpc_jax.differentiable`), and applies optax's
chain(clip_by_global_norm(clip), optimizer). The weights are checked symmetric positive
definite (`cost.check_spd`) at every step and written to weights_last_good.json after every
step whose loss and gradient are finite; a non-finite loss or gradient stops the run with an
error naming the step, the last good weights staying on disk.

Training uses the chosen gradient's controller (`DifferentiableNMPC`: in implicit mode its
forward pass is the NMPC's own; in unrolled mode it is the unrolled solver); the held-out
evaluation always uses the plain `nmpc_jax.NMPC` with the configured solver options.

Outputs in the run folder: loss_curve.png, loss_curve.csv (step, training loss, gradient
norm, smallest eigenvalues of Q, R, P), weights_before.json, weights_after.json (the weights
of the lowest training loss), weights_last_good.json, heldout.json and heldout.md (the
held-out objective and `nmpc_jax.tracking_metrics` of the NMPC and of the LQR gain-switching
baseline, each with the weights before and after; the LQR uses Q and R), summary.json.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from typing import Any

import common  # experiments/common.py
import config  # experiments/config.py: VehicleConfig, SolverConfig, WeightsConfig, builders
import hydra
import jax
import jax.numpy as jnp
import numpy as np
import optax
import track  # experiments/track.py: main_guarded
from hydra.core.config_store import ConfigStore
from omegaconf import DictConfig

import nmpc_jax as nj
from nmpc_jax import plotting
from nmpc_jax.checks import require as need
from nmpc_jax.differentiable import MODES, DifferentiableNMPC, UnrolledOptions
from nmpc_jax.tuning import (
    LossWeights,
    Scenarios,
    check_weights,
    closed_loop_objective,
    spd_report,
    tracking_loss,
    weight_params,
    weights_from_params,
    with_weights,
)

log = logging.getLogger(__name__)


@dataclasses.dataclass
class ScenarioSpec:
    """One closed-loop scenario: the plant's current ν_f [m/s] and initial pose and velocity."""

    current: list[float] = dataclasses.field(default_factory=lambda: [0.0, 0.0, 0.0])
    eta: list[float] = dataclasses.field(default_factory=lambda: [0.0, -1.0, -0.3])
    nu: list[float] = dataclasses.field(default_factory=lambda: [0.8, 0.0, 0.0])


@dataclasses.dataclass
class UnrolledConfig:
    iterations: int = 150  # BFGS iterations per solve
    trials: int = 8  # line-search trials per iteration


@dataclasses.dataclass
class LossConfig:
    heading: float = 1.0  # w_ψ [m²/rad²]
    effort: float = 1e-4  # w_u [m²/(rad/s)²]


@dataclasses.dataclass
class TuneConfig:
    vehicle: config.VehicleConfig = dataclasses.field(default_factory=config.VehicleConfig)
    sample_time: float = 0.2
    horizon: int = 10
    integral: bool = True
    integral_limit: float = 10.0
    integral_gate: float = 2.0
    solver: config.SolverConfig = dataclasses.field(default_factory=config.SolverConfig)
    weights: config.WeightsConfig = dataclasses.field(default_factory=config.WeightsConfig)
    sections: list[config.SectionConfig] = dataclasses.field(default_factory=list)
    samples: int = 40  # K, closed-loop samples per scenario
    gradient: str = "implicit"  # implicit | unrolled
    unrolled: UnrolledConfig = dataclasses.field(default_factory=UnrolledConfig)
    cholesky: bool = False  # also tune the off-diagonal (unit lower-triangular) factors
    optimizer: Any = dataclasses.field(
        default_factory=lambda: {"_target_": "optax.adam", "learning_rate": 0.05}
    )
    clip: float = 1.0  # optax.clip_by_global_norm
    steps: int = 30  # optimisation steps
    loss: LossConfig = dataclasses.field(default_factory=LossConfig)
    train: list[ScenarioSpec] = dataclasses.field(default_factory=list)
    heldout: list[ScenarioSpec] = dataclasses.field(default_factory=list)
    plots: bool = True


ConfigStore.instance().store(name="tune_schema", node=TuneConfig)


class NonFiniteGradient(ValueError):
    """The loss or its gradient is not finite: the run stops, keeping the last good weights."""


def validate(cfg: TuneConfig) -> None:
    """Raise ValueError naming the first key out of range."""

    need(cfg.sample_time > 0, "sample_time", "must be > 0 s", cfg.sample_time)
    need(cfg.horizon >= 1, "horizon", "must be an integer ≥ 1", cfg.horizon)
    need(cfg.samples >= 1, "samples", "must be an integer ≥ 1", cfg.samples)
    need(cfg.steps >= 1, "steps", "must be an integer ≥ 1", cfg.steps)
    need(cfg.gradient in MODES, "gradient", f"unknown option, allowed: {list(MODES)}",
         cfg.gradient)  # fmt: skip
    need(cfg.unrolled.iterations >= 1, "unrolled.iterations", "must be ≥ 1",
         cfg.unrolled.iterations)  # fmt: skip
    need(cfg.unrolled.trials >= 1, "unrolled.trials", "must be ≥ 1", cfg.unrolled.trials)
    need(cfg.clip > 0, "clip", "must be > 0", cfg.clip)
    need(cfg.loss.heading >= 0, "loss.heading", "must be ≥ 0", cfg.loss.heading)
    need(cfg.loss.effort >= 0, "loss.effort", "must be ≥ 0", cfg.loss.effort)
    need(len(cfg.sections) >= 1, "sections", "the reference needs at least one section",
         cfg.sections)  # fmt: skip
    need(len(cfg.train) >= 1, "train", "needs at least one scenario", cfg.train)
    need(len(cfg.heldout) >= 1, "heldout", "needs at least one scenario", cfg.heldout)
    need(isinstance(cfg.optimizer, dict) and "_target_" in cfg.optimizer, "optimizer",
         "must be a mapping with a _target_ (e.g. optax.adam)", cfg.optimizer)  # fmt: skip
    for group in ("train", "heldout"):
        for i, sc in enumerate(getattr(cfg, group)):
            for key, size in (("current", 3), ("eta", 3), ("nu", 3)):
                value = getattr(sc, key)
                ok = len(value) == size and all(math.isfinite(float(v)) for v in value)
                need(ok, f"{group}[{i}].{key}", f"must be {size} finite numbers", value)
    s = cfg.solver
    need(s.max_iterations >= 1, "solver.max_iterations", "must be ≥ 1", s.max_iterations)
    need(s.grad_tol >= 0, "solver.grad_tol", "must be ≥ 0", s.grad_tol)
    need(s.cost_tol >= 0, "solver.cost_tol", "must be ≥ 0", s.cost_tol)


def _track_view(cfg: TuneConfig) -> config.TrackConfig:
    """The TrackConfig fields the shared builders read (weights, solver, sections)."""
    tc = config.TrackConfig()
    tc.sample_time = cfg.sample_time
    tc.controller.integral = cfg.integral
    tc.controller.horizon = cfg.horizon
    tc.controller.integral_limit = cfg.integral_limit
    tc.controller.integral_gate = cfg.integral_gate
    tc.weights = cfg.weights
    tc.solver = cfg.solver
    tc.scenario = config.ScenarioConfig(name="tune", sections=cfg.sections)
    return tc


def build(cfg: TuneConfig) -> dict:
    """Vehicle, reference, trims, initial weights, NMPC, plant, and the scenario batches."""
    tc = _track_view(cfg)
    vehicle = config.build_vehicle(cfg.vehicle)
    trims = nj.section_trims(vehicle, config.build_sections(tc))
    # the predictor is nominal and blind: each scenario's current acts on the plant only
    case = config.Case("tune", (0.0, 0.0, 0.0), "blind")
    ref = config.build_reference(tc, vehicle, case)
    available = ref.time.shape[0] - 1 - cfg.horizon
    if cfg.samples > available:
        raise ValueError(f"samples: must be ≤ {available} for these sections, got {cfg.samples}")
    nmpc = config.build_nmpc(tc, config.build_problem(tc, vehicle, case, trims))
    weights = nmpc.problem.weights
    plant = nj.Plant(vehicle)

    def scenarios(specs):
        s0 = [
            nj.plant_initial_state(plant, jnp.asarray(s.eta, float), jnp.asarray(s.nu, float),
                                   ref.n[0])
            for s in specs
        ]  # fmt: skip
        currents = jnp.asarray([s.current for s in specs], dtype=float)
        return Scenarios(currents, jnp.stack(s0))

    return dict(vehicle=vehicle, trims=trims, ref=ref, weights=weights, nmpc=nmpc, plant=plant,
                train=scenarios(cfg.train), heldout=scenarios(cfg.heldout),
                track=tc)  # fmt: skip


def weights_json(weights) -> dict:
    return {name: np.asarray(w) for name, w in zip(("Q", "R", "P"), weights)} | {
        "spd": spd_report(weights)
    }


def optimise(value_and_grad, params, optimizer, steps, on_step=None):
    """The training loop: `steps` optax updates of `params` (a pytree).

    value_and_grad(params) -> (loss, grads). on_step(step, params, loss, grads), called after
    each finite evaluation before the update, may record or write. Raises NonFiniteGradient
    (naming the step) on a non-finite loss or gradient; the params of that step are not
    passed to on_step. Returns (history: list of (loss, grad_norm), best params, best loss).
    """
    state = optimizer.init(params)
    history, best, best_loss = [], params, math.inf
    for step in range(steps):
        loss, grads = value_and_grad(params)
        loss = float(loss)
        gnorm = float(optax.tree.norm(grads))
        if not (math.isfinite(loss) and math.isfinite(gnorm)):
            raise NonFiniteGradient(
                f"step {step}: non-finite {'loss' if not math.isfinite(loss) else 'gradient'} "
                f"(loss {loss}, gradient norm {gnorm}); stopped, the last good weights are kept"
            )
        if on_step is not None:
            on_step(step, params, loss, gnorm)
        history.append((loss, gnorm))
        if loss < best_loss:
            best, best_loss = params, loss
        updates, state = optimizer.update(grads, state, params)
        params = optax.apply_updates(params, updates)
    return history, best, best_loss


def evaluate(parts: dict, weights, cfg: TuneConfig, loss: LossWeights) -> dict:
    """Held-out closed loops of the NMPC and the LQR with `weights`: per controller the mean
    objective and the mean of each tracking metric over the scenarios."""
    nmpc = with_weights(parts["nmpc"], weights)
    lqr = config.build_lqr(parts["track"], nmpc.problem, parts["trims"])
    out = {}
    sc = parts["heldout"]
    for name, ctrl in (("nmpc", nmpc), ("lqr", lqr)):
        objectives, metrics = [], []
        for current, s0 in zip(sc.current, sc.s0):
            plant = dataclasses.replace(parts["plant"], current=current)
            traj = nj.closed_loop(ctrl, plant, parts["ref"], s0, steps=cfg.samples)
            objectives.append(float(tracking_loss(traj, loss)))
            metrics.append(nj.tracking_metrics(traj, cfg.sample_time, solver=name == "nmpc"))
        keys = [k for k, v in metrics[0].items() if isinstance(v, (int, float))]
        out[name] = {"objective": float(np.mean(objectives)), "objectives": objectives,
                     **{k: float(np.mean([m[k] for m in metrics])) for k in keys}}  # fmt: skip
    return out


def run(cfg: TuneConfig) -> dict:
    common.enable_x64()
    validate(cfg)
    outdir = common.output_dir()
    parts = build(cfg)
    loss = LossWeights(cfg.loss.heading, cfg.loss.effort)
    nx = parts["nmpc"].problem.state_dim
    check_weights(parts["weights"], nx)
    params, basis = weight_params(parts["weights"], cholesky=cfg.cholesky)
    ctrl = DifferentiableNMPC(
        parts["nmpc"], cfg.gradient, UnrolledOptions(cfg.unrolled.iterations, cfg.unrolled.trials)
    )
    plant, ref, train = parts["plant"], parts["ref"], parts["train"]

    def objective(p):
        weights = weights_from_params(p, basis)
        return closed_loop_objective(with_weights(ctrl, weights), plant, ref, train,
                                     cfg.samples, loss)[0]  # fmt: skip

    value_and_grad = jax.jit(jax.value_and_grad(objective))
    optimizer = optax.chain(
        optax.clip_by_global_norm(cfg.clip), hydra.utils.instantiate(dict(cfg.optimizer))
    )
    common.write_json(outdir / "weights_before.json", weights_json(parts["weights"]))

    rows = []

    def on_step(step, p, value, gnorm):
        weights = weights_from_params(p, basis)
        check_weights(weights, nx)  # SPD at every step (by construction; checked anyway)
        spd = spd_report(weights)
        rows.append({"step": step, "train_loss": value, "grad_norm": gnorm,
                     **{f"min_eig_{k}": v["min_eigenvalue"] for k, v in spd.items()}})  # fmt: skip
        common.write_json(outdir / "weights_last_good.json",
                          {"step": step, "train_loss": value, **weights_json(weights)})  # fmt: skip
        log.info("step %3d  train loss %.6g  |grad| %.3g", step, value, gnorm)

    t0 = time.perf_counter()
    try:
        _, best, best_loss = optimise(value_and_grad, params, optimizer, cfg.steps, on_step)
    except NonFiniteGradient as err:
        common.write_table(rows, outdir / "loss_curve.csv", None)
        raise NonFiniteGradient(f"{err} in {outdir / 'weights_last_good.json'}") from None
    wall = time.perf_counter() - t0
    common.write_table(rows, outdir / "loss_curve.csv", None)
    after = weights_from_params(best, basis)
    check_weights(after, nx)
    common.write_json(
        outdir / "weights_after.json", {"train_loss": best_loss, **weights_json(after)}
    )

    heldout = {"before": evaluate(parts, parts["weights"], cfg, loss),
               "after": evaluate(parts, after, cfg, loss)}  # fmt: skip
    table = [{"weights": when, "controller": name, "objective": m["objective"],
              "position_error_mean_m": m["position_error_mean_m"],
              "heading_error_mean_rad": m["heading_error_mean_rad"],
              "control_effort": m["control_effort"]}
             for when, per in heldout.items() for name, m in per.items()]  # fmt: skip
    md = common.write_table(table, None, outdir / "heldout.md")
    common.write_json(outdir / "heldout.json", heldout)
    summary = {
        "gradient": cfg.gradient,
        "optimizer": dict(cfg.optimizer),
        "steps": cfg.steps,
        "train_loss_first": rows[0]["train_loss"],
        "train_loss_best": best_loss,
        "heldout_nmpc_before": heldout["before"]["nmpc"]["objective"],
        "heldout_nmpc_after": heldout["after"]["nmpc"]["objective"],
        "heldout_lqr_before": heldout["before"]["lqr"]["objective"],
        "heldout_lqr_after": heldout["after"]["lqr"]["objective"],
        "optimisation_wall_time_s": wall,
    }
    common.write_json(outdir / "summary.json", summary)
    if cfg.plots:
        fig = plotting.plt.figure(figsize=(6, 3.5))
        ax = fig.add_subplot(1, 1, 1)
        ax.plot([r["step"] for r in rows], [r["train_loss"] for r in rows], marker="o", ms=3)
        ax.set_xlabel("optimisation step")
        ax.set_ylabel("training objective ℓ")
        ax.set_title(f"Tuning Q, R, P ({cfg.gradient} gradient)")
        ax.grid(True, alpha=0.3)
        fig.tight_layout()
        common.write_figure(outdir / "loss_curve.png", fig, dpi=120)
        plotting.plt.close(fig)
    print(md)
    log.info("held-out NMPC objective %.6g -> %.6g (%.1f s of optimisation); results in %s",
             summary["heldout_nmpc_before"], summary["heldout_nmpc_after"], wall,
             outdir)  # fmt: skip
    return summary


@hydra.main(version_base=None, config_path="../conf", config_name="tune")
def main(cfg: DictConfig) -> None:
    track.main_guarded(run, cfg)


if __name__ == "__main__":
    main()
