"""The smooth saturation sat(a; a_min, a_max) of paper §II-B (spec §4), the piece every craft's
intrinsic saturation n̄(n) is built from.

With ε̄ = a_max − ε and ε̲ = a_min + ε,

    sat(a) = a                                   if ε̲ ≤ a ≤ ε̄
           = ε̄ + (a − ε̄) / (1 + (a − ε̄)/ε)       if a > ε̄
           = ε̲ + (a − ε̲) / (1 − (a − ε̲)/ε)       if a < ε̲

sat is C¹, strictly increasing, equal to its input inside [ε̲, ε̄], and tends to a_max (a_min)
as a → +∞ (−∞) without reaching it. Written branch-free as

    sat(a) = clip(a, ε̲, ε̄) + p / (1 + p/ε) + q / (1 − q/ε),   p = max(a − ε̄, 0), q = min(a − ε̲, 0)

so that no untaken branch can divide by zero (no NaN in value or gradient). The clip and the
parts p, q are selections (`jnp.where`), not `min`/`max`: at a tie (a = ε̄, or ε̲ = ε̄ = a when
a bound shrinks to its transition length) reverse-mode AD then takes the inside branch, the
true derivative, where `max` would split the cotangent (giving 1.25 for a slope 1).

The crafts' saturations: the catamaran's (`nmpc_jax.model.catamaran.saturation`), the Otter's
(`nmpc_jax.model.otter.forces`).
"""

from __future__ import annotations

import jax.numpy as jnp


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


def saturation_parts(a, lower, upper, eps):
    """sat and its partial derivatives (∂/∂a, ∂/∂hi, ∂/∂lo, ∂/∂eps), hi = upper − eps,
    lo = lower + eps held as independent variables (for a hand-derived ∂n̄/∂n)."""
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
