"""Waves (spec §10): a sea state, its JONSWAP spectrum, a realisation as a sum of sinusoids, the
first-order wave-frequency (WF) motion of a craft and the second-order wave drift force.

The craft is much shorter than the waves and has no RAOs: its low-frequency (LF) motion (§2) is
driven by the controls, the current and the drift force τ_d (added to τ1 in {B}); the WF motion
η_w is superposed on the LF pose kinematically (total motion = LF + WF) and never feeds back.

Sea state: significant height H_s [m], peak period T_p [s] (ω_0 = 2π/T_p), mean direction β_w
[rad], the direction the waves travel *towards*, in {I} like ψ (0: towards north), peak
enhancement γ ≥ 1, spreading (None: long-crested; "cos2": M(μ) = (2/π) cos²μ on |μ| ≤ π/2),
K components. Spectrum (JONSWAP, DNV form; γ = 1 is Pierson–Moskowitz), S(ω) = 0 for ω ≤ 0:

    S(ω) = (1 − 0.287 ln γ) (5/16) H_s² ω_0⁴ ω⁻⁵ exp(−1.25 (ω_0/ω)⁴) γ^exp(−(ω − ω_0)²/(2σ²ω_0²)),
    σ = 0.07 for ω ≤ ω_0, 0.09 for ω > ω_0.

Realisation: K equal bins of width Δω = 2.5 ω_0 / K over [0.5 ω_0, 3 ω_0], ω_k uniform in bin k,
A_k = √(2 S(ω_k) Δω), phase ε_k uniform in [0, 2π), direction β_k = β_w (long-crested) or
β_w + μ_k with μ_k ~ M, deep-water wave number k_k = ω_k²/g. Realised H_s = 4 √(Σ A_k²/2).

Phase at the craft's LF position (x, y), so that the encounter frequency is automatic:

    θ_k(t) = ω_k t − k_k (x cos β_k + y sin β_k) + ε_k,
    θ̇_k = ω_k − k_k (ẋ cos β_k + ẏ sin β_k)          (ẋ, ẏ: the LF velocity over ground)

Elevation ζ = Σ A_k cos θ_k. WF motion, with c_k = |sin(k_k L/2)/(k_k L/2)| (the orbital motion
averaged over the craft's length L) and ψ the LF heading:

    [x_w, y_w] = Σ c_k A_k sin θ_k [cos β_k, sin β_k],
    ψ_w        = a_ψ Σ c_k k_k A_k sin(2(β_k − ψ)) sin θ_k,          a_ψ = 0.5,

and η̇_w its exact time derivative along the LF motion. Drift force (Newman's approximation):

    F_d = C_w ρ g L ½ [(Σ A_k cos θ_k)² + (Σ A_k sin θ_k)²],   C_w = 0.006, ρ = 1025, g = 9.81,
    τ_d = [F_d cos(β_w − ψ), F_d sin(β_w − ψ), 0]   (in {B}).

The craft enters through its length `craft.length` [m] only. Everything is pure JAX: jittable,
vmappable over keys (runs), sea states and time, in float32 or float64 (the arithmetic runs in
the dtype of the realisation, which is that of the sea state's numbers).
"""

from __future__ import annotations

import dataclasses
import math
from types import MappingProxyType
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from nmpc_jax._util.checks import is_int, require
from nmpc_jax._util.pytree import frozen_pytree, static

GRAVITY = 9.81  # g [m/s²]
WATER_DENSITY = 1025.0  # ρ [kg/m³]
DRIFT_COEFFICIENT = 0.006  # C_w of the drift force [-]
YAW_GAIN = 0.5  # a_ψ of the WF yaw [-]
FREQUENCY_BAND = (0.5, 3.0)  # the components' band, in units of ω_0
SPREADINGS = (None, "cos2")

SEA_STATES = MappingProxyType(
    {
        "calm": MappingProxyType({"Hs": 0.25, "Tp": 3.0, "gamma": 3.3}),
        "moderate": MappingProxyType({"Hs": 0.5, "Tp": 4.0, "gamma": 3.3}),
        "rough": MappingProxyType({"Hs": 1.0, "Tp": 5.0, "gamma": 3.3}),
    }
)


def _peak_frequency(Tp):
    """ω_0 = 2π/T_p [rad/s]."""
    return 2.0 * math.pi / Tp


def _bin_width(Tp, components):
    """Δω = (3 − 0.5) ω_0 / K [rad/s]: the width of each of the K components' bins."""
    lo, hi = FREQUENCY_BAND
    return (hi - lo) * _peak_frequency(Tp) / components


def _checked_number(value, key: str, rule: str, ok):
    """`value` (a Python float for a Python int) if it is a finite real number, or an array of
    them, with ok(value) everywhere; a traced value passes unchecked."""
    if isinstance(value, jax.core.Tracer):
        return value
    arr = None
    if not isinstance(value, (bool, np.bool_, str, bytes)):
        try:
            arr = np.asarray(value)
        except (TypeError, ValueError):
            arr = None
    numeric = arr is not None and arr.dtype.kind in "iuf"
    got = arr.tolist() if numeric else value
    require(numeric and bool(np.all(np.isfinite(arr)) and np.all(ok(arr))), key, rule, got)
    return float(value) if is_int(value) else value


@frozen_pytree
@dataclasses.dataclass(frozen=True)
class SeaState:
    """A sea state (spec §10; module docstring). Leaves (numbers, or arrays of them for a batch):
    Hs [m] ≥ 0 (0: no waves), Tp [s] > 0, direction β_w [rad] (towards which the waves travel,
    in {I} like ψ), gamma ≥ 1 (1: Pierson–Moskowitz). Static: spreading, None (long-crested) or
    "cos2" (β_k = β_w + μ_k, μ_k ~ (2/π) cos²μ on |μ| ≤ π/2); components K, an int ≥ 1."""

    Hs: float
    Tp: float
    direction: float
    gamma: float = 3.3
    spreading: str | None = static(None)
    components: int = static(64)

    def __post_init__(self):
        for name, rule, ok in (
            ("Hs", "must be ≥ 0 m", lambda v: v >= 0),
            ("Tp", "must be > 0 s", lambda v: v > 0),
            ("direction", "must be a finite angle [rad]", lambda v: True),
            ("gamma", "must be ≥ 1", lambda v: v >= 1),
        ):
            value = _checked_number(getattr(self, name), f"waves.{name}", rule, ok)
            object.__setattr__(self, name, value)
        require(
            self.spreading in SPREADINGS, "waves.spreading", f"must be one of {SPREADINGS}",
            self.spreading,
        )  # fmt: skip
        require(
            is_int(self.components) and self.components >= 1, "waves.components",
            "must be an integer ≥ 1", self.components,
        )  # fmt: skip

    @property
    def peak_frequency(self):
        """ω_0 = 2π/T_p [rad/s]."""
        return _peak_frequency(self.Tp)

    @property
    def bin_width(self):
        """Δω = (3 − 0.5) ω_0 / K [rad/s], the width of each component's frequency bin."""
        return _bin_width(self.Tp, self.components)


def sea_state(name: str, direction=0.0, spreading: str | None = None, components: int = 64):
    """The named sea state `name` of spec §10's table (`SEA_STATES`: calm, moderate, rough)
    travelling towards `direction` [rad]."""
    require(name in SEA_STATES, "waves.sea_state", f"must be one of {list(SEA_STATES)}", name)
    return SeaState(**SEA_STATES[name], direction=direction, spreading=spreading,
                    components=components)  # fmt: skip


class WaveComponents(NamedTuple):
    """One realisation of a sea state: K sinusoids (module docstring). Arrays (K,) except
    mean_direction: ()."""

    frequencies: jax.Array  # ω_k [rad/s]
    amplitudes: jax.Array  # A_k [m]
    phases: jax.Array  # ε_k [rad]
    directions: jax.Array  # β_k [rad], towards which component k travels, in {I}
    wave_numbers: jax.Array  # k_k = ω_k²/g [rad/m]
    mean_direction: jax.Array  # β_w [rad], the direction of the drift force


def _float_dtype(*values):
    dtype = jnp.result_type(*values)
    return dtype if jnp.issubdtype(dtype, jnp.floating) else jnp.result_type(float)


def _spectrum_per_height(omega, Tp, gamma):
    """S(ω)/H_s² [s]: the JONSWAP spectrum of unit significant height (module docstring)."""
    w0 = _peak_frequency(Tp)
    w = jnp.where(omega > 0, omega, w0)  # ω ≤ 0 evaluated at a safe point, masked below
    sigma = jnp.where(w <= w0, 0.07, 0.09)
    peak = jnp.exp(-((w - w0) ** 2) / (2.0 * sigma**2 * w0**2))
    pm = (5.0 / 16.0) * w0**4 * w**-5 * jnp.exp(-1.25 * (w0 / w) ** 4)
    s = (1.0 - 0.287 * jnp.log(gamma)) * pm * gamma**peak
    return jnp.where(omega > 0, s, jnp.zeros_like(s))


def jonswap(omega, sea_state: SeaState):
    """S(ω) [m² s/rad] of `sea_state` at the frequencies `omega` [rad/s] (any shape; the result
    has the same shape). JONSWAP, DNV form; S = 0 for ω ≤ 0 (module docstring)."""
    dtype = _float_dtype(omega, sea_state.Hs, sea_state.Tp, sea_state.gamma)
    hs, tp, gamma = (jnp.asarray(v, dtype) for v in (sea_state.Hs, sea_state.Tp, sea_state.gamma))
    return hs**2 * _spectrum_per_height(jnp.asarray(omega, dtype), tp, gamma)


def _cos2_spreading(key, shape, dtype):
    """μ ~ M(μ) = (2/π) cos²μ on |μ| ≤ π/2, without rejection: s = sin μ then has the semicircle
    density (2/π) √(1 − s²), the abscissa of a point uniform in the unit disk, s = √u₁ cos(2π u₂)
    with u₁, u₂ uniform in [0, 1); μ = arcsin s."""
    u = jax.random.uniform(key, (2, *shape), dtype)
    return jnp.arcsin(jnp.sqrt(u[0]) * jnp.cos(2.0 * jnp.pi * u[1]))


def wave_components(sea_state: SeaState, key) -> WaveComponents:
    """A realisation of `sea_state` with the `jax.random` key `key` (module docstring): K
    components, ω_k uniform in the k-th of K equal bins of [0.5 ω_0, 3 ω_0]. The frequencies and
    phases depend only on the key, not on the spreading. vmap over keys gives independent runs."""
    dtype = _float_dtype(sea_state.Hs, sea_state.Tp, sea_state.direction, sea_state.gamma)
    hs, tp, beta, gamma = (
        jnp.asarray(v, dtype)
        for v in (sea_state.Hs, sea_state.Tp, sea_state.direction, sea_state.gamma)
    )
    n = sea_state.components
    w0, d_omega = _peak_frequency(tp), _bin_width(tp, n)
    key_frequency, key_phase, key_spreading = jax.random.split(key, 3)
    edges = FREQUENCY_BAND[0] * w0 + d_omega * jnp.arange(n, dtype=dtype)
    omega = edges + d_omega * jax.random.uniform(key_frequency, (n,), dtype)
    amplitude = hs * jnp.sqrt(2.0 * _spectrum_per_height(omega, tp, gamma) * d_omega)
    phase = jax.random.uniform(key_phase, (n,), dtype, 0.0, 2.0 * jnp.pi)
    spread = (
        jnp.zeros((n,), dtype)
        if sea_state.spreading is None
        else _cos2_spreading(key_spreading, (n,), dtype)
    )
    return WaveComponents(omega, amplitude, phase, beta + spread, omega**2 / GRAVITY, beta)


def _as_dtype_of(components: WaveComponents, *values):
    dtype = components.frequencies.dtype
    return tuple(jnp.asarray(v, dtype) for v in values)


def _phases(components: WaveComponents, t, eta_lf):
    """θ_k(t): (K,) at the LF position (x, y) = eta_lf[:2]."""
    c = components
    along = eta_lf[0] * jnp.cos(c.directions) + eta_lf[1] * jnp.sin(c.directions)
    return c.frequencies * t - c.wave_numbers * along + c.phases


def wave_elevation(components: WaveComponents, t, eta_lf):
    """ζ = Σ A_k cos θ_k [m]: () the elevation at time t [s] at the LF position
    eta_lf[:2] = [x, y] [m] (eta_lf: (≥ 2,))."""
    t, eta_lf = _as_dtype_of(components, t, eta_lf)
    return jnp.sum(components.amplitudes * jnp.cos(_phases(components, t, eta_lf)))


def _wave_motion(components: WaveComponents, t, eta_lf, eta_dot_lf, length):
    c = components
    t, eta_lf, eta_dot_lf, length = _as_dtype_of(c, t, eta_lf, eta_dot_lf, length)
    cb, sb = jnp.cos(c.directions), jnp.sin(c.directions)
    theta = _phases(c, t, eta_lf)
    theta_dot = c.frequencies - c.wave_numbers * (eta_dot_lf[0] * cb + eta_dot_lf[1] * sb)
    gain = c.amplitudes * jnp.abs(jnp.sinc(c.wave_numbers * length / (2.0 * jnp.pi)))
    s, co = jnp.sin(theta), jnp.cos(theta)
    yaw = YAW_GAIN * gain * c.wave_numbers
    rel = 2.0 * (c.directions - eta_lf[2])
    eta_w = jnp.stack(
        [jnp.sum(gain * s * cb), jnp.sum(gain * s * sb), jnp.sum(yaw * jnp.sin(rel) * s)]
    )
    rate = gain * co * theta_dot
    yaw_rate = yaw * (jnp.sin(rel) * co * theta_dot - 2.0 * eta_dot_lf[2] * jnp.cos(rel) * s)
    eta_w_dot = jnp.stack([jnp.sum(rate * cb), jnp.sum(rate * sb), jnp.sum(yaw_rate)])
    return eta_w, eta_w_dot


def wave_motion(components: WaveComponents, t, eta_lf, eta_dot_lf, craft):
    """(η_w, η̇_w): ((3,), (3,)) the WF motion [x_w, y_w, ψ_w] [m, m, rad] and its exact time
    derivative along the LF motion (module docstring), at time t [s].

    eta_lf: (3,) the LF pose [x, y, ψ]; eta_dot_lf: (3,) the LF pose rate over ground
    [ẋ, ẏ, ψ̇] = J(ψ) ν_r + ν_f (§2), not ν_r: the phases live in {I}, so the encounter
    frequency needs the velocity over ground, current included, and the craft's own kinematics
    stay with the craft (this module never builds J(ψ) or sees the current). craft: anything with
    `length` L [m]."""
    return _wave_motion(components, t, eta_lf, eta_dot_lf, craft.length)


def _wave_drift(components: WaveComponents, t, eta_lf, length):
    c = components
    t, eta_lf, length = _as_dtype_of(c, t, eta_lf, length)
    theta = _phases(c, t, eta_lf)
    in_phase = jnp.sum(c.amplitudes * jnp.cos(theta))
    quadrature = jnp.sum(c.amplitudes * jnp.sin(theta))
    scale = DRIFT_COEFFICIENT * WATER_DENSITY * GRAVITY * length
    force = scale * 0.5 * (in_phase**2 + quadrature**2)
    rel = c.mean_direction - eta_lf[2]
    return jnp.stack([force * jnp.cos(rel), force * jnp.sin(rel), jnp.zeros_like(force)])


def wave_drift(components: WaveComponents, t, eta_lf, craft):
    """τ_d: (3,) [N, N, N m] the second-order wave drift force in {B} at time t [s] for the LF
    pose eta_lf = [x, y, ψ]: (3,) (Newman's approximation, module docstring; its mean is
    C_w ρ g L Σ A_k²/2). craft: anything with `length` L [m]."""
    return _wave_drift(components, t, eta_lf, craft.length)
