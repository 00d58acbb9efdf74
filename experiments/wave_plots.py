"""Figures of docs/waves.md from the trajectories.npz of two track.py runs in the same sea, the
filter without and with wave filtering (`estimator.waves=false|true`).

    python experiments/wave_plots.py OUT OFF_RUN ON_RUN [CASE] [CONTROLLER]

CASE defaults to `current_estimated`, CONTROLLER to `nmpc`. It writes, in OUT: waves_position.png
(the ON run's measured, LF, total and estimated position over `track.WAVE_WINDOW`),
waves_applied.png (both runs' applied inputs over that window) and waves_input_psd.png (the PSD
of both runs' applied inputs after 30 s, the wave band [0.5 ω_0, 3 ω_0] of the run's `waves.Tp`
shaded).
"""

from __future__ import annotations

import pathlib
import sys
import types

import numpy as np
import yaml

from experiments import common, track
from nmpc_jax.analysis import plotting

FIELDS = ("time", "state", "eta_ref", "applied", "measured", "estimate", "wave_motion")


def load(run_dir: pathlib.Path, case: str, controller: str):
    """(the run's records as a Trajectory-like namespace, its composed config as a dict)."""
    data = np.load(run_dir / "trajectories.npz")
    prefix = f"{case}/{controller}/"
    rec = {f: data[prefix + f] if prefix + f in data else None for f in FIELDS}
    cfg = yaml.safe_load((run_dir / ".hydra" / "config.yaml").read_text())
    return types.SimpleNamespace(**rec), cfg


def main(argv: list[str]) -> None:
    if len(argv) < 3:
        sys.exit(__doc__)
    outdir = pathlib.Path(argv[0])
    case = argv[3] if len(argv) > 3 else "current_estimated"
    controller = argv[4] if len(argv) > 4 else "nmpc"
    off, cfg = load(pathlib.Path(argv[1]), case, controller)
    on, _ = load(pathlib.Path(argv[2]), case, controller)
    sea, ts = cfg["waves"], float(cfg["sample_time"])
    w0 = 2.0 * np.pi / float(sea["Tp"])
    name = controller.upper()
    runs = {f"{name} without wave filtering": off, f"{name} with wave filtering": on}
    figures = {
        "waves_position": plotting.wave_position_figure(
            on, track.WAVE_WINDOW, f"{name} with wave filtering, {sea['name']} sea"
        ),
        "waves_applied": plotting.applied_inputs_figure(
            runs, track.WAVE_WINDOW, f"Applied inputs, {sea['name']} sea"
        ),
        "waves_input_psd": plotting.input_psd_figure(
            runs,
            ts,
            (0.5 * w0, 3.0 * w0),
            int(round(30.0 / ts)),
            f"Spectrum of the applied inputs after 30 s, {sea['name']} sea",
        ),
    }
    for fname, fig in figures.items():
        common.write_figure(outdir / f"{fname}.png", fig, dpi=110)
        plotting.plt.close(fig)


if __name__ == "__main__":
    main(sys.argv[1:])
