"""The catamaran's intrinsic input saturation n̄(n) (paper §II-B, spec §4), built from the
smooth saturation sat(a; a_min, a_max) of `nmpc_jax.model.saturation`.

n̄_c = sat(n_c; n_c,min, n_c,max), and n̄_d = sat(n_d; −d, d) with d(n̄_c) = min(n̄_c, n_max − n̄_c),
so both propellers n̄_c ± n̄_d stay in [0, n_max] and |n̄_d| ≤ n̄_c. Beyond the spec: where
d < ε (n̄_c within ε of n_max) the transition length of n̄_d is shortened to ε_d = min(ε, d), so
that the bound still holds; this is continuous in d.
"""

from __future__ import annotations

import jax.numpy as jnp

from nmpc_jax.model.saturation import saturation_parts, smooth_saturation


def _differential_bound(vehicle, nc_bar):
    """d(n̄_c) = min(n̄_c, n_max − n̄_c), ε_d = min(ε, d) (kept positive), and their slopes."""
    d = jnp.minimum(nc_bar, vehicle.n_max - nc_bar)
    d_slope = jnp.where(nc_bar < vehicle.n_max - nc_bar, 1.0, -1.0)
    tiny = 1e-9 * vehicle.n_max
    eps_d = jnp.maximum(jnp.minimum(vehicle.eps, d), tiny)
    eps_slope = jnp.where((d < vehicle.eps) & (d > tiny), 1.0, 0.0)  # dε_d/dd
    return d, d_slope, eps_d, eps_slope


def catamaran_saturate(vehicle, n):
    """n̄(n): (2,) of the catamaran (`Vehicle`) for the modes n = [n_c, n_d]: (2,).

    Against rounding: n̄_c is kept in [n_c_min, n_c_max], and where d falls below the floor of
    ε_d (n̄_c within 1e-9 n_max of 0 or of n_max) the smooth n̄_d, which could overshoot ±d
    by rounding-size amounts, is clipped to [−d, d] (flat pieces there), so |n̄_d| ≤ n̄_c and
    both propellers stay in [0, n_max] exactly."""
    nc_bar, _ = _clip_common(
        vehicle, smooth_saturation(n[0], vehicle.n_c_min, vehicle.n_c_max, vehicle.eps)
    )
    d, _, eps_d, _ = _differential_bound(vehicle, nc_bar)
    nd_bar, _ = _clip_to_bound(smooth_saturation(n[1], -d, d, eps_d), d)
    return jnp.stack([nc_bar, nd_bar])


def _clip_common(vehicle, nc):
    """n̄_c kept in [n_c_min, n_c_max] against rounding ((lower + ε) − ε may round below lower
    when ε ≫ lower), as a selection; and whether it was clipped."""
    low, high = vehicle.n_c_min, vehicle.n_c_max
    clipped = (nc < low) | (nc > high)
    return jnp.where(nc < low, low, jnp.where(nc > high, high, nc)), clipped


def _clip_to_bound(nd, d):
    """(n̄_d clipped to [−d, d] as a selection, whether it was clipped)."""
    clipped = jnp.abs(nd) > d
    return jnp.where(clipped, jnp.where(nd > 0, d, -d), nd), clipped


def catamaran_saturate_with_jacobian(vehicle, n):
    """n̄(n): (2,) and its Jacobian ∂n̄/∂n: (2, 2) of the catamaran, by hand:

    ∂n̄_d/∂n_c ≠ 0 because the bound d and the transition length ε_d move with n̄_c:
    with hi = d − ε_d and lo = −d + ε_d,
    ∂n̄_d/∂d = ∂s/∂hi (1 − ε_d') − ∂s/∂lo (1 − ε_d') + ∂s/∂ε ε_d'.
    """
    nc_raw, dc_a, _, _, _ = saturation_parts(n[0], vehicle.n_c_min, vehicle.n_c_max, vehicle.eps)
    nc_bar, clipped_c = _clip_common(vehicle, nc_raw)
    dc_a = jnp.where(clipped_c, 0.0, dc_a)
    d, d_slope, eps_d, eps_slope = _differential_bound(vehicle, nc_bar)
    nd_raw, dd_a, dd_hi, dd_lo, dd_eps = saturation_parts(n[1], -d, d, eps_d)
    dnd_dd = (dd_hi - dd_lo) * (1.0 - eps_slope) + dd_eps * eps_slope
    nd_bar, clipped = _clip_to_bound(nd_raw, d)
    dnd_dd = jnp.where(clipped, jnp.where(nd_raw > 0, 1.0, -1.0), dnd_dd)
    dd_a = jnp.where(clipped, 0.0, dd_a)
    dnd_dnc = dnd_dd * d_slope * dc_a
    zero = jnp.zeros_like(dc_a)
    jac = jnp.stack([jnp.stack([dc_a, zero]), jnp.stack([dnd_dnc, dd_a])])
    return jnp.stack([nc_bar, nd_bar]), jac
