"""The smooth intrinsic input saturation n̄(n) of paper §II-B (spec §4).

With ε̄ = a_max − ε and ε̲ = a_min + ε,

    sat(a) = a                                   if ε̲ ≤ a ≤ ε̄
           = ε̄ + (a − ε̄) / (1 + (a − ε̄)/ε)       if a > ε̄
           = ε̲ + (a − ε̲) / (1 − (a − ε̲)/ε)       if a < ε̲

sat is C¹, strictly increasing, equal to its input inside [ε̲, ε̄], and tends to a_max (a_min)
as a → +∞ (−∞) without reaching it. Written branch-free as

    sat(a) = clip(a, ε̲, ε̄) + p / (1 + p/ε) + q / (1 − q/ε),   p = max(a − ε̄, 0), q = min(a − ε̲, 0)

so that no untaken branch can divide by zero (no NaN in value or gradient).

The craft's saturation: n̄_c = sat(n_c; n_c,min, n_c,max), and n̄_d = sat(n_d; −d, d) with
d(n̄_c) = min(n̄_c, n_max − n̄_c), so both propellers n̄_c ± n̄_d stay in [0, n_max] and
|n̄_d| ≤ n̄_c. Beyond the spec: where d < ε (n̄_c within ε of n_max) the transition length of
n̄_d is shortened to ε_d = min(ε, d), so that the bound still holds; this is continuous in d.
"""

from __future__ import annotations

import jax.numpy as jnp

from nmpc_jax.vehicle import Vehicle


def smooth_saturation(a, lower, upper, eps):
    """sat(a; lower, upper) with transition length eps (requires upper − lower ≥ 2 eps)."""
    hi = upper - eps
    lo = lower + eps
    p = jnp.maximum(a - hi, 0.0)
    q = jnp.minimum(a - lo, 0.0)
    return jnp.clip(a, lo, hi) + p / (1.0 + p / eps) + q / (1.0 - q / eps)


def _saturation_parts(a, lower, upper, eps):
    """sat and its partial derivatives (∂/∂a, ∂/∂hi, ∂/∂lo, ∂/∂eps), hi = upper − eps,
    lo = lower + eps held as independent variables."""
    hi = upper - eps
    lo = lower + eps
    p = jnp.maximum(a - hi, 0.0)
    q = jnp.minimum(a - lo, 0.0)
    value = jnp.clip(a, lo, hi) + p / (1.0 + p / eps) + q / (1.0 - q / eps)
    dp = (eps / (eps + p)) ** 2  # d/dp [p / (1 + p/ε)]
    dq = (eps / (eps - q)) ** 2  # d/dq [q / (1 − q/ε)]
    above, below = a > hi, a < lo
    d_a = jnp.where(above, dp, jnp.where(below, dq, 1.0))
    d_hi = jnp.where(above, 1.0 - dp, 0.0)
    d_lo = jnp.where(below, 1.0 - dq, 0.0)
    d_eps = (p / (eps + p)) ** 2 - (q / (eps - q)) ** 2
    return value, d_a, d_hi, d_lo, d_eps


def _differential_bound(vehicle: Vehicle, nc_bar):
    """d(n̄_c) = min(n̄_c, n_max − n̄_c), ε_d = min(ε, d) (kept positive), and their slopes."""
    d = jnp.minimum(nc_bar, vehicle.n_max - nc_bar)
    d_slope = jnp.where(nc_bar < vehicle.n_max - nc_bar, 1.0, -1.0)
    tiny = 1e-9 * vehicle.n_max
    eps_d = jnp.maximum(jnp.minimum(vehicle.eps, d), tiny)
    eps_slope = jnp.where((d < vehicle.eps) & (d > tiny), 1.0, 0.0)  # dε_d/dd
    return d, d_slope, eps_d, eps_slope


def saturate(vehicle: Vehicle, n):
    """n̄(n): (2,) for n = [n_c, n_d]: (2,)."""
    nc_bar = smooth_saturation(n[0], vehicle.n_c_min, vehicle.n_c_max, vehicle.eps)
    d, _, eps_d, _ = _differential_bound(vehicle, nc_bar)
    nd_bar = smooth_saturation(n[1], -d, d, eps_d)
    return jnp.stack([nc_bar, nd_bar])


def saturate_with_jacobian(vehicle: Vehicle, n):
    """n̄(n): (2,) and its Jacobian ∂n̄/∂n: (2, 2), derived by hand.

    ∂n̄_d/∂n_c ≠ 0 because the bound d and the transition length ε_d move with n̄_c:
    with hi = d − ε_d and lo = −d + ε_d,
    ∂n̄_d/∂d = ∂s/∂hi (1 − ε_d') − ∂s/∂lo (1 − ε_d') + ∂s/∂ε ε_d'.
    """
    nc_bar, dc_a, _, _, _ = _saturation_parts(n[0], vehicle.n_c_min, vehicle.n_c_max, vehicle.eps)
    d, d_slope, eps_d, eps_slope = _differential_bound(vehicle, nc_bar)
    nd_bar, dd_a, dd_hi, dd_lo, dd_eps = _saturation_parts(n[1], -d, d, eps_d)
    dnd_dd = (dd_hi - dd_lo) * (1.0 - eps_slope) + dd_eps * eps_slope
    dnd_dnc = dnd_dd * d_slope * dc_a
    zero = jnp.zeros_like(dc_a)
    jac = jnp.stack([jnp.stack([dc_a, zero]), jnp.stack([dnd_dnc, dd_a])])
    return jnp.stack([nc_bar, nd_bar]), jac
