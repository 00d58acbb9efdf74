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

In waves (spec §10) the sensors see the total motion η_LF + η_w (`wave_measurement`: `paper`
adds η_w to the pose; `gnss` adds η_w to position and heading and η̇_w to the velocity over
ground and the yaw rate). Faults (`SensorFaults`, optional): a GNSS outage, every channel of
the position fix (`FIX_CHANNELS`: x, y and the two velocities) missing (NaN) for t in
[start, start + duration); and outliers, each sample's position off by `outlier_size` [m] in a
uniformly drawn direction with probability `outlier_rate`, from the sample's own key.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from nmpc_jax._util.checks import is_concrete, is_real, is_vector, require, shown
from nmpc_jax._util.pytree import frozen_pytree, static

SUITES = ("paper", "gnss")
#: the channels of the position fix, x, y and the two velocities (gnss: over ground, paper:
#: through the water): what a GNSS outage removes and what the filter's gate tests
FIX_CHANNELS = (0, 1, 3, 4)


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


def wave_measurement(suite: str, eta_w, eta_w_dot):
    """The WF motion's part of the suite's measurement: (6,) for η_w: (3,) and η̇_w: (3,):
    `paper` [η_w, 0, 0, 0] (ν_r is the LF velocity through the water); `gnss` [η_w, η̇_w]
    (position + p_w, heading + ψ_w, velocity over ground + ṗ_w, yaw rate + ψ̇_w)."""
    if suite == "paper":
        return jnp.concatenate([eta_w, jnp.zeros_like(eta_w_dot)])
    if suite == "gnss":
        return jnp.concatenate([eta_w, eta_w_dot])
    raise ValueError(f"sensors.suite: unknown suite {suite!r}; allowed: {list(SUITES)}")


@frozen_pytree
@dataclasses.dataclass(frozen=True)
class SensorFaults:
    """Sensor faults (module docstring). outage: (2,) [start, duration] [s], duration ≥ 0 (0: no
    outage); outlier_rate in [0, 1]: the probability of an outlier per sample; outlier_size
    [m] ≥ 0: how far off its position is."""

    outage: jax.Array = dataclasses.field(default_factory=lambda: jnp.zeros(2))
    outlier_rate: float = 0.0
    outlier_size: float = 30.0

    def __post_init__(self):
        if not is_concrete((self.outage, self.outlier_rate, self.outlier_size)):
            return
        ok = is_vector(self.outage, 2) and float(np.asarray(self.outage)[1]) >= 0
        require(ok, "sensors.outage", "must be [start_s, duration_s] with duration ≥ 0",
                shown(self.outage))  # fmt: skip
        rate = self.outlier_rate
        ok = is_real(rate) and 0.0 <= float(rate) <= 1.0
        require(ok, "sensors.outliers", "the rate must be in [0, 1]", shown(rate))
        ok = is_real(self.outlier_size) and float(self.outlier_size) >= 0.0
        require(ok, "sensors.outliers", "the size must be ≥ 0 m", shown(self.outlier_size))
        object.__setattr__(self, "outage", jnp.asarray(self.outage))

    def apply(self, y, time, key):
        """y: (6,) with the faults of the sample at time t [s]; key: the sample's own."""
        start, duration = self.outage[0], self.outage[1]
        out = (time >= start) & (time < start + duration)
        fix = jnp.zeros(6, bool).at[jnp.asarray(FIX_CHANNELS)].set(True)
        y = jnp.where(out & fix, jnp.nan, y)
        u = jax.random.uniform(key, (2,), dtype=y.dtype)
        hit = u[0] < self.outlier_rate
        angle = 2.0 * jnp.pi * u[1]
        off = jnp.where(hit, self.outlier_size, 0.0) * jnp.stack([jnp.cos(angle), jnp.sin(angle)])
        return y.at[:2].add(off.astype(y.dtype))


@frozen_pytree
@dataclasses.dataclass(frozen=True)
class Sensors:
    """A sensor suite. suite (static): `paper` or `gnss` (module docstring); noise: (6,) the
    standard deviation of each channel, ≥ 0 (paper: [m, m, rad, m/s, m/s, rad/s]; gnss:
    [m, m, rad, m/s, m/s, rad/s] of x, y, ψ, ẋ, ẏ, r); faults: None or `SensorFaults`, which
    the sample step applies after the noise (`nmpc_jax.sim.sample`)."""

    noise: jax.Array = dataclasses.field(default_factory=lambda: jnp.zeros(6))
    suite: str = static("paper")
    faults: SensorFaults | None = None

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
        ok = self.faults is None or isinstance(self.faults, SensorFaults)
        require(ok, "sensors.faults", "must be None or a SensorFaults", type(self.faults).__name__)

    def measure(self, state, current, key):
        """y = h(s) + noise: (6,) for the plant state s: (≥ 6,) under the current ν_f: (3,)."""
        clean = measurement_model(self.suite, state, current)
        std = jnp.asarray(self.noise, clean.dtype)
        return clean + std * jax.random.normal(key, (6,), dtype=clean.dtype)
