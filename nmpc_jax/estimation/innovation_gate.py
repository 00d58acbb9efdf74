"""The measurement update channel by channel, with an innovation gate on the position fix.

A measurement y: (6,) may lack channels (NaN: a GNSS outage removes the fix, x, y and the two
velocities, `nmpc_jax.estimation.sensors.FIX_CHANNELS`) and may hold an outlier. The update uses
the channels present, u_j = isfinite(y_j), by zeroing the rows of the others: with
H̃ = diag(u) H, ν̃ = diag(u) ν and R̃ = diag(u) R + diag(1 − u) (a unit variance on rows that carry
nothing), S̃ = H̃ P H̃ᵀ + R̃ and K̃ = P H̃ᵀ S̃⁻¹ has zero columns for the missing channels, so the
posterior is the EKF update with the present channels alone.

Gate (a chi-square test of the normalised innovation squared, Bar-Shalom et al., "Estimation with
Applications to Tracking and Navigation", §5.4): on the fix channels present, F, with S_FF the
block of S = H P Hᵀ + R on them,

    d² = ν_Fᵀ S_FF⁻¹ ν_F,   rejected ⇔ d² > χ²_{|F|}(p),

χ²_m(p) the p-quantile of the chi-square law with m = |F| degrees of freedom (a consistent
filter rejects a normal sample with probability 1 − p). A rejected fix drops its channels from
the update; heading and yaw rate are kept.
"""

from __future__ import annotations

import functools
import math

import jax.numpy as jnp

from nmpc_jax.estimation.sensors import FIX_CHANNELS


def chi2_cdf(x: float, dof: int) -> float:
    """P(X ≤ x) for X ~ χ²_dof (dof ≥ 1 an integer), by the recursion
    F_{m+2}(x) = F_m(x) − (x/2)^{m/2} e^{−x/2} / Γ(m/2 + 1) from F_1 = erf(√(x/2)),
    F_2 = 1 − e^{−x/2}."""
    if x <= 0:
        return 0.0
    m = 1 if dof % 2 else 2
    f = math.erf(math.sqrt(x / 2)) if m == 1 else 1.0 - math.exp(-x / 2)
    while m < dof:
        f -= math.exp((m / 2) * math.log(x / 2) - x / 2 - math.lgamma(m / 2 + 1))
        m += 2
    return f


@functools.lru_cache(maxsize=64)
def chi2_quantile(p: float, dof: int) -> float:
    """χ²_dof(p): the x with `chi2_cdf(x, dof)` = p, by bisection to 1e-12 (p in (0, 1))."""
    lo, hi = 0.0, 1.0
    while chi2_cdf(hi, dof) < p:
        hi *= 2.0
    while hi - lo > 1e-12 * max(1.0, hi):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if chi2_cdf(mid, dof) < p else (lo, mid)
    return 0.5 * (lo + hi)


def fix_mask(dtype=bool):
    """(6,): True on the channels of the position fix."""
    return jnp.zeros(6, dtype).at[jnp.asarray(FIX_CHANNELS)].set(True)


def gate_test(innovation, S, present, probability: float):
    """(rejected: () bool, d²: ()) for the innovation: (6,) (finite where `present`), its
    covariance S: (6, 6) and the present channels present: (6,) bool (module docstring)."""
    fix = present & fix_mask()
    both = fix[:, None] & fix[None, :]
    S_ff = jnp.where(both, S, jnp.eye(6, dtype=S.dtype))
    nu = jnp.where(fix, innovation, 0.0)
    d2 = nu @ jnp.linalg.solve(S_ff, nu)
    dof = jnp.sum(fix)
    table = [chi2_quantile(probability, m) for m in range(1, len(FIX_CHANNELS) + 1)]
    threshold = jnp.asarray([jnp.inf, *table], S.dtype)[dof]
    return (dof > 0) & (d2 > threshold), d2


def masked_update(z, P, H, innovation, R, use):
    """The EKF update (Joseph form) with the channels `use`: (6,) bool alone (module
    docstring): (mean, cov). z: (n,), P: (n, n), H: (6, n), innovation: (6,), R: (6, 6)
    diagonal."""
    H = jnp.where(use[:, None], H, 0.0)
    innovation = jnp.where(use, innovation, 0.0)
    R = jnp.where(jnp.diag(use), R, jnp.diag(jnp.where(use, 0.0, 1.0).astype(R.dtype)))
    S = H @ P @ H.T + R
    K = jnp.linalg.solve(S, H @ P).T  # P Hᵀ S⁻¹
    mean = z + K @ innovation
    IKH = jnp.eye(z.shape[0], dtype=z.dtype) - K @ H
    cov = IKH @ P @ IKH.T + K @ R @ K.T
    return mean, 0.5 * (cov + cov.T)
