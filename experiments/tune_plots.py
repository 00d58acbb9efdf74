"""Figures of experiments/tune.py: the loss curve, the weights before and after, and the
held-out position error at the section joins."""

from __future__ import annotations

import pathlib

import numpy as np
from omegaconf import OmegaConf

from nmpc_jax.analysis import plotting


def joins_figure(outdir: pathlib.Path, names: list[str]):
    """Position error of the NMPC against time for each held-out track run that has its
    trajectories (rows: cases; left: the whole run, right: the section joins), with the
    section joins marked."""
    data = {}
    colors = {name: f"C{i}" for i, name in enumerate(names)}
    for name in names:
        path = outdir / "track" / name / "trajectories.npz"
        if path.is_file():
            with np.load(path) as f:
                data[name] = {k: f[k] for k in f.files}
    cases = sorted({k.split("/")[0] for d in data.values() for k in d if "/nmpc/" in k},
                   key=lambda c: (c != "no_current", c))  # fmt: skip
    cases = [c for c in cases if c in ("no_current", "current_aware", "current")]
    if not cases:
        return None
    t_end = max(float(d[f"{c}/nmpc/time"][-1]) for d in data.values() for c in cases
                if f"{c}/nmpc/time" in d)  # fmt: skip
    # the section joins of the first run's scenario (from its composed config)
    hydra_cfg = OmegaConf.load(outdir / "track" / next(iter(data)) / ".hydra" / "config.yaml")
    joins = list(np.cumsum([float(sec.duration) for sec in hydra_cfg.scenario.sections])[:-1])
    fig = plotting.plt.figure(figsize=(11, 2.8 * len(cases)))
    for row, case in enumerate(cases):
        ax_all = fig.add_subplot(len(cases), 2, 2 * row + 1)
        ax_join = fig.add_subplot(len(cases), 2, 2 * row + 2)
        for name, d in data.items():
            key = f"{case}/nmpc"
            if f"{key}/state" not in d:
                continue
            t, s, r = d[f"{key}/time"], d[f"{key}/state"], d[f"{key}/eta_ref"]
            e = np.hypot(s[:, 0] - r[:, 0], s[:, 1] - r[:, 1])
            ax_all.plot(t, e, lw=1, label=name, color=colors[name])
            ax_join.plot(t, e, lw=1, label=name, color=colors[name])
        for ax in (ax_all, ax_join):
            for tj in joins:
                ax.axvline(tj, color="k", lw=0.6, ls=":")
            ax.grid(True, alpha=0.3)
            ax.set_ylabel("position error [m]")
        ax_all.set_xlim(0, t_end)
        ax_all.set_title(f"{case.replace('_', ' ')}: whole run")
        if joins:
            ax_join.set_xlim(joins[0] - 8, joins[-1] + 48)
        ax_join.set_ylim(0, None)
        ax_join.set_title(f"{case.replace('_', ' ')}: section joins (dotted)")
        if row == len(cases) - 1:
            ax_all.set_xlabel("t [s]")
            ax_join.set_xlabel("t [s]")
        if row == 0:
            ax_join.legend(fontsize=8)
    fig.tight_layout()
    return fig


def loss_figure(rows: list, title: str):
    """Training objective and gradient norm against the step."""
    fig = plotting.plt.figure(figsize=(7, 3.2))
    steps = [r["step"] for r in rows]
    ax = fig.add_subplot(1, 2, 1)
    ax.plot(steps, [r["train_loss"] for r in rows], marker="o", ms=2)
    ax.set_xlabel("optimisation step")
    ax.set_ylabel("training objective ℓ")
    ax.grid(True, alpha=0.3)
    ax = fig.add_subplot(1, 2, 2)
    ax.semilogy(steps, [r["grad_norm"] for r in rows], marker="o", ms=2, color="C1")
    ax.set_xlabel("optimisation step")
    ax.set_ylabel("‖∇ℓ‖ (before clipping)")
    ax.grid(True, alpha=0.3)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return fig


def weights_figure(before, after, described: dict):
    """Left: the diagonal of Q, R, P after / before per state (log scale). Right: P's
    correlation matrix P_ij / √(P_ii P_jj), before (lower triangle) and after (upper)."""
    labels = described.get("state_order") or [str(i) for i in range(np.shape(before.P)[0])]
    fig = plotting.plt.figure(figsize=(11, 4))
    ax = fig.add_subplot(1, 2, 1)
    x = np.arange(len(labels))
    for k, (name, b, a) in enumerate(zip("QP", (before.Q, before.P), (after.Q, after.P))):
        ratio = np.diag(np.asarray(a)) / np.diag(np.asarray(b))
        ax.bar(x + (k - 0.5) * 0.4, ratio, width=0.4, label=f"{name}_jj after / before")
    r = np.diag(np.asarray(after.R)) / np.diag(np.asarray(before.R))
    ax.axhline(1.0, color="k", lw=0.6)
    ax.set_yscale("log")
    ax.set_xticks(x, labels, rotation=60, fontsize=8)
    ax.set_title(f"diagonals (R_ll after / before: {r[0]:.2f}, {r[1]:.2f})", fontsize=10)
    ax.legend(fontsize=8)
    ax.grid(True, axis="y", alpha=0.3)

    def corr(A):
        A = np.asarray(A)
        s = np.sqrt(np.diag(A))
        return A / np.outer(s, s)

    both = np.tril(corr(before.P), -1) + np.triu(corr(after.P), 1) + np.eye(len(labels))
    ax = fig.add_subplot(1, 2, 2)
    im = ax.imshow(both, cmap="RdBu_r", vmin=-1, vmax=1)
    ax.set_xticks(x, labels, rotation=60, fontsize=7)
    ax.set_yticks(x, labels, fontsize=7)
    ax.set_title("P correlation: before (lower) / after (upper)", fontsize=10)
    fig.colorbar(im, ax=ax, fraction=0.046)
    fig.tight_layout()
    return fig
