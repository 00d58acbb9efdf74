"""Reference trajectories: sections → piecewise trims → stage references over a horizon.

A reference is a list of `Section`s, each a trim ξ = [V, r] flown for a duration; its pose
follows the trim trajectory of the vehicle with no current,

    ψ_c(t) = ψ_0 + r (t − t_0),   p_c(t) = p_0 + ∫ R(ψ_c) [u_c, v_c]ᵀ dt   (closed form),

so the pose is continuous at the joins while the trim velocities and inputs jump (spec §8).
`piecewise_reference` samples it at t_k = k T_s for k = 0 … K + N (N stages of preview past
the end of the run) into a `Reference`. At step k the predictor sees the window k … k + N
(`horizon_window`, the preview), or the trim of step k frozen over the horizon (the paper's
option, `frozen=True`).

With `current_aware=True` the trims are recomputed for a known current ν_f: the inertial path
stays the same, the velocity relative to the water becomes w = ṗ_c − ν_f, and each sample gets
the trim of speed ‖w‖ and yaw rate χ̇_w (the turn rate of w), with the heading crabbed to
ψ_c = atan2(w) − β, β = atan2(v_c, u_c) the trim's sideslip. Such a reference moves as
ṗ_c = J(ψ_c) ν_c + ν_f, so the predictor's error dynamics carry no current term: use it with a
`TrackingProblem` whose `current` is zero. (On a circle under current this is a quasi-trim:
the relative speed changes along the turn and β̇ is neglected in ψ̇_c. Where the current
slows the craft through the water, a tight turn can need a reversed propeller: those samples
are projected onto forward thrust and flagged in `Reference.feasible`.)
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from nmpc_jax._util.checks import is_real, is_vector, require
from nmpc_jax.model.craft import project_trim, trim, trim_unchecked
from nmpc_jax.model.trim import InfeasibleTrimError, Trim
from nmpc_jax.ocp.error_model import StageReference


@dataclasses.dataclass(frozen=True)
class Section:
    """A trim flown for `duration` seconds: speed V [m/s] > 0, yaw_rate r [rad/s]
    (r < 0 turns to port). `start`, if given, is the pose [x, y, ψ] the section must start at
    (checked against the end of the previous section). A reference checks its sections'
    fields (`section_trims`, naming `sections[i].<field>`)."""

    speed: float
    yaw_rate: float
    duration: float
    start: tuple[float, float, float] | None = None


class Reference(NamedTuple):
    """The sampled reference, S = K + N + 1 samples: eta: (S, 3) pose η_c, nu: (S, 3) trim
    velocity, n: (S, 2) trim input, section: (S,) int index, time: (S,) [s], feasible: (S,)
    False where a current-aware quasi-trim needed a reversed propeller and was projected."""

    eta: jax.Array
    nu: jax.Array
    n: jax.Array
    section: jax.Array
    time: jax.Array
    feasible: jax.Array


def paper_sections() -> list[Section]:
    """Spec §8: a 72 m line at 1 m/s, a quarter circle to port at 1.5 m/s and −3 deg/s, a full
    circle to starboard at 1 m/s and +1.6 deg/s."""
    return [
        Section(1.0, 0.0, 72.0, start=(0.0, 0.0, 0.0)),
        Section(1.5, math.radians(-3.0), 90.0 / 3.0),
        Section(1.0, math.radians(1.6), 360.0 / 1.6),
    ]


def _advance(pose: np.ndarray, nu: np.ndarray, r: float, dt: np.ndarray) -> np.ndarray:
    """Pose after flying the trim (ν = [u, v, r]) for times dt: (M,) from `pose`: (M, 3)."""
    psi0 = pose[..., 2]
    psi1 = psi0 + r * dt
    small = abs(r) < 1e-12
    safe_r = 1.0 if small else r
    # ∫ R(ψ) dτ over [0, dt] = (1/r) [[s1 − s0, c1 − c0], [c0 − c1, s1 − s0]]
    a = np.where(small, np.cos(psi0) * dt, (np.sin(psi1) - np.sin(psi0)) / safe_r)
    b = np.where(small, -np.sin(psi0) * dt, (np.cos(psi1) - np.cos(psi0)) / safe_r)
    dx = a * nu[0] + b * nu[1]
    dy = -b * nu[0] + a * nu[1]
    return np.stack([pose[..., 0] + dx, pose[..., 1] + dy, psi1], axis=-1)


def section_trims(vehicle, sections: Sequence[Section]) -> list[Trim]:
    """The trim of each section; raises ValueError naming the field of a malformed section
    (`sections[i].speed`: finite > 0 m/s, `.yaw_rate`: finite, `.duration`: finite > 0 s,
    `.start`: None or 3 finite numbers) or an infeasible one (`sections[i]`)."""
    if len(sections) == 0:
        raise ValueError("sections: the reference needs at least one section, got none")
    trims = []
    for i, sec in enumerate(sections):
        key = f"sections[{i}]"
        require(isinstance(sec, Section), key, "expected a Section", sec)
        ok = is_real(sec.speed) and float(sec.speed) > 0
        require(ok, f"{key}.speed", "must be a finite number > 0 m/s", sec.speed)
        require(is_real(sec.yaw_rate), f"{key}.yaw_rate", "must be a finite number", sec.yaw_rate)
        ok = is_real(sec.duration) and float(sec.duration) > 0
        require(ok, f"{key}.duration", "must be a finite number > 0 s", sec.duration)
        ok = sec.start is None or is_vector(sec.start, 3)
        require(ok, f"{key}.start", "must be None or 3 finite numbers [x, y, ψ]", sec.start)
        try:
            trims.append(trim(vehicle, sec.speed, sec.yaw_rate))
        except InfeasibleTrimError as err:
            raise InfeasibleTrimError(f"{key}: infeasible for this craft: {err}") from None
    return trims


def piecewise_reference(
    vehicle,
    sections: Sequence[Section],
    sample_time: float,
    horizon: int,
    *,
    current=None,
    current_aware: bool = False,
    tol: float = 1e-6,
) -> Reference:
    """Sample the sections at t_k = k T_s for k = 0 … K + N, K = ceil(total / T_s).

    Past the end of the last section its trim continues (preview for the last horizon).
    Raises ValueError for an empty list, a non-positive duration, an infeasible trim, or a
    section whose `start` does not continue the previous one (discontinuous, beyond `tol`).
    """
    ok = is_real(sample_time) and float(sample_time) > 0
    require(ok, "sample_time", "must be a finite number > 0 s", sample_time)
    trims = section_trims(vehicle, sections)
    starts, ends, poses = [], [], []
    t0 = 0.0
    pose = np.asarray(sections[0].start if sections[0].start is not None else (0, 0, 0), float)
    for i, (sec, tr) in enumerate(zip(sections, trims)):
        if sec.start is not None and i > 0 and not np.allclose(sec.start, pose, atol=tol):
            raise ValueError(
                f"sections[{i}].start: the sections are discontinuous: section {i} starts at "
                f"{list(sec.start)} but section {i - 1} ends at {pose.round(6).tolist()}"
            )
        starts.append(t0)
        poses.append(pose)
        t0 += sec.duration
        ends.append(t0)
        pose = _advance(pose, np.asarray(tr.nu), float(tr.yaw_rate), np.asarray(sec.duration))
    steps = int(math.ceil(ends[-1] / sample_time - 1e-9))
    time = np.arange(steps + horizon + 1) * sample_time
    section = np.clip(np.searchsorted(np.asarray(ends), time, side="right"), 0, len(sections) - 1)
    nu = np.stack([np.asarray(trims[s].nu) for s in section])
    n = np.stack([np.asarray(trims[s].n) for s in section])
    eta = np.empty((time.size, 3))
    for s, tr in enumerate(trims):
        mask = section == s
        dt = time[mask] - starts[s]
        eta[mask] = _advance(
            np.broadcast_to(poses[s], (mask.sum(), 3)), np.asarray(tr.nu), float(tr.yaw_rate), dt
        )
    feasible = np.ones(time.size, dtype=bool)
    if current_aware:
        eta, nu, n, feasible = _current_aware_trims(vehicle, section, eta, nu, current)
    return Reference(jnp.asarray(eta), jnp.asarray(nu), jnp.asarray(n), jnp.asarray(section),
                     jnp.asarray(time), jnp.asarray(feasible))  # fmt: skip


def _current_aware_trims(vehicle, section, eta, nu, current):
    if current is None:
        raise ValueError("current: current_aware=True needs the current ν_f")
    vf = np.asarray(current, float)[:2]
    psi = eta[:, 2]
    c, s = np.cos(psi), np.sin(psi)
    ground = np.stack([c * nu[:, 0] - s * nu[:, 1], s * nu[:, 0] + c * nu[:, 1]], axis=1)
    r_ground = nu[:, 2]
    w = ground - vf
    w_dot = r_ground[:, None] * np.stack([-ground[:, 1], ground[:, 0]], axis=1)
    speed = np.hypot(w[:, 0], w[:, 1])
    rate = (w[:, 0] * w_dot[:, 1] - w[:, 1] * w_dot[:, 0]) / speed**2
    new_trims, diag = jax.vmap(lambda V, r: trim_unchecked(vehicle, V, r))(
        jnp.asarray(speed), jnp.asarray(rate)
    )
    # Where the quasi-trim cannot be flown (the catamaran: a reversed propeller), project onto
    # what the craft can do (`project_trim`: the catamaran's thrusts clipped at zero and |n_d|
    # kept inside the saturation's linear range; the Otter's propellers clipped into theirs).
    n_new, feasible = project_trim(vehicle, new_trims, diag, xp=np)
    nu_new = np.asarray(new_trims.nu)
    beta = np.arctan2(nu_new[:, 1], nu_new[:, 0])
    heading = np.unwrap(np.arctan2(w[:, 1], w[:, 0]) - beta)
    heading += 2 * np.pi * np.round((psi[0] - heading[0]) / (2 * np.pi))
    eta = np.concatenate([eta[:, :2], heading[:, None]], axis=1)
    return eta, nu_new, n_new, feasible


def constant_reference(prob, trim: Trim, psi0=0.0) -> StageReference:
    """One trim over the whole horizon: nu: (N + 1, 3), n: (N + 1, 2), psi: (N + 1,), with the
    reference heading ψ_c,i = ψ0 + r_c i T_s."""
    steps = prob.horizon + 1
    nu = jnp.broadcast_to(jnp.asarray(trim.nu), (steps, 3))
    n = jnp.broadcast_to(jnp.asarray(trim.n), (steps, 2))
    psi = psi0 + trim.yaw_rate * prob.sample_time * jnp.arange(steps, dtype=nu.dtype)
    return StageReference(nu=nu, n=n, psi=psi)


def horizon_window(ref: Reference, k, horizon: int, sample_time=None, frozen: bool = False):
    """The StageReference for the horizon starting at sample k: (N + 1) stages.

    Preview (default): samples k … k + N of the reference. frozen=True: the trim of sample k
    over the whole horizon, its heading advancing at that trim's yaw rate (needs sample_time).
    """
    if not frozen:
        take = lambda a: jax.lax.dynamic_slice_in_dim(a, k, horizon + 1)  # noqa: E731
        return StageReference(nu=take(ref.nu), n=take(ref.n), psi=take(ref.eta[:, 2]))
    nu_k, n_k, psi_k = ref.nu[k], ref.n[k], ref.eta[k, 2]
    stages = jnp.arange(horizon + 1, dtype=nu_k.dtype)
    return StageReference(
        nu=jnp.broadcast_to(nu_k, (horizon + 1, 3)),
        n=jnp.broadcast_to(n_k, (horizon + 1, 2)),
        psi=psi_k + nu_k[2] * sample_time * stages,
    )
