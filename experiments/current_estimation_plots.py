"""Figures of docs/currents.md from the trajectories.npz of track.py runs.

    python experiments/current_estimation_plots.py OUT LABEL=RUN_DIR[:CASE] ...

For each LABEL=RUN_DIR (a track.py run folder; CASE defaults to `current_estimated`) it reads
the NMPC's and the LQR's records and writes, in OUT: current_estimation_error.png (position
error of every run; shaded: the samples where a recovery supervisor's LQR law was in charge of
the NMPC run, `Fallback.RECOVERY`) and current_estimation_estimate.png (‖V̂_f − V_f‖ of the runs
that have an estimate, the true current read from the run's .hydra/config.yaml).
"""

from __future__ import annotations

import pathlib
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import yaml

from nmpc_jax.estimation.estimator import CURRENT


def load(run_dir: pathlib.Path, case: str):
    data = np.load(run_dir / "trajectories.npz")
    cfg = yaml.safe_load((run_dir / ".hydra" / "config.yaml").read_text())
    name = case.removesuffix("_estimated").removesuffix("_aware").removesuffix("_told")
    current = np.asarray(cfg["current"]["cases"][name], float)
    out = {}
    for ctrl in ("nmpc", "lqr"):
        prefix = f"{case}/{ctrl}/"
        if prefix + "state" not in data:
            continue
        state, ref = data[prefix + "state"], data[prefix + "eta_ref"]
        rec = {"time": data[prefix + "time"], "error": np.hypot(*(state[:, :2] - ref[:, :2]).T)}
        if prefix + "fallback" in data:
            rec["recovering"] = data[prefix + "fallback"] == 3  # nmpc_jax.Fallback.RECOVERY
        if prefix + "estimate" in data:
            est = data[prefix + "estimate"]
            rec["miss"] = np.linalg.norm(est[:, CURRENT] - current[:2], axis=1)
        out[ctrl] = rec
    return out


def main(argv: list[str]) -> None:
    outdir = pathlib.Path(argv[0])
    outdir.mkdir(parents=True, exist_ok=True)
    runs = {}
    for arg in argv[1:]:
        label, _, where = arg.partition("=")
        folder, _, case = where.partition(":")
        runs[label] = load(pathlib.Path(folder), case or "current_estimated")
    fig, ax = plt.subplots(figsize=(8, 4))
    for label, recs in runs.items():
        for ctrl, rec in recs.items():
            style = "-" if ctrl == "nmpc" else "--"
            error = np.maximum(rec["error"], 1e-3)
            ax.semilogy(rec["time"], error, style, label=f"{label} {ctrl.upper()}", lw=1.0)
            if ctrl == "nmpc" and rec.get("recovering", np.zeros(1, bool)).any():
                ax.fill_between(
                    rec["time"][1:], 0, 1, where=rec["recovering"], color="tab:red", alpha=0.12,
                    transform=ax.get_xaxis_transform(), label=f"{label}: LQR law in charge",
                )  # fmt: skip
    ax.set(xlabel="t [s]", ylabel="position error [m]", title="Position error")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(outdir / "current_estimation_error.png", dpi=120)
    fig, ax = plt.subplots(figsize=(8, 4))
    for label, recs in runs.items():
        rec = recs.get("nmpc", {})
        if "miss" in rec:
            ax.semilogy(rec["time"][:-1], np.maximum(rec["miss"], 1e-9), label=label, lw=1.0)
    ax.set(xlabel="t [s]", ylabel="‖V̂_f − V_f‖ [m/s]", title="Current estimate error (NMPC runs)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(outdir / "current_estimation_estimate.png", dpi=120)


if __name__ == "__main__":
    main(sys.argv[1:])
