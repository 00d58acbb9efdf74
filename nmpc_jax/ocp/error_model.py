"""The trajectory-tracking error model (paper §II-A, §II-C; spec §6).

State x = [ν_e (3), η_e (3), x_i (2, only with integral action), x_n (2)], input u = n_e (2,):

    ν_e = ν_r − ν_c,  η_e = J(ψ)ᵀ (η − η_c) (third entry ψ − ψ_c wrapped to (−π, π]),
    x_i = ∫ Π η_e dt,  Π = [I₂ 0],  x_n the input error decided one step earlier.

Continuous error dynamics (paper eq. (3)), with ν_r = ν_e + ν_c and n = n_c + n_e:

    ν̇_e = ν̇_r(ν_r, n̄(n))
    η̇_e = ν_r − J(ψ_e)ᵀ ν_c − S([0, 0, r]) η_e + J(ψ_e + ψ_c)ᵀ ν̂_f
    ẋ_i = Π η_e

where ν̂_f is the current the predictor is told (zero for the paper's blind predictor).
Forward Euler with T_s and the delay state give x_{i+1} = f(x_i, u_i):

    ν_e' = ν_e + T_s ν̇_r − (ν_c,i+1 − ν_c,i)   (re-referenced at a change of trim)
    η_e' = η_e + T_s η̇_e,   x_i' = x_i + T_s Π η_e,   x_n' = u_i

The input error x_n acting during stage i is relative to stage i's trim n_c,i.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from nmpc_jax._util.checks import require
from nmpc_jax.model.craft import (
    Craft,
    acceleration,
    acceleration_jacobians,
    saturate,
    saturate_with_jacobian,
)

_INPUTS = 2  # the inputs this error model is written for: u = n_e: (2,), x_n: (2,)


class StageReference(NamedTuple):
    """The trim seen at one stage (or, with a leading axis, at each of N + 1 stages):
    nu: (..., 3) trim velocity ν_c, n: (..., 2) trim input n_c, psi: (...,) reference heading
    ψ_c (only used by a predictor told the current)."""

    nu: jax.Array
    n: jax.Array
    psi: jax.Array


def state_dim(integral: bool) -> int:
    """10 with integral action, 8 without."""
    return 10 if integral else 8


def check_craft(craft) -> None:
    """ValueError unless the craft has the 2 inputs this error model is written for (its input
    n_e: (2,), its delay state x_n: (2,), `state_dim`)."""
    require(
        craft.input_dim == _INPUTS,
        "vehicle.input_dim",
        f"must be {_INPUTS}, the inputs of the tracking error model (craft {type(craft).__name__})",
        craft.input_dim,
    )


def wrap_angle(a):
    """Wrap to (−π, π]."""
    return jnp.pi - jnp.mod(jnp.pi - a, 2.0 * jnp.pi)


def tracking_error(eta, nu_r, eta_c, nu_c):
    """(ν_e, η_e) for the pose η: (3,), velocity ν_r: (3,) and the reference pose η_c and trim
    velocity ν_c: η_e = J(ψ)ᵀ(η − η_c), its heading entry wrapped to (−π, π]."""
    d = eta - eta_c
    c, s = jnp.cos(eta[2]), jnp.sin(eta[2])
    eta_e = jnp.stack([c * d[0] + s * d[1], -s * d[0] + c * d[1], wrap_angle(d[2])])
    return nu_r - nu_c, eta_e


def rotate_transpose(psi, w):
    """J(ψ)ᵀ w and d/dψ [J(ψ)ᵀ w], for w: (3,)."""
    c, s = jnp.cos(psi), jnp.sin(psi)
    value = jnp.stack([c * w[0] + s * w[1], -s * w[0] + c * w[1], w[2]])
    slope = jnp.stack([-s * w[0] + c * w[1], -c * w[0] - s * w[1], jnp.zeros_like(w[2])])
    return value, slope


def error_step(
    vehicle: Craft,
    sample_time,
    current,
    integral: bool,
    x,
    u,
    ref: StageReference,
    ref_next,
    target=None,
):
    """x_{i+1} = f(x_i, u_i): (n_x,); ref is the stage-i trim, ref_next the stage-(i+1) one.

    target: (3,) the velocity of the reference pose in its own frame, J(ψ_c)ᵀ η̇_c, where it
    is not the trim velocity ref.nu (None: ref.nu, the tracking problem's trim trajectory;
    the path-following problem's virtual target, `nmpc_jax.ocp.path_model`)."""
    nu_e, eta_e, x_n = x[0:3], x[3:6], x[-2:]
    nu_r = nu_e + ref.nu
    n_bar = saturate(vehicle, ref.n + x_n)
    acc = acceleration(vehicle, nu_r, n_bar)
    rot_c, _ = rotate_transpose(eta_e[2], ref.nu if target is None else target)
    rot_f, _ = rotate_transpose(eta_e[2] + ref.psi, current)
    r = nu_r[2]
    skew = jnp.stack([-r * eta_e[1], r * eta_e[0], jnp.zeros_like(r)])
    eta_dot = nu_r - rot_c - skew + rot_f
    parts = [nu_e + sample_time * acc - (ref_next.nu - ref.nu), eta_e + sample_time * eta_dot]
    if integral:
        parts.append(x[6:8] + sample_time * eta_e[:2])
    parts.append(u)
    return jnp.concatenate(parts)


def error_step_jacobian(
    vehicle: Craft, sample_time, current, integral: bool, x, ref: StageReference, target=None
):
    """A = ∂f/∂x: (n_x, n_x), derived by hand (target as in `error_step`: ν_c in the ∂/∂ψ_e
    column is then the target's velocity). (∂f/∂u = [0; I₂] is constant: u only enters the
    delay state.)

    Blocks, with T = T_s, a = ν̇_r, ψ_e the heading error and r = ν_c,3 + ν_e,3:
      ∂ν_e'/∂ν_e = I + T ∂a/∂ν_r,          ∂ν_e'/∂x_n = T ∂a/∂n̄ · ∂n̄/∂n
      ∂η_e'/∂ν_e = T (I − [0 | 0 | (−y_e, x_e, 0)ᵀ])
      ∂η_e'/∂η_e = I + T (−r S₂ ⊕ 0 + (−∂_ψ J(ψ_e)ᵀν_c + ∂_ψ J(ψ_e + ψ_c)ᵀν̂_f) e₃ᵀ)
      ∂x_i'/∂η_e = T Π,   ∂x_i'/∂x_i = I
    """
    nx = x.shape[0]
    dtype = x.dtype
    nu_e, eta_e, x_n = x[0:3], x[3:6], x[-2:]
    nu_r = nu_e + ref.nu
    n_bar, dsat = saturate_with_jacobian(vehicle, ref.n + x_n)
    a_nu, a_n = acceleration_jacobians(vehicle, nu_r, n_bar)
    _, drot_c = rotate_transpose(eta_e[2], ref.nu if target is None else target)
    _, drot_f = rotate_transpose(eta_e[2] + ref.psi, current)
    r = nu_r[2]
    eye3 = jnp.eye(3, dtype=dtype)
    zero = jnp.zeros_like(r)

    A = jnp.zeros((nx, nx), dtype=dtype)
    A = A.at[0:3, 0:3].set(eye3 + sample_time * a_nu)
    A = A.at[0:3, nx - 2 :].set(sample_time * (a_n @ dsat))
    d_eta_d_nu = eye3.at[:, 2].add(-jnp.stack([-eta_e[1], eta_e[0], zero]))
    A = A.at[3:6, 0:3].set(sample_time * d_eta_d_nu)
    skew = jnp.stack(
        [jnp.stack([zero, -r, zero]), jnp.stack([r, zero, zero]), jnp.stack([zero, zero, zero])]
    )
    d_eta_d_eta = -skew.at[:, 2].add(drot_c - drot_f)
    A = A.at[3:6, 3:6].set(eye3 + sample_time * d_eta_d_eta)
    if integral:
        A = A.at[6:8, 3:5].set(sample_time * jnp.eye(2, dtype=dtype))
        A = A.at[6:8, 6:8].set(jnp.eye(2, dtype=dtype))
    return A
