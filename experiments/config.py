"""Structured configs of the closed-loop experiments and their checks (the builders that turn
them into typed nmpc_jax objects are `experiments.builders`). Config stays here, at the edge:
the library never sees Hydra.

The dataclasses are registered in Hydra's ConfigStore as the schema of conf/track.yaml (and
conf/sea_trial.yaml), so a misspelt key or a value of the wrong type fails at composition with
the key named. `validate` checks what is the config's own (the types of a config built without
Hydra, the choices of a group, the rules between groups) and builds the library objects once:
each checks its own values, and `named` re-raises its error under the config's key.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from collections.abc import Mapping

import jax.numpy as jnp
from hydra.core.config_store import ConfigStore
from omegaconf import MISSING, DictConfig, OmegaConf

import nmpc_jax as nj
from experiments import common
from experiments.builders import (
    CRAFT_FIELDS,
    LIBRARY_KEYS,
    bounds_names,
    build_estimator,
    build_faults,
    build_initial_state,
    build_lqr,
    build_path_controllers,
    build_plant,
    build_problem,
    build_reference,
    build_sections,
    build_solver,
    build_vehicle,
    build_wave_model,
    named,
    nmpc_alone,
    sensor_noise,
    tracking_weights,
)
from nmpc_jax.estimation.estimator import DEFAULT_INITIAL_STD, DEFAULT_PROCESS_NOISE
from nmpc_jax.extend import is_int, is_number
from nmpc_jax.extend import require as need
from nmpc_jax.model.catamaran.parameters import VEHICLES
from nmpc_jax.ocp.problem import BRYSON_SCALES
from nmpc_jax.sim.realtime import DEFAULT_ABORT_POLICY, check_runner_arguments

# the allowed names that exist only here, at the edge (the library checks its own)
KINDS = ("nmpc", "lqr")
MODES = ("blind", "aware", "told", "estimated")
WEIGHT_SOURCES = ("bryson", "file")
TASKS = ("tracking", "path_following")
PATHS = ("paper", "waypoints")


def _listed(values):
    """A list field whose default is a copy of `values` (the library's defaults, where it has
    them)."""
    return dataclasses.field(default_factory=lambda: list(values))


def _vehicle_fields():
    """name, craft, the parameters both kinds have (required), then each kind's own (null for
    the other kind), in the library's order and with its types."""
    cat, otter = CRAFT_FIELDS["catamaran"], CRAFT_FIELDS["otter"]
    hints = typing.get_type_hints(nj.Otter)
    both = [(f, float, dataclasses.field(default=MISSING)) for f in cat if f in otter]
    own = [f for f in (*cat, *otter) if not (f in cat and f in otter)]
    return [
        ("name", str, dataclasses.field(default=MISSING)),
        ("craft", str, dataclasses.field(default="catamaran")),  # catamaran | otter
        *both,
        *((f, hints.get(f, float) | None, dataclasses.field(default=None)) for f in own),
    ]


VehicleConfig = dataclasses.make_dataclass("VehicleConfig", _vehicle_fields())
VehicleConfig.__doc__ = """A craft's parameters (SI units), its `craft` kind and a name; the
values come from the `vehicle` config group, so no number is defaulted here. The group's options
are the library's built-in crafts (`nmpc_jax.model.catamaran.VEHICLES` for the catamarans and
`nmpc_jax.model.otter()`, registered below, the one copy of their numbers) and any
conf/vehicle/<name>.yaml. The fields are those of `nmpc_jax.Vehicle` and `nmpc_jax.Otter`:
`craft: catamaran` takes the former, `craft: otter` the latter; the other kind's stay null."""


def _solver_fields():
    """(name, type, field) of the fields of every options class of the solvers of
    `controller.solver` (`nmpc_jax.SOLVERS`), each name once (the shared stop rules and budgets
    first, as `BFGSOptions` orders them), then `iterations_per_sample`."""
    fields, seen = [], set()
    for kind in nj.SOLVERS.values():
        for name, default in kind.options()._asdict().items():
            if name not in seen:
                seen.add(name)
                fields.append((name, type(default), dataclasses.field(default=default)))
    fields.append(("iterations_per_sample", int | None, dataclasses.field(default=None)))
    return fields


# `nmpc_jax.BFGSOptions` and `nmpc_jax.GaussNewtonOptions` as one structured config: their
# fields, types and defaults, read from the options classes (the paper's stop rule
# |ΔJ̄| < cost_tol, the budget, the line search); each solver reads the fields it has.
# iterations_per_sample (null: off; controller.solver=rti: 1): the real-time iteration of
# that many iterations per sample (`nmpc_jax.build_solver`).
SolverConfig = dataclasses.make_dataclass("SolverConfig", _solver_fields())
SolverConfig.__doc__ = (
    "The fields of `nmpc_jax.BFGSOptions` and `nmpc_jax.GaussNewtonOptions`, and "
    "iterations_per_sample (conf/solver/<name>.yaml)."
)


@dataclasses.dataclass
class RecoveryConfig:
    """The recovery supervisor (`nmpc_jax.RecoverySupervisor`): with `enabled`, the NMPC hands
    over to the LQR law of the same error model while the position error exceeds `enter` [m],
    and takes back below `leave` [m]."""

    enabled: bool = False
    enter: float = 3.0
    leave: float = 1.0


@dataclasses.dataclass
class ControllerConfig:
    kind: str = "nmpc"  # nmpc | lqr (the LQR gain-switching controller alone)
    horizon: int = 30  # N
    integral: bool = True  # integral action on the position error
    solver: str = "bfgs"  # bfgs | gauss_newton | rti (the options: the `solver` group)
    gradient: str = "adjoint"  # adjoint | ad
    tail: str = "repeat"  # last warm-start entry: repeat | trim
    keep_hessian: bool = False  # warm start the BFGS matrix too (shifted)
    frozen: bool = False  # the paper's frozen current trim instead of the preview
    integral_limit: float = 10.0  # anti-windup clip of x_i [m s]
    integral_gate: float = 2.0  # integrate only while the position error is below [m]
    realtime: bool = True  # wall-clock runner (real solve times) instead of the jitted scan
    budget: float | None = None  # wall-clock budget per step [s]; null: 1.25 T_s
    chunk: int = 2  # BFGS iterations per jitted call of the wall-clock runner
    abort_policy: str = DEFAULT_ABORT_POLICY  # command on a budget abort: iterate|keep_once|keep
    slowdown: float = 1.0  # the runner's measured times × slowdown (simulates a slower computer)
    # with kind=nmpc: also run the baselines: the LQR (same Q, R); on a path, the LOS and, on
    # the paper path, the trajectory-tracking NMPC and LQR
    baseline: bool = True
    # the NMPC hands over to the LQR law while far off (nmpc_jax.control.supervisor)
    recovery: RecoveryConfig = dataclasses.field(default_factory=RecoveryConfig)


@dataclasses.dataclass
class WeightsConfig:
    """Bryson scales (largest acceptable excursion; Q_jj = 1/scale²) and the terminal weight,
    or (source = file) Q, R, P read from a JSON file such as experiments/tune.py's
    weights_after.json (`load_weights_file`; the scales are then unused)."""

    nu: list[float] = _listed(BRYSON_SCALES["nu"])
    eta: list[float] = _listed(BRYSON_SCALES["eta"])
    integral: list[float] = _listed(BRYSON_SCALES["integral_scale"])
    delay: list[float] = _listed(BRYSON_SCALES["delay"])
    input: list[float] = _listed(BRYSON_SCALES["input_scale"])
    # riccati: P from the DARE at the first section's trim | scaled | riccati_split: the DARE
    # without the integral state, Q's block on x_i (nmpc_jax.bryson_weights)
    terminal: str = "riccati"
    terminal_factor: float = 10.0  # P = factor · Q when terminal = scaled
    source: str = "bryson"  # bryson: the scales above | file: Q, R, P from `file`
    file: str | None = None  # JSON with "Q", "R", "P" (nested lists), with source = file


@dataclasses.dataclass
class InitialConfig:
    eta: list[float] = _listed([0.0, -1.0, -math.pi / 4])
    nu: list[float] = _listed([0.6, 0.0, 0.0])


@dataclasses.dataclass
class PlantConfig:
    substeps: int = 4  # RK4 sub-steps per T_s
    # first-order propeller lag [s]; null: the craft's own (catamaran 0, the Otter's T_n = 0.1)
    motor_time_constant: float | None = None
    pose_noise: list[float] = _listed([0.0, 0.0, 0.0])
    velocity_noise: list[float] = _listed([0.0, 0.0, 0.0])
    mismatch: float = 0.0  # relative error of each of the craft's model coefficients


@dataclasses.dataclass
class SectionConfig:
    speed: float = MISSING  # V [m/s]
    yaw_rate_deg: float = MISSING  # r [deg/s], < 0 turns to port
    duration: float = MISSING  # [s]
    start: list[float] | None = None  # [x, y, ψ] the section must start at (checked)


@dataclasses.dataclass
class ScenarioConfig:
    """The trajectory, the initial state and the plant (conf/scenario/)."""

    name: str = MISSING
    sections: list[SectionConfig] = MISSING
    initial: InitialConfig = dataclasses.field(default_factory=InitialConfig)
    plant: PlantConfig = dataclasses.field(default_factory=PlantConfig)
    duration: float | None = None  # seconds to simulate; null: the whole reference


def _open_cases() -> DictConfig:
    """An empty name → [V_x, V_y, 0] mapping that takes new names on the command line.

    Hydra composes in struct mode, where a key the config lacks needs `+`; this node opts out
    of it (the flag of a node overrides its parent's), so `current.cases.<name>=[vx, vy, 0]`
    adds a case. Its type stays dict[str, list[float]]: a value that is not a list of numbers
    still fails at composition. (A CurrentConfig built in Python holds this node, a Mapping,
    until it gets cases of its own; a composed one holds a dict after `to_object`.)"""
    cases = dict[str, list[float]]
    node = DictConfig({}, key_type=str, element_type=list[float], ref_type=cases, is_optional=False)
    OmegaConf.set_struct(node, False)
    return node


@dataclasses.dataclass
class CurrentConfig:
    """Named current vectors ν_f [m/s] (conf/current/), optionally a speed × direction grid,
    and how the controllers may use a nonzero current: blind (the paper: the predictor does
    not know it), aware (trims recomputed for it), told (the error model is told it). A new
    case needs no `+`: `current.cases.<name>=[vx, vy, 0]`."""

    name: str = MISSING
    cases: dict[str, list[float]] = dataclasses.field(default_factory=_open_cases)
    grid_speeds: list[float] = dataclasses.field(default_factory=list)  # [m/s]
    grid_directions_deg: list[float] = dataclasses.field(default_factory=list)  # from north
    modes: list[str] = dataclasses.field(default_factory=lambda: ["blind"])


@dataclasses.dataclass
class SensorsConfig:
    """The sensor suite (conf/sensors/, spec §9): `paper`, y = [η, ν_r] (noise null: the
    scenario's plant pose_noise and velocity_noise, as before; a list replaces them), or
    `gnss`, y = [x, y, ψ, ẋ, ẏ, r] over ground (needs current.modes [estimated]). noise: the
    6 channels' std."""

    suite: str = "paper"
    noise: list[float] | None = None
    # faults (gnss; `nmpc_jax.SensorFaults`): every fix channel missing for t in
    # [start_s, start_s + duration_s), and outliers [rate per sample, size_m]; null: none
    outage: list[float] | None = None
    outliers: list[float] | None = None


@dataclasses.dataclass
class EstimatorConfig:
    """The current EKF of mode `estimated` (`nmpc_jax.CurrentEKF`): process noise per sample
    of [x, y, ψ, u, v, r, V_fx, V_fy], the initial current guess and initial std (the filter's
    defaults), a floor on the measurement std the filter assumes (its R), and the process
    model's RK4 sub-steps."""

    process_noise: list[float] = _listed(DEFAULT_PROCESS_NOISE)
    initial_current: list[float] = _listed([0.0, 0.0])
    initial_std: list[float] = _listed(DEFAULT_INITIAL_STD)
    noise_floor: float = 1e-3
    substeps: int = 1
    # wave filtering (`nmpc_jax.WaveModel`, docs/waves.md): the WF states of x, y, ψ with
    # ω_0 = 2π/waves.Tp; false: the filter above, which sees the total motion
    waves: bool = False
    wave_damping: float = 0.3  # λ of the wave model
    wave_std: list[float] = _listed([0.1, 0.1, 0.02])  # σ of x_w, y_w [m], ψ_w [rad]
    wave_drift: str = "current"  # the drift force: into the current estimate | a force bias
    wave_online: bool = False  # ω_0 estimated online too
    gate: float | None = None  # p of the position fix's χ² innovation gate; null: no gate


@dataclasses.dataclass
class WavesConfig:
    """The seaway of the plant (conf/waves/, spec §10; `nmpc_jax.SeaState`): `none` (the
    default: calm water, the plant without waves) or a sea state of significant height Hs [m],
    peak period Tp [s], travelling towards direction_deg (from north, like ψ), JONSWAP gamma,
    spreading null (long-crested) or cos2, `components` sinusoids drawn with the key `seed`."""

    name: str = "none"
    Hs: float = 0.0
    Tp: float = 4.0
    direction_deg: float = 45.0
    gamma: float = 3.3
    spreading: str | None = None
    components: int = 64
    seed: int = 0


@dataclasses.dataclass
class BoundsConfig:
    """The paper's penalty F_S (its eq. (6)): mission-specific box bounds on the error state and
    the input errors, zero inside, ½ w h²(·) outside (`nmpc_jax.ocp.cost.Bounds`). Each entry is a
    component's name → [lower, upper, weight] (±.inf for a one-sided bound); components not
    named are unbounded. State names: u, v, r (ν_e), x, y, psi (η_e), integral_x, integral_y
    (with integral action), delay_<input> (the craft's inputs: delay_n_c, delay_n_d for the
    catamaran); input names: the craft's inputs (n_c, n_d). Both empty (the default): no F_S,
    the problem the paper's runs solve. `bounds_names` lists them for a configuration."""

    state: dict[str, list[float]] = dataclasses.field(default_factory=dict)
    input: dict[str, list[float]] = dataclasses.field(default_factory=dict)


@dataclasses.dataclass
class PathConfig:
    """The path of `task=path_following` (spec §11): `paper`, the scenario's sections as a path
    (their
    speeds the assignment); `waypoints`, legs through `points` joined by arcs of `turn_radius`,
    at `speed` (required there; on `paper` it replaces the sections' speeds)."""

    kind: str = "paper"  # paper | waypoints
    points: list[list[float]] = dataclasses.field(default_factory=list)  # [[x, y], ...] [m]
    turn_radius: float = 10.0  # [m]
    speed: float | None = None  # [m/s]; null: the sections' speeds
    time_factor: float = 1.5  # the run lasts this many times the scheduled time
    # the path NMPC's Bryson scale of v_e [m/s] (null: nj.path_speed_scale(N, T_s); design.md)
    speed_scale: float | None = None


@dataclasses.dataclass
class LOSConfig:
    """The line-of-sight baseline of `task=path_following` (`nmpc_jax.LOSGuidance`)."""

    mode: str = "alos"  # alos | ilos
    lookahead: float = 8.0  # Δ [m]
    adaptation: float = 0.005  # γ of the ALOS crab estimate [1/(m s)]
    integral_gain: float = 0.5  # σ of the ILOS
    heading_frequency: float = 0.5  # ω of the heading autopilot [rad/s]
    speed_gain: float = 0.1  # k_u of the speed autopilot [1/s]


@dataclasses.dataclass
class TrackConfig:
    vehicle: VehicleConfig = dataclasses.field(default_factory=VehicleConfig)
    sample_time: float = 0.2  # T_s [s]
    controller: ControllerConfig = dataclasses.field(default_factory=ControllerConfig)
    solver: SolverConfig = dataclasses.field(default_factory=SolverConfig)
    weights: WeightsConfig = dataclasses.field(default_factory=WeightsConfig)
    scenario: ScenarioConfig = dataclasses.field(default_factory=ScenarioConfig)
    current: CurrentConfig = dataclasses.field(default_factory=CurrentConfig)
    sensors: SensorsConfig = dataclasses.field(default_factory=SensorsConfig)
    estimator: EstimatorConfig = dataclasses.field(default_factory=EstimatorConfig)
    bounds: BoundsConfig = dataclasses.field(default_factory=BoundsConfig)  # F_S (none)
    waves: WavesConfig = dataclasses.field(default_factory=WavesConfig)  # the seaway (none)
    seed: int = 0  # explicit key of the measurement noise
    plots: bool = True
    # JAX's persistent compilation cache (common.compile_cache); conf/*.yaml default it to
    # ${jax_compile_cache:}; None: off
    compile_cache: str | None = None
    task: str = "tracking"  # tracking (the paper's) | path_following (spec §11)
    path: PathConfig = dataclasses.field(default_factory=PathConfig)
    los: LOSConfig = dataclasses.field(default_factory=LOSConfig)


@dataclasses.dataclass(frozen=True)
class Case:
    """One closed-loop case of a run: a named current and the way it is used."""

    name: str
    current: tuple[float, float, float]
    mode: str  # blind | aware | told | estimated


ConfigStore.instance().store(name="track_schema", node=TrackConfig)
# `compile_cache: ${jax_compile_cache:}` in conf/*.yaml: $NMPC_JAX_COMPILE_CACHE, else the
# default folder (common.default_compile_cache)
OmegaConf.register_new_resolver("jax_compile_cache", common.default_compile_cache, replace=True)
# The `vehicle` group's built-in options, `vehicle=delfimx` (the default), `vehicle=delfimx_v1`
# and `vehicle=otter`, from the library's own tables, so the numbers live only in nmpc_jax/.
for _name in VEHICLES:
    ConfigStore.instance().store(
        group="vehicle",
        name=_name,
        node=VehicleConfig(name=_name, craft="catamaran", **nj.load_vehicle(_name)._asdict()),
    )
ConfigStore.instance().store(
    group="vehicle",
    name="otter",
    node=VehicleConfig(name="otter", craft="otter", **dataclasses.asdict(nj.otter())),
)
# The `waves` group's options (conf/waves/README.md): `none` and the library's sea states.
ConfigStore.instance().store(group="waves", name="none", node=WavesConfig())
for _name, _sea in nj.SEA_STATES.items():
    ConfigStore.instance().store(group="waves", name=_name, node=WavesConfig(name=_name, **_sea))


def to_object(cfg) -> TrackConfig:
    """The typed TrackConfig of a composed DictConfig."""
    return OmegaConf.to_object(cfg)


# ------------------------------------------------------------------------------ validation


def _fits(value, kind) -> bool:
    """Whether `value` has the type `kind` of a schema's scalar or list field (a number may be
    inf or NaN: the library checks ranges)."""
    if typing.get_origin(kind) is list:
        item = typing.get_args(kind)[0]
        return isinstance(value, (list, tuple)) and all(_fits(v, item) for v in value)
    if kind is float:
        return is_number(value, finite=False)
    return is_int(value) if kind is int else kind is typing.Any or type(value) is kind


def check_types(value, kind, key: str = "") -> None:
    """ValueError naming `key` unless `value` has the type `kind`: a structured config's
    dataclass (field by field), a field's annotation (a list of sections and a mapping entry
    by entry), as Hydra checks at composition; a config built without Hydra is caught here."""
    origin, args = typing.get_origin(kind), typing.get_args(kind)
    if dataclasses.is_dataclass(kind):
        hints = typing.get_type_hints(kind)
        for f in dataclasses.fields(kind):
            check_types(getattr(value, f.name), hints[f.name], f"{key}.{f.name}".lstrip("."))
    elif origin in (typing.Union, types.UnionType):  # X | None
        if value is not None:
            check_types(value, args[0], key)
    elif origin is dict or (origin is list and dataclasses.is_dataclass(args[0])):
        container = Mapping if origin is dict else list  # a DictConfig node is a Mapping
        need(isinstance(value, container), key, f"must be a {origin.__name__}", value)
        for k, v in value.items() if origin is dict else enumerate(value):
            check_types(v, args[-1], f"{key}.{k}" if origin is dict else f"{key}[{k}]")
    else:
        name = kind.__name__ if isinstance(kind, type) else str(kind)
        need(_fits(value, kind), key, f"must be of type {name}", value)


def choice(key: str, value, allowed) -> None:
    need(value in allowed, key, f"unknown option, allowed: {list(allowed)}", value)


def validate(cfg: TrackConfig) -> dict:
    """Raise ValueError naming the first key whose value has the wrong type or is out of range
    (one line: "<key>: <rule>, got <value>"): the config's own rules here, then every library
    object built once (`check_library`: the vehicle's physical ranges, every section's trim,
    the weights, the controllers, the plant, the sensors, the filter). Returns the vehicle
    and the predictor it built, {"vehicle", "problem"}, for an experiment's own checks."""

    def integer(key: str, value, low: int) -> None:
        need(is_int(value) and value >= low, key, f"must be an integer ≥ {low}", value)

    def number(key: str, value, rule: str, ok=lambda v: True) -> None:
        need(is_number(value) and ok(value), key, f"must be a finite number {rule}", value)

    check_types(cfg, type(cfg))
    need(cfg.seed >= 0, "seed", "must be an integer ≥ 0", cfg.seed)
    c = cfg.controller
    choice("controller.kind", c.kind, KINDS)
    choice("controller.solver", c.solver, nj.SOLVERS)
    # the config's anti-windup clip is finite (the library's default, inf, turns it off)
    number("controller.integral_limit", c.integral_limit, "> 0 m s", lambda v: v > 0)
    # every solver's fields, whichever controller.solver picks: the library checks them
    for name in nj.SOLVERS:
        build_solver(cfg, name)
    # an experiment's budget allows an iteration (the library's max_evaluations = 1, the
    # start's evaluation alone, is a zero budget)
    integer("solver.max_evaluations", cfg.solver.max_evaluations, 2)
    choice("weights.source", cfg.weights.source, WEIGHT_SOURCES)
    duration = cfg.scenario.duration
    ok = duration is None or (is_number(duration) and duration >= cfg.sample_time)
    need(ok, "scenario.duration", "must be ≥ sample_time or null", duration)
    cur = cfg.current
    ok = all(is_number(v) and v >= 0 for v in cur.grid_speeds)
    need(ok, "current.grid_speeds", "must be finite numbers ≥ 0 m/s", cur.grid_speeds)
    ok = all(is_number(v) for v in cur.grid_directions_deg)
    need(ok, "current.grid_directions_deg", "must be finite numbers", cur.grid_directions_deg)
    need(bool(cur.grid_speeds) == bool(cur.grid_directions_deg), "current.grid_directions_deg",
         "a grid needs both speeds and directions", cur.grid_directions_deg)  # fmt: skip
    ok = len(cur.modes) >= 1 and all(m in MODES for m in cur.modes)
    need(ok, "current.modes", f"a non-empty list of {list(MODES)}", cur.modes)
    need(len(cases(cfg)) >= 1, "current.cases", "select at least one current", cur.cases)
    need(
        cfg.sensors.suite == "paper" or all(case.mode == "estimated" for case in cases(cfg)),
        "sensors.suite",
        "gnss does not measure ν_r, which the controllers read: use current.modes [estimated]"
        " (a zero current runs blind, so leave it out)",
        cfg.sensors.suite,
    )
    number("estimator.noise_floor", cfg.estimator.noise_floor, "> 0", lambda v: v > 0)
    w = cfg.waves
    need(w.name != "none" or w.Hs == 0, "waves.Hs", "waves=none is calm water (Hs 0 m); "
         "pick waves=calm|moderate|rough or give waves.name", w.Hs)  # fmt: skip
    need(w.seed >= 0, "waves.seed", "must be an integer ≥ 0", w.seed)
    se = cfg.sensors
    faulty = se.outage is not None or se.outliers is not None
    need(not faulty or se.suite == "gnss", "sensors.suite", "sensor faults need the gnss suite",
         se.suite)  # fmt: skip
    ok = se.outliers is None or len(se.outliers) == 2
    need(ok, "sensors.outliers", "must be [rate, size_m]", se.outliers)
    choice("task", cfg.task, TASKS)
    choice("path.kind", cfg.path.kind, PATHS)
    out = check_library(cfg)
    if cfg.task == "path_following":
        number("path.time_factor", cfg.path.time_factor, "> 0", lambda v: v > 0)
        for case in cases(cfg):
            build_path_controllers(cfg, out["vehicle"], case)
    return out


def check_library(cfg: TrackConfig) -> dict:
    """Build every library object of `cfg` once, each of which checks its own values, with
    every part in use or not (the LQR, the supervisor, the filter, each named current), so
    that a bad value fails before anything runs; a ValueError names the config's key."""
    c, blind = cfg.controller, Case("", (0.0, 0.0, 0.0), "blind")
    with named(LIBRARY_KEYS):
        vehicle = build_vehicle(cfg.vehicle)
    keys = dict(LIBRARY_KEYS)
    for i in range(len(cfg.scenario.sections)):
        keys[f"sections[{i}].yaw_rate"] = f"scenario.sections[{i}].yaw_rate_deg"
    for part, names in zip(("state", "input"), bounds_names(c.integral, vehicle)):
        keys |= {f"bounds.{part}_{x}[{j}]": f"bounds.{part}.{name}"
                 for j, name in enumerate(names) for x in ("lower", "upper", "weight")}  # fmt: skip
    if cfg.sensors.noise is not None:  # the paper suite's noise is the plant's
        keys |= {"plant.pose_noise": "sensors.noise", "plant.velocity_noise": "sensors.noise"}
    with named(keys):  # the cheap checks first, the weights' Riccati solves last
        trims = nj.section_trims(vehicle, build_sections(cfg))
        check_runner_arguments(c.budget, c.chunk, c.abort_policy)
        nj.slowed_clock(c.slowdown)
        plant = build_plant(cfg, vehicle, blind)
        for name, vector in cfg.current.cases.items():
            with named({"plant.current": f"current.cases.{name}"}):
                build_plant(cfg, vehicle, Case(name, tuple(vector), "blind"))
        nj.Sensors(jnp.asarray(sensor_noise(cfg), dtype=float), suite=cfg.sensors.suite,
                   faults=build_faults(cfg))  # fmt: skip
        build_estimator(cfg, vehicle, Case("", (0.0, 0.0, 0.0), "estimated"))
        build_wave_model(cfg)
        prob = build_problem(tracking_weights(cfg), vehicle, blind, trims)  # before the ref
        nj.RecoverySupervisor(nmpc_alone(cfg, prob), build_lqr(cfg, prob, trims),
                              enter=c.recovery.enter, leave=c.recovery.leave)  # fmt: skip
        build_initial_state(cfg, plant, build_reference(cfg, vehicle, blind))
    return {"vehicle": vehicle, "problem": prob}


def cases(cfg: TrackConfig) -> list[Case]:
    """The closed-loop cases: each named current (and grid point) in each mode; a zero current
    only once (blind), since the modes coincide there."""
    cur = cfg.current
    vectors = {name: tuple(float(v) for v in vec) for name, vec in cur.cases.items()}
    for speed in cur.grid_speeds:
        for direction in cur.grid_directions_deg:
            a = math.radians(direction)
            vectors[f"v{speed:.2f}_d{direction:03.0f}"] = (
                speed * math.cos(a),
                speed * math.sin(a),
                0.0,
            )
    out = []
    for name, vec in vectors.items():
        if not any(vec):
            out.append(Case(name, vec, "blind"))
            continue
        for mode in cur.modes:
            out.append(Case(name if mode == "blind" else f"{name}_{mode}", vec, mode))
    return out


def steps(cfg: TrackConfig, ref) -> int:
    """Samples to simulate: all the reference has, or `scenario.duration` of them."""
    available = ref.time.shape[0] - 1 - cfg.controller.horizon
    if cfg.scenario.duration is None:
        return available
    return min(available, int(round(cfg.scenario.duration / cfg.sample_time)))
