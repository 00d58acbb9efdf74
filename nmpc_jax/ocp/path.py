"""Paths of lines and circular arcs, parameterised by arc length (spec §11).

A `Path` is M sections chained end to end, s ∈ [0, S], S = Σ ℓ_j. Section j starts at arc
length s_j = Σ_{i<j} ℓ_i, at the point p_j with the course χ_j (NED: x north, y east, χ
measured like ψ), and has the length ℓ_j > 0 and the signed curvature κ_j (0 for a line, ±1/R
for an arc, κ > 0 to starboard: the course grows along s). With σ = s − s_j ∈ [0, ℓ_j]:

    χ(s) = χ_j + κ_j σ,
    p(s) = p_j + σ sinc(κ_j σ / 2) [cos(χ_j + κ_j σ/2), sin(χ_j + κ_j σ/2)]   (the chord),

one closed form for lines and arcs (sinc(x) = sin x / x, sinc(0) = 1), so that dp/ds =
[cos χ, sin χ] and dχ/ds = κ hold exactly and JAX differentiates p, χ in s (and in the
path's numbers) smoothly inside a section. Each section starts where the previous one ends;
its start course may differ from the previous end course by a turn (a join where the tangent
jumps, as the paper's path does by the change of sideslip). Courses are unwrapped (a full
circle to starboard ends at χ_j + 2π).

At a join s = s_j the queries give the section that starts there (right-continuous): p is
continuous everywhere, χ jumps by the turn and κ jumps to the new section's, so under
`jax.grad` the derivatives at s_j are the right derivatives; the section index is piecewise
constant (an integer, no derivative). Beyond the ends the end tangents are extended straight:
for s < 0 the line through p(0) at χ_0, for s > S the line through p(S) at the end course
(κ = 0 there), so a horizon that looks past the end still sees a smooth path.

`nearest_point` projects a point onto the path as a set (closed form per section: onto a
segment, onto an arc through its centre; then the minimum), optionally within a window of s;
`progress_step` and `progress` are the progress rule of spec §11 (online and over a record).
Every query is jitted (a new path with the same section count does not recompile) and
vmappable over s, over points and over a batch of paths with the same section count (stacked
leaves). The builders (`line_arc_path`, `path_from_sections`,
`waypoint_path`) take concrete numbers (NumPy) and check them.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from nmpc_jax._util.checks import is_number, require
from nmpc_jax._util.pytree import frozen_pytree
from nmpc_jax.ocp.reference import Section, piecewise_reference, section_trims

# The progress rule of spec §11: the window [s* − BEHIND, s* + AHEAD] about the previous s*.
PROGRESS_BEHIND = 5.0  # [m]
PROGRESS_AHEAD = 20.0  # [m]; also the first window [0, AHEAD] (from s* = 0)


class PathPoint(NamedTuple):
    """The path at one s: position (2,) [m], course χ [rad], curvature κ [1/m], section index
    (int; the last for s ≥ S, the first for s < 0)."""

    position: jax.Array
    course: jax.Array
    curvature: jax.Array
    section: jax.Array


class Projection(NamedTuple):
    """The nearest path point to a point: its arc length s [m] and the distance [m]."""

    s: jax.Array
    distance: jax.Array


def _chord(course, curvature, sigma, xp):
    """p(σ) − p_j: (..., 2) for section start course χ_j, curvature κ_j (module docstring)."""
    half = 0.5 * curvature * sigma
    chord = sigma * xp.sinc(half / math.pi)  # xp.sinc(x) = sin(πx)/(πx)
    mid = course + half
    return xp.stack([chord * xp.cos(mid), chord * xp.sin(mid)], axis=-1)


@frozen_pytree
@dataclasses.dataclass(frozen=True)
class Path:
    """M sections of lines and arcs (module docstring). Build one with `line_arc_path`,
    `path_from_sections` or `waypoint_path` (they check the numbers); every field is a leaf.

    points: (M, 2) start point p_j [m]; courses: (M,) start course χ_j [rad]; lengths: (M,)
    ℓ_j > 0 [m]; curvatures: (M,) κ_j [1/m]; offsets: (M,) start arc length s_j [m];
    speeds: (M,) the speed assignment V_j > 0 [m/s] of each section, or None (part of the
    pytree's structure: paths with and without speeds compile separately).
    """

    points: jax.Array
    courses: jax.Array
    lengths: jax.Array
    curvatures: jax.Array
    offsets: jax.Array
    speeds: jax.Array | None = None

    @property
    def length(self) -> jax.Array:
        """S = s_{M−1} + ℓ_{M−1} [m]."""
        return self.offsets[-1] + self.lengths[-1]

    def section_index(self, s) -> jax.Array:
        """j with s_j ≤ s < s_{j+1} (0 for s < 0, M − 1 for s ≥ s_{M−1}): int."""
        return jnp.sum(jnp.asarray(s, self.offsets.dtype) >= self.offsets[1:])

    @jax.jit
    def point(self, s) -> PathPoint:
        """p(s), χ(s), κ(s) and the section index at one s (scalar)."""
        s = jnp.asarray(s, self.offsets.dtype)
        j = self.section_index(s)
        sigma = s - self.offsets[j]
        length = self.lengths[j]
        inside = jnp.where(sigma < 0.0, 0.0, jnp.where(sigma > length, length, sigma))
        extra = sigma - inside  # ≠ 0 only on the straight extensions beyond the ends
        kappa = self.curvatures[j]
        course = self.courses[j] + kappa * inside
        tangent = jnp.stack([jnp.cos(course), jnp.sin(course)])
        position = self.points[j] + _chord(self.courses[j], kappa, inside, jnp) + extra * tangent
        return PathPoint(position, course, jnp.where(extra == 0.0, kappa, 0.0), j)

    def position(self, s) -> jax.Array:
        """p(s): (2,) [m]."""
        return self.point(s).position

    def course(self, s) -> jax.Array:
        """χ(s) [rad], the tangent's course (unwrapped)."""
        return self.point(s).course

    def curvature(self, s) -> jax.Array:
        """κ(s) = dχ/ds [1/m] (0 beyond the ends)."""
        return self.point(s).curvature

    def tangent(self, s) -> jax.Array:
        """The unit tangent dp/ds = [cos χ, sin χ]: (2,)."""
        chi = self.course(s)
        return jnp.stack([jnp.cos(chi), jnp.sin(chi)])

    def frame(self, s) -> jax.Array:
        """R(χ(s)): (2, 2), columns the tangent and the normal to starboard [−sin χ, cos χ].
        The error of a point p in the path frame at s is R(χ(s))ᵀ (p − p(s)) = [along-track,
        cross-track (> 0 to starboard of the path)]."""
        chi = self.course(s)
        c, sn = jnp.cos(chi), jnp.sin(chi)
        return jnp.stack([jnp.stack([c, -sn]), jnp.stack([sn, c])])

    def speed(self, s) -> jax.Array:
        """The speed assignment V(s) [m/s]: the speed of the section at s."""
        require(self.speeds is not None, "path.speeds", "this path has no speed assignment",
                None)  # fmt: skip
        return self.speeds[self.section_index(s)]

    def scheduled_time(self, s) -> jax.Array:
        """t(s) = Σ_{i<j} ℓ_i / V_i + (s − s_j) / V_j [s]: when a craft flying the speed
        assignment from s = 0 reaches s (straight on at the end speeds beyond the ends)."""
        require(self.speeds is not None, "path.speeds", "this path has no speed assignment",
                None)  # fmt: skip
        s = jnp.asarray(s, self.offsets.dtype)
        j = self.section_index(s)
        section_times = self.lengths / self.speeds
        start_times = jnp.cumsum(section_times) - section_times
        return start_times[j] + (s - self.offsets[j]) / self.speeds[j]


def _nearest_in_section(point, course, length, curvature, p, lower, upper):
    """(σ, distance) of the point of section j nearest to p among σ ∈ [lower, upper] ⊆ [0, ℓ_j].

    Line: σ = clip(tᵀ(p − p_j)). Arc: the centre c = p_j + n_j / κ; the angle swept from the
    start radius to p − c, in the direction of travel, gives σ_u ∈ [0, 2πR); the candidate is
    the first σ_u + 2πR k ≥ lower, kept if ≤ upper; the nearest of it and the window's ends
    (ties: the smallest σ; a point at the centre is at R from every point of the arc)."""
    t0 = jnp.stack([jnp.cos(course), jnp.sin(course)])
    n0 = jnp.stack([-t0[1], t0[0]])
    is_arc = curvature != 0.0
    k = jnp.where(is_arc, curvature, 1.0)
    radial0 = -n0 / k  # p_j − c
    radial = jnp.where(is_arc, p - (point - radial0), radial0)  # p − c (a line: any ≠ 0)
    cross = radial0[0] * radial[1] - radial0[1] * radial[0]
    swept = jnp.mod(jnp.sign(k) * jnp.arctan2(cross, radial0 @ radial), 2 * math.pi)
    circumference = 2 * math.pi / jnp.abs(k)
    on_arc = swept / jnp.abs(k)
    on_arc = on_arc + circumference * jnp.ceil((lower - on_arc) / circumference)
    on_arc = jnp.where(on_arc <= upper, on_arc, lower)
    interior = jnp.where(is_arc, on_arc, jnp.clip(t0 @ (p - point), lower, upper))
    sigma = jnp.stack([lower, interior, upper])
    offsets = point + _chord(course, curvature, sigma, jnp)  # (3, 2)
    dist = jnp.linalg.norm(offsets - p, axis=-1)
    best = jnp.argmin(dist)
    return sigma[best], dist[best]


@jax.jit
def nearest_point(path: Path, p, lower=None, upper=None) -> Projection:
    """The nearest point of the path (as the set s ∈ [0, S]) to p: (2,), within the window
    s ∈ [lower, upper] ∩ [0, S] if given: s = argmin ‖p − p_path(s)‖, distance = the minimum
    (ties: the smallest s). lower ≤ upper; scalars (traced values allowed).

    In p, s is piecewise smooth and the distance has the gradient (p − p_path(s))ᵀ / distance,
    undefined on the path itself and at an arc's centre; a horizon problem that needs a smooth
    error should take it in the path frame at its own s (`Path.frame`)."""
    S = path.length
    lo = 0.0 if lower is None else jnp.clip(lower, 0.0, S)
    hi = S if upper is None else jnp.clip(upper, 0.0, S)
    p = jnp.asarray(p, path.points.dtype)
    ends = path.offsets + path.lengths
    a = jnp.clip(lo - path.offsets, 0.0, path.lengths)
    b = jnp.clip(hi - path.offsets, 0.0, path.lengths)
    sigma, dist = jax.vmap(_nearest_in_section, in_axes=(0, 0, 0, 0, None, 0, 0))(
        path.points, path.courses, path.lengths, path.curvatures, p, a, b
    )
    dist = jnp.where((path.offsets <= hi) & (ends >= lo), dist, jnp.inf)
    j = jnp.argmin(dist)
    return Projection(path.offsets[j] + sigma[j], dist[j])


@jax.jit
def cross_track_error(path: Path, p) -> jax.Array:
    """e = min_s ‖p − p_path(s)‖ over s ∈ [0, S] [m], p: (2,) (spec §11)."""
    return nearest_point(path, p).distance


@jax.jit
def progress_step(path: Path, s_prev, p, behind=PROGRESS_BEHIND, ahead=PROGRESS_AHEAD):
    """One step of the progress rule (spec §11): the arc length of the nearest point to p: (2,)
    within [s_prev − behind, s_prev + ahead] ∩ [0, S]. From s_prev = 0 the window is the first
    `ahead` metres, the rule's start. A non-finite p leaves s where it was."""
    s = nearest_point(path, p, s_prev - behind, s_prev + ahead).s
    return jnp.where(jnp.all(jnp.isfinite(p)), s, s_prev)


@jax.jit
def progress(path: Path, positions, behind=PROGRESS_BEHIND, ahead=PROGRESS_AHEAD):
    """s*: (K + 1,) [m] over a record of positions: (K + 1, 2), s*(0) the nearest point of the
    first `ahead` metres and s*(t_k) = progress_step(s*(t_{k−1}), p_k) (one `lax.scan`)."""
    positions = jnp.asarray(positions, path.points.dtype)

    def step(s_prev, p):
        s = progress_step(path, s_prev, p, behind, ahead)
        return s, s

    return jax.lax.scan(step, jnp.zeros((), positions.dtype), positions)[1]


def line_arc_path(
    lengths, curvatures, *, start=(0.0, 0.0), course=0.0, turns=None, speeds=None
) -> Path:
    """The path of M sections of `lengths` ℓ_j > 0 [m] and `curvatures` κ_j [1/m] (0: a line;
    κ > 0 turns to starboard) from `start` (2,) [m] at the course `course` [rad]; `turns`:
    (M − 1,) the course jump at each join [rad] (default 0: a path with a continuous tangent);
    `speeds`: (M,) an optional speed assignment [m/s]. Each start point is the closed-form end
    of the previous section."""
    lengths = np.asarray(lengths, float).reshape(-1)
    curvatures = np.asarray(curvatures, float).reshape(-1)
    M = lengths.size
    require(M >= 1, "lengths", "a path needs at least one section", lengths.tolist())
    require(curvatures.size == M, "curvatures", f"one per section ({M})", curvatures.tolist())
    for j in range(M):
        require(math.isfinite(lengths[j]) and lengths[j] > 0, f"lengths[{j}]",
                "must be a finite number > 0 m", float(lengths[j]))  # fmt: skip
        require(math.isfinite(curvatures[j]), f"curvatures[{j}]", "must be finite",
                float(curvatures[j]))  # fmt: skip
    turns = np.zeros(M - 1) if turns is None else np.asarray(turns, float).reshape(-1)
    require(turns.size == M - 1 and np.all(np.isfinite(turns)), "turns",
            f"one finite course jump per join ({M - 1})", turns.tolist())  # fmt: skip
    start = np.asarray(start, float)
    require(start.shape == (2,) and np.all(np.isfinite(start)), "start",
            "must be a finite point (2,)", start.tolist())  # fmt: skip
    require(is_number(course), "course", "must be a finite number [rad]", course)
    points, courses = [start], [float(course)]
    for j in range(M - 1):
        points.append(points[j] + _chord(courses[j], curvatures[j], lengths[j], np))
        courses.append(courses[j] + curvatures[j] * lengths[j] + turns[j])
    if speeds is not None:
        speeds = np.asarray(speeds, float).reshape(-1)
        require(speeds.size == M and np.all(np.isfinite(speeds)) and np.all(speeds > 0),
                "speeds", f"one finite speed > 0 m/s per section ({M})",
                speeds.tolist())  # fmt: skip
        speeds = jnp.asarray(speeds)
    offsets = np.concatenate([[0.0], np.cumsum(lengths)[:-1]])
    return Path(jnp.asarray(np.stack(points)), jnp.asarray(courses), jnp.asarray(lengths),
                jnp.asarray(curvatures), jnp.asarray(offsets), speeds)  # fmt: skip


def path_from_sections(sections: Sequence[Section], vehicle) -> Path:
    """The path traced by `piecewise_reference(vehicle, sections, …)` without current (spec §11).

    Section j (speed V_j, yaw rate r_j, duration T_j) is a line (r_j = 0) or an arc of radius
    V_j/|r_j| turning with the sign of r_j (κ_j = r_j / V_j), of length V_j T_j, from the start
    pose of `sections[0].start` (default the origin, heading 0). The course is ψ_c + β_j with
    β_j = atan2(v_c, u_c) the sideslip of the section's trim, so the tangent turns by
    β_{j+1} − β_j at each join while the heading ψ_c is continuous. The speed assignment is
    V_j (a craft on schedule flies the path in Σ T_j, the timed reference's duration).

    The vehicle is only needed for the sideslips β_j (and to refuse an infeasible trim, as
    `section_trims` does); a later section's `start` is checked as `piecewise_reference`
    checks it.
    """
    trims = section_trims(vehicle, sections)
    if any(sec.start is not None for sec in sections[1:]):
        piecewise_reference(vehicle, sections, sum(sec.duration for sec in sections), 0)
    beta = [math.atan2(float(tr.nu[1]), float(tr.nu[0])) for tr in trims]
    pose = sections[0].start if sections[0].start is not None else (0.0, 0.0, 0.0)
    return line_arc_path(
        [sec.speed * sec.duration for sec in sections],
        [sec.yaw_rate / sec.speed for sec in sections],
        start=pose[:2],
        course=float(pose[2]) + beta[0],
        turns=np.diff(beta),
        speeds=[sec.speed for sec in sections],
    )


def waypoint_path(points, turn_radius: float, speed: float | None = None) -> Path:
    """Straight legs p_0 … p_M joined at every interior waypoint p_i by the arc of radius
    R = turn_radius tangent to both legs (a fillet): with Δχ_i ∈ (−π, π) the turn between the
    legs' courses, the arc starts R tan(|Δχ_i|/2) before p_i on the incoming leg and ends as
    far after it on the outgoing one, κ = sign(Δχ_i)/R. `points`: (M + 1, 2) [m]; `speed`: an
    optional speed assignment [m/s] for the whole path.

    Raises ValueError naming the waypoint (`points[i]: …`) for a non-finite point, a leg of zero
    length, a reversal (Δχ = ±180°), or a fillet that does not fit: the tangent distances of
    the fillets at both ends of a leg must fit in it; and for fewer than 2 points or R ≤ 0.
    """
    pts = np.asarray(points, float)
    require(pts.ndim == 2 and pts.shape[1] == 2, "points", "must be an array (M + 1, 2)",
            pts.shape)  # fmt: skip
    require(pts.shape[0] >= 2, "points", "a waypoint path needs at least 2 points", pts.tolist())
    require(is_number(turn_radius) and turn_radius > 0, "turn_radius",
            "must be a finite number > 0 m", turn_radius)  # fmt: skip
    for i, p in enumerate(pts):
        require(bool(np.all(np.isfinite(p))), f"points[{i}]", "must be finite", p.tolist())
    legs = np.diff(pts, axis=0)
    leg_length = np.hypot(legs[:, 0], legs[:, 1])
    for i, ell in enumerate(leg_length):
        require(ell > 0, f"points[{i + 1}]", f"must differ from points[{i}] (a leg of zero "
                "length)", pts[i + 1].tolist())  # fmt: skip
    chi = np.arctan2(legs[:, 1], legs[:, 0])
    turn = np.mod(np.diff(chi) + math.pi, 2 * math.pi) - math.pi  # [−π, π)
    for i, dchi in enumerate(turn, start=1):
        require(abs(dchi) < math.pi - 1e-9, f"points[{i}]", "the path reverses here (a turn "
                "of 180°), which no fillet joins", pts[i].tolist())  # fmt: skip
    R = float(turn_radius)
    tangent = np.concatenate([[0.0], R * np.tan(np.abs(turn) / 2), [0.0]])  # (M + 1,)
    for leg, ell in enumerate(leg_length):  # name the waypoint of the larger fillet
        i, other = (leg, leg + 1) if tangent[leg] >= tangent[leg + 1] else (leg + 1, leg)
        if tangent[i] + tangent[other] > ell * (1 + 1e-12):
            held = f", {tangent[other]:.6g} m of it held by the fillet at points[{other}]"
            raise ValueError(
                f"points[{i}]: the fillet of radius {R:g} m (a turn of "
                f"{math.degrees(turn[i - 1]):.6g}°) must fit the legs; it needs "
                f"{tangent[i]:.6g} m of the leg points[{leg}]→points[{leg + 1}], which is "
                f"{ell:.6g} m long{held if tangent[other] > 0 else ''}, got {pts[i].tolist()}"
            )
    lengths, curvatures = [], []
    for i, ell in enumerate(leg_length):
        line = ell - tangent[i] - tangent[i + 1]
        if line > 1e-12 * ell:
            lengths.append(line)
            curvatures.append(0.0)
        if i + 1 < len(leg_length) and abs(turn[i]) > 1e-12:
            lengths.append(R * abs(turn[i]))
            curvatures.append(math.copysign(1.0 / R, turn[i]))
    speeds = None if speed is None else np.full(len(lengths), speed, float)
    return line_arc_path(lengths, curvatures, start=pts[0], course=float(chi[0]), speeds=speeds)
