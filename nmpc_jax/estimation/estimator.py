"""A current estimator: an extended Kalman filter of the pose, the velocity through the water
and the inertial current (offset-free MPC with a disturbance model, Pannocchia & Bemporad
2007; the bias is kept in {I}, where the current is constant, as in Fossen's observers).

Filter state z = [x, y, ψ, u, v, r, V_fx, V_fy]: (8,). Process model: the predictor's own
vehicle, `plant_vector_field`, with the current [V_fx, V_fy, 0] and the inputs the actuators
are asked for by the command actually sent, n̄ = inputs(clip(speeds(n), limits)) (the
actuators' clip, `nmpc_jax.model.craft.actuator_command`: the catamaran's
modes(clip(n_c ± n_d, 0, n_max)), the Otter's clip(n_i, n_min, n_max); a motor lag τ > 0, the
Otter's T_n included, is not modelled), the current a random walk:

    z_{k+1} = F(z_k, n_k) + w_k,   F = RK4 over T_s (`substeps` sub-steps) of
              d/dt [η, ν_r] = plant_vector_field(vehicle, [η, ν_r], n̄_k, [V_fx, V_fy, 0]),
              d/dt [V_fx, V_fy] = 0,                       w_k ~ N(0, diag(process_noise²)),

and the measurement model of the sensor suite (`nmpc_jax.estimation.sensors.measurement_model`),
y_k = h(z_k) + v_k, v_k ~ N(0, diag(measurement_noise²)).

EKF (Jacobians by `jax.jacfwd`), per sample k with the prior (ẑ_k⁻, P_k⁻):

    update:  H = ∂h/∂z(ẑ⁻),  S = H P⁻ Hᵀ + R,  K = P⁻ Hᵀ S⁻¹,
             ẑ = ẑ⁻ + K wrap_ψ(y − h(ẑ⁻)),  P = (I − KH) P⁻ (I − KH)ᵀ + K R Kᵀ  (Joseph form)
    predict: A = ∂F/∂z(ẑ, n_k),  ẑ_{k+1}⁻ = F(ẑ, n_k),  P_{k+1}⁻ = A P Aᵀ + Q.

Why an EKF: over one sample of 0.2 s the model is close to linear (the craft turns at most a
few degrees), the noise is Gaussian and the state is small (8), so the EKF is accurate to the
noise and costs two 8×8 Jacobians per sample; an unscented filter would cost 17 model
evaluations for no measurable gain here. The current is observable with both suites: with
`paper` (ν_r measured) directly from η̇ = J(ψ)ν_r + ν_f; with `gnss` through the model (the
thrust fixes the speed through the water, GNSS gives the speed over ground).

Robustness: a measurement with a NaN or inf entry skips the update (the prior is kept and
the step is flagged); an update or prediction that is not finite is rejected the same way
(the covariance is then only inflated by Q), so the filter is never poisoned.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from nmpc_jax._util.checks import is_concrete, is_real, require
from nmpc_jax._util.pytree import frozen_pytree, static
from nmpc_jax.estimation.sensors import SUITES, measurement_model
from nmpc_jax.model import craft as _craft
from nmpc_jax.model.integrators import rk4
from nmpc_jax.model.vector_field import plant_vector_field
from nmpc_jax.ocp.error_model import wrap_angle

ESTIMATE_DIM = 8
#: the entries of the filter state z: pose η [x, y, ψ], velocity through the water ν_r
#: [u, v, r], inertial current V_f [V_fx, V_fy], and the motion state [η, ν_r] a tracking
#: controller reads
POSE, VELOCITY, CURRENT, MOTION = slice(0, 3), slice(3, 6), slice(6, 8), slice(0, 6)
#: default process noise per sample: pose [m, m, rad], velocity [m/s, m/s, rad/s], current [m/s]
DEFAULT_PROCESS_NOISE = (1e-3, 1e-3, 1e-4, 2e-3, 2e-3, 1e-3, 2e-4, 2e-4)
#: default initial standard deviation: pose, velocity, current (an unknown current of ~0.5 m/s)
DEFAULT_INITIAL_STD = (1.0, 1.0, 0.1, 0.3, 0.3, 0.05, 0.5, 0.5)


class EKFState(NamedTuple):
    """mean: (8,) ẑ = [x, y, ψ, u, v, r, V_fx, V_fy]; cov: (8, 8) its covariance P. The
    accessors read the mean's entries (any leading axes: a batch or a record over time)."""

    mean: jax.Array
    cov: jax.Array

    @property
    def pose(self) -> jax.Array:
        """η̂ = [x̂, ŷ, ψ̂]: (3,)."""
        return self.mean[..., POSE]

    @property
    def velocity(self) -> jax.Array:
        """ν̂_r = [û, v̂, r̂]: (3,) the velocity through the water, in {B}."""
        return self.mean[..., VELOCITY]

    @property
    def current(self) -> jax.Array:
        """V̂_f = [V̂_fx, V̂_fy]: (2,) the inertial current, in {I}."""
        return self.mean[..., CURRENT]

    @property
    def motion(self) -> jax.Array:
        """y = [η̂, ν̂_r]: (6,) what a tracking controller reads (the measurement it would get
        from the `paper` suite)."""
        return self.mean[..., MOTION]

    @property
    def variance(self) -> jax.Array:
        """diag(P): (8,) the variance of each entry of ẑ."""
        return jnp.diagonal(self.cov, axis1=-2, axis2=-1)


@frozen_pytree
@dataclasses.dataclass(frozen=True)
class CurrentEKF:
    """The filter's options (module docstring). vehicle: the process model's craft;
    sample_time T_s [s] > 0; measurement_noise: (6,) std of each channel of the suite, > 0
    (the filter's R; the paper suite is noise-free in the paper's runs, so give it a small
    floor); process_noise: (8,) std per sample of the random walk w_k, > 0; initial_current:
    (2,) the guess [V_fx, V_fy] [m/s]; initial_std: (8,) std of the initial estimate, > 0;
    suite (static): `paper` or `gnss`; substeps (static): RK4 sub-steps of the process model."""

    vehicle: _craft.Craft
    sample_time: float = 0.2
    measurement_noise: jax.Array = dataclasses.field(default_factory=lambda: jnp.full(6, 1e-3))
    process_noise: jax.Array = dataclasses.field(
        default_factory=lambda: jnp.asarray(DEFAULT_PROCESS_NOISE)
    )
    initial_current: jax.Array = dataclasses.field(default_factory=lambda: jnp.zeros(2))
    initial_std: jax.Array = dataclasses.field(
        default_factory=lambda: jnp.asarray(DEFAULT_INITIAL_STD)
    )
    suite: str = static("paper")
    substeps: int = static(1)

    def __post_init__(self):
        if self.suite not in SUITES:
            raise ValueError(
                f"estimator.suite: unknown suite {self.suite!r}; allowed: {list(SUITES)}"
            )
        if isinstance(self.substeps, bool) or not isinstance(self.substeps, int):
            raise ValueError(f"estimator.substeps: must be an integer ≥ 1, got {self.substeps!r}")
        if self.substeps < 1:
            raise ValueError(f"estimator.substeps: must be an integer ≥ 1, got {self.substeps}")
        fields = (("measurement_noise", 6, True), ("process_noise", 8, True),
                  ("initial_current", 2, False), ("initial_std", 8, True))  # fmt: skip
        if any(isinstance(getattr(self, f), jax.core.Tracer) for f, _, _ in fields):
            return
        if is_concrete(self.sample_time):
            ok = is_real(self.sample_time) and self.sample_time > 0
            require(ok, "estimator.sample_time", "must be a finite number > 0 s", self.sample_time)
        for name, size, positive in fields:
            value = np.asarray(getattr(self, name), dtype=float)
            ok = value.shape == (size,) and np.all(np.isfinite(value))
            if positive:
                ok = ok and bool(np.all(value > 0))
            if not ok:
                rule = f"{size} finite numbers" + (" > 0" if positive else "")
                raise ValueError(f"estimator.{name}: expected {rule}, got {value.tolist()}")
            object.__setattr__(self, name, jnp.asarray(getattr(self, name)))

    # ---------------------------------------------------------------- models

    def transition(self, z, command):
        """F(z, n): (8,) the process model over one sample with the command n: (2,) held."""
        vehicle = self.vehicle
        modes = _craft.delivered_input(vehicle, command)

        def field(q, n):
            current = jnp.concatenate([q[CURRENT], jnp.zeros_like(q[:1])])
            motion = plant_vector_field(vehicle, q[MOTION], n, current)
            return jnp.concatenate([motion, jnp.zeros_like(q[CURRENT])])

        return rk4(field, self.sample_time, self.substeps)(z, modes)

    def observation(self, z):
        """h(z): (6,) the suite's noise-free measurement of the filter state z: (8,)."""
        return measurement_model(self.suite, z, z[CURRENT])

    # ---------------------------------------------------------------- filter

    def init(self, y) -> EKFState:
        """The prior at sample 0, centred on the first measurement y: (6,) (non-finite entries
        read as 0): pose from y; velocity through the water from y (paper) or from the
        velocity over ground less the initial current, rotated into {B} (gnss); current
        `initial_current`; covariance diag(initial_std²)."""
        y = jnp.where(jnp.isfinite(y), y, jnp.zeros_like(y))
        vf = jnp.asarray(self.initial_current, y.dtype)
        if self.suite == "paper":
            nu = y[3:6]
        else:
            c, s = jnp.cos(y[2]), jnp.sin(y[2])
            gx, gy = y[3] - vf[0], y[4] - vf[1]
            nu = jnp.stack([c * gx + s * gy, -s * gx + c * gy, y[5]])
        mean = jnp.concatenate([y[:3], nu, vf])
        return EKFState(mean, jnp.diag(jnp.asarray(self.initial_std, y.dtype) ** 2))

    def update(self, state: EKFState, y):
        """The measurement update with y: (6,): (posterior EKFState, skipped: () bool). A
        measurement with a non-finite entry, or a non-finite result, leaves the prior."""
        z, P = state
        R = jnp.diag(jnp.asarray(self.measurement_noise, z.dtype) ** 2)
        H = jax.jacfwd(self.observation)(z)
        innovation = y - self.observation(z)
        innovation = innovation.at[2].set(wrap_angle(innovation[2]))
        S = H @ P @ H.T + R
        K = jnp.linalg.solve(S, H @ P).T  # P Hᵀ S⁻¹ (S, P symmetric)
        mean = z + K @ innovation
        mean = mean.at[2].set(z[2] + wrap_angle(mean[2] - z[2]))
        IKH = jnp.eye(z.shape[0], dtype=z.dtype) - K @ H
        cov = IKH @ P @ IKH.T + K @ R @ K.T
        cov = 0.5 * (cov + cov.T)
        ok = jnp.all(jnp.isfinite(y)) & jnp.all(jnp.isfinite(mean)) & jnp.all(jnp.isfinite(cov))
        return EKFState(jnp.where(ok, mean, z), jnp.where(ok, cov, P)), ~ok

    def predict(self, state: EKFState, command) -> EKFState:
        """The prior of the next sample, the command: (2,) acting in between."""
        z, P = state
        Q = jnp.diag(jnp.asarray(self.process_noise, z.dtype) ** 2)
        A = jax.jacfwd(self.transition)(z, command)
        mean = self.transition(z, command)
        cov = A @ P @ A.T + Q
        cov = 0.5 * (cov + cov.T)
        ok = jnp.all(jnp.isfinite(mean)) & jnp.all(jnp.isfinite(cov))
        return EKFState(jnp.where(ok, mean, z), jnp.where(ok, cov, P + Q))
