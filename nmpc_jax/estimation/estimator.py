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

Wave filtering (`waves`: a `nmpc_jax.estimation.wave_model.WaveModel`; None, the default, is the
filter above, which sees the total motion). The state gains, after the 8 above, the WF states
ξ = [ξ_x1, ξ_x2, ξ_y1, ξ_y2, ξ_ψ1, ξ_ψ2] (Fossen's second-order model per DOF, exact over T_s:
ξ_{k+1} = Φ(ω_0) ξ_k, noise Q_w(ω_0)), then with drift "force" a force bias b = [b_x, b_y] [N]
in {I} (ν̇_r += M⁻¹ R(ψ)ᵀ[b, 0]; the LF dynamics above otherwise), then with `online` ω_0:

    z = [η, ν_r, V_f, ξ (6), (b (2)), (ω_0)],   y = h(z_LF) + wave_measurement(suite, η̂_w, η̇̂_w),
    η̂_w = [ξ_x2, ξ_y2, ξ_ψ2],   η̇̂_w = −ω_0² ξ_·1 − 2λω_0 ξ_·2   (`wave_model`),

so [η̂, ν̂_r] (what the controller reads, `EKFState.motion`) is the LF motion, and the WF motion
is η̂_w (`EKFState.wave_pose`). The update of a filter with waves or a gate goes channel by
channel (`nmpc_jax.estimation.innovation_gate`): a NaN channel is left out (a GNSS outage keeps
the heading and the yaw rate), and with `gate` = p a position fix whose normalised innovation
squared exceeds the χ² p-quantile is rejected (`MeasurementUpdate.rejected`); skipped then
means that no channel was used. A filter with neither is bitwise the filter above.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from nmpc_jax._util.checks import is_concrete, is_real, require
from nmpc_jax._util.pytree import frozen_pytree, static
from nmpc_jax.estimation.innovation_gate import fix_mask, gate_test, masked_update
from nmpc_jax.estimation.sensors import SUITES, measurement_model, wave_measurement
from nmpc_jax.estimation.wave_model import (
    WaveModel,
    stationary_covariance,
    transition_matrix,
    wave_process_noise,
    wave_rates,
)
from nmpc_jax.model import craft as _craft
from nmpc_jax.model.integrators import rk4
from nmpc_jax.model.vector_field import plant_vector_field
from nmpc_jax.ocp.error_model import rotate_transpose, wrap_angle

ESTIMATE_DIM = 8
#: the entries of the filter state z: pose η [x, y, ψ], velocity through the water ν_r
#: [u, v, r], inertial current V_f [V_fx, V_fy], and the motion state [η, ν_r] a tracking
#: controller reads
POSE, VELOCITY, CURRENT, MOTION = slice(0, 3), slice(3, 6), slice(6, 8), slice(0, 6)
#: with wave filtering: the WF states ξ (x, y, ψ, each [ξ_1, ξ_2]) and among them η̂_w = ξ_·2
WAVES, WAVE_POSE = slice(8, 14), slice(9, 14, 2)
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
        """diag(P): (n,) the variance of each entry of ẑ (n = 8 without wave filtering)."""
        return jnp.diagonal(self.cov, axis1=-2, axis2=-1)

    @property
    def wave_pose(self) -> jax.Array:
        """η̂_w = [x̂_w, ŷ_w, ψ̂_w]: (3,) the WF motion of a filter with waves."""
        return self.mean[..., WAVE_POSE]


class MeasurementUpdate(NamedTuple):
    """posterior: the `EKFState` after the update; skipped: () bool, no channel used (the prior
    kept); rejected: () bool, the gate rejected the position fix (None without a gate)."""

    posterior: EKFState
    skipped: jax.Array
    rejected: jax.Array | None = None


@frozen_pytree
@dataclasses.dataclass(frozen=True)
class CurrentEKF:
    """The filter's options (module docstring). vehicle: the process model's craft;
    sample_time T_s [s] > 0; measurement_noise: (6,) std of each channel of the suite, > 0
    (the filter's R; the paper suite is noise-free in the paper's runs, so give it a small
    floor); process_noise: (8,) std per sample of the random walk w_k, > 0; initial_current:
    (2,) the guess [V_fx, V_fy] [m/s]; initial_std: (8,) std of the initial estimate, > 0;
    suite (static): `paper` or `gnss`; substeps (static): RK4 sub-steps of the process model;
    waves: None or the `WaveModel` of wave filtering (module docstring); gate (static): None or
    the probability p in (0, 1) of the position fix's chi-square gate."""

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
    waves: WaveModel | None = None
    gate: float | None = static(None)

    def __post_init__(self):
        ok = self.waves is None or isinstance(self.waves, WaveModel)
        require(ok, "estimator.waves", "must be None or a WaveModel", type(self.waves).__name__)
        ok = self.gate is None or (is_real(self.gate) and 0.0 < float(self.gate) < 1.0)
        require(ok, "estimator.gate", "must be null or a probability in (0, 1)", self.gate)
        if self.waves is not None and self.waves.drift == "force":
            _craft.force_acceleration(self.vehicle, jnp.zeros(3))  # the craft has it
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

    @property
    def state_dim(self) -> int:
        """n: 8, plus the wave model's states (`WaveModel.state_dim`)."""
        return ESTIMATE_DIM + (0 if self.waves is None else self.waves.state_dim)

    def _frequency(self, z):
        """ω_0: the filter's estimate (the last state) with `online`, else the configured one."""
        w = self.waves
        return z[-1] if w.online else jnp.asarray(w.frequency, z.dtype)

    def transition(self, z, command):
        """F(z, n): (n,) the process model over one sample with the command n: (2,) held."""
        vehicle = self.vehicle
        modes = _craft.delivered_input(vehicle, command)
        force = None
        if self.waves is not None and self.waves.drift == "force":
            force = z[ESTIMATE_DIM + 6 : ESTIMATE_DIM + 8]

        def field(q, n):
            current = jnp.concatenate([q[CURRENT], jnp.zeros_like(q[:1])])
            motion = plant_vector_field(vehicle, q[MOTION], n, current)
            if force is not None:  # the bias in {I}, acting in {B}
                tau, _ = rotate_transpose(q[2], jnp.concatenate([force, jnp.zeros_like(q[:1])]))
                motion = motion.at[3:].add(_craft.force_acceleration(vehicle, tau))
            return jnp.concatenate([motion, jnp.zeros_like(q[CURRENT])])

        if self.waves is None:
            return rk4(field, self.sample_time, self.substeps)(z, modes)
        lf = rk4(field, self.sample_time, self.substeps)(z[:ESTIMATE_DIM], modes)
        phi = transition_matrix(self._frequency(z), self.waves.damping, self.sample_time)
        xi = z[WAVES].reshape(3, 2) @ phi.T
        return jnp.concatenate([lf, xi.reshape(6), z[ESTIMATE_DIM + 6 :]])

    def observation(self, z):
        """h(z): (6,) the suite's noise-free measurement of the filter state z: (n,)."""
        lf = measurement_model(self.suite, z, z[CURRENT])
        if self.waves is None:
            return lf
        xi = z[WAVES].reshape(3, 2)
        rates = wave_rates(xi, self._frequency(z), self.waves.damping)
        return lf + wave_measurement(self.suite, xi[:, 1], rates)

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
        cov = jnp.diag(jnp.asarray(self.initial_std, y.dtype) ** 2)
        if self.waves is None:
            return EKFState(mean, cov)
        w = self.waves
        w0, std = jnp.asarray(w.frequency, y.dtype), jnp.asarray(w.std, y.dtype)
        blocks = [cov, *(stationary_covariance(w0, std[i]) for i in range(3))]
        means = [mean, jnp.zeros(6, y.dtype)]
        if w.drift == "force":
            blocks.append(jnp.eye(2, dtype=y.dtype) * jnp.asarray(w.force_std, y.dtype) ** 2)
            means.append(jnp.zeros(2, y.dtype))
        if w.online:
            blocks.append(jnp.reshape(jnp.asarray(w.frequency_std, y.dtype) ** 2, (1, 1)))
            means.append(w0[None])
        return EKFState(jnp.concatenate(means), jax.scipy.linalg.block_diag(*blocks))

    def update(self, state: EKFState, y):
        """The measurement update with y: (6,): (posterior EKFState, skipped: () bool). A
        measurement with a non-finite entry, or a non-finite result, leaves the prior (with
        waves or a gate: channel by channel, `measurement_update`)."""
        out = self.measurement_update(state, y)
        return out.posterior, out.skipped

    def measurement_update(self, state: EKFState, y) -> MeasurementUpdate:
        """The update with y: (6,) and what it used (module docstring)."""
        if self.waves is None and self.gate is None:
            return MeasurementUpdate(*self._joint_update(state, y))
        z, P = state
        R = jnp.diag(jnp.asarray(self.measurement_noise, z.dtype) ** 2)
        present = jnp.isfinite(y)
        H = jax.jacfwd(self.observation)(z)
        innovation = jnp.where(present, y, 0.0) - self.observation(z)
        innovation = innovation.at[2].set(wrap_angle(innovation[2]))
        rejected = None
        use = present
        if self.gate is not None:
            S = H @ P @ H.T + R
            rejected, _ = gate_test(innovation, S, present, float(self.gate))
            use = present & ~(rejected & fix_mask())
        mean, cov = masked_update(z, P, H, innovation, R, use)
        mean = mean.at[2].set(z[2] + wrap_angle(mean[2] - z[2]))
        ok = jnp.any(use) & jnp.all(jnp.isfinite(mean)) & jnp.all(jnp.isfinite(cov))
        post = EKFState(jnp.where(ok, mean, z), jnp.where(ok, cov, P))
        return MeasurementUpdate(post, ~ok, rejected)

    def _joint_update(self, state: EKFState, y):
        """The update of a filter without waves or gate: every channel, or none."""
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
        if self.waves is not None:
            Q = jax.scipy.linalg.block_diag(Q, *self._wave_noise(z))
        A = jax.jacfwd(self.transition)(z, command)
        mean = self.transition(z, command)
        cov = A @ P @ A.T + Q
        cov = 0.5 * (cov + cov.T)
        ok = jnp.all(jnp.isfinite(mean)) & jnp.all(jnp.isfinite(cov))
        return EKFState(jnp.where(ok, mean, z), jnp.where(ok, cov, P + Q))

    def _wave_noise(self, z):
        """The process noise blocks of the wave model's states: Q_w per DOF, the force bias's
        and ω_0's random walks."""
        w = self.waves
        std = jnp.asarray(w.std, z.dtype)
        q = wave_process_noise(self._frequency(z), w.damping, std, self.sample_time)
        blocks = [q[0], q[1], q[2]]
        if w.drift == "force":
            blocks.append(jnp.eye(2, dtype=z.dtype) * jnp.asarray(w.force_noise, z.dtype) ** 2)
        if w.online:
            blocks.append(jnp.reshape(jnp.asarray(w.frequency_noise, z.dtype) ** 2, (1, 1)))
        return blocks
