"""The path-following error model: the paper's error space about a virtual target on a path.

A virtual target moves along the path (`nmpc_jax.ocp.path.Path`) at the arc length s with the
path speed v_s = ṡ; the optimiser chooses its timing law through the path acceleration a_s
(path-following NMPC, Faulwasser & Findeisen), and the craft's error is taken about the target
(Lapierre, Soetanto & Pascoal's virtual target), in the paper's body-frame error space
(spec §6, paper §II-A, §II-C). With n_x = 12 (10 without integral action), n_u = 3:

    x = [ν_e (3), η_e (3), x_i (2, integral only), x_n (2), s_e, v_e],   u = [n_e (2), a_s]

    ν_e = ν_r − ν_c,i,   η_e = [J(ψ)ᵀ(p − p(s)) (2), ψ − ψ_c(s)],   ψ_c(s) = χ(s) − δ_i,
    x_i = ∫ Π η_e dt,   x_n the input error decided one step earlier (relative to n_c,i),
    s_e = s − s̄_i,   v_e = v_s − V_i,

where stage i's window (`PathStages`) holds the trim ν_c,i, n_c,i through the water, the
planned progress s̄_i, the speed assignment V_i, the crab δ_i (the angle from the trim heading
to the path's course: sideslip plus the crab against the current) and the current estimate
V̂_f. The geometry p(s), χ(s), κ(s) is that of the path at the state's own s = s̄_i + s_e,
evaluated exactly (`Path.point`); the trims are data of the planned progress and speed.

Continuous dynamics, with ν_r = ν_e + ν_c, ψ = ψ_e + χ(s) − δ and the target's velocity in
the reference frame {C} (heading ψ_c), J(ψ_c)ᵀ v_s t(s) = v_s [cos δ, sin δ]:

    ν̇_e = ν̇_r(ν_r, n̄(n_c + x_n))
    Π η̇_e = Π (ν_r − J(ψ_e)ᵀ ν_t − S([0, 0, r]) η_e + J(ψ)ᵀ V̂_f),   ν_t = v_s [cos δ, sin δ, 0]
    ψ̇_e = r − κ(s) v_s,   ẋ_i = Π η_e,   ṡ = v_s,   v̇_s = 0.01 a_s   (a_s in cm/s²)

which is the tracking model (`error_model`, paper eq. (3)) with the trim trajectory's motion
J(ψ_e)ᵀ ν_c replaced by the target's ν_t and its heading rate r_c by ψ̇_c(s). Forward Euler
with T_s and the delay state give x_{i+1} = f(x_i, u_i), s' = s + T_s v_s:

    ν_e' = ν_e + T_s ν̇_r − (ν_c,i+1 − ν_c,i),   Π η_e' = Π (η_e + T_s η̇_e)
    ψ_e' = ψ_e + T_s r − (χ(s') − χ(s)) + wrap(δ_{i+1} − δ_i)
    x_i' = x_i + T_s Π η_e,   x_n' = n_e,
    s_e' = s_e + T_s v_s − (s̄_{i+1} − s̄_i),   v_e' = v_e + 0.01 T_s a_s − (V_{i+1} − V_i)

(the errors re-referenced at each stage, as ν_e is at a change of trim). The input a_s is in
cm/s² (ACCELERATION_UNIT = 0.01 m/s²): in this unit its Bryson scale (50 cm/s²) is of the
order of the craft's inputs' (40 rad/s), so that the Hessian of J̄ in U is scaled as the
tracking problem's (in m/s² its diagonal entries exceed the craft inputs' by four orders of
magnitude, and BFGS, started from a scaled identity, stops on the paper's |ΔJ̄| rule far from
the minimum: docs/design.md, "Path following").

The heading update keeps ψ_e,i = ψ_i − ψ_c(s_i) exactly along the prediction (ψ by Euler):
χ(s') − χ(s) is the path's exact turn over the step, κ v_s T_s inside a section and with the
tangent's jump where s' passes a join (where the plan's crab does not change at the same
stage, the heading error then jumps by it: a path with a kink has one). On a line on schedule
(s_e = v_e = 0, a_s = 0, no current, δ = 0) the step is the tracking one.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from nmpc_jax.ocp.error_model import (
    StageReference,
    error_step,
    error_step_jacobian,
    rotate_transpose,
    tracking_error,
    wrap_angle,
)

INPUT_DIM = 3  # [n_e (2), a_s]
ACCELERATION_UNIT = 0.01  # [m/s²]: a_s is in cm/s²


class PathStages(NamedTuple):
    """The window of a path-following problem at one stage (or, with a leading axis, at each
    of N + 1 stages; build it with `nmpc_jax.ocp.path_window.path_window`):

    nu: (..., 3) trim velocity ν_c through the water; n: (..., 2) trim input n_c;
    progress: (...,) the planned arc length s̄ [m]; speed: (...,) the speed assignment V
    [m/s]; crab: (...,) δ = χ(s̄) − ψ_c [rad], the angle from the trim heading to the path's
    course; current: (..., 2) the current estimate V̂_f [m/s] in {I}."""

    nu: jax.Array
    n: jax.Array
    progress: jax.Array
    speed: jax.Array
    crab: jax.Array
    current: jax.Array


def path_state_dim(integral: bool) -> int:
    """12 with integral action, 10 without."""
    return 12 if integral else 10


def path_error(path, s, eta, nu_r, stage: PathStages):
    """(ν_e, η_e) of the pose η: (3,) and velocity ν_r: (3,) about the virtual target at the
    arc length s: ν_r − ν_c and [J(ψ)ᵀ(p − p(s)), ψ − ψ_c(s)] with ψ_c(s) = χ(s) − δ, its heading
    entry wrapped to (−π, π] (`error_model.tracking_error` about the pose [p(s), ψ_c(s)])."""
    point = path.point(s)
    target = jnp.concatenate([point.position, (point.course - stage.crab)[None]])
    return tracking_error(eta, nu_r, target, stage.nu)


def _target(x, stage: PathStages, path, sample_time):
    """(s, v_s, point at s, point at s' = s + T_s v_s, ν_t, V̂_f as (3,), the tracking
    StageReference of the stage with ψ_c = χ(s) − δ)."""
    k = x.shape[0] - 2
    s = stage.progress + x[k]
    v = stage.speed + x[k + 1]
    here, there = path.point(s), path.point(s + sample_time * v)
    zero = jnp.zeros_like(v)
    target = jnp.stack([v * jnp.cos(stage.crab), v * jnp.sin(stage.crab), zero])
    current = jnp.concatenate([stage.current, zero[None]])
    ref = StageReference(nu=stage.nu, n=stage.n, psi=here.course - stage.crab)
    return v, here, there, target, current, ref


def path_step(vehicle, path, sample_time, integral: bool, x, u, stage: PathStages, stage_next):
    """x_{i+1} = f(x_i, u_i): (n_x,) for x: (n_x,), u: (3,), the stage-i window and the
    stage-(i+1) one (module docstring)."""
    k = x.shape[0] - 2
    v, here, there, target, current, ref = _target(x, stage, path, sample_time)
    ref_next = StageReference(nu=stage_next.nu, n=stage_next.n, psi=ref.psi)  # reads ν_c only
    craft = error_step(
        vehicle, sample_time, current, integral, x[:k], u[:2], ref, ref_next, target=target
    )
    turn = wrap_angle(stage_next.crab - stage.crab) - (there.course - here.course)
    craft = craft.at[5].add(turn)
    s_e = x[k] + sample_time * v - (stage_next.progress - stage.progress)
    v_e = x[k + 1] + sample_time * (ACCELERATION_UNIT * u[2]) - (stage_next.speed - stage.speed)
    return jnp.concatenate([craft, jnp.stack([s_e, v_e])])


def path_step_jacobian(vehicle, path, sample_time, integral: bool, x, stage: PathStages):
    """A = ∂f/∂x: (n_x, n_x), derived by hand; B = ∂f/∂u is constant (`path_input_jacobian`).

    The craft block [ν_e, η_e, x_i, x_n] is `error_model.error_step_jacobian` with the
    target's velocity ν_t in the ∂/∂ψ_e column and ψ_c = χ(s) − δ in the current's; the
    columns of the path states, with κ = κ(s), κ' = κ(s'), T = T_s:

      ∂Πη_e'/∂s_e = T ∂_ψ[J(ψ)ᵀV̂_f] κ,          ∂Πη_e'/∂v_e = −T J(ψ_e)ᵀ[cos δ, sin δ]
      ∂ψ_e'/∂s_e = κ − κ',                       ∂ψ_e'/∂v_e = −T κ'
      ∂s_e'/∂s_e = 1,  ∂s_e'/∂v_e = T,  ∂v_e'/∂v_e = 1

    (κ is the right derivative of χ at a join, as `Path.point` gives it; χ, κ are constant in
    s beyond the ends, so every entry is that of `jax.jacfwd` of `path_step`.)"""
    nx = x.shape[0]
    k = nx - 2
    dtype = x.dtype
    _, here, there, target, current, ref = _target(x, stage, path, sample_time)
    craft = error_step_jacobian(vehicle, sample_time, current, integral, x[:k], ref, target=target)
    psi_e = x[5]
    _, drot_f = rotate_transpose(psi_e + ref.psi, current)
    zero = jnp.zeros_like(psi_e)
    along, _ = rotate_transpose(psi_e, jnp.stack([jnp.cos(stage.crab), jnp.sin(stage.crab), zero]))
    kappa, kappa_next = here.curvature, there.curvature
    A = jnp.zeros((nx, nx), dtype=dtype).at[:k, :k].set(craft)
    A = A.at[3:5, k].set(sample_time * kappa * drot_f[:2])
    A = A.at[5, k].set(kappa - kappa_next)
    A = A.at[3:5, k + 1].set(-sample_time * along[:2])
    A = A.at[5, k + 1].set(-sample_time * kappa_next)
    A = A.at[k, k].set(1.0)
    A = A.at[k, k + 1].set(sample_time)
    return A.at[k + 1, k + 1].set(1.0)


def path_input_jacobian(sample_time, state_dim: int, dtype):
    """B = ∂f/∂u: (n_x, 3): I₂ on x_n from n_e, 0.01 T_s on v_e from a_s [cm/s²]."""
    k = state_dim - 2
    B = jnp.zeros((state_dim, INPUT_DIM), dtype)
    B = B.at[k - 2 : k, 0:2].set(jnp.eye(2, dtype=dtype))
    return B.at[k + 1, 2].set(jnp.asarray(sample_time * ACCELERATION_UNIT, dtype))
