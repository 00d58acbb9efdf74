"""The two panels of the paper's Fig. 3 that `nmpc_jax.analysis.plotting` has no function for: the
generalized position error η_e over time and the solve time per step of several runs.
The trajectory and actuation panels are `plotting.trajectories_figure` and
`plotting.actuation_figure`; the colours here follow that module's rule for the same labels.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from nmpc_jax.analysis import plotting

plt = plotting.plt  # the Agg backend is selected there


def eta_error_figure(time, errors: Mapping[str, np.ndarray], title: str = ""):
    """x_e, y_e [m] and ψ_e [deg] over time; errors: label → (K + 1, 3) η_e = J(ψ)ᵀ(η − η_c)."""
    t = np.asarray(time)
    fig, axes = plt.subplots(3, 1, figsize=(8.0, 6.4), sharex=True)
    names = ("$x_e$ [m]", "$y_e$ [m]", r"$\psi_e$ [deg]")
    scale = (1.0, 1.0, 180.0 / np.pi)
    for i, (label, e) in enumerate(errors.items()):
        e = np.asarray(e)
        for j, ax in enumerate(axes):
            ax.plot(t, scale[j] * e[:, j], color=plotting.colour(label, i), lw=1.0, label=label)
    for ax, name in zip(axes, names):
        ax.axhline(0.0, color="0.5", lw=0.8)
        ax.set_ylabel(name)
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("t [s]")
    axes[0].set_title(title or r"Generalized position error $\eta_e$ (body frame)")
    fig.tight_layout()
    return fig


def solve_times_figure(runs: Mapping[str, object], sample_time: float, title: str = ""):
    """Wall time per step [ms] of each run (label → Trajectory) with the line 1.25 T_s."""
    fig, ax = plt.subplots(figsize=(8.0, 3.0))
    for i, (label, tr) in enumerate(runs.items()):
        t = np.asarray(tr.time)[1:]
        ms = 1e3 * np.asarray(tr.solve_time)
        ax.semilogy(t, ms, ".", ms=2, color=plotting.colour(label, i), label=label)
    ax.axhline(1.25e3 * sample_time, color="k", ls="--", lw=1, label="1.25 $T_s$")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("wall time per step [ms]")
    ax.grid(alpha=0.3, which="both")
    ax.legend(loc="best", markerscale=4)
    ax.set_title(title or "Solve time per step")
    fig.tight_layout()
    return fig
