"""The builders of the closed-loop experiments: a typed config (`experiments.config`) in,
typed nmpc_jax objects out. Each library object checks its own values; `named` re-raises its
ValueError under the config's key (`LIBRARY_KEYS`), so that a bad value names what the user
typed. `experiments.config.validate` builds every object once through these before a job runs.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import pathlib
import typing

import jax
import jax.numpy as jnp
import numpy as np

import nmpc_jax as nj
from nmpc_jax.extend import is_number
from nmpc_jax.extend import require as need
from nmpc_jax.ocp.cost import check_spd
from nmpc_jax.ocp.path_model import INPUT_DIM as PATH_INPUT_DIM
from nmpc_jax.ocp.problem import BRYSON_SCALES

if typing.TYPE_CHECKING:
    from experiments.config import Case, TrackConfig, VehicleConfig

# the fields each kind of craft takes (the rest of VehicleConfig must stay null)
CRAFT_FIELDS = {
    "catamaran": tuple(nj.Vehicle._fields),
    "otter": tuple(f.name for f in dataclasses.fields(nj.Otter)),
}


# The library's keys in the config: a library error "horizon: …" is "controller.horizon: …"
# (`named`; a key's sub-keys follow it: "plant.substeps" is "scenario.plant.substeps").
LIBRARY_KEYS = {
    "horizon": "controller.horizon",
    "integral": "controller.integral",
    "budget": "controller.budget",
    "chunk": "controller.chunk",
    "abort_policy": "controller.abort_policy",
    "slowdown": "controller.slowdown",
    "weights.integral_scale": "weights.integral",
    "weights.input_scale": "weights.input",
    "sections": "scenario.sections",
    "eta0": "scenario.initial.eta",
    "nu0": "scenario.initial.nu",
    "plant": "scenario.plant",
    "mismatch": "scenario.plant.mismatch",
    "estimator.sample_time": "sample_time",
    "waves.direction": "waves.direction_deg",
    "estimator.wave_frequency": "waves.Tp",
}


@contextlib.contextmanager
def named(keys: dict[str, str]):
    """Re-raise a library ValueError "<key>: …" under the config's key: `keys` maps library
    keys to the config's, the longest one the error's key starts with (whole parts) applies
    and the rest of the key follows it."""
    try:
        yield
    except ValueError as err:
        key, colon, rest = str(err).partition(":")
        found = [k for k in keys if key == k or key.startswith((f"{k}.", f"{k}["))]
        if not colon or not found:
            raise
        match = max(found, key=len)
        raise ValueError(keys[match] + key[len(match) :] + colon + rest) from None


def build_vehicle(vcfg: VehicleConfig):
    """The craft of `vehicle` (`craft: catamaran` → `nmpc_jax.Vehicle`, `otter` →
    `nmpc_jax.Otter`), validated by the library: a ValueError names `vehicle.<field>` and its
    allowed range."""
    kind = vcfg.craft
    need(kind in CRAFT_FIELDS, "vehicle.craft", f"unknown kind, allowed: {list(CRAFT_FIELDS)}",
         kind)  # fmt: skip
    values = {k: v for k, v in dataclasses.asdict(vcfg).items() if k not in ("name", "craft")}
    own = CRAFT_FIELDS[kind]
    for name, value in values.items():
        rule = f"not a parameter of craft {kind}; its fields are {list(own)}"
        need(name in own or value is None, f"vehicle.{name}", rule, value)
    fields = {k: values[k] for k in own}
    if kind == "catamaran":
        return nj.vehicle_from_mapping(fields)
    with named({"otter": "vehicle"}):
        return nj.Otter(**fields)


def load_weights_file(path, state_dim: int, input_dim: int = 2):
    """`nmpc_jax.Weights` from a JSON file with keys "Q" (state_dim × state_dim), "R"
    (input_dim × input_dim: 2, or 3 for the path NMPC) and "P" (state_dim × state_dim), each
    a nested list of numbers (other keys are ignored; experiments/tune.py writes such files).
    Raises ValueError naming `weights.file` and the
    problem: no path, a missing or unreadable file, a missing key, a wrong shape, a matrix
    that is not finite symmetric positive definite (`cost.check_spd`)."""
    if not isinstance(path, str) or not path:
        raise ValueError(f"weights.file: needs the path of a JSON weights file, got {path!r}")
    file = pathlib.Path(path)
    if not file.is_file():
        raise ValueError(f"weights.file: no such file: {path}")
    try:
        data = json.loads(file.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ValueError(f"weights.file: cannot read {path} as JSON: {err}") from None
    if not isinstance(data, dict):
        raise ValueError(f"weights.file: {path} must hold a JSON object with Q, R, P")
    matrices = {}
    for key, size in (("Q", state_dim), ("R", input_dim), ("P", state_dim)):
        if key not in data:
            raise ValueError(f"weights.file: {path} has no key {key!r} (needs Q, R, P)")
        try:
            a = np.asarray(data[key], dtype=float)
        except (TypeError, ValueError):
            raise ValueError(
                f"weights.file: {path}: {key} must be a {size} × {size} list of numbers"
            ) from None
        if a.shape != (size, size):
            raise ValueError(
                f"weights.file: {path}: {key} has shape {list(a.shape)}, expected [{size}, "
                f"{size}] (state dimension {state_dim}: controller.integral must match the "
                "file's)"
            )
        try:
            check_spd(key, a, size)
        except ValueError as err:
            raise ValueError(f"weights.file: {path}: {err}") from None
        matrices[key] = jnp.asarray(a)
    return nj.Weights(**matrices)


def tracking_weights(cfg: TrackConfig) -> TrackConfig:
    """The config whose `weights` the tracking problem reads: `cfg`, except that with
    task=path_following a weights file is the path NMPC's (`build_path_nmpc`), so the
    tracking runs beside it take the default weights (a fresh `weights` group)."""
    if cfg.task == "path_following" and cfg.weights.source == "file":
        return dataclasses.replace(cfg, weights=type(cfg.weights)())
    return cfg


def build_weights(cfg: TrackConfig, vehicle, trim):
    w = cfg.weights
    c = cfg.controller
    if w.source == "file":
        return load_weights_file(w.file, nj.state_dim(c.integral))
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


def build_sections(cfg: TrackConfig) -> list:
    return [
        nj.Section(
            sec.speed,
            math.radians(sec.yaw_rate_deg),
            sec.duration,
            None if sec.start is None else tuple(sec.start),
        )
        for sec in cfg.scenario.sections
    ]


def build_reference(cfg: TrackConfig, vehicle, case: Case):
    return nj.piecewise_reference(
        vehicle,
        build_sections(cfg),
        cfg.sample_time,
        cfg.controller.horizon,
        current=case.current,
        current_aware=case.mode == "aware",
    )


def build_problem(cfg: TrackConfig, vehicle, case: Case, trims):
    """The predictor: Bryson/Riccati weights at the first section's trim, the `bounds` of F_S
    (none by default); told the current only in mode `told`."""
    c = cfg.controller
    predictor_current = case.current if case.mode == "told" else (0.0, 0.0, 0.0)
    return nj.TrackingProblem(
        vehicle=vehicle,
        horizon=c.horizon,
        sample_time=cfg.sample_time,
        integral=c.integral,
        weights=build_weights(cfg, vehicle, trims[0]),
        bounds=build_bounds(cfg, vehicle),
        current=jnp.asarray(predictor_current, dtype=float),
    )


def bounds_names(integral: bool, vehicle) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """(state names, input names) of the `bounds` section, in the error state's order."""
    inputs = tuple(vehicle.input_names)
    state = ("u", "v", "r", "x", "y", "psi")
    state += ("integral_x", "integral_y") if integral else ()
    state += tuple(f"delay_{name}" for name in inputs)
    return state, inputs


def build_bounds(cfg: TrackConfig, vehicle):
    """`nmpc_jax.ocp.cost.Bounds` of the `bounds` section, or None when it names nothing (no F_S:
    the same problem as without the section): unbounded and unweighted where not named. A
    ValueError names `bounds.state.<name>` / `bounds.input.<name>` for an unknown component or
    an entry that is not [lower, upper, weight] (the problem checks their values)."""
    if not cfg.bounds.state and not cfg.bounds.input:
        return None
    arrays = []
    for part, names in zip(("state", "input"), bounds_names(cfg.controller.integral, vehicle)):
        n = len(names)
        lower, upper, weight = np.full(n, -np.inf), np.full(n, np.inf), np.zeros(n)
        for name, entry in getattr(cfg.bounds, part).items():
            key = f"bounds.{part}.{name}"
            need(name in names, key, f"unknown component, allowed: {list(names)}", name)
            need(len(entry) == 3, key, "must be [lower, upper, weight]", entry)
            j = names.index(name)
            lower[j], upper[j], weight[j] = entry
        arrays += [lower, upper, weight]
    return nj.Bounds(*(jnp.asarray(a, dtype=float) for a in arrays))


def build_options(cfg: TrackConfig):
    """The solver of `controller.solver` (`nmpc_jax.build_solver`) from the `solver` fields
    its options have; with `solver.iterations_per_sample` = k its real-time iteration (k
    iterations, no convergence test). Its `fixed_iterations` tells the metrics whether
    MAX_ITERATIONS is a budget hit. A bad value raises the library's ValueError, keyed
    `solver.<field>`."""
    return build_solver(cfg, cfg.controller.solver)


def build_solver(cfg: TrackConfig, name: str):
    """The options of solver `name` (a key of `nmpc_jax.SOLVERS`) from the `solver` fields it
    has, whichever `controller.solver` picks (`validate` builds every one)."""
    values = dataclasses.asdict(cfg.solver)
    fields = nj.SOLVERS[name].options._fields if name in nj.SOLVERS else ()
    return nj.build_solver(name, values["iterations_per_sample"], **{k: values[k] for k in fields})


def build_nmpc(cfg: TrackConfig, prob, trims=None):
    """The NMPC of `controller` and `solver` on the predictor `prob`; with
    `controller.recovery.enabled`, inside a `RecoverySupervisor` whose recovery law is the LQR
    of `prob` at `trims` (one gain per section; then required)."""
    c = cfg.controller
    nmpc = nmpc_alone(cfg, prob)
    if not c.recovery.enabled:
        return nmpc
    if trims is None:
        raise ValueError(
            "controller.recovery.enabled: this job builds its NMPC without section trims, so "
            "it has no LQR law to recover with; set controller.recovery.enabled=false"
        )
    return nj.RecoverySupervisor(
        nmpc, build_lqr(cfg, prob, trims), enter=c.recovery.enter, leave=c.recovery.leave
    )


def nmpc_alone(cfg: TrackConfig, prob):
    """The NMPC of `controller` and `solver` on `prob`, without a recovery supervisor."""
    c = cfg.controller
    return nj.NMPC(
        prob,
        build_options(cfg),
        gradient=c.gradient,
        tail=c.tail,
        keep_hessian=c.keep_hessian,
        frozen=c.frozen,
        integral_limit=c.integral_limit,
        integral_gate=c.integral_gate,
    )


def build_lqr(cfg: TrackConfig, prob, trims):
    """The LQR gain-switching baseline on `prob`'s error model and weights, one gain per trim."""
    c = cfg.controller
    return nj.LQRSwitching.from_trims(
        prob, trims, integral_limit=c.integral_limit, integral_gate=c.integral_gate
    )


def build_controllers(cfg: TrackConfig, vehicle, case: Case) -> dict:
    """{"nmpc": NMPC, "lqr": LQRSwitching} as selected (controller.kind, controller.baseline),
    sharing the error model, Q and R."""
    c = cfg.controller
    trims = nj.section_trims(vehicle, build_sections(cfg))
    prob = build_problem(cfg, vehicle, case, trims)
    out = {}
    if c.kind == "nmpc":
        out["nmpc"] = build_nmpc(cfg, prob, trims)
    if c.kind == "lqr" or c.baseline:
        out["lqr"] = build_lqr(cfg, prob, trims)
    return out


def build_sea_state(cfg: TrackConfig):
    """The `nmpc_jax.SeaState` of `waves`, or None for `waves=none` (calm water)."""
    w = cfg.waves
    if w.name == "none":
        return None
    return nj.SeaState(w.Hs, w.Tp, math.radians(w.direction_deg), gamma=w.gamma,
                       spreading=w.spreading, components=w.components)  # fmt: skip


def build_waves(cfg: TrackConfig):
    """The plant's realisation of `waves` (`nmpc_jax.wave_components` with the key
    `waves.seed`), or None for `waves=none`."""
    sea = build_sea_state(cfg)
    return None if sea is None else nj.wave_components(sea, jax.random.PRNGKey(cfg.waves.seed))


def build_wave_model(cfg: TrackConfig):
    """The filter's `nmpc_jax.WaveModel` (ω_0 = 2π/waves.Tp, `estimator.wave_*`)."""
    est = cfg.estimator
    with named(LIBRARY_KEYS):
        return nj.WaveModel(
            2.0 * math.pi / cfg.waves.Tp if cfg.waves.Tp > 0 else cfg.waves.Tp,
            damping=est.wave_damping,
            std=jnp.asarray(est.wave_std, dtype=float),
            online=est.wave_online,
            drift=est.wave_drift,
        )


def build_plant(cfg: TrackConfig, vehicle, case: Case):
    p = cfg.scenario.plant
    true_vehicle = nj.perturb_vehicle(vehicle, p.mismatch) if p.mismatch != 0 else vehicle
    # the paper suite's noise is the plant's measurement noise (sensors.noise, if given)
    pose, velocity = plant_noise(cfg) if cfg.sensors.suite == "paper" else ([0.0] * 3,) * 2
    return nj.Plant(
        true_vehicle,
        current=jnp.asarray(case.current, dtype=float),
        motor_time_constant=p.motor_time_constant,
        pose_noise=jnp.asarray(pose, dtype=float),
        velocity_noise=jnp.asarray(velocity, dtype=float),
        substeps=p.substeps,
        waves=build_waves(cfg),
    )


def plant_noise(cfg: TrackConfig) -> tuple[list[float], list[float]]:
    """The std of the pose and of the velocity channels: `sensors.noise` split in two, or the
    plant's pose_noise and velocity_noise."""
    noise, p = cfg.sensors.noise, cfg.scenario.plant
    return (p.pose_noise, p.velocity_noise) if noise is None else (noise[:3], noise[3:])


def sensor_noise(cfg: TrackConfig) -> list[float]:
    """The 6 channels' std (`plant_noise`)."""
    pose, velocity = plant_noise(cfg)
    return [*pose, *velocity]


def build_sensors(cfg: TrackConfig):
    """The `nmpc_jax.Sensors` of `sensors`, or None for the paper suite: its noise is the
    plant's (`build_plant`), measured by `nmpc_jax.sim.plant.measure`, the same draws as before
    sensors existed, and every runner (the wall-clock one too) takes it."""
    se = cfg.sensors
    if se.suite == "paper":
        return None
    return nj.Sensors(jnp.asarray(sensor_noise(cfg), dtype=float), suite=se.suite,
                      faults=build_faults(cfg))  # fmt: skip


def build_faults(cfg: TrackConfig):
    """The `nmpc_jax.SensorFaults` of `sensors.outage` and `sensors.outliers`, or None."""
    se = cfg.sensors
    if se.outage is None and se.outliers is None:
        return None
    rate, size = (0.0, 30.0) if se.outliers is None else se.outliers
    outage = [0.0, 0.0] if se.outage is None else se.outage
    return nj.SensorFaults(jnp.asarray(outage, dtype=float), outlier_rate=rate, outlier_size=size)


def build_estimator(cfg: TrackConfig, vehicle, case: Case):
    """The `nmpc_jax.CurrentEKF` of a case in mode `estimated` (None otherwise): the predictor's
    vehicle, R = diag(max(sensor std, noise_floor)²)."""
    if case.mode != "estimated":
        return None
    est = cfg.estimator
    noise = [max(float(v), est.noise_floor) for v in sensor_noise(cfg)]
    return nj.CurrentEKF(
        vehicle,
        sample_time=cfg.sample_time,
        measurement_noise=jnp.asarray(noise, dtype=float),
        process_noise=jnp.asarray(est.process_noise, dtype=float),
        initial_current=jnp.asarray(est.initial_current, dtype=float),
        initial_std=jnp.asarray(est.initial_std, dtype=float),
        suite=cfg.sensors.suite,
        substeps=est.substeps,
        waves=build_wave_model(cfg) if est.waves else None,
        gate=est.gate,
    )


def build_initial_state(cfg: TrackConfig, plant, ref):
    init = cfg.scenario.initial
    return nj.plant_initial_state(plant, jnp.asarray(init.eta), jnp.asarray(init.nu), ref.n[0])


# ------------------------------------------------------------------------ path following


def build_path(cfg: TrackConfig, vehicle):
    """The `nmpc_jax.Path` of `path` (`PathConfig`); a ValueError names `path.<key>`."""
    p = cfg.path
    if p.kind == "paper":
        path = nj.path_from_sections(build_sections(cfg), vehicle)
        if p.speed is not None:
            need(is_number(p.speed) and p.speed > 0, "path.speed",
                 "must be a finite number > 0 m/s or null", p.speed)  # fmt: skip
            path = dataclasses.replace(path, speeds=jnp.full_like(path.lengths, float(p.speed)))
        return path
    need(p.speed is not None, "path.speed", "a waypoint path needs one speed > 0 m/s", p.speed)
    with named({"points": "path.points", "turn_radius": "path.turn_radius",
                "speed": "path.speed"}):  # fmt: skip
        return nj.waypoint_path(p.points, p.turn_radius, p.speed)


def build_path_task(cfg: TrackConfig, vehicle, case: Case):
    """The run's `nmpc_jax.PathTask`, telling the controller the current in modes aware and
    told (estimated: the filter replaces it each sample)."""
    told = case.current if case.mode in ("aware", "told") else None
    with named({"time_factor": "path.time_factor"}):
        return nj.path_task(vehicle, build_path(cfg, vehicle), cfg.sample_time,
                            time_factor=cfg.path.time_factor, current=told)  # fmt: skip


def build_path_controllers(cfg: TrackConfig, vehicle, case: Case) -> dict:
    """{"nmpc": PathNMPC, "alos": LOSGuidance} on the path (controller.kind=lqr: the LOS
    alone; controller.baseline=false: the path NMPC alone): the path NMPC with the
    `controller` and `solver` settings and the default path weights but the speed scale
    `path.speed_scale` (or, with `weights=from_file`, the file's); the LOS of `los`."""
    c, path = cfg.controller, build_path(cfg, vehicle)
    out = {}
    if c.kind == "nmpc":
        out["nmpc"] = build_path_nmpc(cfg, vehicle, path)
    if c.kind == "lqr" or c.baseline:
        out[cfg.los.mode] = build_los(cfg, vehicle)
    return out


def build_path_nmpc(cfg: TrackConfig, vehicle, path, scale: float = 1.0, horizon=None):
    """The path NMPC of `build_path_controllers` on `path` (with `weights=from_file`, Q, R
    and P from the file: Q, P (n_x, n_x), n_x = `nj.path_state_dim`, R (3, 3)); `scale` s
    multiplies the state weights of Q by s (every Bryson state scale divided by √s; R
    unchanged, P the Riccati solution for the scaled Q), `horizon` (default
    controller.horizon) with its stages beyond `active` masked when given as (padded,
    active); the default speed scale is the active horizon's (`nj.path_speed_scale`)."""
    c = cfg.controller
    padded, active = (c.horizon, None) if horizon is None else horizon
    n = padded if active is None else int(active)
    speed = cfg.path.speed_scale
    scales = dict(speed=nj.path_speed_scale(n, cfg.sample_time) if speed is None else speed)
    if scale != 1.0:
        r = 1.0 / math.sqrt(scale)
        defaults = BRYSON_SCALES
        scales = dict(
            nu=[v * r for v in defaults["nu"]], eta=[v * r for v in defaults["eta"]],
            integral_scale=[v * r for v in defaults["integral_scale"]],
            delay=[v * r for v in defaults["delay"]],
            progress=nj.PATH_SCALES["progress"] * r,
            speed=scales["speed"] * r,
        )  # fmt: skip
    if cfg.weights.source == "file":  # e.g. experiments/tune.py task=path_following's
        need(scale == 1.0, "weights.source", "a weights file is used as it is (weight scale 1)",
             scale)  # fmt: skip
        state_dim = nj.path_state_dim(c.integral)
        weights = load_weights_file(cfg.weights.file, state_dim, PATH_INPUT_DIM)
    else:
        with named({"speed": "path.speed_scale"}):
            weights = nj.path_weights(c.integral, vehicle=vehicle, sample_time=cfg.sample_time,
                                      horizon=n, **scales)  # fmt: skip
    prob = nj.PathFollowingProblem(vehicle, path, horizon=padded, weights=weights,
                                   sample_time=cfg.sample_time, integral=c.integral)  # fmt: skip
    if active is not None:
        prob = prob.replace(active_horizon=jnp.asarray(active, jnp.int32))
    return nj.PathNMPC(prob, build_options(cfg), gradient=c.gradient, tail=c.tail,
                       keep_hessian=c.keep_hessian, integral_limit=c.integral_limit,
                       integral_gate=c.integral_gate)  # fmt: skip


def build_los(cfg: TrackConfig, vehicle):
    """The LOS baseline of `los` (`nmpc_jax.LOSGuidance`)."""
    lo = cfg.los
    with named({f"controller.{k}": f"los.{k}" for k in dataclasses.asdict(lo)}):
        los = nj.LOSGuidance(vehicle, sample_time=cfg.sample_time, lookahead=lo.lookahead,
                             adaptation=lo.adaptation, integral_gain=lo.integral_gain,
                             heading_frequency=lo.heading_frequency, speed_gain=lo.speed_gain,
                             speed=cfg.path.speed, mode=lo.mode)  # fmt: skip
    return los


def path_steps(cfg: TrackConfig, task) -> int:
    """Samples of a path run: the task's, or `scenario.duration` of them."""
    available = task.time.shape[0] - 1
    if cfg.scenario.duration is None:
        return available
    return min(available, int(round(cfg.scenario.duration / cfg.sample_time)))
