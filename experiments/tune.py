"""Tune the NMPC weights Q, R, P by gradient descent through the closed loop (optax).

    python experiments/tune.py                                     # defaults: conf/tune.yaml
    python experiments/tune.py gradient=unrolled steps=10
    python experiments/tune.py optimizer._target_=optax.sgd optimizer.learning_rate=0.02
    python experiments/tune.py study=short_horizon                 # conf/study/short_horizon.yaml
    python experiments/tune.py study=short_horizon hydra.run.dir=D # rerun: resumes from D
    python experiments/tune.py study=path_following                # the path-following NMPC

θ: the log-diagonals of the LDLᵀ factors of Q, R and P (and with `cholesky=true` the strictly
lower entries of the unit factors, with `scaled=true` of the scaled matrices;
`nmpc_jax.learning.tuning`), started from the configured weights (default: the project's default
weights). Each step evaluates the closed-loop objective ℓ(θ) — mean position term and squared
heading error from `loss.settle` seconds on, plus `loss.effort` × the actuation effort —
over the training scenarios (batched with vmap; each scenario may fly its own sections, and
with mode `aware` the current-aware reference of its current) and its gradient, implicit (IFT
at each solve, the default) or unrolled (`nmpc_jax.learning.differentiable`), and applies optax's
chain(clip_by_global_norm(clip), optimizer). The weights are checked symmetric positive
definite (`cost.check_spd`) at every step and written to weights_last_good.json after every
step whose loss and gradient are finite; a non-finite loss or gradient stops the run with an
error naming the step, the last good weights staying on disk. Each step logs its loss,
gradient norm and wall time.

Checkpoints: after every step checkpoint.npz (parameters, optimizer state, best parameters,
the loss curve, the configuration's fingerprint) is written atomically. With `resume=true`
(default) a run whose folder holds a checkpoint continues from it — rerun with the same
`hydra.run.dir` — and gives the same result as an uninterrupted run; `steps` may be raised to
continue a finished run, any other change of the configuration is refused.

Held-out evaluation: `heldout` (scenarios flown in-process, as training) and/or `track_runs`,
each a run of experiments/track.py as a subprocess, in <run folder>/track/<name>, with the
arguments given, `{weights}` replaced by the path of weights_after.json; their metrics are
gathered into heldout_track.md/.json and position_error_joins.png.

Path following (`task=path_following`): the controller is the path NMPC (`nj.PathNMPC`, built
as track.py builds it: `builders.build_path_nmpc`, the default path weights with
`path.speed_scale`, or `weights=from_file`), each scenario flies the path of its sections
(`path.kind=paper`; in mode `aware` told the current), the objective is the path loss
(`nj.path_loss`: cross-track error, heading against the path's tangent, effort, and
`loss.progress` × the squared relative lag behind the schedule), and the held-out
evaluation reports spec §11's metrics (`nj.path_metrics`) of the path NMPC and of the LOS
baseline (`los` defaults; the same before and after: it has no weights) in place of the LQR.
track_runs then take track.py's `task=path_following` arguments (its `weights=from_file`
loads the path NMPC's weights; heldout_track.* gathers the path NMPC's path metrics).

Training uses the chosen gradient's controller (`DifferentiableNMPC`: in implicit mode its
forward pass is the NMPC's own; in unrolled mode it is the unrolled solver); the held-out
evaluation always uses the plain `nmpc_jax.NMPC` with the configured solver options.

Outputs in the run folder: loss_curve.png, loss_curve.csv (step, training loss, gradient
norm, wall time, smallest eigenvalues of Q, R, P), weights_before.json, weights_after.json
(the weights of the lowest training loss; loadable by track.py with `weights=from_file`),
weights_last_good.json, checkpoint.npz, heldout.json and heldout.md (the held-out objective
and `nmpc_jax.tracking_metrics` of the NMPC and of the LQR gain-switching baseline, each with
the weights before and after; the LQR uses Q and R), heldout_track.*, summary.json.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import logging
import math
import os
import pathlib
import resource
import subprocess
import sys
import time
from typing import Any

import hydra
import jax
import jax.numpy as jnp
import numpy as np
import optax
from hydra.core.config_store import ConfigStore
from omegaconf import MISSING, DictConfig

import nmpc_jax as nj
from experiments import builders, checkpoints, common, config, track, tune_plots
from experiments.checkpoints import TrainState
from nmpc_jax.analysis import plotting
from nmpc_jax.extend import require as need
from nmpc_jax.learning.differentiable import DifferentiableNMPC, UnrolledOptions
from nmpc_jax.learning.losses import LossWeights, path_loss, tracking_loss
from nmpc_jax.learning.tuning import (
    Scenarios,
    check_weights,
    closed_loop_objective,
    spd_report,
    stack_references,
    stack_tasks,
    weight_params,
    weights_from_params,
    with_path,
    with_weights,
)

ROOT = pathlib.Path(__file__).resolve().parents[1]
SCENARIO_MODES = ("blind", "aware")
CHECKPOINT = "checkpoint.npz"

log = logging.getLogger(__name__)


@dataclasses.dataclass
class ScenarioSpec:
    """One closed-loop scenario: the plant's current ν_f [m/s], initial pose and velocity, its
    own sections (null: the top-level `sections`), and how the controller uses the current:
    blind (nominal reference, predictor blind) or aware (the current-aware reference of
    `piecewise_reference`, trims recomputed for the current; the predictor's error model
    stays current-free, as track.py's current_aware case)."""

    current: list[float] = dataclasses.field(default_factory=lambda: [0.0, 0.0, 0.0])
    eta: list[float] = dataclasses.field(default_factory=lambda: [0.0, -1.0, -0.3])
    nu: list[float] = dataclasses.field(default_factory=lambda: [0.8, 0.0, 0.0])
    sections: list[config.SectionConfig] | None = None
    mode: str = "blind"  # blind | aware


@dataclasses.dataclass
class UnrolledConfig:
    iterations: int = 150  # BFGS iterations per solve
    trials: int = 8  # line-search trials per iteration


@dataclasses.dataclass
class LossConfig:
    heading: float = 1.0  # w_ψ [m²/rad²]
    effort: float = 1e-4  # w_u [m²/(rad/s)²]
    settle: float = 0.0  # [s] left out of the tracking terms at the start of each loop
    position: str = "squared"  # squared: ‖e‖² | norm: ‖e‖ (smoothed), the reported metric
    progress: float = 0.0  # w_s of the squared relative schedule lag (task=path_following)


@dataclasses.dataclass
class TrackRun:
    """A held-out run of experiments/track.py: a name (its folder) and its arguments, in which
    `{weights}` stands for the path of the tuned weights_after.json."""

    name: str = MISSING
    args: list[str] = dataclasses.field(default_factory=list)
    plot: bool = True  # in position_error_joins.png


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
    scaled: bool = (
        False  # factorise diag(s)⁻¹ A diag(s)⁻¹, s = √diag(A₀) (nmpc_jax.learning.tuning)
    )
    optimizer: Any = dataclasses.field(
        default_factory=lambda: {"_target_": "optax.adam", "learning_rate": 0.05}
    )
    clip: float = 1.0  # optax.clip_by_global_norm
    steps: int = 30  # optimisation steps
    loss: LossConfig = dataclasses.field(default_factory=LossConfig)
    train: list[ScenarioSpec] = dataclasses.field(default_factory=list)
    heldout: list[ScenarioSpec] = dataclasses.field(default_factory=list)
    track_runs: list[TrackRun] = dataclasses.field(default_factory=list)
    resume: bool = True  # continue from checkpoint.npz in the run folder, if there is one
    plots: bool = True
    # JAX's persistent compilation cache (common.compile_cache; conf: ${jax_compile_cache:})
    compile_cache: str | None = None
    task: str = "tracking"  # tracking | path_following (the path NMPC on its sections' paths)
    path: config.PathConfig = dataclasses.field(default_factory=config.PathConfig)


ConfigStore.instance().store(name="tune_schema", node=TuneConfig)


class NonFiniteGradient(ValueError):
    """The loss or its gradient is not finite: the run stops, keeping the last good weights."""


def validate(cfg: TuneConfig) -> None:
    """Raise ValueError naming the first key out of range: the types and the tuning's own rules
    here; the library checks the rest as it builds the NMPC, its differentiable form, the loss
    and each scenario's plant and initial state (`config.named` maps its keys to these)."""
    config.check_types(cfg, TuneConfig)
    need(cfg.task in config.TASKS, "task", f"unknown option, allowed: {list(config.TASKS)}",
         cfg.task)  # fmt: skip
    if cfg.task == "tracking":
        need(cfg.loss.progress == 0, "loss.progress", "only task=path_following reads it (the "
             "lag behind a path's schedule)", cfg.loss.progress)  # fmt: skip
        need(cfg.path == config.PathConfig(), "path", "only task=path_following reads it",
             dataclasses.asdict(cfg.path))  # fmt: skip
    else:
        need(cfg.path.kind == "paper", "path.kind", "tune.py flies the path of each "
             "scenario's sections: only 'paper'", cfg.path.kind)  # fmt: skip
    need(cfg.samples >= 1, "samples", "must be an integer ≥ 1", cfg.samples)
    need(cfg.steps >= 1, "steps", "must be an integer ≥ 1", cfg.steps)
    need(cfg.clip > 0, "clip", "must be > 0", cfg.clip)
    need(len(cfg.train) >= 1, "train", "needs at least one scenario", cfg.train)
    need(len(cfg.heldout) + len(cfg.track_runs) >= 1, "heldout",
         "needs at least one scenario (or track_runs)", cfg.heldout)  # fmt: skip
    need(isinstance(cfg.optimizer, dict) and "_target_" in cfg.optimizer, "optimizer",
         "must be a mapping with a _target_ (e.g. optax.adam)", cfg.optimizer)  # fmt: skip
    for group in ("train", "heldout"):
        for i, sc in enumerate(getattr(cfg, group)):
            need(sc.mode in SCENARIO_MODES, f"{group}[{i}].mode",
                 f"unknown option, allowed: {list(SCENARIO_MODES)}", sc.mode)  # fmt: skip
            need(sc.sections is None or len(sc.sections) >= 1, f"{group}[{i}].sections",
                 "null (the top-level sections) or at least one section", sc.sections)  # fmt: skip
    names = [r.name for r in cfg.track_runs]
    for i, r in enumerate(cfg.track_runs):
        need(bool(r.name) and "/" not in r.name and names.count(r.name) == 1,
             f"track_runs[{i}].name", "must be a unique folder name", r.name)  # fmt: skip
    s = cfg.solver
    need(s.max_iterations >= 1, "solver.max_iterations", "must be ≥ 1", s.max_iterations)
    need(s.grad_tol >= 0, "solver.grad_tol", "must be ≥ 0", s.grad_tol)
    need(s.cost_tol >= 0, "solver.cost_tol", "must be ≥ 0", s.cost_tol)
    tc, case = _track_view(cfg), config.Case("tune", (0.0, 0.0, 0.0), "blind")
    # the library's keys that differ from this config's (its groups are flat)
    keys = {
        "mode": "gradient",
        "controller.integral_limit": "integral_limit",
        "controller.integral_gate": "integral_gate",
        "weights.integral_scale": "weights.integral",
        "weights.input_scale": "weights.input",
    }
    with config.named(keys):
        vehicle = builders.build_vehicle(cfg.vehicle)
        trims = nj.section_trims(vehicle, builders.build_sections(tc))
        if cfg.task == "path_following":
            nmpc = builders.build_path_nmpc(tc, vehicle, builders.build_path(tc, vehicle))
        else:
            nmpc = builders.build_nmpc(tc, builders.build_problem(tc, vehicle, case, trims))
        unrolled = UnrolledOptions(cfg.unrolled.iterations, cfg.unrolled.trials)
        DifferentiableNMPC(nmpc, cfg.gradient, unrolled)
        loss_weights(cfg)
    need(0 <= cfg.loss.settle < cfg.samples * cfg.sample_time, "loss.settle",
         f"must be in [0, samples × sample_time = {cfg.samples * cfg.sample_time:g} s)",
         cfg.loss.settle)  # fmt: skip
    for group in ("train", "heldout"):
        for i, sc in enumerate(getattr(cfg, group)):
            spec = ("plant.current", "current"), ("eta0", "eta"), ("nu0", "nu")
            with config.named({lib: f"{group}[{i}].{key}" for lib, key in spec}):
                plant = nj.Plant(vehicle, current=jnp.asarray(sc.current, dtype=float))
                nj.plant_initial_state(plant, sc.eta, sc.nu, trims[0].n)


def _track_view(cfg: TuneConfig, sections=None) -> config.TrackConfig:
    """The TrackConfig fields the shared builders read (weights, solver, sections)."""
    tc = config.TrackConfig()
    tc.sample_time = cfg.sample_time
    tc.controller.integral = cfg.integral
    tc.controller.horizon = cfg.horizon
    tc.controller.integral_limit = cfg.integral_limit
    tc.controller.integral_gate = cfg.integral_gate
    tc.weights = cfg.weights
    tc.solver = cfg.solver
    tc.scenario = config.ScenarioConfig(name="tune", sections=sections or cfg.sections)
    tc.task, tc.path = cfg.task, cfg.path
    return tc


def loss_weights(cfg: TuneConfig) -> LossWeights:
    """The loss's weights, `loss.settle` in samples."""
    settle = int(round(cfg.loss.settle / cfg.sample_time))
    return LossWeights(cfg.loss.heading, cfg.loss.effort, settle, cfg.loss.position,
                       cfg.loss.progress)  # fmt: skip


def build(cfg: TuneConfig) -> dict:
    """Vehicle, reference, trims, initial weights, NMPC, plant, and the scenario batches.

    The initial weights (their Riccati P) and the NMPC come from the top-level `sections`;
    each scenario flies its own sections (or those) and, in mode aware, their current-aware
    reference. The references are cut to a common K + N + 1 samples and stacked. With
    task=path_following, `build_path`'s."""
    if cfg.task == "path_following":
        return build_path(cfg)
    tc = _track_view(cfg)
    vehicle = builders.build_vehicle(cfg.vehicle)
    trims = nj.section_trims(vehicle, builders.build_sections(tc))
    # the predictor's error model is current-free: blind, or aware through the reference
    case = config.Case("tune", (0.0, 0.0, 0.0), "blind")
    ref = builders.build_reference(tc, vehicle, case)
    nmpc = builders.build_nmpc(tc, builders.build_problem(tc, vehicle, case, trims))
    weights = nmpc.problem.weights
    plant = nj.Plant(vehicle)
    length = cfg.samples + cfg.horizon + 1

    def scenarios(group, specs):
        refs, lqr_trims = [], []
        for i, s in enumerate(specs):
            view = _track_view(cfg, s.sections)
            sc_case = config.Case(f"{group}[{i}]", tuple(s.current), s.mode)
            try:
                r = builders.build_reference(view, vehicle, sc_case)
            except ValueError as err:
                raise ValueError(f"{group}[{i}].sections: {err}") from None
            available = r.time.shape[0] - 1 - cfg.horizon
            if cfg.samples > available:
                raise ValueError(f"samples: must be ≤ {available} for the sections of "
                                 f"{group}[{i}], got {cfg.samples}")  # fmt: skip
            refs.append(r)
            lqr_trims.append(nj.section_trims(vehicle, builders.build_sections(view)))
        s0 = [
            nj.plant_initial_state(plant, jnp.asarray(s.eta, float), jnp.asarray(s.nu, float),
                                   r.n[0])
            for s, r in zip(specs, refs)
        ]  # fmt: skip
        currents = jnp.asarray([s.current for s in specs], dtype=float)
        batch = Scenarios(currents, jnp.stack(s0), stack_references(refs, length))
        return batch, lqr_trims

    train, _ = scenarios("train", cfg.train)
    heldout, heldout_trims = scenarios("heldout", cfg.heldout) if cfg.heldout else (None, [])
    return dict(vehicle=vehicle, trims=trims, ref=ref, weights=weights, nmpc=nmpc, plant=plant,
                train=train, heldout=heldout, heldout_trims=heldout_trims,
                track=tc)  # fmt: skip


def build_path(cfg: TuneConfig) -> dict:
    """`build`'s parts for task=path_following: the path NMPC on the top-level sections' path
    (its weights the starting point), and each scenario's `PathTask` on its own sections'
    path (told the current in mode aware), cut to K + 1 sample times and stacked (the paths
    must have one section count); the LOS baseline of the held-out evaluation."""
    tc = _track_view(cfg)
    vehicle = builders.build_vehicle(cfg.vehicle)
    blind = config.Case("tune", (0.0, 0.0, 0.0), "blind")
    task = builders.build_path_task(tc, vehicle, blind)
    nmpc = builders.build_path_nmpc(tc, vehicle, task.path)
    plant = nj.Plant(vehicle)

    def scenarios(group, specs):
        tasks = []
        for i, s in enumerate(specs):
            view = _track_view(cfg, s.sections)
            try:
                t = builders.build_path_task(view, vehicle, config.Case(f"{group}[{i}]",
                                             tuple(s.current), s.mode))  # fmt: skip
            except ValueError as err:
                raise ValueError(f"{group}[{i}].sections: {err}") from None
            available = t.time.shape[0] - 1
            if cfg.samples > available:
                raise ValueError(f"samples: must be ≤ {available} for the path of "
                                 f"{group}[{i}], got {cfg.samples}")  # fmt: skip
            tasks.append(t)
        s0 = [nj.plant_initial_state(plant, jnp.asarray(s.eta, float), jnp.asarray(s.nu, float),
                                     t.start_input) for s, t in zip(specs, tasks)]  # fmt: skip
        try:
            stacked = stack_tasks(tasks, cfg.samples + 1)
        except ValueError as err:
            raise ValueError(f"{group}{str(err).removeprefix('tasks')}") from None
        currents = jnp.asarray([s.current for s in specs], dtype=float)
        return Scenarios(currents, jnp.stack(s0), stacked)

    heldout = scenarios("heldout", cfg.heldout) if cfg.heldout else None
    return dict(vehicle=vehicle, ref=task, weights=nmpc.problem.weights, nmpc=nmpc,
                plant=plant, train=scenarios("train", cfg.train), heldout=heldout, track=tc,
                baseline=builders.build_los(tc, vehicle))  # fmt: skip


def weights_json(weights, integral: bool | None = None, inputs=("n_c", "n_d"),
                 path: bool = False) -> dict:  # fmt: skip
    """Q, R, P, their SPD report and (integral given) the state order; the delay states are
    named after the craft's `inputs` (the catamaran's n_c, n_d; the Otter's n_port, n_stbd);
    `path`: the path-following problem's, with s_e and v_e last."""
    out = {name: np.asarray(w) for name, w in zip(("Q", "R", "P"), weights)}
    if integral is not None:
        integral_states = ["x_i x", "x_i y"] if integral else []
        out["state_order"] = ["nu_e u", "nu_e v", "nu_e r", "eta_e x", "eta_e y", "eta_e psi",
                              *integral_states, *(f"x_n {n}" for n in inputs),
                              *(["s_e", "v_e"] if path else [])]  # fmt: skip
    return out | {"spd": spd_report(weights)}


def optimise(value_and_grad, params, optimizer, steps, on_step=None, *, start=None,
             on_update=None):  # fmt: skip
    """The training loop: optax updates of `params` (a pytree) up to step `steps`.

    value_and_grad(params) -> (loss, grads). on_step(step, params, loss, grad_norm), called
    after each finite evaluation before the update, may record or write; on_update(state), a
    `TrainState` after each update, may checkpoint. start: a `TrainState` to resume from
    (default: step 0 at `params`). Raises NonFiniteGradient (naming the step) on a
    non-finite loss or gradient; the params of that step are not passed to on_step. Returns
    (history: list of (loss, grad_norm, seconds), best params, best loss).
    """
    if start is None:
        start = TrainState(0, params, optimizer.init(params), params, math.inf, ())
    state = start
    for step in range(state.step, steps):
        t0 = time.perf_counter()
        loss, grads = value_and_grad(state.params)
        loss = float(loss)
        gnorm = float(optax.tree.norm(grads))
        seconds = time.perf_counter() - t0
        if not (math.isfinite(loss) and math.isfinite(gnorm)):
            raise NonFiniteGradient(
                f"step {step}: non-finite {'loss' if not math.isfinite(loss) else 'gradient'} "
                f"(loss {loss}, gradient norm {gnorm}); stopped, the last good weights are kept"
            )
        if on_step is not None:
            on_step(step, state.params, loss, gnorm)
        best, best_loss = state.best, state.best_loss
        if loss < best_loss:
            best, best_loss = state.params, loss
        updates, opt_state = optimizer.update(grads, state.opt_state, state.params)
        params = optax.apply_updates(state.params, updates)
        history = (*state.history, (loss, gnorm, seconds))
        state = TrainState(step + 1, params, opt_state, best, best_loss, history)
        if on_update is not None:
            on_update(state)
    return list(state.history), state.best, state.best_loss


@functools.partial(jax.jit, static_argnames=("steps", "loss"))
def objective_and_grad(params, basis, controller, plant, ref, scenarios, steps, loss):
    """(ℓ, ∇_θ ℓ) of `closed_loop_objective` with the weights of `params`: one compiled
    program per structure (a rerun in the same process does not recompile)."""

    def objective(p):
        ctrl = with_weights(controller, weights_from_params(p, basis))
        return closed_loop_objective(ctrl, plant, ref, scenarios, steps, loss)[0]

    return jax.value_and_grad(objective)(params)


def fingerprint(cfg: TuneConfig) -> str:
    """SHA-256 of the configuration less what a resumed run may change (steps, plots,
    resume, track_runs, compile_cache)."""
    d = dataclasses.asdict(cfg)
    for key in ("steps", "plots", "resume", "track_runs", "compile_cache"):
        d.pop(key)
    if cfg.task == "tracking":  # the tracking runs keep their fingerprints
        for key in ("task", "path"):
            d.pop(key)
        d["loss"].pop("progress")
    return hashlib.sha256(json.dumps(d, sort_keys=True, default=str).encode()).hexdigest()


# ---------------------------------------------------------------------------- evaluation


def _unstack(tree, i):
    return jax.tree_util.tree_map(lambda a: a[i], tree)


def evaluate(parts: dict, weights, cfg: TuneConfig, loss: LossWeights) -> dict:
    """Held-out closed loops of the NMPC and the LQR with `weights`: per controller the mean
    objective and the mean of each tracking metric over the scenarios (task=path_following:
    `evaluate_path`'s)."""
    if cfg.task == "path_following":
        return evaluate_path(parts, weights, cfg, loss)
    nmpc = with_weights(parts["nmpc"], weights)
    out = {}
    sc = parts["heldout"]
    lqrs = [builders.build_lqr(parts["track"], nmpc.problem, t) for t in parts["heldout_trims"]]
    for name in ("nmpc", "lqr"):
        objectives, metrics = [], []
        for i, (current, s0) in enumerate(zip(sc.current, sc.s0)):
            ctrl = nmpc if name == "nmpc" else lqrs[i]
            plant = dataclasses.replace(parts["plant"], current=current)
            traj = nj.closed_loop(ctrl, plant, _unstack(sc.ref, i), s0, steps=cfg.samples)
            objectives.append(float(tracking_loss(traj, loss)))
            metrics.append(
                nj.tracking_metrics(
                    traj,
                    cfg.sample_time,
                    solver=name == "nmpc",
                    vehicle=parts["vehicle"],
                    fixed_iterations=nmpc.options.fixed_iterations,
                )
            )
        keys = [k for k, v in metrics[0].items() if isinstance(v, (int, float))]
        out[name] = {"objective": float(np.mean(objectives)), "objectives": objectives,
                     **{k: float(np.mean([m[k] for m in metrics])) for k in keys}}  # fmt: skip
    return out


def evaluate_path(parts: dict, weights, cfg: TuneConfig, loss: LossWeights) -> dict:
    """Held-out closed loops on the scenarios' paths of the path NMPC with `weights` and of
    the LOS baseline: per controller the mean path objective and the mean over the scenarios
    of each number of `nj.tracking_metrics` (about the chosen target) and `nj.path_metrics`
    (spec §11; a completion time only where every run completed)."""
    nmpc = with_weights(parts["nmpc"], weights)
    sc, out = parts["heldout"], {}
    for name in ("nmpc", "alos"):
        objectives, metrics = [], []
        for i, (current, s0) in enumerate(zip(sc.current, sc.s0)):
            task = _unstack(sc.ref, i)
            ctrl = with_path(nmpc, task.path) if name == "nmpc" else parts["baseline"]
            plant = dataclasses.replace(parts["plant"], current=current)
            traj = nj.closed_loop(ctrl, plant, task, s0, steps=cfg.samples)
            objectives.append(float(path_loss(traj, task.path, loss)))
            tracking = nj.tracking_metrics(
                traj,
                cfg.sample_time,
                solver=name == "nmpc",
                vehicle=parts["vehicle"],
                fixed_iterations=nmpc.options.fixed_iterations,
            )
            metrics.append(tracking | nj.path_metrics(traj.state[:, :2], cfg.sample_time,
                                                      task.path))  # fmt: skip
        keys = [k for k in metrics[0] if all(isinstance(m[k], (int, float)) for m in metrics)]
        out[name] = {"objective": float(np.mean(objectives)), "objectives": objectives,
                     **{k: float(np.mean([m[k] for m in metrics])) for k in keys}}  # fmt: skip
    return out


TRACK_COLUMNS = ["run", "case", "position_error_mean_after_30s_m", "position_error_mean_m",
                 "position_error_max_m", "validity_violations", "iterations_mean",
                 "solve_time_median_s", "solve_time_p99_s"]  # fmt: skip
PATH_TRACK_COLUMNS = ["run", "case", "cross_track_error_mean_after_30s_m",
                      "cross_track_error_max_after_30s_m", "completion_time_s",
                      "along_track_speed_mean_mps", "lost", "validity_violations",
                      "iterations_mean", "solve_time_median_s"]  # fmt: skip
HELDOUT_COLUMNS = {
    "tracking": ["position_error_mean_m", "heading_error_mean_rad", "control_effort"],
    "path_following": ["cross_track_error_mean_after_30s_m", "cross_track_error_max_after_30s_m",
                       "heading_error_mean_rad", "control_effort"],
}  # fmt: skip


def run_track(cfg: TuneConfig, outdir: pathlib.Path, weights_file: pathlib.Path) -> list:
    """Each of `track_runs` as `python experiments/track.py <args>` in outdir/track/<name>;
    returns one row per (run, case) of the NMPC's metrics (with task=path_following arguments
    the path NMPC's, spec §11's among them). A run is skipped if its folder
    holds a complete run of the same arguments and the same weights file contents
    (track/runs.json records them), so that a rerun of a finished study does not redo it."""
    rows = []
    digest = hashlib.sha256(weights_file.read_bytes()).hexdigest()
    manifest_path = outdir / "track" / "runs.json"
    manifest = json.loads(manifest_path.read_text()) if manifest_path.is_file() else {}
    for i, r in enumerate(cfg.track_runs):
        folder = outdir / "track" / r.name
        args = [a.replace("{weights}", str(weights_file)) for a in r.args]
        record = {"args": args, "weights_sha256": digest}
        seen = manifest.get(r.name, {})
        if not (common.is_complete(folder) and all(seen.get(k) == v for k, v in record.items())):
            cmd = [sys.executable, str(ROOT / "experiments" / "track.py"), *args,
                   f"hydra.run.dir={folder}"]  # fmt: skip
            log.info("held-out run %s: python experiments/track.py %s", r.name, " ".join(args))
            t0 = time.perf_counter()
            done = subprocess.run(cmd, capture_output=True, text=True, env=os.environ.copy())
            if done.returncode != 0:
                raise ValueError(f"track_runs[{i}] ({r.name}): track.py exited with "
                                 f"{done.returncode}: {done.stderr.strip()[-2000:]}")  # fmt: skip
            record["wall_time_s"] = time.perf_counter() - t0
            log.info("held-out run %s: %.1f s", r.name, record["wall_time_s"])
            manifest[r.name] = record
            common.write_json(manifest_path, manifest)
        metrics = json.loads((folder / "metrics.json").read_text())
        for case, per in metrics.items():
            if "nmpc" in per:
                rows.append({"run": r.name, "case": case, "args": " ".join(args), **per["nmpc"]})
    return rows


# ----------------------------------------------------------------------------------- run


def _peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def run(cfg: TuneConfig) -> dict:
    common.enable_x64()
    validate(cfg)
    outdir = common.output_dir()
    t_job = time.perf_counter()
    parts = build(cfg)
    inputs = parts["vehicle"].input_names  # names the delay states in the weights files
    loss = loss_weights(cfg)
    on_path = cfg.task == "path_following"
    nx, nu = parts["nmpc"].problem.state_dim, parts["nmpc"].problem.input_dim
    check_weights(parts["weights"], nx, nu)
    params, basis = weight_params(parts["weights"], cholesky=cfg.cholesky, scaled=cfg.scaled)
    ctrl = DifferentiableNMPC(
        parts["nmpc"], cfg.gradient, UnrolledOptions(cfg.unrolled.iterations, cfg.unrolled.trials)
    )
    plant, ref, train = parts["plant"], parts["ref"], parts["train"]

    def value_and_grad(p):
        return objective_and_grad(p, basis, ctrl, plant, ref, train, cfg.samples, loss)

    optimizer = optax.chain(
        optax.clip_by_global_norm(cfg.clip), hydra.utils.instantiate(dict(cfg.optimizer))
    )
    before = weights_json(parts["weights"], cfg.integral, inputs, on_path)
    common.write_json(outdir / "weights_before.json", before)

    fprint = fingerprint(cfg)
    ckpt = outdir / CHECKPOINT
    start, rows, wall_before = None, [], 0.0
    if cfg.resume and ckpt.is_file():
        template = TrainState(0, params, optimizer.init(params), params, math.inf, ())
        start, rows, wall_before = checkpoints.load(ckpt, template, fprint)
        log.info("resuming from %s at step %d of %d", ckpt, start.step, cfg.steps)

    pending = {}

    def on_step(step, p, value, gnorm):
        weights = weights_from_params(p, basis)
        check_weights(weights, nx, nu)  # SPD at every step (by construction; checked anyway)
        spd = spd_report(weights)
        pending.update({f"min_eig_{k}": v["min_eigenvalue"] for k, v in spd.items()})
        common.write_json(outdir / "weights_last_good.json",
                          {"step": step, "train_loss": value,
                           **weights_json(weights, cfg.integral, inputs, on_path)})  # fmt: skip

    t_loop = time.perf_counter()

    def on_update(state: TrainState):
        step = state.step - 1
        value, gnorm, seconds = state.history[-1]
        rows.append({"step": step, "train_loss": value, "grad_norm": gnorm, "seconds": seconds,
                     **pending})  # fmt: skip
        common.write_table(rows, outdir / "loss_curve.csv", None)
        checkpoints.save(ckpt, state, rows, fprint, wall_before + time.perf_counter() - t_loop)
        log.info("step %3d/%d  loss %.6g  |grad| %.3g  %.2f s/step  (best %.6g)", step + 1,
                 cfg.steps, value, gnorm, seconds, state.best_loss)  # fmt: skip

    try:
        _, best, best_loss = optimise(value_and_grad, params, optimizer, cfg.steps, on_step,
                                      start=start, on_update=on_update)  # fmt: skip
    except NonFiniteGradient as err:
        common.write_table(rows, outdir / "loss_curve.csv", None)
        raise NonFiniteGradient(f"{err} in {outdir / 'weights_last_good.json'}") from None
    wall = wall_before + time.perf_counter() - t_loop
    common.write_table(rows, outdir / "loss_curve.csv", None)
    after = weights_from_params(best, basis)
    check_weights(after, nx, nu)
    after_file = common.write_json(
        outdir / "weights_after.json",
        {"train_loss": best_loss, "horizon": cfg.horizon, "integral": cfg.integral,
         **({"task": cfg.task} if on_path else {}),
         **weights_json(after, cfg.integral, inputs, on_path)},
    )  # fmt: skip

    summary = {
        "gradient": cfg.gradient,
        "optimizer": dict(cfg.optimizer),
        "steps": cfg.steps,
        "horizon": cfg.horizon,
        "samples": cfg.samples,
        "train_scenarios": len(cfg.train),
        "parameters": int(sum(np.size(a) for a in jax.tree_util.tree_leaves(params))),
        "train_loss_first": rows[0]["train_loss"],
        "train_loss_best": best_loss,
        "optimisation_wall_time_s": wall,
        "first_step_s": rows[0]["seconds"],
        "step_median_s": float(np.median([r["seconds"] for r in rows[1:]] or [math.nan])),
        "peak_rss_mb": _peak_rss_mb(),
    }
    if parts["heldout"] is not None:
        heldout = {"before": evaluate(parts, parts["weights"], cfg, loss),
                   "after": evaluate(parts, after, cfg, loss)}  # fmt: skip
        columns = HELDOUT_COLUMNS[cfg.task]
        table = [{"weights": when, "controller": name, "objective": m["objective"],
                  **{k: m.get(k) for k in columns}}
                 for when, per in heldout.items() for name, m in per.items()]  # fmt: skip
        print(common.write_table(table, None, outdir / "heldout.md"))
        common.write_json(outdir / "heldout.json", heldout)
        for when, per in heldout.items():  # heldout_nmpc_before, heldout_lqr_after, …
            summary |= {f"heldout_{name}_{when}": m["objective"] for name, m in per.items()}
        if on_path:
            key = "cross_track_error_mean_after_30s_m"
            summary |= {f"heldout_nmpc_{key}_{when}": per["nmpc"][key]
                        for when, per in heldout.items()}  # fmt: skip
    if cfg.track_runs:
        t0 = time.perf_counter()
        track_rows = run_track(cfg, outdir, after_file)
        common.write_json(outdir / "heldout_track.json", track_rows)
        columns = PATH_TRACK_COLUMNS if on_path else TRACK_COLUMNS
        print(common.write_table(track_rows, outdir / "heldout_track.csv",
                                 outdir / "heldout_track.md", columns))  # fmt: skip
        summary["track_runs_wall_time_s"] = time.perf_counter() - t0
        keys = columns[2:]
        summary["heldout_track"] = {
            f"{r['run']}/{r['case']}": {k: r.get(k) for k in keys} for r in track_rows
        }
        if cfg.plots and not on_path:  # the paper's section joins in time: a tracking figure
            fig = tune_plots.joins_figure(outdir, [r.name for r in cfg.track_runs if r.plot])
            if fig is not None:
                common.write_figure(outdir / "position_error_joins.png", fig, dpi=120)
                plotting.plt.close(fig)
    summary["job_wall_time_s"] = time.perf_counter() - t_job
    common.write_json(outdir / "summary.json", summary)
    if cfg.plots:
        what = "the path NMPC's " if on_path else ""
        fig = tune_plots.loss_figure(
            rows, f"Tuning {what}Q, R, P ({cfg.gradient} gradient, N = {cfg.horizon})"
        )
        common.write_figure(outdir / "loss_curve.png", fig, dpi=120)
        plotting.plt.close(fig)
        fig = tune_plots.weights_figure(
            parts["weights"], after, weights_json(after, cfg.integral, inputs, on_path)
        )
        common.write_figure(outdir / "weights_change.png", fig, dpi=120)
        plotting.plt.close(fig)
    log.info("training objective %.6g -> %.6g (%.1f s of optimisation); results in %s",
             summary["train_loss_first"], best_loss, wall, outdir)  # fmt: skip
    return summary


@hydra.main(version_base=None, config_path="../conf", config_name="tune")
def main(cfg: DictConfig) -> None:
    track.main_guarded(run, cfg)


if __name__ == "__main__":
    main()
