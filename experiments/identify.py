"""Recover perturbed vehicle coefficients from simulated data by gradient descent (optax).

    python experiments/identify.py                                   # conf/identify.yaml
    python experiments/identify.py 'coefficients=[N_r]' 'truth={N_r: 0.3}'

The "true" plant is the nominal vehicle with c_j,true = c_j,nom (1 + truth_j) (a current
component: ν_f,j = truth_j [m/s]); it is driven open loop for `duration` seconds by the trim
input of a straight line plus sinusoids on both inputs (the catamaran's modes n_c, n_d; the
Otter's propellers n_port, n_stbd: `vehicle=otter`, coefficients among its
`model_coefficients`), and its states are recorded (optionally
with Gaussian noise of std `noise` × the scales). Starting from the nominal model (θ = 0),
`nmpc_jax.learning.identification.fit` minimises the one-step prediction error E(θ) with the
configured optax optimiser (clipped). Writes identify.json (truth, estimate and error per
coefficient, the loss history), loss_curve.csv and loss_curve.png in the run folder.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from typing import Any

import hydra
import jax
import jax.numpy as jnp
import numpy as np
import optax
from hydra.core.config_store import ConfigStore
from omegaconf import DictConfig

import nmpc_jax as nj
from experiments import builders, common, config, track
from nmpc_jax.analysis import plotting
from nmpc_jax.learning import identification as ident

log = logging.getLogger(__name__)


@dataclasses.dataclass
class IdentifyConfig:
    vehicle: config.VehicleConfig = dataclasses.field(default_factory=config.VehicleConfig)
    sample_time: float = 0.2
    duration: float = 60.0  # [s] of recorded data
    speed: float = 1.0  # trim speed of the excitation [m/s]
    # on the craft's two inputs (the catamaran's n_c, n_d; the Otter's n_port, n_stbd)
    amplitude: list[float] = dataclasses.field(default_factory=lambda: [8.0, 6.0])
    periods: list[float] = dataclasses.field(default_factory=lambda: [17.0, 7.0])  # [s]
    coefficients: list[str] = dataclasses.field(default_factory=lambda: ["N_r", "Y_v"])
    truth: dict[str, float] = dataclasses.field(default_factory=lambda: {"N_r": 0.3, "Y_v": -0.2})
    noise: float = 0.0  # measurement noise, in units of the prediction-error scales
    optimizer: Any = dataclasses.field(
        default_factory=lambda: {"_target_": "optax.adam", "learning_rate": 0.05}
    )
    clip: float = 1.0
    steps: int = 300
    seed: int = 0
    plots: bool = True
    # JAX's persistent compilation cache (common.compile_cache; conf: ${jax_compile_cache:})
    compile_cache: str | None = None


ConfigStore.instance().store(name="identify_schema", node=IdentifyConfig)


def validate(cfg: IdentifyConfig, vehicle=None) -> tuple[str, ...]:
    """The coefficient names, checked against `vehicle`'s (default: the configured craft's)."""
    if vehicle is None:
        vehicle = builders.build_vehicle(cfg.vehicle)
    names = ident.check_names(cfg.coefficients, vehicle)
    for key in cfg.truth:
        if key not in names:
            raise ValueError(f"truth.{key}: not among coefficients {list(names)}")
    for key, value in cfg.truth.items():
        if key not in ident.CURRENT_NAMES and not value > -1:
            raise ValueError(f"truth.{key}: a relative change must be > −1, got {value}")
    checks = [("sample_time", cfg.sample_time > 0), ("duration", cfg.duration > cfg.sample_time),
              ("speed", cfg.speed > 0), ("steps", cfg.steps >= 1), ("clip", cfg.clip > 0),
              ("noise", cfg.noise >= 0)]  # fmt: skip
    for key, ok in checks:
        if not ok:
            raise ValueError(f"{key}: out of range, got {getattr(cfg, key)!r}")
    if len(cfg.amplitude) != 2 or len(cfg.periods) != 2 or min(cfg.periods) <= 0:
        raise ValueError(
            f"amplitude, periods: two numbers each ({', '.join(vehicle.input_names)}), "
            f"periods > 0 s, got {list(cfg.amplitude)}, {list(cfg.periods)}"
        )
    return names


def record(cfg: IdentifyConfig, plant: nj.Plant):
    """(states: (K + 1, 8), inputs: (K, 2)): the plant driven by trim + sinusoids."""
    trim = nj.trim(plant.vehicle, cfg.speed, 0.0)
    steps = int(round(cfg.duration / cfg.sample_time))
    t = np.arange(steps) * cfg.sample_time
    modes = np.asarray(trim.n)[None, :] + np.stack(
        [a * np.sin(2 * math.pi * t / p) for a, p in zip(cfg.amplitude, cfg.periods)], axis=1
    )
    modes = jnp.asarray(modes)
    s0 = nj.plant_initial_state(plant, jnp.zeros(3), jnp.asarray(trim.nu), trim.n)

    def body(s, n):
        nxt = nj.plant_step(plant, s, n, cfg.sample_time).state
        return nxt, nxt

    _, states = jax.lax.scan(body, s0, modes)
    return jnp.concatenate([s0[None], states]), modes


def run(cfg: IdentifyConfig) -> dict:
    common.enable_x64()
    vehicle = builders.build_vehicle(cfg.vehicle)
    names = validate(cfg, vehicle)
    outdir = common.output_dir()
    nominal = nj.Plant(vehicle)
    truth = jnp.asarray([float(cfg.truth.get(n, 0.0)) for n in names])
    states, modes = record(cfg, ident.model_plant(nominal, names, truth))
    if cfg.noise > 0:
        key = jax.random.PRNGKey(cfg.seed)
        scales = jnp.asarray(ident.PREDICTION_SCALES)
        noise = cfg.noise * scales * jax.random.normal(key, (states.shape[0], 6))
        states = states.at[:, :6].add(noise)

    def loss(theta):
        return ident.prediction_error(theta, nominal, names, states, modes, cfg.sample_time)

    optimizer = optax.chain(
        optax.clip_by_global_norm(cfg.clip), hydra.utils.instantiate(dict(cfg.optimizer))
    )
    theta0 = jnp.zeros(len(names))
    theta, history = ident.fit(loss, theta0, optimizer, cfg.steps)
    rows = []
    for i, name in enumerate(names):
        if name in ident.CURRENT_NAMES:
            nom, true, est = 0.0, float(truth[i]), float(theta[i])
        else:
            nom = float(getattr(vehicle, name))
            true, est = nom * (1 + float(truth[i])), nom * (1 + float(theta[i]))
        rows.append({"coefficient": name, "nominal": nom, "true": true, "estimate": est,
                     "relative_error": abs(est - true) / max(abs(true), 1e-12)})  # fmt: skip
    out = {
        "coefficients": rows,
        "theta_true": truth,
        "theta_estimate": theta,
        "loss_initial": float(loss(theta0)),
        "loss_final": float(loss(theta)),
        "loss_at_truth": float(loss(truth)),
        "samples": int(modes.shape[0]),
    }
    common.write_json(outdir / "identify.json", out)
    common.write_table([{"step": i, "loss": float(v)} for i, v in enumerate(history)],
                       outdir / "loss_curve.csv", None)  # fmt: skip
    if cfg.plots:
        fig = plotting.plt.figure(figsize=(6, 3.5))
        ax = fig.add_subplot(1, 1, 1)
        ax.semilogy(np.asarray(history))
        ax.set_xlabel("optimisation step")
        ax.set_ylabel("one-step prediction error E(θ)")
        ax.grid(True, alpha=0.3)
        fig.tight_layout()
        common.write_figure(outdir / "loss_curve.png", fig, dpi=120)
        plotting.plt.close(fig)
    print(common.markdown_table(rows, formats={"relative_error": ".2e"}))
    return out


@hydra.main(version_base=None, config_path="../conf", config_name="identify")
def main(cfg: DictConfig) -> None:
    track.main_guarded(run, cfg)


if __name__ == "__main__":
    main()
