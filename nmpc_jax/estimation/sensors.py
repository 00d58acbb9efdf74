"""Sensor suites (spec §9): what the controller's side measures of the plant, with noise.

With the plant state s = [x, y, ψ, u, v, r, n_p, n_s] and the current ν_f = [V_fx, V_fy, 0]:

- `paper`: y = h_paper(s) = [x, y, ψ, u, v, r]: the pose and the velocity through the water
  (what `nmpc_jax.sim.plant.measure` gives, the paper's simulations);
- `gnss`: y = h_gnss(s) = [x, y, ψ, ẋ, ẏ, r], the GNSS position and velocity over ground in
  {I}, [ẋ, ẏ] = R(ψ)[u, v] + [V_fx, V_fy], the compass heading and the gyro's yaw rate. The
  velocity through the water is not measured; the current is then observable only through
  the model (thrust gives the speed through the water, GNSS the speed over ground).

Each channel gets independent Gaussian noise of standard deviation `noise`: (6,), drawn with an
explicit key: y_k = h(s_k) + diag(noise) w_k, w_k ~ N(0, I₆).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from nmpc_jax._util.pytree import frozen_pytree, static

SUITES = ("paper", "gnss")


def measurement_model(suite: str, pose_velocity, current):
    """h(z): (6,) the noise-free measurement of suite `suite` for z = [x, y, ψ, u, v, r]: (6,)
    (more entries are ignored) under the current ν_f: (2,) or (3,) [V_fx, V_fy(, 0)]."""
    z = pose_velocity
    if suite == "paper":
        return z[:6]
    if suite == "gnss":
        c, s = jnp.cos(z[2]), jnp.sin(z[2])
        x_dot = c * z[3] - s * z[4] + current[0]
        y_dot = s * z[3] + c * z[4] + current[1]
        return jnp.stack([z[0], z[1], z[2], x_dot, y_dot, z[5]])
    raise ValueError(f"sensors.suite: unknown suite {suite!r}; allowed: {list(SUITES)}")


@frozen_pytree
@dataclasses.dataclass(frozen=True)
class Sensors:
    """A sensor suite. suite (static): `paper` or `gnss` (module docstring); noise: (6,) the
    standard deviation of each channel, ≥ 0 (paper: [m, m, rad, m/s, m/s, rad/s]; gnss:
    [m, m, rad, m/s, m/s, rad/s] of x, y, ψ, ẋ, ẏ, r)."""

    noise: jax.Array = dataclasses.field(default_factory=lambda: jnp.zeros(6))
    suite: str = static("paper")

    def __post_init__(self):
        if self.suite not in SUITES:
            raise ValueError(
                f"sensors.suite: unknown suite {self.suite!r}; allowed: {list(SUITES)}"
            )
        if isinstance(self.noise, jax.core.Tracer):
            return
        noise = np.asarray(self.noise, dtype=float)
        if noise.shape != (6,) or not np.all(np.isfinite(noise)) or np.any(noise < 0):
            raise ValueError(
                f"sensors.noise: expected 6 finite standard deviations ≥ 0, got {noise.tolist()}"
            )
        object.__setattr__(self, "noise", jnp.asarray(self.noise))

    def measure(self, state, current, key):
        """y = h(s) + noise: (6,) for the plant state s: (≥ 6,) under the current ν_f: (3,)."""
        clean = measurement_model(self.suite, state, current)
        std = jnp.asarray(self.noise, clean.dtype)
        return clean + std * jax.random.normal(key, (6,), dtype=clean.dtype)
