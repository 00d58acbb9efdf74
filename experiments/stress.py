"""Real time under stress: the wall-clock runner's abort policies against the time budget.

    python experiments/stress.py                                  # the default study
    python experiments/stress.py controller.slowdown=10           # a computer 10× slower
    python experiments/stress.py stress.budgets=[0.001,0.25] stress.policies=[keep,iterate]

For each case of the `current` group (default: no current and the paper's current
ν_f = [−0.1, 0.2, 0] m/s, the predictor blind to it), each abort policy of `stress.policies`
(`nmpc_jax.ABORT_POLICIES`) and each budget of `stress.budgets` [s], the NMPC flies the
scenario on the wall-clock runner (`nmpc_jax.run_realtime`) with that budget per solve, and
the clock slowed by `controller.slowdown` (`nmpc_jax.slowed_clock`: every measured time ×
slowdown, so budget B on a computer S times slower is budget B / S on this one). Every cell
is the NMPC row of

    python experiments/track.py current=<none|paper> controller.baseline=false \\
        controller.budget=B controller.abort_policy=P controller.slowdown=S

(the same config, the same numbers up to the timing noise); here the runs share one process,
so the runner's jitted pieces compile once. The runs are timing-sensitive: each row records
the machine's 1-minute load average (`os.getloadavg`) when it started.

Outputs in the run folder: stress.csv (one row per case, policy and budget: every metric of
`nmpc_jax.tracking_metrics`, the load and the track.py command), stress.md (its main columns;
also printed), metrics.json ({"machine": …, "runs": rows}), stress.png (mean position error
after 30 s and budget hits against the budget, log x axis, one line per policy, one column of
panels per case) and, last, complete.json.
"""

from __future__ import annotations

import dataclasses
import logging
import os
import time

import hydra
import jax
from hydra.core.config_store import ConfigStore
from omegaconf import DictConfig

import nmpc_jax as nj
from experiments import builders, common, config, track
from nmpc_jax.analysis import plotting
from nmpc_jax.extend import require as need
from nmpc_jax.sim.realtime import check_abort_policy, check_runner_arguments

log = logging.getLogger(__name__)

BUDGETS = [0.0005, 0.0007, 0.001, 0.002, 0.005, 0.01, 0.25]  # [s]
COLOURS = {"iterate": "tab:blue", "keep_once": "tab:green", "keep": "tab:red"}


@dataclasses.dataclass
class StressOptions:
    budgets: list[float] = dataclasses.field(default_factory=lambda: list(BUDGETS))  # [s]
    policies: list[str] = dataclasses.field(default_factory=lambda: list(nj.ABORT_POLICIES))


@dataclasses.dataclass
class StressConfig(config.TrackConfig):
    stress: StressOptions = dataclasses.field(default_factory=StressOptions)


ConfigStore.instance().store(name="stress_schema", node=StressConfig)


def validate(cfg: StressConfig) -> None:
    """`config.validate` plus the study's own keys (the runner checks each budget and policy);
    ValueError naming the key."""
    config.validate(cfg)
    c, s = cfg.controller, cfg.stress
    if c.kind != "nmpc" or not c.realtime:
        raise ValueError(
            "controller.realtime: the stress study times the NMPC on the wall-clock runner; "
            f"needs controller.kind=nmpc and controller.realtime=true, got kind={c.kind!r}, "
            f"realtime={c.realtime!r}"
        )
    if any(case.mode != "blind" for case in config.cases(cfg)):
        raise ValueError(
            f"current.modes: the stress study flies the blind predictor only, [blind], got "
            f"{cfg.current.modes!r}"
        )
    need(len(s.budgets) > 0, "stress.budgets", "a non-empty list of budgets", s.budgets)
    need(len(s.policies) > 0 and len(set(s.policies)) == len(s.policies), "stress.policies",
         "a non-empty list of distinct abort policies", s.policies)  # fmt: skip
    with config.named({"budget": "stress.budgets", "abort_policy": "stress.policies"}):
        for budget in s.budgets:
            check_runner_arguments(budget, c.chunk, c.abort_policy)
        for policy in s.policies:
            check_abort_policy(policy)


PAPER_CURRENT = (-0.1, 0.2, 0.0)  # conf/current/paper.yaml


def _study_overrides() -> list[str]:
    """The command-line overrides this study was given (none outside Hydra), less its own
    `stress.*` keys and the keys `command` sets."""
    from hydra.core.hydra_config import HydraConfig

    try:
        task = list(HydraConfig.get().overrides.task)
    except ValueError:  # not running under @hydra.main
        return []
    own = ("stress.", "hydra.", "current", "controller.budget=", "controller.abort_policy=",
           "controller.baseline=")  # fmt: skip
    return [o for o in task if not o.lstrip("+~").startswith(own)]


def command(case: config.Case, policy: str, budget: float, overrides=()) -> str:
    """The track.py command line whose NMPC row is this run (`overrides`: the study's own
    command-line overrides, passed on)."""
    if not any(case.current):
        args = ["current=none"]
    elif tuple(case.current) == PAPER_CURRENT:
        args = ["current=paper"]
    else:
        args = [
            "current=paper",
            f"current.cases.current=[{','.join(f'{v:g}' for v in case.current)}]",
        ]
    args += ["controller.baseline=false", f"controller.budget={budget:g}",
             f"controller.abort_policy={policy}", *overrides]  # fmt: skip
    return "python experiments/track.py " + " ".join(args)


def simulate_case(cfg: StressConfig, case: config.Case) -> list[dict]:
    """Every policy × budget on one case: one row of metrics per run."""
    vehicle = builders.build_vehicle(cfg.vehicle)
    ref = builders.build_reference(cfg, vehicle, case)
    plant = builders.build_plant(cfg, vehicle, case)
    s0 = builders.build_initial_state(cfg, plant, ref)
    trims = nj.section_trims(vehicle, builders.build_sections(cfg))
    controller = builders.build_nmpc(cfg, builders.build_problem(cfg, vehicle, case, trims), trims)
    fixed = builders.build_options(cfg).fixed_iterations  # for the budget hits
    key = jax.random.PRNGKey(cfg.seed)
    steps = config.steps(cfg, ref)
    c = cfg.controller
    clock = nj.slowed_clock(c.slowdown)
    overrides = _study_overrides()
    rows = []
    for budget in cfg.stress.budgets:
        for policy in cfg.stress.policies:
            timed = dict(budget=budget, chunk=c.chunk, abort_policy=policy, clock=clock)
            nj.run_realtime(controller, plant, ref, s0, key, steps=1, **timed)  # compiles
            load = os.getloadavg()[0]
            t0 = time.perf_counter()
            traj = nj.run_realtime(controller, plant, ref, s0, key, steps=steps, **timed)
            wall = time.perf_counter() - t0
            m = nj.tracking_metrics(traj, cfg.sample_time, vehicle=vehicle,
                                    fixed_iterations=fixed)  # fmt: skip
            rows.append({
                "case": case.name, "policy": policy, "budget_ms": 1e3 * budget,
                "slowdown": c.slowdown, **m, "steps": steps, "run_wall_s": wall,
                "load_1min": load, "command": command(case, policy, budget, overrides),
            })  # fmt: skip
            log.info(
                "%s / %s / %g ms: mean error after 30 s %.3g m, %d budget hits (%.1f s)",
                case.name, policy, 1e3 * budget, m["position_error_mean_after_30s_m"],
                m["budget_hits"], wall,
            )  # fmt: skip
    return rows


COLUMNS = ["case", "policy", "budget_ms", "position_error_mean_after_30s_m",
           "position_error_max_m", "budget_hits", "aborts", "aborts_kept", "iterations_mean",
           "solve_time_median_s", "solve_time_p99_s", "load_1min"]  # fmt: skip


def figure(rows: list[dict], title: str = ""):
    """Mean position error after 30 s (top, log y) and budget hits (bottom) against the
    budget (log x: a zero budget is left out of the figure), one line per policy, one column
    per case."""
    cases = list(dict.fromkeys(r["case"] for r in rows))
    policies = list(dict.fromkeys(r["policy"] for r in rows))
    fig, axes = plotting.plt.subplots(
        2, len(cases), figsize=(5.0 * len(cases), 6.0), sharex=True, squeeze=False
    )
    for j, case in enumerate(cases):
        for policy in policies:
            pick = sorted(
                (
                    r
                    for r in rows
                    if r["case"] == case and r["policy"] == policy and r["budget_ms"] > 0
                ),
                key=lambda r: r["budget_ms"],
            )
            b = [r["budget_ms"] for r in pick]
            style = dict(marker="o", lw=1.4, ms=4, color=COLOURS[policy])
            axes[0, j].plot(b, [r["position_error_mean_after_30s_m"] for r in pick],
                            label=policy, **style)  # fmt: skip
            axes[1, j].plot(b, [r["budget_hits"] for r in pick], label=policy, **style)
        steps = max(r["steps"] for r in rows if r["case"] == case)
        axes[1, j].axhline(steps, color="k", lw=0.8, ls=":", label=f"all {steps} steps")
        axes[0, j].set_title(case.replace("_", " "))
        axes[0, j].set_yscale("log")
        axes[0, j].set_ylabel("mean position error after 30 s [m]")
        axes[1, j].set_ylabel("budget hits [steps]")
        axes[1, j].set_xlabel("budget per solve [ms]")
        for ax in axes[:, j]:
            ax.set_xscale("log")
            ax.grid(alpha=0.3, which="both")
        axes[0, j].legend(fontsize=8)
        axes[1, j].legend(fontsize=8)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return fig


def run(cfg: StressConfig) -> dict:
    """The whole study; returns the metrics dict that is also written to metrics.json."""
    common.enable_x64()
    validate(cfg)
    outdir = common.output_dir()
    machine = {"cpus": os.cpu_count(), "load_start": list(os.getloadavg()),
               "slowdown": cfg.controller.slowdown}  # fmt: skip
    rows = []
    for case in config.cases(cfg):
        rows += simulate_case(cfg, case)
        machine["load_end"] = list(os.getloadavg())
        common.write_json(outdir / "metrics.json", {"machine": machine, "runs": rows})
    common.write_table(rows, outdir / "stress.csv", None)  # every field, the command included
    md = common.write_table(rows, None, outdir / "stress.md", COLUMNS)
    if cfg.plots:
        slow = cfg.controller.slowdown
        title = "Abort policies against the budget" + (
            f" (slowdown × {slow:g})" if slow != 1 else ""
        )
        fig = figure(rows, title)
        common.write_figure(outdir / "stress.png", fig, dpi=120)
        plotting.plt.close(fig)
    print(md)
    log.info("results in %s", outdir)
    return {"machine": machine, "runs": rows}


@hydra.main(version_base=None, config_path="../conf", config_name="stress")
def main(cfg: DictConfig) -> None:
    track.main_guarded(run, cfg)


if __name__ == "__main__":
    main()
