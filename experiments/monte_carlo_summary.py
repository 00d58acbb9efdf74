"""The Monte Carlo campaign's per-run metrics and its summary (experiments/monte_carlo.py).

Per run (arrays over the runs of a batched Trajectory, e_k the position error [m]): the mean,
max and final e_k and the mean after 30 s; `nonfinite`: any NaN/inf in the states,
measurements, commands, applied modes or costs; `diverged`: max e_k above `divergence_m`, or
non-finite; the steps per solver result code (`nmpc_jax.Result`, 0 … 4) and per fallback code
(`nmpc_jax.Fallback`, 0 … 2); validity violations and control effort as in `nmpc_jax.metrics`.
Per controller: quantiles of the mean and max error, the divergence and non-finite fractions,
result-code totals, budget hits (MAX_ITERATIONS + MAX_EVALUATIONS steps), fallback totals and
the worst runs (largest max error) with their keys and replay commands.
"""

from __future__ import annotations

import itertools
import pathlib

import numpy as np

import nmpc_jax as nj
from nmpc_jax import plotting

QUANTILES = (0.05, 0.25, 0.5, 0.75, 0.95, 0.99)
N_CODES = 5  # nmpc_jax.Result codes 0 … 4
N_FALLBACKS = 3  # nmpc_jax.Fallback codes 0 … 2


# --------------------------------------------------------------------------- per-run metrics


def run_metrics(traj, sample_time: float, divergence_m: float) -> dict:
    """Per-run metrics of a batched Trajectory (numpy leaves with a leading axis B): arrays."""
    state, ref = traj.state, traj.eta_ref
    e = np.hypot(state[..., 0] - ref[..., 0], state[..., 1] - ref[..., 1])  # (B, K + 1)
    settle = min(int(round(30.0 / sample_time)), e.shape[1] - 1)
    fields = (traj.state, traj.measured, traj.command, traj.decided, traj.applied, traj.cost)
    bad = np.zeros(e.shape[0], dtype=bool)
    for a in fields:
        bad |= ~np.all(np.isfinite(a.reshape(a.shape[0], -1)), axis=1)
    e_finite = np.where(np.isfinite(e), e, np.inf)
    err_max = e_finite.max(axis=1)
    cmd, trim_next = traj.command, traj.trim_n[:, 1:]
    codes = np.stack([np.sum(traj.result == c, axis=1) for c in range(N_CODES)], axis=1)
    falls = np.stack([np.sum(traj.fallback == c, axis=1) for c in range(N_FALLBACKS)], axis=1)
    # a non-finite run counts as an infinite error in every statistic (never a NaN that
    # would turn every quantile of the campaign into NaN)
    return {
        "error_mean": e_finite.mean(axis=1),
        "error_max": err_max,
        "error_final": e_finite[:, -1],
        "error_mean_after_30s": e_finite[:, settle:].mean(axis=1),
        "nonfinite": bad,
        "diverged": bad | (err_max > divergence_m),
        "iterations_mean": traj.iterations.mean(axis=1),
        "iterations_max": traj.iterations.max(axis=1),
        "result_counts": codes,  # (B, 5): steps per nmpc_jax.Result code
        "fallback_counts": falls,  # (B, 3): steps per nmpc_jax.Fallback code
        "validity_violations": np.sum(np.abs(cmd[..., 1]) > cmd[..., 0], axis=1),
        "control_effort": np.sqrt(np.mean(np.sum((cmd - trim_next) ** 2, axis=-1), axis=1)),
    }


# ---------------------------------------------------------------------------------- summary


_HUGE = 1e300  # stands for an infinite error inside np.quantile (whose interpolation gives
# inf − inf = NaN); any quantile that interpolates towards it is infinite


def _quantiles(x: np.ndarray) -> dict:
    """Linearly interpolated quantiles, mean and max; the infinite errors of non-finite runs
    make the quantiles that reach them inf, never NaN."""
    q = np.quantile(np.minimum(x, _HUGE), QUANTILES)
    q = np.where(q > 1e-10 * _HUGE, np.inf, q)
    out = {f"q{round(100 * level):02d}": float(v) for level, v in zip(QUANTILES, q)}
    out.update(mean=float(np.mean(x)), max=float(np.max(x)))
    return out


def _by_speed(runs: dict, speed_range, bins: int = 3) -> list[dict]:
    """The divergence fraction in `bins` equal bins of the current speed [m/s]."""
    speed = np.hypot(runs["current"][:, 0], runs["current"][:, 1])
    edges = np.linspace(speed_range[0], speed_range[1], bins + 1)
    out = []
    for lo, hi in itertools.pairwise(edges):
        inside = (speed >= lo) & ((speed < hi) | (hi == edges[-1]))
        n = int(inside.sum())
        frac = float(runs["diverged"][inside].mean()) if n else None
        out.append({"speed_m_s": [float(lo), float(hi)], "runs": n, "divergence_fraction": frac})
    return out


def summarise(cfg, runs: dict, outdir: pathlib.Path, factor_names) -> dict:
    """The campaign's figures for one controller from its per-run arrays; each worst run
    with its replay command (add the campaign's own overrides, .hydra/overrides.yaml)."""
    o = cfg.monte_carlo
    n = runs["index"].size
    codes = runs["result_counts"].sum(axis=0)
    falls = runs["fallback_counts"].sum(axis=0)
    order = np.argsort(-runs["error_max"], kind="stable")[: o.worst]
    worst = []
    for j in order:
        i = int(runs["index"][j])
        worst.append({
            "run": i, "key": f"fold_in(PRNGKey({cfg.seed}), {i})",
            "error_max_m": float(runs["error_max"][j]),
            "error_mean_m": float(runs["error_mean"][j]),
            "current": runs["current"][j].tolist(),
            "current_speed": float(np.hypot(*runs["current"][j][:2])),
            "factors": dict(zip(factor_names, runs["factors"][j].tolist())),
            "motor_time_constant": float(runs["motor_time_constant"][j]),
            "initial_offset": runs["offset"][j].tolist(),
            "replay": f"python experiments/monte_carlo.py hydra.run.dir={outdir} "
                      f"monte_carlo.replay={i}",
        })  # fmt: skip
    steps = int(runs["result_counts"][0].sum())
    budget = [nj.Result.MAX_ITERATIONS, nj.Result.MAX_EVALUATIONS]
    hits_per_run = runs["result_counts"][:, budget].sum(axis=1)
    return {
        "runs": n,
        "steps_per_run": steps,
        "position_error_mean_m": _quantiles(runs["error_mean"]),
        "position_error_max_m": _quantiles(runs["error_max"]),
        "position_error_mean_after_30s_m": _quantiles(runs["error_mean_after_30s"]),
        "position_error_final_m": _quantiles(runs["error_final"]),
        "final_error_above_divergence_m": int(np.sum(~(runs["error_final"] <= o.divergence_m))),
        "divergence_m": o.divergence_m,
        "diverged": int(runs["diverged"].sum()),
        "divergence_fraction": float(runs["diverged"].mean()),
        "divergence_by_current_speed": _by_speed(runs, o.current_speed),
        "nonfinite_runs": int(runs["nonfinite"].sum()),
        "nonfinite_fraction": float(runs["nonfinite"].mean()),
        "result_codes": {nj.result_name(c): int(codes[c]) for c in range(N_CODES)},
        "budget_hits": int(codes[nj.Result.MAX_ITERATIONS] + codes[nj.Result.MAX_EVALUATIONS]),
        "runs_with_budget_hits": int(np.sum(hits_per_run > 0)),
        "fallbacks": {"shifted": int(falls[1]), "trim": int(falls[2])},
        "runs_with_fallbacks": int(np.sum(runs["fallback_counts"][:, 1:].sum(axis=1) > 0)),
        "iterations_mean": float(runs["iterations_mean"].mean()),
        "iterations_max": int(runs["iterations_max"].max()),
        "validity_violations_mean": float(runs["validity_violations"].mean()),
        "control_effort_mean": float(runs["control_effort"].mean()),
        "compute_s": float(runs["seconds"].sum()),
        "worst": worst,
    }


def histogram_figure(per: dict, bins: int):
    """Histograms of the mean and max position error per controller (log-spaced bins)."""
    fig, axes = plotting.plt.subplots(1, 2, figsize=(11.0, 3.8))
    for ax, key, title in zip(axes, ("error_mean", "error_max"), ("mean", "max")):
        values = np.concatenate([r[key][np.isfinite(r[key])] for r in per.values()])
        lo, hi = max(float(values.min()), 1e-3), max(float(values.max()), 1e-2)
        edges = np.geomspace(lo, hi * 1.0001, bins + 1) if hi > lo else bins
        for name, r in per.items():
            ax.hist(r[key][np.isfinite(r[key])], bins=edges, histtype="step", label=name)
        ax.set_xscale("log")
        ax.set_xlabel(f"{title} position error [m]")
        ax.set_ylabel("runs")
        ax.legend()
    fig.tight_layout()
    return fig


COLUMNS = ["controller", "runs", "mean q50", "mean q95", "mean q99", "max q50", "max q95",
           "max q99", "max max", "diverged", "nonfinite", "budget_hits", "fallbacks",
           "iterations_mean"]  # fmt: skip


def table_rows(summary: dict) -> list[dict]:
    rows = []
    for name, s in summary.items():
        me, mx = s["position_error_mean_m"], s["position_error_max_m"]
        rows.append({
            "controller": name, "runs": s["runs"], "mean q50": me["q50"], "mean q95": me["q95"],
            "mean q99": me["q99"], "max q50": mx["q50"], "max q95": mx["q95"],
            "max q99": mx["q99"], "max max": mx["max"],
            "diverged": f"{s['diverged']} ({100 * s['divergence_fraction']:.2f} %)",
            "nonfinite": s["nonfinite_runs"], "budget_hits": s["budget_hits"],
            "fallbacks": s["fallbacks"]["shifted"] + s["fallbacks"]["trim"],
            "iterations_mean": s["iterations_mean"],
        })  # fmt: skip
    return rows
