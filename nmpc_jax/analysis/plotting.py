"""Paper-style figures (matplotlib only here). Each function returns a Figure; the caller saves.

`runs` is a mapping label → Trajectory (e.g. {"NMPC": traj, "LQR": traj}).
"""

from __future__ import annotations

from collections.abc import Mapping

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from nmpc_jax.analysis.metrics import position_error
from nmpc_jax.model.craft import actuator_limits, invalid_commands

_COLOURS = {"NMPC": "tab:blue", "LQR": "tab:red"}
_OTHERS = ("tab:orange", "tab:green", "tab:purple", "tab:brown", "tab:pink", "tab:olive")


def colour(label: str, i: int) -> str:
    """NMPC blue, LQR red, any other label the i-th colour of a list holding neither."""
    return _COLOURS.get(label, _OTHERS[i % len(_OTHERS)])


def trajectories_figure(runs: Mapping[str, object], title: str = "", path_xy=None):
    """The 2-D tracks (east y horizontal, north x vertical, as a chart) against the reference
    (the first run's), or against the path: path_xy (M, 2) [x, y] points along it."""
    fig, ax = plt.subplots(figsize=(6.5, 6.0))
    first = next(iter(runs.values()))
    ref, label = (np.asarray(first.eta_ref), "reference") if path_xy is None else (
        np.asarray(path_xy), "path")  # fmt: skip
    ax.plot(ref[:, 1], ref[:, 0], "k--", lw=1.2, label=label)
    for i, (label, tr) in enumerate(runs.items()):
        s = np.asarray(tr.state)
        ax.plot(s[:, 1], s[:, 0], color=colour(label, i), lw=1.3, label=label)
        ax.plot(s[0, 1], s[0, 0], "o", color=colour(label, i), ms=4)
    ax.set_xlabel("y (east) [m]")
    ax.set_ylabel("x (north) [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(alpha=0.3)
    ax.legend(loc="best")
    ax.set_title(title or "2-D trajectory")
    fig.tight_layout()
    return fig


def position_error_figure(runs: Mapping[str, object], title: str = ""):
    """‖p − p_c‖ over time, with the section joins marked."""
    fig, ax = plt.subplots(figsize=(8.0, 3.2))
    for i, (label, tr) in enumerate(runs.items()):
        ax.plot(
            np.asarray(tr.time), position_error(tr), color=colour(label, i), lw=1.1, label=label
        )
    _mark_joins(ax, next(iter(runs.values())))
    ax.set_xlabel("t [s]")
    ax.set_ylabel("position error [m]")
    ax.grid(alpha=0.3)
    ax.legend(loc="best")
    ax.set_title(title or "Position error")
    fig.tight_layout()
    return fig


def actuation_figure(runs: Mapping[str, object], title: str = "", vehicle=None):
    """Commanded n_c and n_d over time, with the validity boundary |n_d| = n_c marked; for a
    craft with other inputs (`vehicle` given and not the catamaran: the Otter's n_port,
    n_stbd) its two inputs, its actuator limits and the commands beyond them."""
    fig, axes = plt.subplots(
        len(runs), 1, figsize=(8.0, 2.6 * len(runs)), sharex=True, squeeze=False
    )
    names = getattr(vehicle, "input_names", ("n_c", "n_d"))
    modes = names == ("n_c", "n_d")
    for i, (ax, (label, tr)) in enumerate(zip(axes[:, 0], runs.items())):
        t = np.asarray(tr.time)[1:]
        cmd = np.asarray(tr.command)
        first, second = (f"${n[0]}_{{{n[2:]}}}$" for n in names)
        ax.plot(t, cmd[:, 0], color=colour(label, i), lw=1.1, label=first)
        ax.plot(t, cmd[:, 1], color="tab:green", lw=1.1, label=second)
        if modes:
            ax.fill_between(
                t, cmd[:, 0], -cmd[:, 0], color="0.85", label="valid: $|n_d| \\leq n_c$"
            )
            bad = np.abs(cmd[:, 1]) > cmd[:, 0]
            marks = cmd[bad, 1]
            what = f"$|n_d| > n_c$ ({bad.sum()})"
        else:
            lo, hi = (float(b) for b in actuator_limits(vehicle))
            ax.axhspan(lo, hi, color="0.92", label=f"limits [{lo:.0f}, {hi:.0f}]")
            bad = np.asarray(invalid_commands(vehicle, cmd))
            marks = cmd[bad, 0]
            what = f"beyond the limits ({bad.sum()})"
        if np.any(bad):
            ax.plot(t[bad], marks, "x", color="k", ms=4, label=what)
        ax.set_ylabel(f"{label}\n[rad/s]")
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right", fontsize=8, ncol=4)
    axes[-1, 0].set_xlabel("t [s]")
    axes[0, 0].set_title(title or "Actuation (commanded)")
    fig.tight_layout()
    return fig


def path_following_figure(records: Mapping[str, tuple], schedule, title: str = "",
                          smoothing: float = 2.0):  # fmt: skip
    """Three panels over time: the cross-track error, the progress s* against the schedule,
    and the speed along the path ds*/dt (a centred mean over `smoothing` seconds).

    records: label → (t: (K + 1,) [s], e: (K + 1,) [m], s*: (K + 1,) [m]) (e.g.
    `nmpc_jax.path_records`); schedule: (t: (M,), s: (M,)) the scheduled progress."""
    fig, axes = plt.subplots(3, 1, figsize=(8.0, 7.5), sharex=True)
    for i, (label, (t, e, s)) in enumerate(records.items()):
        t, e, s = (np.asarray(a, float) for a in (t, e, s))
        c = colour(label, i)
        axes[0].plot(t, e, color=c, lw=1.1, label=label)
        axes[1].plot(t, s, color=c, lw=1.1, label=label)
        dt = float(t[1] - t[0]) if t.size > 1 else 1.0
        width = max(1, int(round(smoothing / dt)))
        speed = np.gradient(s, t) if t.size > 1 else np.zeros_like(s)
        axes[2].plot(t, np.convolve(speed, np.ones(width) / width, mode="same"), color=c,
                     lw=1.1, label=label)  # fmt: skip
    axes[1].plot(*(np.asarray(a) for a in schedule), "k--", lw=1.0, label="schedule")
    ts, ss = (np.asarray(a, float) for a in schedule)
    if ts.size > 1:
        axes[2].plot(ts[1:], np.diff(ss) / np.diff(ts), "k--", lw=1.0, label="assigned")
    for ax, name in zip(axes, ("cross-track error [m]", "progress s* [m]",
                               "speed along the path [m/s]")):  # fmt: skip
        ax.set_ylabel(name)
        ax.grid(alpha=0.3)
    axes[0].legend(loc="best")
    axes[1].legend(loc="best")
    axes[-1].set_xlabel("t [s]")
    axes[0].set_title(title or "Path following")
    fig.tight_layout()
    return fig


def solve_time_figure(traj, sample_time: float, title: str = ""):
    """Wall time per NMPC step [ms] with the real-time budget 1.25 T_s."""
    fig, ax = plt.subplots(figsize=(8.0, 2.8))
    t = np.asarray(traj.time)[1:]
    ms = 1e3 * np.asarray(traj.solve_time)
    ax.semilogy(t, ms, ".", ms=2, color="tab:blue", label="solve time")
    ax.axhline(1.25e3 * sample_time, color="k", ls="--", lw=1, label="budget 1.25 $T_s$")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("wall time [ms]")
    ax.grid(alpha=0.3, which="both")
    ax.legend(loc="best")
    ax.set_title(title or "NMPC solve time per step")
    fig.tight_layout()
    return fig


def _mark_joins(ax, traj) -> None:
    ref = np.asarray(traj.trim_n)
    t = np.asarray(traj.time)
    joins = np.nonzero(np.any(np.diff(ref, axis=0) != 0, axis=1))[0]
    if joins.size <= 5:  # piecewise trims (a current-aware reference changes every sample)
        for j in joins:
            ax.axvline(t[j + 1], color="0.6", lw=0.8, ls=":")


def heatmaps_figure(grids, speeds, directions_deg, title: str = ""):
    """Side-by-side heatmaps of a metric against current speed (rows) and direction (columns),
    one panel per label in `grids` (label → (len(speeds), len(directions)) array), on a
    shared colour scale."""
    values = np.concatenate([np.ravel(z) for z in grids.values()])
    vmin, vmax = np.nanmin(values), np.nanmax(values)
    fig, axes = plt.subplots(
        1, len(grids), figsize=(4.8 * len(grids), 3.9), squeeze=False, layout="constrained"
    )
    for ax, (label, z) in zip(axes[0], grids.items()):
        im = ax.imshow(z, origin="lower", aspect="auto", vmin=vmin, vmax=vmax, cmap="viridis")
        ax.set_xticks(range(len(directions_deg)), [f"{d:g}" for d in directions_deg])
        ax.set_yticks(range(len(speeds)), [f"{v:g}" for v in speeds])
        ax.set_xlabel("current direction [deg from north]")
        ax.set_ylabel("current speed [m/s]")
        ax.set_title(label)
        for (i, j), v in np.ndenumerate(z):
            if np.isfinite(v):
                ax.text(j, i, f"{v:.2g}", ha="center", va="center", fontsize=7, color="w")
    fig.colorbar(im, ax=axes[0].tolist(), shrink=0.85, label=title)
    fig.suptitle(title)
    return fig


def wave_position_figure(traj, window: tuple[float, float], title: str = ""):
    """In waves, the x and y of one run over the time window (t0, t1) [s]: the measured
    position y_k, the LF position (the plant's state), the total position (LF + p_w,
    `Trajectory.wave_motion`) and, with an estimator, the filter's estimate; the reference."""
    t = np.asarray(traj.time)  # samples 0 … K; measured and estimate: samples 0 … K − 1
    k = (t >= window[0]) & (t <= window[1])
    ks = k[:-1]
    lf = np.asarray(traj.state)[:, :2]
    fig, axes = plt.subplots(2, 1, figsize=(8.0, 5.0), sharex=True)
    for j, ax in enumerate(axes):
        ax.plot(t[:-1][ks], np.asarray(traj.measured)[ks, j], ".", color="0.55", ms=3,
                label="measured")  # fmt: skip
        if traj.wave_motion is not None:
            total = lf + np.asarray(traj.wave_motion)[:, :2]
            ax.plot(t[k], total[k, j], color="tab:orange", lw=0.9, label="total (LF + WF)")
        ax.plot(t[k], lf[k, j], color="tab:blue", lw=1.6, label="LF (plant)")
        if traj.estimate is not None:
            est = np.asarray(traj.estimate)[:, j]
            ax.plot(t[:-1][ks], est[ks], "--", color="tab:red", lw=1.2,
                    label="estimated")  # fmt: skip
        ax.plot(t[k], np.asarray(traj.eta_ref)[k, j], ":", color="k", lw=1.0, label="reference")
        ax.set_ylabel(("x", "y")[j] + " [m]")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=8, ncol=3)
    axes[-1].set_xlabel("t [s]")
    axes[0].set_title(title or "Position in waves")
    fig.tight_layout()
    return fig


def applied_inputs_figure(runs: Mapping[str, object], window: tuple[float, float], title=""):
    """The applied inputs (`Trajectory.applied`) of several runs (label → Trajectory, e.g.
    without and with wave filtering) over the time window (t0, t1) [s], one panel per input."""
    fig, axes = plt.subplots(2, 1, figsize=(8.0, 5.0), sharex=True)
    for i, (label, tr) in enumerate(runs.items()):
        t = np.asarray(tr.time)[:-1]
        k = (t >= window[0]) & (t <= window[1])
        applied = np.asarray(tr.applied)
        for j, ax in enumerate(axes):
            ax.step(t[k], applied[k, j], where="post", color=colour(label, i), lw=1.0,
                    label=label)  # fmt: skip
    for j, ax in enumerate(axes):
        ax.set_ylabel(f"input {j + 1} [rad/s]")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("t [s]")
    axes[0].set_title(title or "Applied inputs")
    fig.tight_layout()
    return fig


def input_psd(applied, sample_time: float, first: int = 0):
    """(ω [rad/s]: (F,), PSD: (F, 2) [(rad/s)² s/rad]) of the applied inputs: (K ≥ 2, 2) from
    step `first` on, each less its mean: the one-sided periodogram of a Hann-windowed record,
    S(ω_j) = 2 T_s |Σ_k w_k x_k e^{−iω_j k T_s}|² / (2π Σ_k w_k²), so that ∫S dω is the
    variance."""
    x = np.asarray(applied)
    x = x[min(first, x.shape[0] - 2) :]  # a record shorter than `first`: its last two steps
    x = x - x.mean(axis=0)
    w = np.hanning(x.shape[0])[:, None]
    spectrum = np.abs(np.fft.rfft(w * x, axis=0)) ** 2
    psd = 2.0 * sample_time * spectrum / (2.0 * np.pi * np.sum(w**2))
    omega = 2.0 * np.pi * np.fft.rfftfreq(x.shape[0], sample_time)
    return omega, psd


def input_psd_figure(runs: Mapping[str, object], sample_time: float, band, first: int = 0,
                     title: str = ""):  # fmt: skip
    """The PSD of the applied inputs (`input_psd`) of several runs, log scale, with the wave
    band `band` = (ω_lo, ω_hi) [rad/s] shaded (e.g. [0.5 ω_0, 3 ω_0], spec §10)."""
    fig, axes = plt.subplots(2, 1, figsize=(8.0, 5.0), sharex=True)
    for i, (label, tr) in enumerate(runs.items()):
        omega, psd = input_psd(tr.applied, sample_time, first)
        for j, ax in enumerate(axes):
            ax.semilogy(omega[1:], psd[1:, j], color=colour(label, i), lw=1.0, label=label)
    for j, ax in enumerate(axes):
        ax.axvspan(*band, color="tab:cyan", alpha=0.15, label="wave band")
        ax.set_ylabel(f"PSD of input {j + 1}\n[(rad/s)² s/rad]")
        ax.grid(alpha=0.3, which="both")
    axes[0].legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("ω [rad/s]")
    axes[0].set_title(title or "Spectrum of the applied inputs")
    fig.tight_layout()
    return fig
