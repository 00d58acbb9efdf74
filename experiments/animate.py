"""A GIF of a recorded track.py run: the craft's outline at its LF pose and, in waves, at its total
pose (LF + WF), the reference, the path flown, and in waves the elevation field around the craft.

    python experiments/animate.py RUN_DIR [CASE] [CONTROLLER] [--every K] [--out FILE]

CASE defaults to the run's first case, CONTROLLER to `nmpc`; one frame every K samples
(default 10, 2 s at T_s = 0.2 s); the GIF goes to RUN_DIR/<case>_<controller>.gif unless --out
says where. The sea is rebuilt from the run's .hydra/config.yaml (`builders.build_waves`, the
same key), so the elevation is the one the plant saw. Matplotlib's Pillow writer; no new
dependency.
"""

from __future__ import annotations

import argparse
import pathlib

import jax
import jax.numpy as jnp
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib import animation
from omegaconf import OmegaConf

import nmpc_jax as nj
from experiments import builders, common, config

#: half the side of the elevation field around the craft [m], and its grid points per side
FIELD_HALF_WIDTH, FIELD_POINTS = 12.0, 41


def outline(eta, length: float) -> np.ndarray:
    """(6, 2) [east, north] of a pointed hull of the given length at the pose eta = [x, y, ψ]."""
    half, beam = 0.5 * length, 0.2 * length
    body = np.asarray([[half, 0.0], [0.4 * half, beam], [-half, beam], [-half, -beam],
                       [0.4 * half, -beam], [half, 0.0]])  # fmt: skip
    c, s = np.cos(eta[2]), np.sin(eta[2])
    north = eta[0] + c * body[:, 0] - s * body[:, 1]
    east = eta[1] + s * body[:, 0] + c * body[:, 1]
    return np.stack([east, north], axis=1)


def load_config(run_dir: pathlib.Path) -> config.TrackConfig:
    """The run's TrackConfig from its .hydra/config.yaml."""
    saved = OmegaConf.load(run_dir / ".hydra" / "config.yaml")
    return OmegaConf.to_object(OmegaConf.merge(OmegaConf.structured(config.TrackConfig), saved))


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run_dir", type=pathlib.Path)
    parser.add_argument("case", nargs="?")
    parser.add_argument("controller", nargs="?", default="nmpc")
    parser.add_argument("--every", type=int, default=10)
    parser.add_argument("--out", type=pathlib.Path)
    args = parser.parse_args(argv)
    common.enable_x64()
    data = np.load(args.run_dir / "trajectories.npz")
    case = args.case or next(iter(data.files)).split("/")[0]
    prefix = f"{case}/{args.controller}/"
    state, ref = data[prefix + "state"], data[prefix + "eta_ref"]
    time = data[prefix + "time"]
    wave = data[prefix + "wave_motion"] if prefix + "wave_motion" in data else None
    cfg = load_config(args.run_dir)
    length = float(nj.model.craft.hull_length(builders.build_vehicle(cfg.vehicle)))
    comp = builders.build_waves(cfg)
    if comp is not None:
        grid = np.linspace(-FIELD_HALF_WIDTH, FIELD_HALF_WIDTH, FIELD_POINTS)
        elevation = jax.jit(jax.vmap(nj.wave_elevation, in_axes=(None, None, 0)))
    fig, ax = plt.subplots(figsize=(6.0, 6.0))
    frames = range(0, state.shape[0], max(args.every, 1))

    def draw(k):
        ax.clear()
        x, y = state[k, 0], state[k, 1]
        if comp is not None:
            north, east = np.meshgrid(x + grid, y + grid, indexing="ij")
            points = jnp.stack([north.ravel(), east.ravel(), jnp.zeros(north.size)], axis=1)
            zeta = np.asarray(elevation(comp, float(time[k]), points)).reshape(north.shape)
            limit = max(float(cfg.waves.Hs), 1e-3)  # a crest of about H_s/2, the highest ~H_s
            ax.pcolormesh(east, north, zeta, cmap="Blues_r", vmin=-limit, vmax=limit,
                          shading="auto", alpha=0.8)  # fmt: skip
        ax.plot(ref[:, 1], ref[:, 0], "k--", lw=0.8, label="reference")
        ax.plot(state[: k + 1, 1], state[: k + 1, 0], color="tab:blue", lw=1.0, label="LF path")
        ax.fill(*outline(state[k, :3], length).T, color="tab:blue", alpha=0.9, label="LF pose")
        if wave is not None:
            total = state[k, :3] + wave[k]
            ax.fill(*outline(total, length).T, fill=False, ec="tab:orange", lw=1.5,
                    label="total pose")  # fmt: skip
        ax.plot(ref[k, 1], ref[k, 0], "k+", ms=10)
        ax.set_xlim(y - FIELD_HALF_WIDTH, y + FIELD_HALF_WIDTH)
        ax.set_ylim(x - FIELD_HALF_WIDTH, x + FIELD_HALF_WIDTH)
        ax.set_aspect("equal")
        ax.set_xlabel("y (east) [m]")
        ax.set_ylabel("x (north) [m]")
        sea = "calm water" if comp is None else f"{cfg.waves.name} sea"
        ax.set_title(f"{case} / {args.controller}, {sea}, t = {time[k]:.1f} s")
        ax.legend(loc="upper right", fontsize=7)

    movie = animation.FuncAnimation(fig, draw, frames=frames)
    out = args.out or args.run_dir / f"{case}_{args.controller}.gif"
    movie.save(out, writer=animation.PillowWriter(fps=5))
    print(out)


if __name__ == "__main__":
    main()
