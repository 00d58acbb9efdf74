"""A Monte Carlo campaign: the paper's trajectory under random currents, model mismatch, motor
lag, sensor noise and initial errors, for the NMPC without and with integral action and the LQR.

    python experiments/monte_carlo.py                               # 10,000 runs per controller
    python experiments/monte_carlo.py monte_carlo.runs=200          # a pilot
    python experiments/monte_carlo.py hydra.run.dir=<folder>        # resume: skips chunks done
    python experiments/monte_carlo.py hydra.run.dir=<folder> monte_carlo.replay=1234
    python experiments/monte_carlo.py -m hydra/launcher=joblib monte_carlo.shards=2 \
        hydra.run.dir=<folder> hydra.sweep.dir=<folder>           # one shard job per core
    python experiments/monte_carlo.py -m hydra/launcher=submitit_slurm monte_carlo.shards=64 \
        hydra.run.dir=<folder> hydra.sweep.dir=<folder>           # 64 Slurm array tasks
    python experiments/monte_carlo.py task=path_following \
        'monte_carlo.controllers=[nmpc_path_estimated,alos_estimated]'   # path following
    python experiments/monte_carlo.py \
        'monte_carlo.waves={Hs:[0.0,1.0],Tp:[3.0,6.0],direction_deg:[0.0,360.0]}' \
        estimator.waves=true sensors=gnss \
        'monte_carlo.controllers=[lqr_estimated,nmpc_integral_estimated]'  # random sea states

Run i (0 ≤ i < runs) draws everything from its own key, k_i = fold_in(PRNGKey(seed), i),
split into a draw key and a noise key: u = uniform(k_draw, (6 + K,)) gives, with K the number
of the craft's `model_coefficients` (`nmpc_jax.model.craft`; the catamaran's and the Otter's K = 10,
so u: (16,)):
- the current ν_f = V [cos χ, sin χ, 0], V = V_lo + (V_hi − V_lo) u_0 [m/s] (default 0–0.6),
  χ = χ_lo + (χ_hi − χ_lo) u_1 (default 0–360°, any direction);
- the plant's mismatch: each model coefficient, in the craft's order, scaled by
  1 + m (2 u_j − 1), j = 2 … K + 1 (default m = 0.2: ±20 %, each independently; the predictor
  keeps the nominal model, blind to the current as in the paper). The catamaran's: its
  hydrodynamic coefficients (added masses, linear and quadratic damping) and k_T; the Otter's
  (`vehicle=otter scenario=otter`): added masses, damping, C_d, k_pos, k_neg;
- the motor time constant τ = τ_lo + (τ_hi − τ_lo) u_{K+2} [s] (first-order propeller lag);
- the initial pose: the reference's start plus an offset of radius ρ_max √u_{K+3} (uniform in
  the disc) in the direction 2π u_{K+4}, and a heading error ψ_max (2 u_{K+5} − 1);
and the noise key seeds the Gaussian measurement noise of the whole run (fixed stds
`monte_carlo.pose_noise`, `velocity_noise`). The draws are the same for every controller (common
random numbers), so the controllers are compared run by run.

Path following (`task=path_following`, spec §11; `path.*` and `los.*` as for
track.py): the controllers `nmpc_path` (the path NMPC of track.py, `controller.*` and the path
weights, blind to the current, nominal predictor), `nmpc_path_estimated` (the same fed by the
current EKF, its window re-trimmed for the estimate, as track.py's `current.modes=[estimated]`),
`alos` / `ilos` (the LOS baseline, `los.*` with the mode its name says, blind) and
`alos_estimated` / `ilos_estimated` (fed by the same EKF, as track.py flies the LOS in mode
estimated); a tracking name is refused there, and a path name with task=tracking. Run i has the
draws of run i of the tracking campaign, its initial pose the path's start [p(0), χ(0)] plus
the offset, and flies the path's `PathTask` (`path.time_factor` × its scheduled time, or
`scenario.duration`); a run is held from the sample it completes the path
(`nmpc_jax.sim.closed_loop`), and `lost_m` stops it on the cross-track error. Metrics:
`monte_carlo_summary.path_run_metrics`.

Random sea states (`monte_carlo.waves`, null by default: calm water, the campaign and its
fingerprints as without the key): a mapping of `SeaStates`' fields; run i draws, from
k_w = fold_in(k_i, 1) split into a draw key and a phase key, H_s, T_p and the direction the
waves travel towards uniformly in the ranges `Hs`, `Tp`, `direction_deg`, and its plant's
`nmpc_jax.wave_components` of that sea state (`gamma`, `spreading`, `components`) with the
phase key; the other draws are those of calm water. `estimator.waves=true` gives each
*_estimated run the wave filter of its own T_p (ω_0 = 2π/T_p, `estimator.wave_*`); false: the
filter sees the total motion. `waves.name` stays none (the sea states are drawn here).

Batching: the runs go in chunks of `chunk_size` through `nmpc_jax.batched_closed_loop` (the
last chunk padded to the same length, one compiled program per controller); inside a chunk,
groups of `vectorize` runs are vmapped (`lax.map` over the groups; 1: one run at a time).
Each chunk's per-run results go, atomically, to chunks/<controller>_<first>-<last>.npz with
the campaign's fingerprint (a hash of every config value that changes the numbers); a rerun
in the same folder skips every chunk file already there (and refuses a folder written with a
different config), so an interrupted campaign resumes, and a larger `runs` extends one. One
log line per chunk: runs done / total, seconds. The summary is built from the chunk files.
Several processes may share one folder (one per core, or per machine on a shared disk):
`monte_carlo.shard=[k, n]` computes only the chunks j with j mod n = k (of every controller),
checks before each chunk that no other process has written it meanwhile, and writes no
summary (its marker, Hydra files and log go to shards/<k>_of_<n>/); a run in the folder
without a shard computes whatever is missing and sums up. A multirun with
`monte_carlo.shards=S` (conf/monte_carlo.yaml: the sweep `monte_carlo.shard=[k,S]`, k < S,
each job writing into the sweep folder itself) runs the S shards through any Hydra launcher;
the shard that finds every chunk in the folder when it ends claims the summary
(`claim_summary`: one file created exclusively, so exactly one shard writes it) and writes it
with the folder's complete.json. The same command again computes only the missing chunks.

Lost runs: a run whose true position error exceeds `lost_m` (default 50 m, five times the
divergence threshold; null: never) is *lost* and stopped there by the closed loop's stop rule
(`nmpc_jax.sim.closed_loop`, `stop_error`): its later solves are skipped (SKIPPED steps) and its
plant is held. A craft that far off its path does not come back within the paper's run, and
its solves are mostly 100-iteration budget hits: in a 64-run pilot the lost runs (13) took
46 % of all BFGS iterations after they crossed 50 m, and half of the iterations of the
batched loop vmapped in groups of 4. Runs that stay below `lost_m` are simulated to the end,
and the rule changes nothing they do (the gated program equals the ungated one to rounding:
tests/test_batch.py). A lost run's errors are censored at the stop, and the summary counts it
as an infinite error in the error quantiles (it is worse than every run that was not lost; by
how much is not simulated).

Replay: `monte_carlo.replay=i` simulates run i alone from its key, with exactly the numbers of
the campaign: with vectorize = 1 through `closed_loop` (the same unbatched program as each run
of the campaign's `lax.map`), otherwise through `batched_closed_loop` on copies of run i filling
one vmapped group (a vmapped run does not depend on the other runs of its group, but vmapped
and unbatched kernels round differently, and the closed loop amplifies rounding). It writes
replay/run_<i>.json (its metrics and draws; compared with the chunk file where the folder has
one) and a trajectory figure.

Metrics per run (definitions in `nmpc_jax.analysis.metrics` and `monte_carlo_summary`): the mean,
max and final position error, the mean and max after 30 s, the mean heading error, `nonfinite`
(any NaN/inf in the states, measurements, commands, applied modes or costs: must never happen
for the NMPC), `diverged` (max position error above `divergence_m`, default 10 m, or
non-finite), `lost` (above), the count of each solver result code over the steps, budget hits
(MAX_ITERATIONS + MAX_EVALUATIONS steps), fallbacks (`nmpc_jax.Fallback`: steps where the
controller used the shifted previous solution or the trims), validity violations and control
effort. The summary (metrics.json, written last with complete.json, summary.md, figures
histograms.png, by_current_speed.png, lost_by_current.png) has per controller the quantiles
of the errors, the divergence, lost and non-finite fractions (also by current speed, and on a
grid of speed × direction), the result-code and fallback totals and the worst runs (lost ones
first, then the largest max error) with their keys and replay commands.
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
import socket
import time
import typing
import zipfile

import hydra
import jax
import jax.numpy as jnp
import numpy as np
from hydra.core.config_store import ConfigStore
from omegaconf import DictConfig, OmegaConf

import nmpc_jax as nj
from experiments import builders, common, config, track
from experiments.monte_carlo_summary import (
    COLUMNS,
    PATH_COLUMNS,
    PATH_SPEED_COLUMNS,
    WAVE_COLUMNS,
    current_figure,
    histogram_figure,
    path_run_metrics,
    path_speed_rows,
    path_table_rows,
    replay_figure,
    run_metrics,
    speed_figure,
    summarise,
    table_rows,
    wave_rows,
)
from nmpc_jax.analysis import plotting
from nmpc_jax.extend import require
from nmpc_jax.model.catamaran.parameters import MODEL_COEFFICIENTS
from nmpc_jax.model.mismatch import model_coefficients, scale_coefficients
from nmpc_jax.ocp.problem import TERMINALS
from nmpc_jax.sim.batch import Batched, check_batch_arguments

log = logging.getLogger(__name__)

# NMPC without / with integral action, LQR (integral), all blind to the current as in the paper;
# `<name>_estimated`: the same controller fed by the current EKF with current-aware trims online
# (mode `estimated`, docs/currents.md)
# `<nmpc name>_recovery`: that NMPC inside the recovery supervisor, handing over to the LQR law
# of the same error model while far off (`controller.recovery.enter` / `leave`,
# nmpc_jax.control.supervisor)
CONTROLLERS = (
    "nmpc",
    "nmpc_integral",
    "lqr",
    "nmpc_estimated",
    "nmpc_integral_estimated",
    "lqr_estimated",
    "nmpc_integral_recovery",
    "nmpc_estimated_recovery",
    "nmpc_integral_estimated_recovery",
)


class Kind(typing.NamedTuple):
    """What a controller name says: base (nmpc | nmpc_integral | lqr), estimated (fed by the
    current EKF), recovery (inside the recovery supervisor)."""

    base: str
    estimated: bool
    recovery: bool


def kind(name: str) -> Kind:
    """Parse a name of CONTROLLERS: `<base>[_estimated][_recovery]`."""
    recovery = name.endswith("_recovery")
    stem = name.removesuffix("_recovery")
    estimated = stem.endswith("_estimated")
    return Kind(stem.removesuffix("_estimated"), estimated, recovery)


DEFAULT_CONTROLLERS = ("nmpc", "nmpc_integral", "lqr", "nmpc_integral_estimated")
# task=path_following (module docstring): the path NMPC (`controller.*`, the path weights of
# track.py) blind to the current, `nmpc_path_estimated` fed by the current EKF (its window
# re-trimmed for the estimate, as track.py's mode estimated); the LOS baseline (`los.*`, the
# mode its name says), blind or fed by the same EKF (as track.py flies it in mode estimated)
PATH_CONTROLLERS = (
    "nmpc_path",
    "nmpc_path_estimated",
    "alos",
    "alos_estimated",
    "ilos",
    "ilos_estimated",
)


def task_controllers(task: str) -> tuple[str, ...]:
    """The controller names a campaign of `task` may run."""
    return PATH_CONTROLLERS if task == "path_following" else CONTROLLERS


# the catamaran's, each drawn × (1 + U(−m, m)), in this order; a campaign uses its craft's
# `model_coefficients` (`campaign_fields`)
MISMATCH_FIELDS = MODEL_COEFFICIENTS
N_UNIFORMS = 6 + len(MISMATCH_FIELDS)  # the catamaran's: 16


def campaign_fields(vehicle) -> tuple[str, ...]:
    """The coefficients the campaign perturbs: the craft's `model_coefficients`, in order."""
    return model_coefficients(vehicle)


@dataclasses.dataclass
class SeaStates:
    """Random sea states (`monte_carlo.waves`, module docstring): each run draws H_s [m], T_p [s]
    and the direction the waves travel towards [deg, from north] uniformly in these ranges,
    and its own wave phases; gamma, spreading and components as `waves.*` (conf/waves/)."""

    Hs: list[float] = dataclasses.field(default_factory=lambda: [0.0, 1.0])
    Tp: list[float] = dataclasses.field(default_factory=lambda: [3.0, 6.0])
    direction_deg: list[float] = dataclasses.field(default_factory=lambda: [0.0, 360.0])
    gamma: float = 3.3
    spreading: str | None = None
    components: int = 64


@dataclasses.dataclass
class MonteCarloOptions:
    runs: int = 10_000  # runs per controller
    chunk_size: int = 64  # runs per jitted call (one chunk file each)
    vectorize: int = 1  # runs vmapped together inside a chunk (1: one at a time)
    controllers: list[str] = dataclasses.field(default_factory=lambda: list(DEFAULT_CONTROLLERS))
    current_speed: list[float] = dataclasses.field(default_factory=lambda: [0.0, 0.6])  # m/s
    current_direction_deg: list[float] = dataclasses.field(default_factory=lambda: [0.0, 360.0])
    mismatch: float = 0.2  # each of the craft's model coefficients × (1 ± mismatch), uniform
    motor_time_constant: list[float] = dataclasses.field(default_factory=lambda: [0.1, 0.5])  # s
    pose_noise: list[float] = dataclasses.field(default_factory=lambda: [0.05, 0.05, 0.01])
    velocity_noise: list[float] = dataclasses.field(default_factory=lambda: [0.02, 0.02, 0.005])
    initial_position_error_m: float = 2.0  # radius of the disc of initial offsets
    initial_heading_error_deg: float = 45.0  # ± this
    divergence_m: float = 10.0  # a run diverges when its max position error exceeds this
    lost_m: float | None = 50.0  # a run is lost, and stopped, beyond this error (None: never)
    # the terminal weight of the *_estimated NMPCs (None: weights.terminal, as the others)
    estimated_terminal: str | None = "riccati_split"
    worst: int = 10  # worst runs listed per controller
    histogram_bins: int = 60
    replay: int | None = None  # a run index: simulate that run alone (see the module docstring)
    shard: list[int] | None = None  # [k, n]: compute only the chunks j with j mod n = k
    # S: with -m, a multirun of S jobs (shard = [k, S], k < S) into one folder, hydra.sweep.dir;
    # the last to finish sums up (module docstring)
    shards: int | None = None
    # random sea states: null (calm water, the campaign as without waves) or the fields of
    # SeaStates, e.g. {Hs: [0.0, 1.0], Tp: [3.0, 6.0], direction_deg: [0.0, 360.0]} (those not
    # given: SeaStates' defaults); `sea_states` reads it (typed Any: a mapping given on the
    # command line replaces the null)
    waves: typing.Any = None


@dataclasses.dataclass
class MonteCarloConfig(config.TrackConfig):
    monte_carlo: MonteCarloOptions = dataclasses.field(default_factory=MonteCarloOptions)


ConfigStore.instance().store(name="monte_carlo_schema", node=MonteCarloConfig)


def validate(cfg: MonteCarloConfig) -> None:
    """config.validate, then the campaign's own keys (ValueError naming the first bad one); the
    library checks its own options (the batched loop's, the plant's noise)."""
    # the campaign draws its currents (the `current` group is unused), so the track config's
    # rule "gnss needs mode estimated" is checked here per controller instead
    o = cfg.monte_carlo
    for key, value, off in (("estimator.gate", cfg.estimator.gate, None),
                            ("sensors.outage", cfg.sensors.outage, None),
                            ("sensors.outliers", cfg.sensors.outliers, None)):  # fmt: skip
        require(value == off, key, f"the campaign runs with faultless sensors; leave it {off}",
                value)  # fmt: skip
    require(cfg.waves.name == "none", "waves.name", "the campaign draws its sea states: leave "
            "it none and set monte_carlo.waves (ranges of Hs, Tp, direction_deg)",
            cfg.waves.name)  # fmt: skip
    require(not cfg.estimator.waves or o.waves is not None, "estimator.waves",
            "the wave filter needs the campaign's sea states: set monte_carlo.waves (or leave "
            "it false)", cfg.estimator.waves)  # fmt: skip
    paper = dataclasses.replace(cfg.sensors, suite="paper")
    vehicle = config.validate(dataclasses.replace(cfg, sensors=paper))["vehicle"]
    nj.Sensors(suite=cfg.sensors.suite)
    keys = {"chunk_size": "chunk_size", "vectorize": "vectorize", "stop_error": "lost_m",
            "plant.pose_noise": "pose_noise", "plant.velocity_noise": "velocity_noise"}  # fmt: skip
    with config.named({lib: f"monte_carlo.{key}" for lib, key in keys.items()}):
        check_batch_arguments(o.chunk_size, vectorize=o.vectorize, stop_error=o.lost_m)
        nj.Plant(vehicle, pose_noise=o.pose_noise, velocity_noise=o.velocity_noise)

    def need(ok, key, rule, got):
        require(ok, f"monte_carlo.{key}", rule, got)

    def interval(key, value, lo, hi=math.inf):
        ok = isinstance(value, (list, tuple)) and len(value) == 2
        ok = ok and all(isinstance(v, (int, float)) and math.isfinite(v) for v in value)
        need(ok and lo <= value[0] <= value[1] <= hi, key,
             f"a range [low, high] with {lo} ≤ low ≤ high ≤ {hi}", value)  # fmt: skip

    need(o.runs >= 1, "runs", "must be an integer ≥ 1", o.runs)
    need(
        o.chunk_size % o.vectorize == 0,
        "vectorize",
        "an integer ≥ 1 dividing chunk_size (every vmapped group the same size)",
        o.vectorize,
    )
    allowed = task_controllers(cfg.task)
    need(
        len(o.controllers) >= 1
        and len(set(o.controllers)) == len(o.controllers)
        and all(c in allowed for c in o.controllers),
        "controllers",
        f"with task={cfg.task} a non-empty list of distinct names from {list(allowed)}",
        o.controllers,
    )
    need(
        o.estimated_terminal is None or o.estimated_terminal in TERMINALS,
        "estimated_terminal",
        f"null (weights.terminal) or one of {list(TERMINALS)}",
        o.estimated_terminal,
    )
    blind = [c for c in o.controllers if not kind(c).estimated]
    need(
        cfg.sensors.suite == "paper" or not blind,
        "controllers",
        f"with sensors.suite={cfg.sensors.suite!r} (ν_r is not measured) only the *_estimated "
        f"controllers can run; drop {blind}",
        o.controllers,
    )
    require(
        not cfg.controller.recovery.enabled,
        "controller.recovery.enabled",
        "must be false in a campaign: the names say which NMPCs run supervised (the "
        "*_recovery controllers); controller.recovery.enter / leave set their hysteresis",
        cfg.controller.recovery.enabled,
    )
    interval("current_speed", o.current_speed, 0.0)
    interval("current_direction_deg", o.current_direction_deg, -360.0, 720.0)
    need(0 <= o.mismatch < 1, "mismatch", "must be in [0, 1)", o.mismatch)
    interval("motor_time_constant", o.motor_time_constant, 0.0)
    need(
        math.isfinite(o.initial_position_error_m) and o.initial_position_error_m >= 0,
        "initial_position_error_m",
        "must be ≥ 0 m",
        o.initial_position_error_m,
    )
    need(
        0 <= o.initial_heading_error_deg <= 180,
        "initial_heading_error_deg",
        "must be in [0, 180] deg",
        o.initial_heading_error_deg,
    )
    need(o.divergence_m > 0, "divergence_m", "must be > 0 m", o.divergence_m)
    need(
        o.lost_m is None or (math.isfinite(o.lost_m) and o.lost_m >= o.divergence_m),
        "lost_m",
        f"null (never stop a run) or a finite error ≥ divergence_m = {o.divergence_m} m",
        o.lost_m,
    )
    need(o.worst >= 0, "worst", "must be an integer ≥ 0", o.worst)
    need(o.histogram_bins >= 1, "histogram_bins", "must be an integer ≥ 1", o.histogram_bins)
    need(
        o.shard is None or (len(o.shard) == 2 and 0 <= o.shard[0] < o.shard[1]),
        "shard",
        "null or [k, n] with integers 0 ≤ k < n (this process computes chunks j ≡ k mod n)",
        o.shard,
    )
    need(
        o.shards is None or o.shards >= 1,
        "shards",
        "null or an integer S ≥ 1 (with -m: S jobs, shard = [k, S] each)",
        o.shards,
    )
    need(
        o.shards is None or o.shard is None or o.shard[1] == o.shards,
        "shard",
        f"[k, {o.shards}] with monte_carlo.shards = {o.shards} (the sweep sets it; leave it out)",
        o.shard,
    )
    need(
        o.replay is None or 0 <= o.replay < o.runs,
        "replay",
        f"null or a run index in [0, runs = {o.runs})",
        o.replay,
    )
    w = sea_states(o)
    if w is not None:
        interval("waves.Hs", w.Hs, 0.0)
        interval("waves.Tp", w.Tp, 0.0)
        need(w.Tp[0] > 0, "waves.Tp", "a range [low, high] with 0 < low ≤ high", w.Tp)
        interval("waves.direction_deg", w.direction_deg, -360.0, 720.0)
        with config.named({"waves": "monte_carlo.waves"}):
            nj.SeaState(w.Hs[1], w.Tp[1], 0.0, gamma=w.gamma, spreading=w.spreading,
                        components=w.components)  # fmt: skip


# ------------------------------------------------------------------------------ the draws


def run_keys(seed: int, indices) -> jax.Array:
    """k_i = fold_in(PRNGKey(seed), i) for each run index: (B, 2) uint32."""
    base = jax.random.PRNGKey(seed)
    return jax.vmap(lambda i: jax.random.fold_in(base, i))(jnp.asarray(indices, jnp.uint32))


@functools.partial(jax.jit, static_argnums=1)
def _uniforms_and_noise_keys(keys, count: int = N_UNIFORMS):
    """Per run: u: (count,) uniforms in [0, 1) and the noise key (integer arithmetic only, so a
    run's numbers do not depend on the batch it is drawn in)."""

    def one(key):
        k_draw, k_noise = jax.random.split(key)
        return jax.random.uniform(k_draw, (count,), dtype=jnp.float64), k_noise

    return jax.vmap(one)(keys)


def draw(o: MonteCarloOptions, indices, seed: int, fields=MISMATCH_FIELDS) -> dict:
    """The physical draws of the runs `indices` (see the module docstring), as numpy arrays:
    current (B, 3), factors (B, K) the mismatch scale of each of `fields` (the craft's model
    coefficients, default the catamaran's), motor_time_constant (B,), offset (B, 3) [x, y, ψ]
    added to the reference's (the path's) start pose, noise_key (B, 2), and with
    `monte_carlo.waves` the sea states of `draw_sea_states`. The transforms run in Python
    floats, run by run."""
    k = len(fields)
    u, noise_keys = _uniforms_and_noise_keys(run_keys(seed, indices), 6 + k)
    u = np.asarray(u)
    current, factors, tau, offset = [], [], [], []
    v_lo, v_hi = o.current_speed
    d_lo, d_hi = (math.radians(d) for d in o.current_direction_deg)
    t_lo, t_hi = o.motor_time_constant
    for row in u.tolist():
        speed = v_lo + (v_hi - v_lo) * row[0]
        chi = d_lo + (d_hi - d_lo) * row[1]
        current.append([speed * math.cos(chi), speed * math.sin(chi), 0.0])
        factors.append([1.0 + o.mismatch * (2.0 * a - 1.0) for a in row[2 : 2 + k]])
        tau.append(t_lo + (t_hi - t_lo) * row[2 + k])
        rho = o.initial_position_error_m * math.sqrt(row[3 + k])
        theta = 2.0 * math.pi * row[4 + k]
        psi = math.radians(o.initial_heading_error_deg) * (2.0 * row[5 + k] - 1.0)
        offset.append([rho * math.cos(theta), rho * math.sin(theta), psi])
    w = sea_states(o)
    sea = {} if w is None else draw_sea_states(w, indices, seed)
    return {
        "current": np.asarray(current),
        "factors": np.asarray(factors),
        "motor_time_constant": np.asarray(tau),
        "offset": np.asarray(offset),
        "noise_key": np.asarray(noise_keys),
        **sea,
    }


def sea_states(o: MonteCarloOptions) -> SeaStates | None:
    """The campaign's `SeaStates` (None: calm water); a key SeaStates has not is named."""
    if o.waves is None:
        return None
    fields = [f.name for f in dataclasses.fields(SeaStates)]
    require(isinstance(o.waves, dict), "monte_carlo.waves", f"null or a mapping of {fields}",
            o.waves)  # fmt: skip
    for key in o.waves:
        require(key in fields, f"monte_carlo.waves.{key}", f"unknown key; allowed: {fields}", key)
    return SeaStates(**o.waves)


WAVE_STREAM = 1  # run i's sea state comes from fold_in(k_i, WAVE_STREAM), apart from u


@jax.jit
def _sea_uniforms_and_keys(keys):
    """Per run: the 3 uniforms of its sea state and the key of its wave phases, from
    k_w = fold_in(k_i, WAVE_STREAM) (integer arithmetic, as `_uniforms_and_noise_keys`)."""

    def one(key):
        k_draw, k_phases = jax.random.split(jax.random.fold_in(key, WAVE_STREAM))
        return jax.random.uniform(k_draw, (3,), dtype=jnp.float64), k_phases

    return jax.vmap(one)(keys)


def draw_sea_states(w: SeaStates, indices, seed: int) -> dict:
    """The sea states of the runs `indices` (module docstring): Hs (B,) [m], Tp (B,) [s],
    wave_direction_deg (B,), wave_key (B, 2) (the key of the run's `wave_components`)."""
    u, keys = _sea_uniforms_and_keys(run_keys(seed, indices))
    scaled = [[lo + (hi - lo) * a for a, (lo, hi) in zip(row, (w.Hs, w.Tp, w.direction_deg))]
              for row in np.asarray(u).tolist()]  # fmt: skip
    hs, tp, direction = (np.asarray(c) for c in zip(*scaled))
    return {"Hs": hs, "Tp": tp, "wave_direction_deg": direction, "wave_key": np.asarray(keys)}


def sea_components(w: SeaStates, d: dict, b: int):
    """The plant's `WaveComponents` of run b of the draws d."""
    sea = nj.SeaState(float(d["Hs"][b]), float(d["Tp"][b]),
                      math.radians(float(d["wave_direction_deg"][b])), gamma=w.gamma,
                      spreading=w.spreading, components=w.components)  # fmt: skip
    return nj.wave_components(sea, jnp.asarray(d["wave_key"][b]))


# ------------------------------------------------------------------------- the batch


@dataclasses.dataclass(frozen=True)
class Setup:
    """What every run shares: the nominal craft, the reference (task=path_following: the
    `PathTask`), the controllers, and per controller its (sensors, estimator) pair ((None,
    None): the plant's `measure`, no filter); fields: the craft's model coefficients the
    plants perturb (`campaign_fields`)."""

    vehicle: nj.Craft
    ref: nj.Reference
    controllers: dict
    steps: int
    observers: dict
    fields: tuple[str, ...] = MISMATCH_FIELDS


def measurement_noise(cfg: MonteCarloConfig) -> list[float]:
    """The 6 channels' std the campaign measures with: the plant's pose_noise and
    velocity_noise for the paper suite (as without an estimator), `sensors.noise` for gnss."""
    if cfg.sensors.suite == "paper" or cfg.sensors.noise is None:
        return [*cfg.monte_carlo.pose_noise, *cfg.monte_carlo.velocity_noise]
    return list(cfg.sensors.noise)


def build_observer(cfg: MonteCarloConfig, vehicle, name: str, peak_period=None):
    """(sensors, estimator) of controller `name`: (None, None) unless it is `*_estimated`; then
    the current EKF of the nominal vehicle (`estimator.*`, R = diag(max(std, noise_floor)²) of
    the campaign's measurement noise) and, for gnss, the `Sensors` suite that measures. With
    `peak_period` T_p [s] (a run's sea state, `estimator.waves=true`) the filter has the wave
    model of ω_0 = 2π/T_p (`builders.build_wave_model`)."""
    if not kind(name).estimated:
        return None, None
    est = cfg.estimator
    noise = measurement_noise(cfg)
    waves = None
    if peak_period is not None:
        sea = dataclasses.replace(cfg.waves, Tp=float(peak_period))
        waves = builders.build_wave_model(dataclasses.replace(cfg, waves=sea))
    ekf = nj.CurrentEKF(
        vehicle,
        sample_time=cfg.sample_time,
        measurement_noise=jnp.asarray([max(float(v), est.noise_floor) for v in noise]),
        process_noise=jnp.asarray(est.process_noise, dtype=jnp.float64),
        initial_current=jnp.asarray(est.initial_current, dtype=jnp.float64),
        initial_std=jnp.asarray(est.initial_std, dtype=jnp.float64),
        suite=cfg.sensors.suite,
        substeps=est.substeps,
        **({} if waves is None else {"waves": waves}),
    )
    sensors = None
    if cfg.sensors.suite != "paper":
        sensors = nj.Sensors(jnp.asarray(noise, dtype=jnp.float64), suite=cfg.sensors.suite)
    return sensors, ekf


def run_observer(cfg: MonteCarloConfig, s: Setup, name: str, d: dict):
    """(sensors, estimator) of controller `name` for the runs of the draws d: the shared pair
    of `s.observers`, but with `estimator.waves=true` one filter per run, each with the wave
    model of its run's T_p (a `Batched`)."""
    sensors, estimator = s.observers[name]
    if estimator is None or not cfg.estimator.waves:
        return sensors, estimator
    filters = [build_observer(cfg, s.vehicle, name, tp)[1] for tp in d["Tp"]]
    return sensors, _all_batched(filters)


def setup_path(cfg: MonteCarloConfig) -> Setup:
    """`setup` for task=path_following: the `PathTask` of `path` and the path controllers."""
    vehicle = builders.build_vehicle(cfg.vehicle)
    case = config.Case("monte_carlo", (0.0, 0.0, 0.0), "blind")
    task = builders.build_path_task(cfg, vehicle, case)
    controllers, observers = {}, {}
    for name in cfg.monte_carlo.controllers:
        base = kind(name).base
        if base == "nmpc_path":
            one = dataclasses.replace(cfg, controller=dataclasses.replace(cfg.controller,
                                                                          kind="nmpc"))  # fmt: skip
            controllers[name] = builders.build_path_controllers(one, vehicle, case)["nmpc"]
        else:
            one = dataclasses.replace(
                cfg, controller=dataclasses.replace(cfg.controller, kind="lqr"),
                los=dataclasses.replace(cfg.los, mode=base),
            )  # fmt: skip
            controllers[name] = builders.build_path_controllers(one, vehicle, case)[base]
        observers[name] = build_observer(cfg, vehicle, name)
    steps = builders.path_steps(cfg, task)
    return Setup(vehicle, task, controllers, steps, observers, campaign_fields(vehicle))


def is_path_task(cfg: MonteCarloConfig) -> bool:
    return cfg.task == "path_following"


def setup(cfg: MonteCarloConfig) -> Setup:
    if is_path_task(cfg):
        return setup_path(cfg)
    vehicle = builders.build_vehicle(cfg.vehicle)
    case = config.Case("monte_carlo", (0.0, 0.0, 0.0), "blind")
    ref = builders.build_reference(cfg, vehicle, case)
    trims = nj.section_trims(vehicle, builders.build_sections(cfg))
    controllers, observers = {}, {}
    for name in cfg.monte_carlo.controllers:
        base, estimated, recovery = kind(name)
        integral = base != "nmpc"
        rec = dataclasses.replace(cfg.controller.recovery, enabled=recovery)
        c = dataclasses.replace(cfg.controller, integral=integral, recovery=rec)
        one = dataclasses.replace(cfg, controller=c)
        terminal = cfg.monte_carlo.estimated_terminal
        if estimated and terminal is not None:
            one = dataclasses.replace(
                one, weights=dataclasses.replace(cfg.weights, terminal=terminal)
            )
        prob = builders.build_problem(one, vehicle, case, trims)
        if base == "lqr":
            controllers[name] = builders.build_lqr(one, prob, trims)
        else:
            controllers[name] = builders.build_nmpc(one, prob, trims)
        observers[name] = build_observer(cfg, vehicle, name)
    fields = campaign_fields(vehicle)
    return Setup(vehicle, ref, controllers, config.steps(cfg, ref), observers, fields)


def plants_and_states(cfg: MonteCarloConfig, s: Setup, d: dict):
    """One Plant and one initial state per run of the draws d; every plant leaf batched."""
    o = cfg.monte_carlo
    sea = sea_states(o)
    plants, states = [], []
    if is_path_task(cfg):  # the path's start: its first point, on its course
        start = s.ref.path.point(0.0)
        eta_start = np.asarray([*np.asarray(start.position), float(start.course)])
        n_start = s.ref.start_input
    else:
        eta_start, n_start = np.asarray(s.ref.eta[0]), s.ref.n[0]
    nu0 = jnp.asarray(cfg.scenario.initial.nu, dtype=jnp.float64)
    for b in range(d["current"].shape[0]):
        waves = {} if sea is None else {"waves": sea_components(sea, d, b)}
        true = scale_coefficients(
            s.vehicle, {name: float(f) for name, f in zip(s.fields, d["factors"][b])}
        )
        plant = nj.Plant(
            true,
            current=jnp.asarray(d["current"][b]),
            motor_time_constant=float(d["motor_time_constant"][b]),
            pose_noise=jnp.asarray(o.pose_noise, dtype=jnp.float64),
            velocity_noise=jnp.asarray(o.velocity_noise, dtype=jnp.float64),
            substeps=cfg.scenario.plant.substeps,
            **waves,
        )
        plants.append(plant)
        eta0 = jnp.asarray(eta_start + d["offset"][b])
        states.append(nj.plant_initial_state(plant, eta0, nu0, n_start))
    return _all_batched(plants), jnp.stack(states)


def _all_batched(trees) -> Batched:
    """Stack every leaf (even equal ones), so that the compiled program is the same for any
    chunk, a chunk of copies of one run included."""
    flat = [jax.tree_util.tree_flatten(t) for t in trees]
    treedef = flat[0][1]
    columns = zip(*(leaves for leaves, _ in flat))
    leaves = tuple(jnp.stack([jnp.asarray(v, dtype=jnp.float64) for v in c]) for c in columns)
    return Batched(treedef, leaves, (True,) * len(leaves), len(trees), trees[0])


def simulate(cfg: MonteCarloConfig, s: Setup, name: str, indices, pad_to: int | None = None):
    """The closed loops of runs `indices` for controller `name`: (Trajectory with numpy leaves
    (B, …), draws). The batch is padded to `pad_to` runs by repeating the last (dropped)."""
    indices = list(indices)
    o = cfg.monte_carlo
    n_real = len(indices)
    if pad_to is not None and n_real < pad_to:
        indices = indices + [indices[-1]] * (pad_to - n_real)
    d = draw(o, indices, cfg.seed, s.fields)
    plants, s0 = plants_and_states(cfg, s, d)
    vectorize = None if o.vectorize >= len(indices) else o.vectorize
    sensors, estimator = run_observer(cfg, s, name, d)
    traj = nj.batched_closed_loop(
        s.controllers[name], plants, s.ref, s0, d["noise_key"], steps=s.steps,
        chunk_size=len(indices), vectorize=vectorize, stop_error=o.lost_m,
        sensors=sensors, estimator=estimator,
    )  # fmt: skip
    cut = lambda a: np.asarray(a)[:n_real]  # noqa: E731
    return jax.tree_util.tree_map(cut, traj), {k: v[:n_real] for k, v in d.items()}


def replay_alone(cfg: MonteCarloConfig, s: Setup, name: str, index: int):
    """Run `index` alone, with the campaign's numbers (module docstring): (Trajectory, draws)."""
    o = cfg.monte_carlo
    if o.vectorize == 1 and o.chunk_size > 1:  # the campaign ran each run unbatched
        d = draw(o, [index], cfg.seed, s.fields)
        plants, s0 = plants_and_states(cfg, s, d)
        plant = plants.run(0)
        sensors, estimator = run_observer(cfg, s, name, d)
        if isinstance(estimator, Batched):
            estimator = estimator.run(0)
        traj = nj.closed_loop(
            s.controllers[name], plant, s.ref, s0[0], jnp.asarray(d["noise_key"][0]), s.steps,
            stop_error=o.lost_m, sensors=sensors, estimator=estimator,
        )  # fmt: skip
        one = jax.tree_util.tree_map(lambda a: np.asarray(a)[None], traj)
        return one, d
    group = min(o.vectorize, o.chunk_size)
    return simulate(cfg, s, name, [index] * group)


# ------------------------------------------------------------------------------ chunk files


# The version of what a chunk file holds and of the code's numbers: bump it whenever a change
# alters a run's numbers or the per-run metrics, so that a resumed campaign never mixes
# chunks of two code versions (the config alone cannot tell).
CHUNK_FORMAT = 3  # 3: the stop rule for lost runs (lost, stop_step, SKIPPED steps)


def fingerprint(cfg: MonteCarloConfig, name: str) -> str:
    """A hash of every config value that changes controller `name`'s numbers (not `runs`, nor
    the reporting keys) and of `CHUNK_FORMAT`, so a chunk file is reused only by the campaign
    (and the code version) that wrote it."""
    o = dataclasses.asdict(cfg.monte_carlo)
    for key in ("runs", "controllers", "worst", "histogram_bins", "replay", "shard", "shards"):
        o.pop(key)
    k = kind(name)
    path = is_path_task(cfg)
    if not k.estimated or path:
        o.pop("estimated_terminal")  # it changes only the estimated (tracking) NMPCs
    if o["waves"] is None:  # calm water: the campaigns without waves keep their fingerprints
        o.pop("waves")
    else:  # every field of the sea states, defaults included
        o["waves"] = dataclasses.asdict(sea_states(cfg.monte_carlo))
    controller = dataclasses.asdict(cfg.controller)
    if not k.recovery:  # only the supervised controllers read it (the names say which)
        controller.pop("recovery")
    relevant = {
        "controller_name": name,
        "vehicle": dataclasses.asdict(cfg.vehicle),
        "sample_time": cfg.sample_time,
        "controller": controller,
        "solver": dataclasses.asdict(cfg.solver),
        "weights": dataclasses.asdict(cfg.weights),
        "sections": [dataclasses.asdict(sec) for sec in cfg.scenario.sections],
        "initial_nu": list(cfg.scenario.initial.nu),
        "substeps": cfg.scenario.plant.substeps,
        "duration": cfg.scenario.duration,
        "seed": cfg.seed,
        "monte_carlo": o,
        # F_S only where set (the campaigns without it keep their fingerprints)
        **(
            {"bounds": dataclasses.asdict(cfg.bounds)}
            if cfg.bounds.state or cfg.bounds.input
            else {}
        ),
        # the measurement suite (its noise) and the filter change the estimated runs only
        **(
            {
                "sensors": set_fields(cfg.sensors, ("outage", "outliers")),
                "estimator": estimator_fields(cfg.estimator),
            }
            if k.estimated
            else {}
        ),
        # the path task's (the tracking campaigns keep their fingerprints)
        **(
            {
                "task": cfg.task,
                "path": dataclasses.asdict(cfg.path),
                **(
                    {"los": dataclasses.asdict(dataclasses.replace(cfg.los, mode=k.base))}
                    if k.base != "nmpc_path"
                    else {}
                ),
            }
            if path
            else {}
        ),
        "float64": True,
        "chunk_format": CHUNK_FORMAT,
    }
    text = json.dumps(relevant, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def set_fields(section, optional) -> dict:
    """The fields of a config section, less those of `optional` that are null (the campaigns
    without them keep their fingerprints)."""
    fields = dataclasses.asdict(section)
    return {k: v for k, v in fields.items() if not (k in optional and v is None)}


def estimator_fields(est) -> dict:
    """The filter's fields of a fingerprint: the wave filter's only where it is on, the gate
    only where set."""
    fields = set_fields(est, ("gate",))
    if not est.waves:
        fields = {k: v for k, v in fields.items() if not k.startswith("wave")}
    return fields


def chunk_ranges(o: MonteCarloOptions) -> list[tuple[int, int]]:
    return [(a, min(a + o.chunk_size, o.runs)) for a in range(0, o.runs, o.chunk_size)]


def chunk_path(outdir: pathlib.Path, name: str, start: int, stop: int) -> pathlib.Path:
    return outdir / "chunks" / f"{name}_{start:06d}-{stop - 1:06d}.npz"


class CorruptChunkError(ValueError):
    """A chunk file that cannot be read back (truncated, not an npz, no fingerprint)."""


def load_chunk(path: pathlib.Path, expected: str) -> dict:
    """The arrays of a chunk file written by this campaign's config (`expected` fingerprint).
    Raises CorruptChunkError naming the file if it cannot be read, ValueError if another
    config wrote it."""
    try:
        with np.load(path) as data:
            arrays = {k: data[k] for k in data.files}
        got = str(arrays.pop("fingerprint"))
    except (OSError, EOFError, KeyError, ValueError, zipfile.BadZipFile) as err:
        raise CorruptChunkError(
            f"hydra.run.dir: {path} is not a readable chunk file ({type(err).__name__}: {err})"
        ) from None
    if got != expected:
        raise ValueError(
            f"hydra.run.dir: {path} was written by a campaign with another config "
            f"(fingerprint {got}, this one {expected}); use a new folder"
        )
    return arrays


def metrics(cfg: MonteCarloConfig, s: Setup, name: str, traj, d: dict) -> dict:
    """The per-run metrics of a batch of controller `name` (`monte_carlo_summary`): the
    campaign's, and on a path spec §11's (`path_run_metrics`)."""
    o = cfg.monte_carlo
    vehicle = None if isinstance(s.vehicle, nj.Vehicle) else s.vehicle
    waves = o.waves is not None
    if is_path_task(cfg):
        return path_run_metrics(traj, cfg.sample_time, o.divergence_m, s.ref.path,
                                d["current"], vehicle=vehicle, waves=waves)  # fmt: skip
    return run_metrics(traj, cfg.sample_time, o.divergence_m, d["current"], kind(name).recovery,
                       vehicle=vehicle, waves=waves)  # fmt: skip


def mine(o: MonteCarloOptions, j: int) -> bool:
    """Whether chunk j is this process's (all of them without a shard)."""
    return o.shard is None or j % o.shard[1] == o.shard[0]


def campaign(cfg: MonteCarloConfig, outdir: pathlib.Path, s: Setup) -> dict:
    """Compute every chunk (of this shard) not already in the folder;
    {controller: {"runs_computed", "wall_s"}}."""
    o = cfg.monte_carlo
    ranges = chunk_ranges(o)
    timing = {}
    for name in o.controllers:
        fp = fingerprint(cfg, name)
        todo = []
        for j, (a, b) in enumerate(ranges):
            path = chunk_path(outdir, name, a, b)
            if path.exists():
                try:
                    load_chunk(path, fp)  # refuse another campaign's folder
                    continue
                except CorruptChunkError as err:  # e.g. a disk filled up: recompute it
                    aside = path.with_name(path.name + ".corrupt")
                    path.replace(aside)
                    log.warning("%s; set aside as %s, to be computed again", err, aside.name)
            if mine(o, j):
                todo.append((a, b))
        log.info(
            "%s: %d of %d chunks already in %s, %d to compute%s", name,
            sum(chunk_path(outdir, name, a, b).exists() for a, b in ranges), len(ranges), outdir,
            len(todo), "" if o.shard is None else f" (shard {o.shard[0]} of {o.shard[1]})",
        )  # fmt: skip
        t0 = time.perf_counter()
        computed = 0
        for a, b in todo:
            if chunk_path(outdir, name, a, b).exists():  # another process wrote it meanwhile
                load_chunk(chunk_path(outdir, name, a, b), fp)
                continue
            tc = time.perf_counter()
            traj, d = simulate(cfg, s, name, range(a, b), pad_to=o.chunk_size)
            m = metrics(cfg, s, name, traj, d)
            seconds = time.perf_counter() - tc
            common.write_npz(
                chunk_path(outdir, name, a, b),
                fingerprint=np.asarray(fp),
                index=np.arange(a, b),
                seconds=np.full(b - a, seconds / (b - a)),  # the chunk's wall time, per run
                **{k: v for k, v in d.items()},
                **m,
            )
            computed += b - a
            done = sum(  # by every process sharing the folder
                hi - lo for lo, hi in ranges if chunk_path(outdir, name, lo, hi).exists()
            )
            log.info(
                "%s: %d/%d runs, chunk %.1f s, %.1f s in all",
                name, done, o.runs, time.perf_counter() - tc, time.perf_counter() - t0,
            )  # fmt: skip
        wall = time.perf_counter() - t0
        timing[name] = {"runs_computed": computed, "wall_s": wall}
    return timing


def claim_summary(cfg: MonteCarloConfig, outdir: pathlib.Path) -> pathlib.Path | None:
    """For a shard that finds every chunk in the folder: claim the summary of these chunk files
    (shards/summary_<digest>.claim, created exclusively; the digest hashes every chunk file's
    name, size and modification time). The claim's path for the one shard that wins it, None
    for the others; chunks computed again later (a deleted or corrupt one) make a new digest,
    so that rerun sums up again, once."""
    h = hashlib.sha256()
    for name in cfg.monte_carlo.controllers:
        for a, b in chunk_ranges(cfg.monte_carlo):
            st = chunk_path(outdir, name, a, b).stat()
            h.update(f"{name} {a} {b} {st.st_size} {st.st_mtime_ns}\n".encode())
    path = outdir / "shards" / f"summary_{h.hexdigest()[:16]}.claim"
    who = {"shard": cfg.monte_carlo.shard, "host": socket.gethostname(), "pid": os.getpid()}
    return path if common.claim(path, json.dumps(who) + "\n") else None


def missing(cfg: MonteCarloConfig, outdir: pathlib.Path) -> int:
    """The number of chunk files (over the controllers) not yet in the folder."""
    return sum(
        not chunk_path(outdir, name, a, b).exists()
        for name in cfg.monte_carlo.controllers
        for a, b in chunk_ranges(cfg.monte_carlo)
    )


def gather(cfg: MonteCarloConfig, outdir: pathlib.Path, name: str) -> dict:
    """All runs of controller `name`, concatenated from its chunk files in run order."""
    fp = fingerprint(cfg, name)
    parts = [
        load_chunk(chunk_path(outdir, name, a, b), fp) for a, b in chunk_ranges(cfg.monte_carlo)
    ]
    keys = set(parts[0])
    for (a, b), p in zip(chunk_ranges(cfg.monte_carlo), parts):
        if set(p) != keys:  # cannot happen with equal fingerprints; never summarise a mixture
            raise ValueError(f"hydra.run.dir: {chunk_path(outdir, name, a, b)} holds other "
                             f"fields ({sorted(set(p) ^ keys)}); use a new folder")  # fmt: skip
    return {k: np.concatenate([p[k] for p in parts]) for k in sorted(keys)}


# --------------------------------------------------------------------------------- the job


def difference(a, b) -> float:
    """max |a − b| of two records of a run's metric, 0 where both are the same number (an
    infinity included) or both NaN (e.g. the completion time of a run that did not complete)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    same = (a == b) | (np.isnan(a) & np.isnan(b))
    return float(np.max(np.where(same, 0.0, np.abs(a - b)), initial=0.0))


def replay(cfg: MonteCarloConfig, outdir: pathlib.Path, s: Setup) -> dict:
    """Simulate run `monte_carlo.replay` alone for each controller; compare with its chunk."""
    o = cfg.monte_carlo
    i = o.replay
    out, runs_traj = {}, {}
    start = (i // o.chunk_size) * o.chunk_size
    stop = min(start + o.chunk_size, o.runs)
    for name in o.controllers:
        traj, d = replay_alone(cfg, s, name, i)
        m = metrics(cfg, s, name, traj, d)
        one = {k: v[0].tolist() for k, v in m.items()}
        entry = {"metrics": one, "draws": {k: v[0].tolist() for k, v in d.items()}}
        path = chunk_path(outdir, name, start, stop)
        if path.exists():
            saved = load_chunk(path, fingerprint(cfg, name))
            j = i - start
            diffs = {k: difference(saved[k][j], m[k][0]) for k in m}
            entry["campaign_chunk"] = str(path.relative_to(outdir))
            entry["max_abs_difference"] = diffs
            entry["equal"] = all(v == 0.0 for v in diffs.values())
            log.info("%s run %d: equal to the campaign's chunk: %s", name, i, entry["equal"])
        out[name] = entry
        runs_traj[name.upper()] = jax.tree_util.tree_map(lambda a: a[0], traj)
    common.write_json(outdir / "replay" / f"run_{i:06d}.json", out)
    fields = ("time", "state", "eta_ref", "command", "decided", "iterations", "result", "cost",
              "fallback")  # fmt: skip
    arrays = {
        f"{name}/{f}": np.asarray(getattr(tr, f)) for name, tr in runs_traj.items() for f in fields
    }
    for name, tr in runs_traj.items():
        for f in ("estimate", "reference_feasible", "progress", "completed", "wave_motion"):
            if getattr(tr, f, None) is not None:
                arrays[f"{name}/{f}"] = np.asarray(getattr(tr, f))
    common.write_npz(outdir / "replay" / f"run_{i:06d}.npz", **arrays)
    if cfg.plots:
        fig = plotting.trajectories_figure(runs_traj, f"Monte Carlo run {i}")
        common.write_figure(outdir / "replay" / f"run_{i:06d}_trajectory.png", fig, dpi=120)
        plotting.plt.close(fig)
        fig = replay_figure(runs_traj, cfg.sample_time, f"Monte Carlo run {i}")
        common.write_figure(outdir / "replay" / f"run_{i:06d}_commands.png", fig, dpi=120)
        plotting.plt.close(fig)
    return out


def run(cfg: MonteCarloConfig) -> dict:
    common.enable_x64()
    validate(cfg)
    outdir = common.output_dir()
    s = setup(cfg)
    o = cfg.monte_carlo
    if o.replay is not None:
        return replay(cfg, outdir, s)
    log.info("%d runs × %s, %d samples each", o.runs, o.controllers, s.steps)
    timing = campaign(cfg, outdir, s)
    if o.shard is None:  # a run without a shard computes what is missing and sums up
        return sum_up(cfg, outdir, s, timing)
    for name, t in timing.items():
        log.info("%s: %d runs computed in %.1f s", name, t["runs_computed"], t["wall_s"])
    left = missing(cfg, outdir)
    claim = None if left or o.shards is None else claim_summary(cfg, outdir)
    if claim is None:  # chunks missing, a shard of its own (no `shards`), or another sums up
        log.info("shard %s done; %d chunks missing in the folder; no summary here", o.shard, left)
        return {"timing": timing, "chunks_missing": left}
    log.info("shard %s: every chunk is in the folder; this shard sums up (%s)", o.shard, claim)
    with common.run_folder(outdir):  # the folder's complete.json, after the summary
        return sum_up(cfg, outdir, s, timing)


def sum_up(cfg: MonteCarloConfig, outdir: pathlib.Path, s: Setup, timing: dict) -> dict:
    """The campaign's summary from every chunk file of the folder (metrics.json last, the
    tables, the figures); `timing`: this process's computing (`campaign`)."""
    o = cfg.monte_carlo
    per = {name: gather(cfg, outdir, name) for name in o.controllers}
    sea = sea_states(o)
    hs = None if sea is None else sea.Hs
    summary = {name: summarise(cfg, r, outdir, s.fields, hs) for name, r in per.items()}
    for t in timing.values():
        n = t["runs_computed"]
        t["step_solves_per_s"] = n * s.steps / t["wall_s"] if n and t["wall_s"] > 0 else None
    rows = table_rows(summary)
    md = common.write_table(rows, outdir / "summary.csv", outdir / "summary.md", COLUMNS)
    tables = []  # the path task's and the waves' own tables: (name, rows, columns)
    if is_path_task(cfg):
        tables += [
            ("path_summary", path_table_rows(summary), PATH_COLUMNS),
            ("path_by_current_speed", path_speed_rows(summary), PATH_SPEED_COLUMNS),
        ]
    if o.waves is not None:
        tables.append(("by_wave_height", wave_rows(summary), WAVE_COLUMNS))
    for fname, table, columns in tables:
        md += "\n" + common.write_table(table, outdir / f"{fname}.csv", outdir / f"{fname}.md",
                                        columns)  # fmt: skip
    if cfg.plots:
        fig = histogram_figure(per, o.histogram_bins)
        common.write_figure(outdir / "histograms.png", fig, dpi=120)
        plotting.plt.close(fig)
        fig = speed_figure(summary)
        common.write_figure(outdir / "by_current_speed.png", fig, dpi=120)
        plotting.plt.close(fig)
        fig = current_figure(summary)
        common.write_figure(outdir / "lost_by_current.png", fig, dpi=120)
        plotting.plt.close(fig)
    metrics = {
        "runs": o.runs,
        "steps_per_run": s.steps,
        "seed": cfg.seed,
        "fingerprints": {name: fingerprint(cfg, name) for name in o.controllers},
        "timing": timing,
        "controllers": summary,
    }
    common.write_json(outdir / "metrics.json", metrics)  # last: the summary is complete
    print(md)
    for name, t in timing.items():
        print(f"{name}: {t['runs_computed']} runs computed in {t['wall_s']:.1f} s")
    return metrics


def shard_sweep(shards) -> DictConfig:
    """`hydra.sweeper.params` (conf/monte_carlo.yaml): with `monte_carlo.shards` = S ≥ 1, the
    sweep monte_carlo.shard=[0,S],[1,S],…,[S−1,S], one job per shard (Hydra's basic sweeper
    crosses it with the command line's sweeps; a `shard` given there replaces it); else none.
    A config node, as the params a config file gives."""
    if shards is None or shards < 1:  # validate names a bad S in the job
        return OmegaConf.create({})
    return OmegaConf.create(
        {"monte_carlo.shard": ",".join(f"[{k},{shards}]" for k in range(shards))}
    )


def sweep_subdir(shards, num) -> str:
    """`hydra.sweep.subdir`: a shard job of `monte_carlo.shards` writes into the sweep folder
    itself (the campaign's, shared by its shards); any other job of a multirun into <num>/."""
    return "." if shards is not None else str(num)


def log_file(output_dir, shard, job_name) -> str:
    """Hydra's job log (`hydra.job_logging.handlers.file.filename`): a shard's in its own
    shards/<k>_of_<n>/ (created here: Hydra opens the log before it makes its folders), so that
    the shards sharing a folder never append to one file; else <run folder>/<job name>.log."""
    folder = pathlib.Path(output_dir)
    if shard is not None:
        folder = folder / _side_folder(None, shard)
        folder.mkdir(parents=True, exist_ok=True)
    return str(folder / f"{job_name}.log")


def _side_folder(replay, shard) -> str | None:
    """The subfolder of a replay or a shard run (None: the campaign's own run)."""
    if replay is not None:
        return "replay"
    if shard is not None:
        return f"shards/{shard[0]}_of_{shard[1]}"
    return None


def hydra_subdir(replay, shard) -> str:
    """`hydra.output_subdir` (conf/monte_carlo.yaml): a replay or a shard keeps its Hydra
    files (config, overrides, log) in its own subfolder, so it never overwrites the
    campaign's .hydra/."""
    side = _side_folder(replay, shard)
    return ".hydra" if side is None else f"{side}/.hydra"


OmegaConf.register_new_resolver("monte_carlo_hydra_subdir", hydra_subdir, replace=True)
OmegaConf.register_new_resolver("monte_carlo_shard_sweep", shard_sweep, replace=True)
OmegaConf.register_new_resolver("monte_carlo_sweep_subdir", sweep_subdir, replace=True)
OmegaConf.register_new_resolver("monte_carlo_log", log_file, replace=True)


def marker_subfolder(cfg) -> str | None:
    """Where the run's `complete.json` goes: a replay is a run of its own that writes only
    into `replay/`, so it neither marks an interrupted campaign complete nor, if it fails,
    removes a finished campaign's marker; a shard's goes to shards/<k>_of_<n>/ (the folder's
    own marker comes with the summary, from a run without a shard)."""
    return _side_folder(cfg.monte_carlo.replay, cfg.monte_carlo.shard)


# conf/ by its absolute path: the script runs as the module experiments.monte_carlo (below),
# for which Hydra would take a relative config_path as a package's
CONF = str(pathlib.Path(__file__).resolve().parents[1] / "conf")


@hydra.main(version_base=None, config_path=CONF, config_name="monte_carlo")
def main(cfg: DictConfig) -> None:
    track.main_guarded(run, cfg, marker_subfolder(cfg))


if __name__ == "__main__":
    # The script runs its importable twin, experiments.monte_carlo, so that a launcher that
    # pickles the job (submitit) refers to classes and functions a fresh interpreter imports
    # (the annotations of the schema's dataclasses pickled from __main__ resolve nowhere there).
    from experiments import monte_carlo

    monte_carlo.main()
