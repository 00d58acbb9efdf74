"""Compare three gradients of the horizon cost J̄(U) of a `nj.TrackingProblem`.

    AD       reverse-mode automatic differentiation through the rollout scan
             (`nj.ad_value_and_gradient`, of which `nj.ad_gradient` is the second output)
    adjoint  the explicit Hamiltonian sweep of paper §III-B (`nj.adjoint_value_and_gradient`)
    FD       central finite differences of `nj.horizon_cost`, all 2N components in one
             `jax.vmap` over the basis directions e_j:

                 g_j ≈ (J̄(U + h_j e_j) − J̄(U − h_j e_j)) / ((U + h_j e_j) − (U − h_j e_j))_j

             with h_j = c · max(|U_j|, 1). The default c = ε^(1/3), ε the machine epsilon of
             the dtype (6.1e-6 for float64, 4.9e-3 for float32), balances the O(h²)
             truncation error against the O(ε/h) rounding error of a central difference
             (override with `fd_relative_step`). Dividing by the step actually taken removes
             the rounding of U ± h e_j from the quotient.

for every horizon N in `horizons`, dtype in `dtypes` and integral-action setting in `integral`,
on `n_samples` random (U, x0) per case. A case is the `vehicle` (a built-in craft: the surrogate
DELFIMx by default, `vehicle=otter` for the Otter), a reference
that switches trim mid-horizon (`reference`, with a continuous heading) and the predictor's
current `predictor_current` (the paper's [-0.1, 0.2, 0] m/s by default; not `current`, the
name of the closed-loop experiments' config group). For float32 every leaf of the problem,
U, x0 and the reference is cast to float32; the truth is then the float64 adjoint gradient at
those float32-rounded inputs, besides the pairwise comparisons. (In float32 the
FD quotient is dominated by the rounding of J̄, errors of order 1e-2 on these cases, so there
the float64 truth, not FD, is the meaningful check of AD and the adjoint.)

Metrics per (N, dtype, integral), errors as max over samples of ‖a − b‖/‖b‖:
    err_ad_adjoint, err_ad_fd, err_adjoint_fd   pairwise, a = first, b = second
    err_ad_f64, err_adjoint_f64, err_fd_f64     float32 only: against the float64 truth
    value_ad_adjoint                            max |J̄_AD − J̄_adjoint| / |J̄_adjoint|
    compile_*_s                                 trace + lower + XLA compile of a new
                                                signature (`jax.jit(...).lower(...).compile()`,
                                                JAX's caches cleared at the start of `run`)
    run_*_median_ms, run_*_p90_ms               one call of the compiled function, over
                                                `repeats` calls (AD and adjoint interleaved,
                                                after `warmup` calls, `block_until_ready`)
    adjoint_over_ad                             run_adjoint_median / run_ad_median (< 1: the
                                                adjoint sweep is faster)

Outputs in the Hydra run folder: gradients.csv, gradients.md, gradients.png, metrics.json
(and Hydra's .hydra/config.yaml); the Markdown table is printed at the end.

    python experiments/compare_gradients.py                        # the defaults, conf/
    python experiments/compare_gradients.py horizons=[10,30] n_samples=2
    python experiments/compare_gradients.py -m seed=0,1            # a multirun sweep
"""

from __future__ import annotations

import dataclasses
import logging
import math
import os
import pathlib
import platform
import sys
import time
from typing import Any

import hydra
import jax
import jax.numpy as jnp
import matplotlib
import numpy as np
from hydra.core.config_store import ConfigStore
from omegaconf import DictConfig, OmegaConf

import nmpc_jax as nj
from experiments import builders, common, config
from nmpc_jax.extend import is_int, is_number
from nmpc_jax.extend import require as need

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # after selecting the Agg backend
import matplotlib.ticker

log = logging.getLogger(__name__)

DTYPES = {"float32": jnp.float32, "float64": jnp.float64}
METHODS = ("ad", "adjoint")

# Typical magnitudes of each error-state entry, for drawing random x0 (times `state_scale`).
# Order: ν_e [u, v, r], η_e [x, y, ψ], x_i [x, y] (integral action only), x_n [n_c, n_d].
STATE_SCALE = {True: (0.3, 0.1, 0.05, 2.0, 2.0, 0.5, 3.0, 3.0, 10.0, 10.0),
               False: (0.3, 0.1, 0.05, 2.0, 2.0, 0.5, 10.0, 10.0)}  # fmt: skip

# (comparison key, a, b): err = ‖a − b‖ / ‖b‖; "f64" is the float64 adjoint truth.
PAIRWISE = (("ad_adjoint", "ad", "adjoint"), ("ad_fd", "ad", "fd"), ("adjoint_fd", "adjoint", "fd"))
VS_F64 = (("ad_f64", "ad", "f64"), ("adjoint_f64", "adjoint", "f64"), ("fd_f64", "fd", "f64"))

COLUMNS = (
    "horizon", "dtype", "integral", "n_samples", "fd_relative_step",
    *(f"err_{k}" for k, _, _ in PAIRWISE + VS_F64), "value_ad_adjoint",
    "compile_ad_s", "compile_adjoint_s", "compile_fd_s",
    "run_ad_median_ms", "run_ad_p90_ms", "run_adjoint_median_ms", "run_adjoint_p90_ms",
    "adjoint_over_ad",
)  # fmt: skip
MD_FORMATS = {
    **{c: ".1e" for c in COLUMNS if c.startswith(("err_", "value_", "fd_"))},
    **{c: ".3f" for c in COLUMNS if c.startswith("compile_")},
    **{c: ".3g" for c in COLUMNS if c.startswith("run_")},
    "adjoint_over_ad": ".2f",
}


# ----------------------------------------------------------------------------- configuration


@dataclasses.dataclass
class ReferenceConfig:
    """The reference: trim 1 for stages i < (N + 1) // 2, then trim 2 (heading continuous)."""

    speed_1: float = 1.0  # V_c [m/s]
    yaw_rate_1_deg: float = 0.0  # r_c [deg/s]
    speed_2: float = 1.5
    yaw_rate_2_deg: float = -3.0


def _builtin(name: str) -> config.VehicleConfig:
    """The `vehicle` group's node of a built-in catamaran."""
    return config.VehicleConfig(name=name, craft="catamaran", **nj.load_vehicle(name)._asdict())


@dataclasses.dataclass
class CompareGradientsConfig:
    """The schema of conf/compare_gradients.yaml (types checked by Hydra, ranges by `run`)."""

    horizons: list[int] = dataclasses.field(default_factory=lambda: [10, 30, 50, 100, 200])
    dtypes: list[str] = dataclasses.field(default_factory=lambda: ["float64", "float32"])
    integral: list[bool] = dataclasses.field(default_factory=lambda: [True, False])
    n_samples: int = 5  # random (U, x0) per case
    seed: int = 0  # root of the jax.random keys
    repeats: int = 50  # timed calls per function
    warmup: int = 3  # untimed calls before timing
    sample_time: float = 0.2  # T_s [s]
    predictor_current: list[float] = dataclasses.field(default_factory=lambda: [-0.1, 0.2, 0.0])
    control_scale: float = 8.0  # U ~ control_scale · N(0, 1) [rad/s]
    state_scale: float = 1.0  # x0 ~ state_scale · STATE_SCALE · N(0, 1)
    fd_relative_step: float | None = None  # c in h_j = c max(|U_j|, 1); None: ε^(1/3)
    reference: ReferenceConfig = dataclasses.field(default_factory=ReferenceConfig)
    # the `vehicle` group's craft (vehicle=otter, …); None: delfimx
    vehicle: Any = dataclasses.field(default_factory=lambda: _builtin("delfimx"))
    plot: bool = True
    # JAX's persistent compilation cache (common.compile_cache; conf: ${jax_compile_cache:})
    compile_cache: str | None = None


ConfigStore.instance().store(name="compare_gradients_schema", node=CompareGradientsConfig)


def craft(cfg: CompareGradientsConfig):
    """The craft of the `vehicle` group (`vehicle=otter`, …), delfimx when none is given."""
    if cfg.vehicle is None:
        return nj.delfimx()
    vcfg = cfg.vehicle
    if not isinstance(vcfg, config.VehicleConfig):
        schema = OmegaConf.structured(config.VehicleConfig)
        vcfg = OmegaConf.to_object(OmegaConf.merge(schema, vcfg))
    return builders.build_vehicle(vcfg)


def craft_name(cfg: CompareGradientsConfig) -> str:
    return "delfimx" if cfg.vehicle is None else str(cfg.vehicle["name"] if isinstance(
        cfg.vehicle, dict) else cfg.vehicle.name)  # fmt: skip


def validate(cfg: CompareGradientsConfig) -> None:
    """Raise ValueError naming the first key whose value is out of range."""
    craft(cfg)  # ValueError naming vehicle.<field>

    need(len(cfg.horizons) > 0, "horizons", "must list at least one horizon", cfg.horizons)
    for n in cfg.horizons:
        need(is_int(n) and n >= 1, "horizons", "every entry must be an integer ≥ 1", n)
    need(
        len(set(cfg.horizons)) == len(cfg.horizons),
        "horizons",
        "entries must be distinct",
        cfg.horizons,
    )
    need(len(cfg.dtypes) > 0, "dtypes", "must list at least one dtype", cfg.dtypes)
    for d in cfg.dtypes:
        if d not in DTYPES:
            raise ValueError(f"dtypes: unknown dtype {d!r}, allowed: {', '.join(sorted(DTYPES))}")
    need(len(set(cfg.dtypes)) == len(cfg.dtypes), "dtypes", "entries must be distinct", cfg.dtypes)
    need(len(cfg.integral) > 0, "integral", "must list true, false or both", cfg.integral)
    for b in cfg.integral:
        need(isinstance(b, (bool, np.bool_)), "integral", "every entry must be true or false", b)
    need(
        len(set(cfg.integral)) == len(cfg.integral),
        "integral",
        "entries must be distinct",
        cfg.integral,
    )
    need(is_int(cfg.n_samples) and cfg.n_samples >= 1, "n_samples", "must be ≥ 1", cfg.n_samples)
    need(is_int(cfg.seed) and 0 <= cfg.seed < 2**32, "seed", "must be in [0, 2^32)", cfg.seed)
    need(is_int(cfg.repeats) and cfg.repeats >= 1, "repeats", "must be ≥ 1", cfg.repeats)
    need(is_int(cfg.warmup) and cfg.warmup >= 0, "warmup", "must be ≥ 0", cfg.warmup)

    def positive(key: str, x) -> None:
        need(is_number(x) and x > 0, key, "must be a finite number > 0", x)

    positive("control_scale", cfg.control_scale)
    positive("state_scale", cfg.state_scale)
    if cfg.fd_relative_step is not None:
        positive("fd_relative_step", cfg.fd_relative_step)
    # the problem checks sample_time and the current, the trims the reference's speeds and
    # yaw rates
    with config.named({"current": "predictor_current"}):
        base_problem(cfg, cfg.integral[0])
    reference_trims(craft(cfg), cfg.reference)


def as_config(cfg: CompareGradientsConfig | DictConfig | dict) -> CompareGradientsConfig:
    """A CompareGradientsConfig from Hydra's DictConfig (or a dict), type-checked by OmegaConf."""
    if isinstance(cfg, CompareGradientsConfig):
        return cfg
    schema = OmegaConf.structured(CompareGradientsConfig)
    merged = OmegaConf.merge(schema, cfg)
    if "hydra" in merged:
        del merged["hydra"]
    return OmegaConf.to_object(merged)


# ----------------------------------------------------------------------------- cases


def reference_trims(vehicle, cfg: ReferenceConfig) -> tuple[nj.Trim, nj.Trim]:
    """The two trims of the reference. Raises ValueError naming the `reference` keys of a trim
    the vehicle cannot fly."""
    trims = []
    for k in (1, 2):
        speed, yaw_deg = getattr(cfg, f"speed_{k}"), getattr(cfg, f"yaw_rate_{k}_deg")
        try:
            trims.append(nj.trim(vehicle, speed, math.radians(yaw_deg)))
        except nj.InfeasibleTrimError as e:
            raise ValueError(f"reference.speed_{k}, reference.yaw_rate_{k}_deg: {e}") from None
    return trims[0], trims[1]


def build_reference(prob: nj.TrackingProblem, trims: tuple[nj.Trim, nj.Trim]):
    """StageReference: trim 1 for stages i < (N + 1) // 2 and trim 2 after, ψ_c continuous."""
    t1, t2 = trims
    cut = (prob.horizon + 1) // 2
    # ψ_c,i = r_1 T_s i before the cut and r_1 T_s cut + r_2 T_s (i − cut) after it.
    psi0_2 = (t1.yaw_rate - t2.yaw_rate) * prob.sample_time * cut
    r1 = nj.constant_reference(prob, t1)
    r2 = nj.constant_reference(prob, t2, psi0=psi0_2)
    return jax.tree_util.tree_map(lambda a, b: jnp.concatenate([a[:cut], b[cut:]]), r1, r2)


def base_problem(cfg: CompareGradientsConfig, integral: bool) -> nj.TrackingProblem:
    """The `vehicle` problem with the library's default weights (no bounds), horizon 1; the cases
    use `.replace(horizon=N)`, which keeps the weights (computed once: they include a Riccati
    solve)."""
    return nj.TrackingProblem(
        vehicle=craft(cfg), horizon=1,
        sample_time=float(cfg.sample_time), integral=integral,
        current=jnp.asarray(cfg.predictor_current, dtype=jnp.float64),
    )  # fmt: skip


def build_cases(cfg: CompareGradientsConfig, base: nj.TrackingProblem, horizon: int, trims):
    """`n_samples` float64 cases (prob, U: (N, 2), x0: (n_x,), ref) sharing the problem `base`
    with horizon N and the reference of `trims`.

    The keys are explicit: fold_in(fold_in(key(seed), horizon), integral), split per sample.
    """
    prob, integral = base.replace(horizon=horizon), base.integral
    ref = build_reference(prob, trims)
    key = jax.random.fold_in(jax.random.fold_in(jax.random.key(cfg.seed), horizon), int(integral))
    scale = jnp.asarray(STATE_SCALE[integral], dtype=jnp.float64)
    cases = []
    for k in jax.random.split(key, cfg.n_samples):
        k_u, k_x = jax.random.split(k)
        U = cfg.control_scale * jax.random.normal(k_u, (horizon, 2), dtype=jnp.float64)
        x0 = cfg.state_scale * scale * jax.random.normal(k_x, (prob.state_dim,), jnp.float64)
        cases.append((prob, U, x0, ref))
    return cases


def cast(tree, dtype):
    """Every floating leaf of a pytree (problem, U, x0, reference) as a `dtype` array.

    Rounded by numpy on the host (round to nearest, as XLA), which saves compiling a convert
    for every leaf shape."""

    def leaf(a):
        a = np.asarray(a)
        return jnp.asarray(a.astype(dtype) if np.issubdtype(a.dtype, np.floating) else a)

    return jax.tree_util.tree_map(leaf, tree)


# ----------------------------------------------------------------------------- gradients


def fd_relative_step(cfg: CompareGradientsConfig, dtype) -> float:
    """c in h_j = c max(|U_j|, 1): `fd_relative_step`, or ε^(1/3) of the dtype."""
    if cfg.fd_relative_step is not None:
        return float(cfg.fd_relative_step)
    return float(jnp.finfo(dtype).eps) ** (1.0 / 3.0)


def fd_steps(U, relative_step: float):
    """h: (N, 2), h_j = relative_step · max(|U_j|, 1), in the dtype of U."""
    u = np.asarray(U)
    return jnp.asarray((relative_step * np.maximum(np.abs(u), 1.0)).astype(u.dtype))


@jax.jit
def central_differences(prob: nj.TrackingProblem, U, x0, ref, steps):
    """∂J̄/∂U: (N, 2) by central differences with the steps h: (N, 2), vmapped over the 2N
    basis directions; each quotient divides by the step actually taken."""
    n = U.size
    basis = jnp.eye(n, dtype=U.dtype).reshape(n, *U.shape)

    def component(e):
        d = e * steps
        up, down = U + d, U - d
        taken = jnp.sum((up - down) * e)
        return (nj.horizon_cost(prob, up, x0, ref) - nj.horizon_cost(prob, down, x0, ref)) / taken

    return jax.vmap(component)(basis).reshape(U.shape)


def compile_timed(fn, *args):
    """(compiled, seconds): trace + lower + XLA compile of the jitted `fn` at `args`.

    JAX caches both steps in memory, so this is the compile time only for a signature (shapes,
    dtypes, static N and integral) not compiled before in this process. `run` clears JAX's
    caches once at its start (the jobs of a Hydra multirun share one process), and within a
    run every (N, dtype, integral) is a new signature. (Clearing before every compile would
    also drop the caches of the small eager operations, which would then recompile each time.)
    """
    t0 = time.perf_counter()
    compiled = fn.lower(*args).compile()
    return compiled, time.perf_counter() - t0


def time_calls(fns: dict, args: tuple, repeats: int, warmup: int) -> dict[str, np.ndarray]:
    """Seconds per call of each compiled function, `repeats` calls each, interleaved (so that
    drifts of the machine hit all alike) after `warmup` untimed calls."""
    for fn in fns.values():
        for _ in range(warmup):
            jax.block_until_ready(fn(*args))
    times = {name: np.empty(repeats) for name in fns}
    for r in range(repeats):
        for name, fn in fns.items():
            t0 = time.perf_counter()
            jax.block_until_ready(fn(*args))
            times[name][r] = time.perf_counter() - t0
    return times


def rel_err(a, b) -> float:
    """‖a − b‖ / ‖b‖ in float64."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    return float(np.linalg.norm(a - b) / np.linalg.norm(b))


def compare_case(cfg, horizon, integral, dtype_name, cases, truth_fn):
    """(row, samples, compiled): the metrics row of one (N, dtype, integral), the per-sample
    errors and the compiled functions {"ad", "adjoint", "fd"}.

    cases: float64 cases from `build_cases`; truth_fn(prob, U, x0, ref) -> (J̄, g), the compiled
    float64 adjoint of this N and integral (used for float32 only, may be None for float64).
    """
    dtype = DTYPES[dtype_name]
    is64 = dtype_name == "float64"
    c = fd_relative_step(cfg, dtype)
    cases = [cast(case, dtype) for case in cases]
    first = cases[0]
    steps0 = fd_steps(first[1], c)
    compiled, compile_s = {}, {}
    compiled["ad"], compile_s["ad"] = compile_timed(nj.ad_value_and_gradient, *first)
    compiled["adjoint"], compile_s["adjoint"] = compile_timed(nj.adjoint_value_and_gradient, *first)
    compiled["fd"], compile_s["fd"] = compile_timed(central_differences, *first, steps0)

    samples = []
    for s, case in enumerate(cases):
        J_ad, g = {}, {}
        J_ad["ad"], g["ad"] = compiled["ad"](*case)
        J_ad["adjoint"], g["adjoint"] = compiled["adjoint"](*case)
        g["fd"] = compiled["fd"](*case, fd_steps(case[1], c))
        for name, grad in g.items():
            if grad.dtype != dtype:
                raise TypeError(f"{name} gradient has dtype {grad.dtype}, expected {dtype_name}")
        errs = {f"err_{k}": rel_err(g[a], g[b]) for k, a, b in PAIRWISE}
        if not is64:
            g["f64"] = truth_fn(*cast(case, jnp.float64))[1]
            errs |= {f"err_{k}": rel_err(g[a], g[b]) for k, a, b in VS_F64}
        j_ad, j_adj = float(J_ad["ad"]), float(J_ad["adjoint"])
        errs["value_ad_adjoint"] = abs(j_ad - j_adj) / abs(j_adj)
        samples.append(dict(horizon=horizon, dtype=dtype_name, integral=integral, sample=s, **errs))

    times = time_calls({m: compiled[m] for m in METHODS}, first, cfg.repeats, cfg.warmup)
    row: dict[str, Any] = dict(
        horizon=horizon, dtype=dtype_name, integral=integral, n_samples=len(cases),
        fd_relative_step=c,
    )  # fmt: skip
    for k, _, _ in PAIRWISE + VS_F64:  # the float64 rows have no err_*_f64 (None)
        key = f"err_{k}"
        row[key] = max(smp[key] for smp in samples) if key in samples[0] else None
    row["value_ad_adjoint"] = max(smp["value_ad_adjoint"] for smp in samples)
    for m in (*METHODS, "fd"):
        row[f"compile_{m}_s"] = compile_s[m]
    for m in METHODS:
        row[f"run_{m}_median_ms"] = 1e3 * float(np.median(times[m]))
        row[f"run_{m}_p90_ms"] = 1e3 * float(np.percentile(times[m], 90))
    row["adjoint_over_ad"] = row["run_adjoint_median_ms"] / row["run_ad_median_ms"]
    return row, samples, compiled


# ----------------------------------------------------------------------------- outputs


def plot(rows: list[dict], cfg: CompareGradientsConfig, title: str):
    """Relative errors (left) and run times (right) vs horizon, one row of panels per
    integral-action setting; log scales. Colour and marker: the comparison (or method);
    solid: float64, dashed: float32. Lines drawn first are wider, so that coinciding lines
    (AD vs FD and adjoint vs FD, as AD ≈ adjoint) stay visible."""
    line = {"float64": "-", "float32": "--"}
    comparisons = PAIRWISE + VS_F64
    look = {k: dict(color=f"C{i}", marker="o^vDsX"[i]) for i, (k, _, _) in enumerate(comparisons)}
    nrows = len(cfg.integral)
    fig, axes = plt.subplots(nrows, 2, figsize=(13, 4.8 * nrows), squeeze=False)
    ticks = matplotlib.ticker.FuncFormatter(lambda v, _: f"{v:g}")
    for (ax_err, ax_t), integral in zip(axes, cfg.integral):
        for dtype in cfg.dtypes:
            sel = sorted(
                (r for r in rows if r["dtype"] == dtype and r["integral"] == integral),
                key=lambda r: r["horizon"],
            )
            n = np.array([r["horizon"] for r in sel])
            for i, (k, a, b) in enumerate(comparisons):
                v = np.array([np.nan if r[f"err_{k}"] is None else r[f"err_{k}"] for r in sel])
                if np.all(np.isnan(v)):
                    continue
                v = np.where(v > 0, v, np.nan)  # an exact 0 has no place on a log axis
                label = f"{a} vs {'float64 adjoint' if b == 'f64' else b}, {dtype}"
                ax_err.plot(n, v, ls=line[dtype], lw=2.6 - 0.3 * i, ms=8 - i, label=label,
                            mfc="none" if dtype == "float32" else None, **look[k])  # fmt: skip
            for m, color, marker in zip(METHODS, ("C0", "C3"), "os"):
                med = np.array([r[f"run_{m}_median_ms"] for r in sel])
                p90 = np.array([r[f"run_{m}_p90_ms"] for r in sel])
                ax_t.plot(n, med, color=color, marker=marker, ls=line[dtype],
                          label=f"{m}, {dtype}")  # fmt: skip
                ax_t.fill_between(n, med, p90, color=color, alpha=0.12, lw=0)
        for dtype in cfg.dtypes:
            eps = float(jnp.finfo(DTYPES[dtype]).eps)
            ax_err.axhline(eps, color="0.5", lw=0.8, ls=":")
            ax_err.annotate(f"ε {dtype}", (0.01, eps), xycoords=("axes fraction", "data"),
                            va="bottom", fontsize=7, color="0.35")  # fmt: skip
        mode = "integral action on" if integral else "integral action off"
        ax_err.set(xscale="log", yscale="log", xlabel="horizon N",
                   ylabel="relative error ‖a − b‖/‖b‖ (max over samples)",
                   title=f"∂J̄/∂U relative errors, {mode}")  # fmt: skip
        ax_t.set(xscale="log", yscale="log", xlabel="horizon N",
                 ylabel="time per call [ms] (line: median; band: to p90)",
                 title=f"value and gradient run time, {mode}")  # fmt: skip
        for ax in (ax_err, ax_t):
            ax.set_xticks(sorted(cfg.horizons))
            ax.xaxis.set_major_formatter(ticks)
            ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
            ax.grid(True, which="both", alpha=0.3)
        ax_t.yaxis.set_major_formatter(ticks)
        ax_err.legend(fontsize=7, ncol=2, loc="best")
        ax_t.legend(fontsize=8, loc="upper left")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return fig


def environment() -> dict:
    dev = jax.devices()[0]
    return dict(
        python=sys.version.split()[0], platform=platform.platform(), jax=jax.__version__,
        numpy=np.__version__, backend=jax.default_backend(), device=str(dev),
        device_kind=dev.device_kind, cpu_count=os.cpu_count(),
        x64=bool(jax.config.jax_enable_x64),
        dtype_promotion=str(jax.config.jax_numpy_dtype_promotion),
    )  # fmt: skip


def run(
    cfg: CompareGradientsConfig | DictConfig | dict, out_dir: str | os.PathLike | None = None
) -> list[dict]:
    """Run the comparison and write gradients.{csv,md,png} and metrics.json to `out_dir`
    (default `common.output_dir()`, Hydra's run folder). Returns the metrics rows.

    Raises ValueError naming the config key of an out-of-range value, before any work.
    """
    t_start = time.perf_counter()
    cfg = as_config(cfg)
    validate(cfg)
    common.enable_x64()  # idempotent; the entry point has already done it
    jax.clear_caches()  # so that compile times are those of new signatures, in a multirun too
    trims = reference_trims(craft(cfg), cfg.reference)
    out = pathlib.Path(out_dir) if out_dir is not None else common.output_dir()
    rows, samples = [], []
    for integral in cfg.integral:
        base = base_problem(cfg, integral)
        for horizon in cfg.horizons:
            cases = build_cases(cfg, base, horizon, trims)
            truth = None  # the compiled float64 adjoint: the truth for float32
            # float64 first: its compiled adjoint is the truth, its compile time is clean
            for dtype in sorted(cfg.dtypes, key=lambda d: d != "float64"):
                if dtype != "float64" and truth is None:  # float64 not asked for itself
                    truth = nj.adjoint_value_and_gradient.lower(*cases[0]).compile()
                row, smp, compiled = compare_case(cfg, horizon, integral, dtype, cases, truth)
                if dtype == "float64":
                    truth = compiled["adjoint"]
                rows.append(row)
                samples += smp
                log.info(
                    "N=%d %s integral=%s: AD/adjoint %.1e, AD/FD %.1e, adjoint/FD %.1e; "
                    "run AD %.3g ms, adjoint %.3g ms",
                    horizon, dtype, integral, row["err_ad_adjoint"], row["err_ad_fd"],
                    row["err_adjoint_fd"], row["run_ad_median_ms"], row["run_adjoint_median_ms"],
                )  # fmt: skip
    order = {d: i for i, d in enumerate(cfg.dtypes)}
    rows.sort(key=lambda r: (order[r["dtype"]], not r["integral"], r["horizon"]))
    md = common.write_table(rows, out / "gradients.csv", out / "gradients.md", COLUMNS, MD_FORMATS)
    env = environment()
    if cfg.plot:
        title = (
            f"AD vs adjoint vs central differences (FD); {craft_name(cfg)}, "
            f"n_samples={cfg.n_samples}, "
            f"seed={cfg.seed}, repeats={cfg.repeats}; {env['backend']}"
            + (f" ({env['device_kind']})" if env["device_kind"] != env["backend"] else "")
            + f", {env['cpu_count']} CPU cores"
        )
        fig = plot(rows, cfg, title)
        common.write_figure(out / "gradients.png", fig, dpi=120)
        plt.close(fig)
    wall = time.perf_counter() - t_start
    metrics = dict(
        config=dataclasses.asdict(cfg),
        environment=env,
        vehicle=craft_name(cfg),
        weights="the library default, nj.default_weights(integral, vehicle, sample_time)",
        fd_relative_step={d: fd_relative_step(cfg, DTYPES[d]) for d in cfg.dtypes},
        wall_time_s=wall,
        rows=rows,
        samples=samples,
    )
    common.write_json(out / "metrics.json", metrics)
    log.info("wrote %s in %.1f s", out, wall)
    print(md, end="")
    return rows


@hydra.main(version_base="1.3", config_path="../conf", config_name="compare_gradients")
def main(cfg: DictConfig) -> None:
    common.compile_cache(cfg.compile_cache)
    run(cfg)


if __name__ == "__main__":
    common.enable_x64()
    main()
