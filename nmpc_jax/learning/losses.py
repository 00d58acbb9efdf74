"""The losses a closed-loop tuning minimises: one trajectory's ℓ, on a reference or on a path.

Tracking (`tracking_loss`, a run on a timed `Reference`): with the settle sample k_0,

    ℓ = (1/(K+1−k_0)) Σ_{k≥k_0} (ρ(p_k − p_c,k) + w_ψ wrap(ψ_k − ψ_c,k)²)
        + w_u (1/K) Σ_k ‖n_cmd,k − n_c,k+1‖²,

the mean position term [m² or m] and squared heading error [rad²] from k_0 on, plus an
actuation-effort term (the commands' distance from the trim input they act on, [rad²/s²]).
The position term ρ is ‖e‖² ("squared", the default) or the smoothed norm
√(‖e‖² + δ²) − δ, δ = 1 mm ("norm": the mean position error that `tracking_metrics`
reports, less dominated by the largest transients).

Path following (`path_loss`, a run on a `PathTask`; spec §11), every term from k_0 on, the
means over k = k_0 … K (the effort's over k_0 … K − 1):

    ℓ = mean_k (ρ(r_k) + w_ψ e_ψ,k²) + w_u mean_k ‖n_cmd,k − n_c,k+1‖² + w_s mean_k (λ_k / D)²

- cross-track: r_k = p_k − p(s⁰_k), s⁰_k the nearest point of the path to p_k (over the whole
  path: ‖r_k‖ is spec §11's cross-track error, `cross_track_error`). s⁰_k is held fixed
  under differentiation: at a nearest point ∂‖p − p(s)‖²/∂s = 0, so ∂‖r_k‖²/∂p_k = 2 r_k is
  the derivative of the distance squared (the envelope theorem), smooth even on the path,
  where the distance's own derivative is not defined.
- heading: e_ψ,k = wrap(ψ_k − (χ(s⁰_k) − δ_k)), the heading against the path's tangent at
  s⁰_k less the crab δ_k = wrap(χ(σ_k) − ψ_c,k) of the trim the controller's target flew at
  its own arc length σ_k (`Trajectory.progress`, ψ_c,k = `eta_ref`): the sideslip of an arc's
  trim and the crab against a current are what a craft on the path must fly, not an error.
  (δ = 0 on a straight line in still water: e_ψ = ψ − χ.)
- effort: the commands against the target's trims `trim_n`, as tracking's.
- progress: λ_k = s_sch,k − s̃_k, the lag behind the schedule. s*_k is spec §11's progress
  (`nmpc_jax.progress`, the windowed nearest point), s̃_k = s*_k + t(s*_k)ᵀ(p_k − p(s*_k)) its
  differentiable form (s*_k held fixed: s̃ = s* at an interior nearest point, ∂s̃/∂p = tᵀ);
  the schedule starts where the craft starts, s_sch,k = s(t(s*_0) + t_k)
  (`schedule_progress`, `Path.scheduled_time`), and D = s_sch,K − s*_0 > 0 is the distance
  the schedule covers in the run (floored at 1 mm): λ/D is the lag as a fraction of the run.
  Ahead of the schedule counts as much as behind (the speed assignment is the user's).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
from jax import lax

from nmpc_jax._util.checks import is_int, is_real, require
from nmpc_jax.ocp.error_model import wrap_angle
from nmpc_jax.ocp.path import Path, nearest_point, progress
from nmpc_jax.ocp.path_task import schedule_progress
from nmpc_jax.sim.closed_loop import Trajectory

__all__ = ["LossWeights", "path_loss", "tracking_loss"]

POSITION_TERMS = ("squared", "norm")
_NORM_SMOOTHING = 1e-3  # δ [m] of the smoothed norm
_MIN_DISTANCE = 1e-3  # [m]: the floor of D (a run that starts at the path's end)


@dataclasses.dataclass(frozen=True)
class LossWeights:
    """heading: w_ψ [m²/rad²] ≥ 0; effort: w_u [m²/(rad/s)²] ≥ 0 of the actuation-effort term;
    settle: k_0 ≥ 0, the samples at the start left out of the tracking terms; position: the
    position term ρ, "squared" or "norm"; progress: w_s ≥ 0, the weight of the relative
    schedule lag (read by `path_loss` only). Python numbers (static, hashable); ValueError
    naming `loss.<field>` for a value out of range (module docstring)."""

    heading: float = 1.0
    effort: float = 1e-4
    settle: int = 0
    position: str = "squared"
    progress: float = 0.0

    def __post_init__(self):
        for name in ("heading", "effort", "progress"):
            value = getattr(self, name)
            ok = is_real(value) and value >= 0
            require(ok, f"loss.{name}", "must be a finite number ≥ 0", value)
        ok = is_int(self.settle) and self.settle >= 0
        require(ok, "loss.settle", "must be an integer ≥ 0 (samples)", self.settle)
        allowed = f"unknown option, allowed: {list(POSITION_TERMS)}"
        require(self.position in POSITION_TERMS, "loss.position", allowed, self.position)


def _position_term(squared, loss: LossWeights):
    """ρ of the squared distances `squared`: (M,) (module docstring)."""
    if loss.position == "norm":
        d = _NORM_SMOOTHING
        return jnp.sqrt(squared + d**2) - d
    return squared


def _effort(traj: Trajectory, k0: int = 0):
    """mean_{k≥k0} ‖n_cmd,k − n_c,k+1‖²: the commands against the trims they act on."""
    return jnp.mean(jnp.sum((traj.command[k0:] - traj.trim_n[k0 + 1 :]) ** 2, axis=1))


def tracking_loss(traj: Trajectory, loss: LossWeights = LossWeights()):
    """ℓ of one trajectory on a reference (module docstring): () — differentiable in the
    trajectory."""
    k0 = loss.settle
    pos = traj.state[k0:, :2] - traj.eta_ref[k0:, :2]
    head = wrap_angle(traj.state[k0:, 2] - traj.eta_ref[k0:, 2])
    position = _position_term(jnp.sum(pos**2, axis=1), loss)
    track = jnp.mean(position + loss.heading * head**2)
    return track + loss.effort * _effort(traj)


def path_loss(traj: Trajectory, path: Path, loss: LossWeights = LossWeights()):
    """ℓ of one trajectory on `path` (module docstring): () — differentiable in the
    trajectory's states (the nearest points and the progress held fixed). traj: a run on a
    `PathTask` (its `progress`, `eta_ref` and `trim_n` are the controller's targets)."""
    k0 = loss.settle
    positions = traj.state[:, :2]
    held = lax.stop_gradient(positions)
    nearest = jax.vmap(lambda p: nearest_point(path, p).s)(held[k0:])
    at = jax.vmap(path.point)(nearest)
    r = positions[k0:] - at.position
    crab = wrap_angle(jax.vmap(path.course)(traj.progress[k0:]) - traj.eta_ref[k0:, 2])
    head = wrap_angle(traj.state[k0:, 2] - (at.course - crab))
    track = jnp.mean(_position_term(jnp.sum(r**2, axis=1), loss) + loss.heading * head**2)

    s_star = progress(path, held)
    on = jax.vmap(path.point)(s_star[k0:])
    tangent = jnp.stack([jnp.cos(on.course), jnp.sin(on.course)], axis=1)
    along = s_star[k0:] + jnp.sum(tangent * (positions[k0:] - on.position), axis=1)
    schedule = schedule_progress(path, path.scheduled_time(s_star[0]) + traj.time)
    distance = jnp.maximum(schedule[-1] - s_star[0], _MIN_DISTANCE)
    lag = (schedule[k0:] - along) / distance
    return track + loss.effort * _effort(traj, k0) + loss.progress * jnp.mean(lag**2)
