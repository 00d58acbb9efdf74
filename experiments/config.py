"""Structured configs of the closed-loop experiments and the builders that turn them into
typed nmpc_jax objects. Config stays here, at the edge: the library never sees Hydra.

The dataclasses are registered in Hydra's ConfigStore as the schema of conf/track.yaml (and
conf/sea_trial.yaml), so a misspelt key or a value of the wrong type fails at composition with
the key named; `validate` then checks ranges and names the key of any value out of range.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import jax.numpy as jnp
from hydra.core.config_store import ConfigStore
from omegaconf import MISSING, OmegaConf

import nmpc_jax as nj
from nmpc_jax.problem import DEFAULT_SCALES

GRADIENTS = ("adjoint", "ad")
TAILS = ("repeat", "trim")
SCENARIOS = ("no_current", "current", "current_aware", "current_told")


@dataclasses.dataclass
class VehicleConfig:
    """The fields of `nmpc_jax.Vehicle` (SI units) plus a name; the values come from the
    `vehicle` config group (conf/vehicle/<name>.yaml), so none is defaulted here."""

    name: str = MISSING
    m: float = MISSING
    I_z: float = MISSING
    X_udot: float = MISSING
    Y_vdot: float = MISSING
    N_rdot: float = MISSING
    X_u: float = MISSING
    X_uu: float = MISSING
    Y_v: float = MISSING
    Y_vv: float = MISSING
    N_r: float = MISSING
    N_rr: float = MISSING
    l: float = MISSING
    k_T: float = MISSING
    n_max: float = MISSING
    n_c_min: float = MISSING
    n_c_max: float = MISSING
    eps: float = MISSING


@dataclasses.dataclass
class SolverConfig:
    """`nmpc_jax.BFGSOptions`: the paper's stop rule |ΔJ̄| < cost_tol and the budget."""

    cost_tol: float = 1e-2
    grad_tol: float = 1e-8
    max_iterations: int = 100
    max_evaluations: int = 1000
    c1: float = 1e-4
    c2: float = 0.9
    max_linesearch_steps: int = 20


@dataclasses.dataclass
class ControllerConfig:
    horizon: int = 30  # N
    integral: bool = True  # integral action on the position error
    gradient: str = "adjoint"  # adjoint | ad
    tail: str = "repeat"  # last warm-start entry: repeat | trim
    keep_hessian: bool = False  # warm start the BFGS matrix too (shifted)
    frozen: bool = False  # the paper's frozen current trim instead of the preview
    integral_limit: float = 10.0  # anti-windup clip of x_i [m s]
    integral_gate: float = 2.0  # integrate only while the position error is below [m]
    realtime: bool = True  # wall-clock runner (real solve times) instead of the jitted scan
    budget: float | None = None  # wall-clock budget per step [s]; null: 1.25 T_s
    chunk: int = 2  # BFGS iterations per jitted call of the wall-clock runner
    lqr: bool = True  # also run the LQR gain-switching baseline


@dataclasses.dataclass
class WeightsConfig:
    """Bryson scales (largest acceptable excursion; Q_jj = 1/scale²) and the terminal weight."""

    nu: list[float] = dataclasses.field(default_factory=lambda: list(DEFAULT_SCALES["nu"]))
    eta: list[float] = dataclasses.field(default_factory=lambda: list(DEFAULT_SCALES["eta"]))
    integral: list[float] = dataclasses.field(
        default_factory=lambda: list(DEFAULT_SCALES["integral_scale"])
    )
    delay: list[float] = dataclasses.field(default_factory=lambda: list(DEFAULT_SCALES["delay"]))
    input: list[float] = dataclasses.field(
        default_factory=lambda: list(DEFAULT_SCALES["input_scale"])
    )
    terminal: str = "riccati"  # riccati: P from the DARE at the first section's trim | scaled
    terminal_factor: float = 10.0  # P = factor · Q when terminal = scaled


@dataclasses.dataclass
class InitialConfig:
    eta: list[float] = dataclasses.field(default_factory=lambda: [0.0, -1.0, -math.pi / 4])
    nu: list[float] = dataclasses.field(default_factory=lambda: [0.6, 0.0, 0.0])


@dataclasses.dataclass
class ScenarioConfig:
    name: str = "no_current"
    current: list[float] = dataclasses.field(default_factory=lambda: [0.0, 0.0, 0.0])
    current_aware: bool = False  # recompute the trims for the known current
    predictor_current: bool = False  # tell the predictor the current (error-model term)


@dataclasses.dataclass
class PlantConfig:
    substeps: int = 4  # RK4 sub-steps per T_s
    motor_time_constant: float = 0.0  # first-order propeller lag [s]
    pose_noise: list[float] = dataclasses.field(default_factory=lambda: [0.0, 0.0, 0.0])
    velocity_noise: list[float] = dataclasses.field(default_factory=lambda: [0.0, 0.0, 0.0])
    mismatch: float = 0.0  # relative error of every hydrodynamic coefficient and k_T


def _default_scenarios() -> list[ScenarioConfig]:
    return [
        ScenarioConfig("no_current", [0.0, 0.0, 0.0]),
        ScenarioConfig("current", [-0.1, 0.2, 0.0]),
        ScenarioConfig("current_aware", [-0.1, 0.2, 0.0], current_aware=True),
        ScenarioConfig("current_told", [-0.1, 0.2, 0.0], predictor_current=True),
    ]


@dataclasses.dataclass
class TrackConfig:
    vehicle: VehicleConfig = dataclasses.field(default_factory=VehicleConfig)
    sample_time: float = 0.2  # T_s [s]
    controller: ControllerConfig = dataclasses.field(default_factory=ControllerConfig)
    solver: SolverConfig = dataclasses.field(default_factory=SolverConfig)
    weights: WeightsConfig = dataclasses.field(default_factory=WeightsConfig)
    initial: InitialConfig = dataclasses.field(default_factory=InitialConfig)
    plant: PlantConfig = dataclasses.field(default_factory=PlantConfig)
    scenario_list: list[ScenarioConfig] = dataclasses.field(default_factory=_default_scenarios)
    scenarios: list[str] = dataclasses.field(default_factory=lambda: list(SCENARIOS))
    duration: float | None = None  # seconds to simulate; null: the whole reference (327 s)
    seed: int = 0  # explicit key of the measurement noise
    plots: bool = True


ConfigStore.instance().store(name="track_schema", node=TrackConfig)


def to_object(cfg) -> TrackConfig:
    """The typed TrackConfig of a composed DictConfig."""
    return OmegaConf.to_object(cfg)


# ------------------------------------------------------------------------------ validation


def validate(cfg: TrackConfig) -> None:
    """Raise ValueError naming the first key whose value is out of range."""

    def need(ok: bool, key: str, rule: str, got: Any) -> None:
        if not ok:
            raise ValueError(f"{key}: {rule}, got {got!r}")

    def vector(key: str, value, size: int) -> None:
        need(
            len(value) == size and all(math.isfinite(float(v)) for v in value),
            key,
            f"must be a list of {size} finite numbers",
            value,
        )

    need(
        cfg.sample_time > 0 and math.isfinite(cfg.sample_time),
        "sample_time",
        "must be > 0 s",
        cfg.sample_time,
    )
    c = cfg.controller
    need(c.horizon >= 1, "controller.horizon", "must be an integer ≥ 1", c.horizon)
    need(
        c.gradient in GRADIENTS,
        "controller.gradient",
        f"unknown option, allowed: {list(GRADIENTS)}",
        c.gradient,
    )
    need(c.tail in TAILS, "controller.tail", f"unknown option, allowed: {list(TAILS)}", c.tail)
    need(c.integral_limit > 0, "controller.integral_limit", "must be > 0 m s", c.integral_limit)
    need(c.integral_gate > 0, "controller.integral_gate", "must be > 0 m", c.integral_gate)
    need(c.budget is None or c.budget >= 0, "controller.budget", "must be ≥ 0 s or null", c.budget)
    need(c.chunk >= 1, "controller.chunk", "must be an integer ≥ 1", c.chunk)
    s = cfg.solver
    need(
        s.max_iterations >= 1,
        "solver.max_iterations",
        "the budget must allow at least one iteration (≥ 1)",
        s.max_iterations,
    )
    need(s.max_evaluations >= 2, "solver.max_evaluations", "must be ≥ 2", s.max_evaluations)
    need(s.cost_tol >= 0, "solver.cost_tol", "must be ≥ 0", s.cost_tol)
    need(s.grad_tol >= 0, "solver.grad_tol", "must be ≥ 0", s.grad_tol)
    need(0 < s.c1 < s.c2 < 1, "solver.c1", "the Wolfe constants need 0 < c1 < c2 < 1", (s.c1, s.c2))
    need(
        s.max_linesearch_steps >= 1,
        "solver.max_linesearch_steps",
        "must be ≥ 1",
        s.max_linesearch_steps,
    )
    w = cfg.weights
    for key, size in (("nu", 3), ("eta", 3), ("integral", 2), ("delay", 2), ("input", 2)):
        value = getattr(w, key)
        vector(f"weights.{key}", value, size)
        need(all(v > 0 for v in value), f"weights.{key}", "scales must be > 0", value)
    need(
        w.terminal in ("riccati", "scaled"),
        "weights.terminal",
        "unknown option, allowed: ['riccati', 'scaled']",
        w.terminal,
    )
    need(w.terminal_factor > 0, "weights.terminal_factor", "must be > 0", w.terminal_factor)
    vector("initial.eta", cfg.initial.eta, 3)
    vector("initial.nu", cfg.initial.nu, 3)
    p = cfg.plant
    need(p.substeps >= 1, "plant.substeps", "must be an integer ≥ 1", p.substeps)
    need(
        p.motor_time_constant >= 0,
        "plant.motor_time_constant",
        "must be ≥ 0 s",
        p.motor_time_constant,
    )
    need(0 <= p.mismatch < 1, "plant.mismatch", "must be in [0, 1)", p.mismatch)
    for key in ("pose_noise", "velocity_noise"):
        vector(f"plant.{key}", getattr(p, key), 3)
        need(
            all(v >= 0 for v in getattr(p, key)),
            f"plant.{key}",
            "standard deviations must be ≥ 0",
            getattr(p, key),
        )
    names = [sc.name for sc in cfg.scenario_list]
    need(len(set(names)) == len(names), "scenario_list", "scenario names must be unique", names)
    for i, sc in enumerate(cfg.scenario_list):
        vector(f"scenario_list[{i}].current", sc.current, 3)
    need(
        cfg.duration is None or cfg.duration >= cfg.sample_time,
        "duration",
        "must be ≥ sample_time or null",
        cfg.duration,
    )
    need(len(cfg.scenarios) >= 1, "scenarios", "select at least one scenario", cfg.scenarios)
    for name in cfg.scenarios:
        need(
            name in names,
            "scenarios",
            f"unknown scenario {name!r}, allowed: {names}",
            cfg.scenarios,
        )


def steps(cfg: TrackConfig, ref) -> int | None:
    """Samples to simulate: all the reference has, or `duration` of them."""
    available = ref.time.shape[0] - 1 - cfg.controller.horizon
    if cfg.duration is None:
        return available
    return min(available, int(round(cfg.duration / cfg.sample_time)))


def selected_scenarios(cfg: TrackConfig) -> list[ScenarioConfig]:
    by_name = {sc.name: sc for sc in cfg.scenario_list}
    return [by_name[name] for name in cfg.scenarios]


# -------------------------------------------------------------------------------- builders


def build_vehicle(vcfg: VehicleConfig):
    fields = {k: v for k, v in dataclasses.asdict(vcfg).items() if k != "name"}
    return nj.vehicle_from_mapping(fields)


def build_weights(cfg: TrackConfig, vehicle, trim):
    w = cfg.weights
    c = cfg.controller
    return nj.bryson_weights(
        c.integral,
        nu=w.nu,
        eta=w.eta,
        integral_scale=w.integral,
        delay=w.delay,
        input_scale=w.input,
        terminal=w.terminal,
        terminal_factor=w.terminal_factor,
        vehicle=vehicle,
        sample_time=cfg.sample_time,
        trim=trim,
    )


def build_reference(cfg: TrackConfig, vehicle, scenario: ScenarioConfig):
    return nj.piecewise_reference(
        vehicle,
        nj.paper_sections(),
        cfg.sample_time,
        cfg.controller.horizon,
        current=scenario.current,
        current_aware=scenario.current_aware,
    )


def build_controllers(cfg: TrackConfig, vehicle, scenario: ScenarioConfig):
    """(NMPC, LQRSwitching or None) for a scenario, sharing Q and R."""
    c, s = cfg.controller, cfg.solver
    trims = nj.section_trims(vehicle, nj.paper_sections())
    weights = build_weights(cfg, vehicle, trims[0])
    predictor_current = scenario.current if scenario.predictor_current else [0.0, 0.0, 0.0]
    prob = nj.TrackingProblem(
        vehicle=vehicle,
        horizon=c.horizon,
        sample_time=cfg.sample_time,
        integral=c.integral,
        weights=weights,
        current=jnp.asarray(predictor_current, dtype=float),
    )
    options = nj.BFGSOptions(
        cost_tol=s.cost_tol,
        grad_tol=s.grad_tol,
        max_iterations=s.max_iterations,
        max_evaluations=s.max_evaluations,
        c1=s.c1,
        c2=s.c2,
        max_linesearch_steps=s.max_linesearch_steps,
    )
    nmpc = nj.NMPC(
        prob,
        options,
        integral_limit=c.integral_limit,
        integral_gate=c.integral_gate,
        gradient=c.gradient,
        tail=c.tail,
        keep_hessian=c.keep_hessian,
        frozen=c.frozen,
    )
    lqr = None
    if c.lqr:
        lqr = nj.LQRSwitching.from_trims(
            prob, trims, integral_limit=c.integral_limit, integral_gate=c.integral_gate
        )
    return nmpc, lqr


def build_plant(cfg: TrackConfig, vehicle, scenario: ScenarioConfig):
    p = cfg.plant
    true_vehicle = nj.perturb_vehicle(vehicle, p.mismatch) if p.mismatch > 0 else vehicle
    return nj.Plant(
        true_vehicle,
        current=jnp.asarray(scenario.current, dtype=float),
        motor_time_constant=p.motor_time_constant,
        pose_noise=jnp.asarray(p.pose_noise, dtype=float),
        velocity_noise=jnp.asarray(p.velocity_noise, dtype=float),
        substeps=p.substeps,
    )
