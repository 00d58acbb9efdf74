"""The filter's wave model: a second-order linear model of the wave-frequency (WF) motion per
degree of freedom (Fossen, Handbook of Marine Craft Hydrodynamics and Motion Control, 2nd ed.,
§10.2: the WF model of wave filtering), and the drift-force bias option.

For each degree of freedom i ∈ {x, y, ψ}, a state ξ_i = [ξ_i1, ξ_i2]: (2,) with

    ξ̇_i = A_w ξ_i + E_i w_i,   A_w = [[0, 1], [−ω_0², −2λω_0]],   E_i = [0, K_i],   w_i white,
    η_w,i = ξ_i2,   η̇_w,i = ξ̇_i2 = −ω_0² ξ_i1 − 2λω_0 ξ_i2   (the deterministic part),

the transfer function η_w,i / w_i = K_i s / (s² + 2λω_0 s + ω_0²), a narrow band about ω_0.
Its stationary covariance solves A P + P Aᵀ + E Eᵀ = 0: P_∞ = diag(σ_i²/ω_0², σ_i²) with
σ_i² = K_i² / (4λω_0), so the model is set by the std σ_i of the WF motion it expects.

Discretisation over T_s, exact: ξ_{k+1} = Φ ξ_k + w_k with, for 0 < λ < 1, a = λω_0 and
ω_d = ω_0 √(1 − λ²),

    Φ = e^{−aT} [[cos ω_dT + (a/ω_d) sin ω_dT,  sin ω_dT / ω_d],
                 [−(ω_0²/ω_d) sin ω_dT,         cos ω_dT − (a/ω_d) sin ω_dT]],

and the noise that keeps the sampled process stationary, Q_w = P_∞ − Φ P_∞ Φᵀ (exact for the
sampled continuous model; positive semi-definite). ω_0 is the configured one (2π/T_p of the sea
state) or, with `online`, a filter state too (a random walk); Φ and Q_w are then evaluated at the
estimate, and the EKF's Jacobian carries ∂Φ/∂ω_0.

The drift force (spec §10: τ_d = R(ψ)ᵀ F_d [cos β_w, sin β_w, 0], a force of slowly varying size
in a fixed direction of {I}) is either left to the inertial current estimate (`drift` =
"current": a constant force in {I} moves the craft like a current, the current estimate takes
it in) or given a bias of its own (`drift` = "force"): b = [b_x, b_y] [N] in {I}, a random walk,
acting in {B} as ν̇_r += M⁻¹ R(ψ)ᵀ [b_x, b_y, 0] (`nmpc_jax.model.craft.force_acceleration`).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from nmpc_jax._util.checks import is_concrete, is_real, is_vector, require, shown
from nmpc_jax._util.pytree import frozen_pytree, static

DRIFTS = ("current", "force")
#: default λ of the model: Fossen's fit of a JONSWAP spectrum with γ = 3.3 is λ ≈ 0.1; the
#: encounter frequency of a craft under way spreads the band, so the default is wider
DEFAULT_DAMPING = 0.3


@frozen_pytree
@dataclasses.dataclass(frozen=True)
class WaveModel:
    """The filter's wave model (module docstring). frequency ω_0 [rad/s] > 0; damping λ in
    (0, 1); std: (3,) σ of the WF motion x_w, y_w [m], ψ_w [rad], > 0; online (static): ω_0 a
    filter state too; frequency_noise [rad/s per sample] > 0 and frequency_std [rad/s] > 0, its
    random walk and initial std (used with `online`); drift (static): "current" or "force";
    force_noise [N per sample] > 0 and force_std [N] > 0, the bias's random walk and initial
    std (used with drift "force")."""

    frequency: float
    damping: float = DEFAULT_DAMPING
    std: jax.Array = dataclasses.field(default_factory=lambda: jnp.asarray([0.1, 0.1, 0.02]))
    frequency_noise: float = 0.01
    frequency_std: float = 0.3
    force_noise: float = 0.2
    force_std: float = 5.0
    online: bool = static(False)
    drift: str = static("current")

    def __post_init__(self):
        require(isinstance(self.online, bool), "estimator.wave_online",
                "must be true or false", self.online)  # fmt: skip
        require(self.drift in DRIFTS, "estimator.wave_drift", f"must be one of {list(DRIFTS)}",
                self.drift)  # fmt: skip
        if not is_concrete(
            (self.frequency, self.damping, self.std, self.frequency_noise, self.frequency_std,
             self.force_noise, self.force_std)
        ):  # fmt: skip
            return
        for name, rule, ok in (
            ("frequency", "must be a finite number > 0 rad/s", lambda v: v > 0),
            ("damping", "must be in (0, 1)", lambda v: 0 < v < 1),
            ("frequency_noise", "must be a finite number > 0 rad/s", lambda v: v > 0),
            ("frequency_std", "must be a finite number > 0 rad/s", lambda v: v > 0),
            ("force_noise", "must be a finite number > 0 N", lambda v: v > 0),
            ("force_std", "must be a finite number > 0 N", lambda v: v > 0),
        ):
            value = getattr(self, name)
            require(is_real(value) and ok(float(value)), f"estimator.wave_{name}", rule,
                    shown(value))  # fmt: skip
        ok = is_vector(self.std, 3) and bool(np.all(np.asarray(self.std) > 0))
        require(ok, "estimator.wave_std", "must be 3 finite numbers > 0 (m, m, rad)",
                shown(self.std))  # fmt: skip
        object.__setattr__(self, "std", jnp.asarray(self.std))

    @property
    def state_dim(self) -> int:
        """The filter states the model adds: 6 (ξ for x, y, ψ), + 2 (the force bias), + 1 (ω_0)."""
        return 6 + 2 * (self.drift == "force") + int(self.online)


def transition_matrix(frequency, damping, sample_time):
    """Φ = exp(A_w T_s): (2, 2), the exact transition of one DOF over T_s (module docstring)."""
    w0 = jnp.asarray(frequency)
    a = damping * w0
    wd = w0 * jnp.sqrt(1.0 - damping**2)
    c, s = jnp.cos(wd * sample_time), jnp.sin(wd * sample_time)
    e = jnp.exp(-a * sample_time)
    return e * jnp.stack(
        [jnp.stack([c + (a / wd) * s, s / wd]), jnp.stack([-(w0**2 / wd) * s, c - (a / wd) * s])]
    )


def stationary_covariance(frequency, std):
    """P_∞ = diag(σ²/ω_0², σ²): (2, 2) of one DOF of WF std σ (module docstring)."""
    return jnp.diag(jnp.stack([(std / frequency) ** 2, std**2]))


def wave_process_noise(frequency, damping, std, sample_time):
    """Q_w = P_∞ − Φ P_∞ Φᵀ: (3, 2, 2), the per-sample noise of each DOF's ξ (std: (3,))."""
    phi = transition_matrix(frequency, damping, sample_time)
    p = jax.vmap(stationary_covariance, in_axes=(None, 0))(frequency, std)
    q = p - phi @ p @ phi.T
    return 0.5 * (q + jnp.swapaxes(q, -1, -2))


def wave_rates(xi, frequency, damping):
    """η̇_w = ξ̇_2 = −ω_0² ξ_1 − 2λω_0 ξ_2: (3,) for ξ: (3, 2), the deterministic WF rates."""
    return -(frequency**2) * xi[:, 0] - 2.0 * damping * frequency * xi[:, 1]
