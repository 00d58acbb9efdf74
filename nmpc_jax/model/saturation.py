"""The smooth intrinsic input saturation n̄(n) of paper §II-B (spec §4).

With ε̄ = a_max − ε and ε̲ = a_min + ε,

    sat(a) = a                                   if ε̲ ≤ a ≤ ε̄
           = ε̄ + (a − ε̄) / (1 + (a − ε̄)/ε)       if a > ε̄
           = ε̲ + (a − ε̲) / (1 − (a − ε̲)/ε)       if a < ε̲

sat is C¹, strictly increasing, equal to its input inside [ε̲, ε̄], and tends to a_max (a_min)
as a → +∞ (−∞) without reaching it. Written branch-free as

    sat(a) = clip(a, ε̲, ε̄) + p / (1 + p/ε) + q / (1 − q/ε),   p = max(a − ε̄, 0), q = min(a − ε̲, 0)

so that no untaken branch can divide by zero (no NaN in value or gradient). The clip and the
parts p, q are selections (`jnp.where`), not `min`/`max`: at a tie (a = ε̄, or ε̲ = ε̄ = a when
the bound of n̄_d shrinks to its transition length) reverse-mode AD then takes the inside
branch, the true derivative, where `max` would split the cotangent (giving 1.25 for a slope 1).

The craft's saturation: n̄_c = sat(n_c; n_c,min, n_c,max), and n̄_d = sat(n_d; −d, d) with
d(n̄_c) = min(n̄_c, n_max − n̄_c), so both propellers n̄_c ± n̄_d stay in [0, n_max] and
|n̄_d| ≤ n̄_c. Beyond the spec: where d < ε (n̄_c within ε of n_max) the transition length of
n̄_d is shortened to ε_d = min(ε, d), so that the bound still holds; this is continuous in d.
"""

from __future__ import annotations

import jax.numpy as jnp

from nmpc_jax.model import craft as _craft
from nmpc_jax.model.catamaran import Vehicle


def _select(a, lo, hi):
    """(clip(a, lo, hi), p = max(a − hi, 0), q = min(a − lo, 0)) as selections."""
    zero = jnp.zeros_like(a - hi)
    above, below = a > hi, a < lo
    inside = jnp.where(above, hi, jnp.where(below, lo, a))
    return inside, jnp.where(above, a - hi, zero), jnp.where(below, a - lo, zero)


def smooth_saturation(a, lower, upper, eps):
    """sat(a; lower, upper) with transition length eps (requires upper − lower ≥ 2 eps)."""
    hi = upper - eps
    lo = lower + eps
    inside, p, q = _select(a, lo, hi)
    return inside + p / (1.0 + p / eps) + q / (1.0 - q / eps)


def _saturation_parts(a, lower, upper, eps):
    """sat and its partial derivatives (∂/∂a, ∂/∂hi, ∂/∂lo, ∂/∂eps), hi = upper − eps,
    lo = lower + eps held as independent variables."""
    hi = upper - eps
    lo = lower + eps
    inside, p, q = _select(a, lo, hi)
    value = inside + p / (1.0 + p / eps) + q / (1.0 - q / eps)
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


def saturate(vehicle, n):
    """n̄(n): (2,) of any craft (`nmpc_jax.model.craft.Craft`: the Otter's per propeller box), for
    the catamaran n = [n_c, n_d]: (2,) as follows.

    Against rounding: n̄_c is kept in [n_c_min, n_c_max], and where d falls below the floor of
    ε_d (n̄_c within 1e-9 n_max of 0 or of n_max) the smooth n̄_d, which could overshoot ±d
    by rounding-size amounts, is clipped to [−d, d] (flat pieces there), so |n̄_d| ≤ n̄_c and
    both propellers stay in [0, n_max] exactly."""
    if not isinstance(vehicle, Vehicle):
        return vehicle.saturate(n)
    nc_bar, _ = _clip_common(
        vehicle, smooth_saturation(n[0], vehicle.n_c_min, vehicle.n_c_max, vehicle.eps)
    )
    d, _, eps_d, _ = _differential_bound(vehicle, nc_bar)
    nd_bar, _ = _clip_to_bound(smooth_saturation(n[1], -d, d, eps_d), d)
    return jnp.stack([nc_bar, nd_bar])


def _clip_common(vehicle: Vehicle, nc):
    """n̄_c kept in [n_c_min, n_c_max] against rounding ((lower + ε) − ε may round below lower
    when ε ≫ lower), as a selection; and whether it was clipped."""
    low, high = vehicle.n_c_min, vehicle.n_c_max
    clipped = (nc < low) | (nc > high)
    return jnp.where(nc < low, low, jnp.where(nc > high, high, nc)), clipped


def _clip_to_bound(nd, d):
    """(n̄_d clipped to [−d, d] as a selection, whether it was clipped)."""
    clipped = jnp.abs(nd) > d
    return jnp.where(clipped, jnp.where(nd > 0, d, -d), nd), clipped


def saturate_with_jacobian(vehicle, n):
    """n̄(n): (2,) and its Jacobian ∂n̄/∂n: (2, 2); for a craft other than the catamaran
    `nmpc_jax.model.craft.saturate_with_jacobian` (its own or by AD). The catamaran's, by hand:

    ∂n̄_d/∂n_c ≠ 0 because the bound d and the transition length ε_d move with n̄_c:
    with hi = d − ε_d and lo = −d + ε_d,
    ∂n̄_d/∂d = ∂s/∂hi (1 − ε_d') − ∂s/∂lo (1 − ε_d') + ∂s/∂ε ε_d'.
    """
    if not isinstance(vehicle, Vehicle):
        return _craft.saturate_with_jacobian(vehicle, n)
    nc_raw, dc_a, _, _, _ = _saturation_parts(n[0], vehicle.n_c_min, vehicle.n_c_max, vehicle.eps)
    nc_bar, clipped_c = _clip_common(vehicle, nc_raw)
    dc_a = jnp.where(clipped_c, 0.0, dc_a)
    d, d_slope, eps_d, eps_slope = _differential_bound(vehicle, nc_bar)
    nd_raw, dd_a, dd_hi, dd_lo, dd_eps = _saturation_parts(n[1], -d, d, eps_d)
    dnd_dd = (dd_hi - dd_lo) * (1.0 - eps_slope) + dd_eps * eps_slope
    nd_bar, clipped = _clip_to_bound(nd_raw, d)
    dnd_dd = jnp.where(clipped, jnp.where(nd_raw > 0, 1.0, -1.0), dnd_dd)
    dd_a = jnp.where(clipped, 0.0, dd_a)
    dnd_dnc = dnd_dd * d_slope * dc_a
    zero = jnp.zeros_like(dc_a)
    jac = jnp.stack([jnp.stack([dc_a, zero]), jnp.stack([dnd_dnc, dd_a])])
    return jnp.stack([nc_bar, nd_bar]), jac
