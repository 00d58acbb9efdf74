"""The horizon cost of paper §III (spec §7): quadratic stage and terminal costs plus the
penalty F_S for state and input bounds.

    J̄ = F̄_N + Σ_{i<N} L̄_i,   F̄_N = ½ x_Nᵀ P x_N + F_S(x_N, 0),
    L̄_i = ½ (x_iᵀ Q x_i + u_iᵀ R u_i) + F_S(x_i, u_i),
    F_S(x, u) = Σ_j f_s(x_j) + Σ_l f_s(u_l),   f_s(a) = ½ w_a h(|a − a_center| − a_range)²,

with h(a) = max(a, 0). For finite bounds h(|a − a_center| − a_range) equals
max(a − a_upper, 0) + max(a_lower − a, 0), the form used here: it also admits infinite bounds
(an unbounded component) without NaN.

A problem whose bounded quantities are not its error states themselves passes `offset`: the
state box then bounds z = x + offset (the path-following problem bounds the absolute progress
s = s̄_i + s_e and path speed v_s = V_i + v_e, `nmpc_jax.ocp.path_problem`). The input
dimension n_u is that of the problem (2 for tracking).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from nmpc_jax._util.checks import require


class Weights(NamedTuple):
    """Q: (n_x, n_x) stage state weight, R: (n_u, n_u) input weight (n_u = 2 for tracking),
    P: (n_x, n_x) terminal weight; all symmetric positive definite."""

    Q: jax.Array
    R: jax.Array
    P: jax.Array


class Bounds(NamedTuple):
    """Box bounds for the penalty F_S. state_*: (n_x,), input_*: (n_u,); weights w ≥ 0.

    Use ±inf for an unbounded component (its penalty is then identically zero).
    """

    state_lower: jax.Array
    state_upper: jax.Array
    state_weight: jax.Array
    input_lower: jax.Array
    input_upper: jax.Array
    input_weight: jax.Array


def box_penalty(a, lower, upper, weight):
    """Σ_j ½ w_j h(|a_j − c_j| − ρ_j)² for a: (n,), and its gradient (n,)."""
    excess = jnp.maximum(a - upper, 0.0) - jnp.maximum(lower - a, 0.0)
    return 0.5 * jnp.sum(weight * excess**2), weight * excess


def stage_cost(weights: Weights, bounds: Bounds | None, x, u, offset=None):
    """L̄(x, u) = ½ (xᵀQx + uᵀRu) + F_S(x + offset, u) and its gradients ((n_x,), (n_u,));
    offset: (n_x,) or None (zero)."""
    qx, ru = weights.Q @ x, weights.R @ u
    value = 0.5 * (x @ qx + u @ ru)
    if bounds is None:
        return value, qx, ru
    z = x if offset is None else x + offset
    px, gx = box_penalty(z, bounds.state_lower, bounds.state_upper, bounds.state_weight)
    pu, gu = box_penalty(u, bounds.input_lower, bounds.input_upper, bounds.input_weight)
    return value + px + pu, qx + gx, ru + gu


def terminal_cost(weights: Weights, bounds: Bounds | None, x, offset=None):
    """F̄(x) = ½ xᵀPx + F_S(x + offset, 0) and its gradient (n_x,)."""
    px = weights.P @ x
    value = 0.5 * (x @ px)
    if bounds is None:
        return value, px
    z = x if offset is None else x + offset
    pen, grad = box_penalty(z, bounds.state_lower, bounds.state_upper, bounds.state_weight)
    zero_u = jnp.zeros_like(bounds.input_lower)
    pen_u, _ = box_penalty(zero_u, bounds.input_lower, bounds.input_upper, bounds.input_weight)
    return value + pen + pen_u, px + grad


def box_penalty_curvature(a, lower, upper, weight):
    """The diagonal of ∇²_a Σ_j f_s(a_j): (n,), w_j where a_j lies outside [lower_j, upper_j]
    and 0 inside (f_s is piecewise quadratic; at a bound the inside value 0 is taken)."""
    outside = (a > upper) | (a < lower)
    return jnp.where(outside, weight, jnp.zeros_like(weight))


def stage_cost_hessians(weights: Weights, bounds: Bounds | None, x, u, offset=None):
    """∇²_xx L̄ = Q + diag(w_x [x + offset outside]): (n_x, n_x) and ∇²_uu L̄ = R + diag(w_u
    [u outside]): (n_u, n_u): the exact Hessians of the convex outer terms (no x–u coupling)."""
    if bounds is None:
        return weights.Q, weights.R
    z = x if offset is None else x + offset
    cx = box_penalty_curvature(z, bounds.state_lower, bounds.state_upper, bounds.state_weight)
    cu = box_penalty_curvature(u, bounds.input_lower, bounds.input_upper, bounds.input_weight)
    return weights.Q + jnp.diag(cx), weights.R + jnp.diag(cu)


def terminal_cost_hessian(weights: Weights, bounds: Bounds | None, x, offset=None):
    """∇²F̄(x) = P + diag(w_x [x + offset outside]): (n_x, n_x)."""
    if bounds is None:
        return weights.P
    z = x if offset is None else x + offset
    cx = box_penalty_curvature(z, bounds.state_lower, bounds.state_upper, bounds.state_weight)
    return weights.P + jnp.diag(cx)


# ----------------------------------------------------------------------------- validation


def check_spd(name: str, matrix, size: int) -> np.ndarray:
    """Validate that `matrix` is a finite symmetric positive definite (size, size) matrix."""
    a = np.asarray(matrix, dtype=float)
    if a.shape != (size, size):
        raise ValueError(f"{name}: expected shape ({size}, {size}), got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name}: must be finite")
    scale = max(float(np.max(np.abs(a))), 1e-300)
    if not np.allclose(a, a.T, rtol=0.0, atol=1e-10 * scale):
        raise ValueError(
            f"{name}: must be symmetric (max |A − Aᵀ| = {np.max(np.abs(a - a.T)):.3g})"
        )
    eig = np.linalg.eigvalsh(a)
    smallest, largest = float(eig[0]), float(eig[-1])
    # positive beyond rounding: an eigenvalue of size eps · ‖A‖ is a zero one, not a positive
    floor = size * np.finfo(float).eps * max(largest, 0.0)
    if not (smallest > 0.0 and smallest > floor):
        raise ValueError(
            f"{name}: must be positive definite (smallest eigenvalue {smallest:.3g}, not above "
            f"the rounding floor {floor:.3g} of the largest {largest:.3g})"
        )
    return a


def check_bounds(bounds: Bounds, state_dim: int, input_dim: int = 2) -> None:
    """Validate shapes, order and weights of a Bounds with concrete values; the first bad
    component j is named `bounds.<state|input>_<lower|upper|weight>[j]`."""
    names = ("lower", "upper", "weight")
    for field, size in (("state", state_dim), ("input", input_dim)):
        arrays = [np.asarray(getattr(bounds, f"{field}_{name}"), dtype=float) for name in names]
        for name, arr in zip(names, arrays):
            if arr.shape != (size,):
                raise ValueError(
                    f"bounds.{field}_{name}: expected shape ({size},), got {arr.shape}"
                )
        for j, box in enumerate(np.stack(arrays, axis=1).tolist()):
            key = f"bounds.{field}_{{}}[{j}]".format
            for name, value in zip(names, box):
                require(not math.isnan(value), key(name), f"the {name} must not be NaN", box)
            require(box[0] <= box[1], key("lower"), "the lower bound must be ≤ the upper one", box)
            ok = math.isfinite(box[2]) and box[2] >= 0
            require(ok, key("weight"), "the weight must be a finite number ≥ 0", box)


def unbounded(state_dim: int, input_dim: int = 2) -> Bounds:
    """A Bounds with every component unbounded (F_S ≡ 0), a start for setting a few entries."""
    inf = np.full(state_dim, np.inf)
    inf_u = np.full(input_dim, np.inf)
    return Bounds(
        jnp.asarray(-inf), jnp.asarray(inf), jnp.zeros(state_dim),
        jnp.asarray(-inf_u), jnp.asarray(inf_u), jnp.zeros(input_dim),
    )  # fmt: skip
