"""Paths of lines and arcs (spec §11) against closed forms: the queries, their derivatives in s,
the nearest point and the progress rule, the paper's path against the timed reference, waypoint
paths and their refusals, jit, vmap and no recompilation."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import nmpc_jax as nj

TOL = 1e-12


_points = jax.jit(lambda path, s: jax.vmap(path.point)(s))
_nearest = jax.jit(jax.vmap(nj.nearest_point, in_axes=(None, 0)))


def at(path, s):
    """p(s): (n, 2), χ(s), κ(s): (n,) over the arc lengths s."""
    pts = _points(path, jnp.asarray(s, float))
    return np.asarray(pts.position), np.asarray(pts.course), np.asarray(pts.curvature)


def nearest(path, points):
    """(s, distance): (n,) each, the nearest points to points: (n, 2)."""
    proj = _nearest(path, jnp.asarray(points, float))
    return np.asarray(proj.s), np.asarray(proj.distance)


@pytest.fixture(scope="module")
def paper_path():
    return nj.path_from_sections(nj.paper_sections(), nj.delfimx())


# ---- queries on lines and arcs ------------------------------------------------------------


def test_line_queries_and_straight_extensions():
    start, chi = np.array([1.0, 2.0]), 0.3
    path = nj.line_arc_path([10.0], [0.0], start=start, course=chi)
    s = np.array([-3.0, 0.0, 4.0, 10.0, 12.5])  # both extensions beyond [0, S]
    p, c, k = at(path, s)
    np.testing.assert_allclose(p, start + s[:, None] * [math.cos(chi), math.sin(chi)], atol=TOL)
    np.testing.assert_allclose(c, chi, atol=TOL)
    np.testing.assert_array_equal(k, 0.0)
    assert float(path.length) == 10.0


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_arc_queries_against_the_circle(sign):
    """κ = ±1/R from the origin heading north: the centre is R to starboard (east) for κ > 0,
    to port for κ < 0, p(s) = c + R sign [sin χ, −cos χ], χ = κ s; after a quarter circle the
    craft is at (R, ±R) heading east or west."""
    R = 5.0
    path = nj.line_arc_path([math.pi * R], [sign / R])  # a half circle
    s = np.linspace(0.0, math.pi * R, 7)
    p, c, k = at(path, s)
    centre = np.array([0.0, sign * R])
    chi = sign * s / R
    circle = centre + sign * R * np.stack([np.sin(chi), -np.cos(chi)], axis=1)
    np.testing.assert_allclose(p, circle, atol=TOL)
    np.testing.assert_allclose(c, chi, atol=TOL)
    np.testing.assert_allclose(k, sign / R, atol=TOL)
    np.testing.assert_allclose(path.position(math.pi * R / 2), [R, sign * R], atol=TOL)
    # beyond the end: straight on along the end tangent (course ±π: south), κ = 0
    end = np.array([0.0, 2 * sign * R])
    np.testing.assert_allclose(path.position(math.pi * R + 3.0), end - [3.0, 0.0], atol=TOL)
    assert float(path.curvature(math.pi * R + 3.0)) == 0.0
    assert float(path.course(math.pi * R + 3.0)) == pytest.approx(sign * math.pi, abs=TOL)


def test_a_tiny_curvature_is_the_line_to_rounding():
    line = nj.line_arc_path([10.0], [0.0], course=0.7)
    bent = nj.line_arc_path([10.0], [1e-13], course=0.7)
    s = np.linspace(0.0, 10.0, 5)
    np.testing.assert_allclose(at(bent, s)[0], at(line, s)[0], atol=1e-11)


def test_derivatives_in_s_inside_sections_and_at_joins():
    """dp/ds = tangent, dχ/ds = κ by AD (jacfwd and grad) inside each section; at a join the
    queries are those of the section that starts there, their derivatives the right ones."""
    path = nj.line_arc_path([4.0, 3.0, 5.0], [0.0, 0.25, -0.1], start=(1.0, -1.0), course=0.2,
                            turns=[0.05, -0.1])  # fmt: skip

    @jax.jit
    @jax.vmap
    def derivatives(s):
        return (jax.jacfwd(path.position)(s), path.tangent(s), jax.grad(path.course)(s),
                path.curvature(s), jax.grad(path.curvature)(s),
                jax.jacfwd(jax.jacfwd(path.position))(s), path.frame(s)[:, 1])  # fmt: skip

    dp, tangent, dchi, kappa, dkappa, d2p, normal = derivatives(
        jnp.asarray([1.0, 4.0, 5.5, 7.0, 9.0, 12.0])
    )
    np.testing.assert_allclose(dp, tangent, atol=TOL)
    np.testing.assert_allclose(dchi, kappa, atol=TOL)
    np.testing.assert_array_equal(dkappa, 0.0)
    np.testing.assert_allclose(d2p, kappa[:, None] * normal, atol=1e-12)  # d²p/ds² = κ n
    np.testing.assert_allclose(kappa, [0.0, 0.25, 0.25, -0.1, -0.1, -0.1], atol=0)
    # finite differences agree on an arc
    h = 1e-5
    fd = (path.position(5.5 + h) - path.position(5.5 - h)) / (2 * h)
    np.testing.assert_allclose(fd, path.tangent(5.5), atol=1e-9)


def test_joins_continuous_position_and_course_jumps():
    path = nj.line_arc_path([4.0, 3.0, 5.0], [0.0, 0.25, -0.1], course=0.2, turns=[0.05, -0.1])
    for j, (s_j, turn) in enumerate([(4.0, 0.05), (7.0, -0.1)], start=1):
        eps = 1e-9
        left, right = path.point(s_j - eps), path.point(s_j)
        np.testing.assert_allclose(left.position, right.position, atol=1e-8)
        assert float(right.course - left.course) == pytest.approx(turn, abs=1e-8)
        assert int(right.section) == j and int(left.section) == j - 1
        np.testing.assert_allclose(path.position(s_j), path.points[j], atol=TOL)
    assert int(path.section_index(-1.0)) == 0 and int(path.section_index(99.0)) == 2
    # the end of the arc, closed form: χ_1 = 0.25, χ at its end 0.25 + 0.75
    assert float(path.courses[1]) == pytest.approx(0.25, abs=TOL)
    assert float(path.courses[2]) == pytest.approx(0.25 + 0.75 - 0.1, abs=TOL)


def test_frame_columns_and_the_error_in_the_path_frame():
    path = nj.line_arc_path([10.0], [0.1], course=0.4)
    s = 3.0
    F = np.asarray(path.frame(s))
    np.testing.assert_allclose(F.T @ F, np.eye(2), atol=TOL)
    np.testing.assert_allclose(F[:, 0], path.tangent(s), atol=TOL)
    p = path.position(s) + 0.7 * F[:, 1]  # 0.7 m to starboard
    np.testing.assert_allclose(F.T @ (p - path.position(s)), [0.0, 0.7], atol=TOL)


# ---- nearest point and cross-track error ---------------------------------------------------


def test_nearest_point_on_a_line_inside_and_beyond_the_ends():
    path = nj.line_arc_path([10.0], [0.0])  # from (0, 0) north to (10, 0)
    cases = [([4.0, 3.0], 4.0, 3.0), ([4.0, -2.0], 4.0, 2.0), ([-3.0, 4.0], 0.0, 5.0),
             ([13.0, -4.0], 10.0, 5.0)]  # fmt: skip
    s, e = nearest(path, [c[0] for c in cases])
    np.testing.assert_allclose(s, [c[1] for c in cases], atol=TOL)
    np.testing.assert_allclose(e, [c[2] for c in cases], atol=TOL)
    assert float(jax.jit(nj.cross_track_error)(path, jnp.asarray(cases[0][0]))) == 3.0


def test_nearest_point_on_an_arc():
    """A quarter circle to starboard, R = 4, centre (0, 4), from (0, 0) north to (4, 4) east."""
    R = 4.0
    path = nj.line_arc_path([math.pi * R / 2], [1 / R])
    c = np.array([0.0, 4.0])
    rho, ang = np.array([6.0, 1.5]), np.array([0.3, 1.0])  # outside and inside, swept angle
    pts = c + rho[:, None] * np.stack([np.sin(ang), -np.cos(ang)], axis=1)
    behind, past = np.array([-2.0, -1.0]), np.array([5.0, 7.0])  # beyond the ends
    s, e = nearest(path, np.concatenate([pts, [c, behind, past]]))
    np.testing.assert_allclose(s[:2], R * ang, atol=1e-10)
    np.testing.assert_allclose(e[:2], np.abs(rho - R), atol=1e-10)
    assert e[2] == pytest.approx(R, abs=TOL) and s[2] == 0.0  # the centre: R off, s = 0
    assert s[3] == 0.0 and e[3] == pytest.approx(math.sqrt(5), abs=TOL)
    assert s[4] == pytest.approx(math.pi * R / 2, abs=1e-10)
    assert e[4] == pytest.approx(math.hypot(1.0, 3.0), abs=1e-10)


def test_nearest_point_matches_dense_sampling(paper_path):
    """The closed form against the minimum over 20 001 samples of the path: never above it,
    and below it by no more than the sampling's error."""
    dense = at(paper_path, np.linspace(0.0, float(paper_path.length), 20_001))[0]
    rng = np.random.default_rng(0)
    pts = rng.uniform([-20.0, -100.0], [120.0, 20.0], size=(40, 2))
    s, e = nearest(paper_path, pts)
    d = np.linalg.norm(dense[None, :, :] - pts[:, None, :], axis=-1).min(axis=1)
    assert np.all(e <= d + 1e-12) and np.all(d - e < 1e-4)
    # the nearest point found is at that distance
    np.testing.assert_allclose(np.linalg.norm(at(paper_path, s)[0] - pts, axis=1), e, atol=1e-9)


def test_nearest_point_at_a_corner():
    """Two lines at a right angle (north 5 m, then east 5 m, a turn of +90° at the join):
    outside the corner the nearest point is the corner itself."""
    path = nj.line_arc_path([5.0, 5.0], [0.0, 0.0], turns=[math.pi / 2])
    np.testing.assert_allclose(path.position(7.0), [5.0, 2.0], atol=TOL)
    s, e = nearest(path, [[7.0, -1.0], [4.0, 1.0]])  # outside; inside, 1 m from both legs
    np.testing.assert_allclose(s, [5.0, 4.0], atol=TOL)
    np.testing.assert_allclose(e, [math.sqrt(5.0), 1.0], atol=TOL)


def test_nearest_point_within_a_window():
    """A full circle: the start point is at s = 0 and s = S; a window picks one."""
    R = 10.0
    path = nj.line_arc_path([2 * math.pi * R], [1 / R])
    S = float(path.length)
    p0 = jnp.asarray([0.0, -1.0])  # 1 m to port of the start, on its radius
    assert float(nj.nearest_point(path, p0).s) == 0.0
    assert float(nj.nearest_point(path, p0, S - 10.0, S + 5.0).s) == pytest.approx(S, abs=1e-9)
    # a window that excludes the nearest point: its nearer end
    proj = nj.nearest_point(path, p0, 20.0, 30.0)
    assert float(proj.s) == pytest.approx(20.0, abs=TOL)
    np.testing.assert_allclose(proj.distance, np.linalg.norm(path.position(20.0) - p0), atol=TOL)


# ---- the progress rule ---------------------------------------------------------------------


@pytest.mark.parametrize("curvature", [0.0, -1 / 30.0])
def test_progress_at_constant_speed(curvature):
    """A craft at V = 1.5 m/s along a line or an arc, 0.8 m to starboard: s*(t) = V t."""
    V, Ts = 1.5, 0.2
    path = nj.line_arc_path([80.0], [curvature], start=(3.0, 1.0), course=0.5)
    s = V * Ts * np.arange(250)
    s = s[s <= 80.0]
    pts = jax.vmap(lambda si: path.position(si) + 0.8 * path.frame(si)[:, 1])(jnp.asarray(s))
    np.testing.assert_allclose(nj.progress(path, pts), s, atol=1e-9)


def test_progress_moves_within_its_window(paper_path):
    """A craft that jumps back 30 m per sample loses at most 5 m per step; one that jumps ahead
    gains at most 20 m; a non-finite position leaves s* where it was."""
    back = jax.vmap(paper_path.position)(jnp.asarray([200.0, 170.0, 140.0, 110.0]))
    s = np.asarray(nj.progress(paper_path, back))
    assert s[0] <= 20.0  # the first window is the first 20 m
    ahead = jax.vmap(paper_path.position)(jnp.asarray([0.0, 50.0, 100.0, 150.0]))
    s = np.asarray(nj.progress(paper_path, ahead))
    np.testing.assert_allclose(s, [0.0, 20.0, 40.0, 60.0], atol=1e-9)
    start = jax.vmap(paper_path.position)(jnp.asarray([60.0, 62.0, 61.0, 55.0, 45.0, 90.0]))
    s = np.asarray(nj.progress(paper_path, jnp.concatenate([ahead, start])))
    steps = np.diff(s)
    assert np.all(steps >= -5.0 - 1e-9) and np.all(steps <= 20.0 + 1e-9)
    np.testing.assert_allclose(s[4:], [60.0, 62.0, 61.0, 56.0, 51.0, 71.0], atol=1e-9)
    s_prev = jnp.asarray(30.0)
    p = jnp.asarray([jnp.nan, 1.0])
    assert float(nj.progress_step(paper_path, s_prev, p)) == 30.0


def test_progress_starts_in_the_first_20_m():
    """On a closed circle the start point is also the end (s = S): s*(0) = 0, and a craft that
    starts 30 m along the path is placed at the end of the first window."""
    R = 20.0
    path = nj.line_arc_path([2 * math.pi * R], [1 / R])
    assert float(nj.progress(path, path.position(0.0)[None])[0]) == 0.0
    s0 = float(nj.progress(path, path.position(30.0)[None])[0])
    assert s0 == pytest.approx(20.0, abs=TOL)


# ---- the paper's path ----------------------------------------------------------------------


def test_paper_path_geometry(paper_path):
    np.testing.assert_allclose(paper_path.lengths, [72.0, 45.0, 225.0], atol=1e-12)
    assert float(paper_path.length) == pytest.approx(342.0, abs=1e-12)
    radius = 1 / np.abs(np.asarray(paper_path.curvatures[1:]))
    np.testing.assert_allclose(radius, [1.5 / math.radians(3.0), 1 / math.radians(1.6)],
                               rtol=1e-14)  # fmt: skip
    np.testing.assert_allclose(radius, [28.648, 35.810], atol=5e-4)
    chi, kappa, ell = (np.asarray(a) for a in (paper_path.courses, paper_path.curvatures,
                                               paper_path.lengths))  # fmt: skip
    assert kappa[0] == 0.0 and kappa[1] < 0 < kappa[2]  # a line, to port, to starboard
    turns = np.degrees(chi[1:] - (chi[:-1] + kappa[:-1] * ell[:-1]))
    np.testing.assert_allclose(turns, [1.398, -2.161], atol=5e-4)
    np.testing.assert_allclose(paper_path.speeds, [1.0, 1.5, 1.0], atol=0)
    assert float(paper_path.scheduled_time(paper_path.length)) == pytest.approx(327.0, abs=1e-12)
    assert float(paper_path.speed(100.0)) == 1.5 and float(paper_path.speed(300.0)) == 1.0


def test_paper_path_is_the_trace_of_the_timed_reference(paper_path):
    """p(s(t_k)) = η_c(t_k)[:2] and χ(s(t_k)) = ψ_c(t_k) + β, s(t) the arc length a craft on
    schedule has flown at t (the speed assignment inverted)."""
    vehicle = nj.delfimx()
    ref = nj.piecewise_reference(vehicle, nj.paper_sections(), 0.2, 0)
    t = np.asarray(ref.time)
    starts, speeds = np.array([0.0, 72.0, 102.0]), np.array([1.0, 1.5, 1.0])
    j = np.asarray(ref.section)
    s = np.asarray(paper_path.offsets)[j] + speeds[j] * (t - starts[j])
    np.testing.assert_allclose(jax.vmap(paper_path.scheduled_time)(jnp.asarray(s)), t, atol=1e-9)
    p, chi, _ = at(paper_path, s)
    np.testing.assert_allclose(p, np.asarray(ref.eta)[:, :2], atol=1e-9)
    trims = nj.section_trims(vehicle, nj.paper_sections())
    beta = np.array([math.atan2(float(tr.nu[1]), float(tr.nu[0])) for tr in trims])[j]
    inner = s < 342.0 - 1e-9  # at s = S the course is the end's, as the reference's
    np.testing.assert_allclose(chi[inner], np.asarray(ref.eta)[inner, 2] + beta[inner], atol=1e-9)


def test_path_from_sections_refuses_a_discontinuous_start():
    sections = nj.paper_sections()
    sections[1] = nj.Section(1.5, math.radians(-3.0), 30.0, start=(70.0, 0.0, 0.0))
    with pytest.raises(ValueError, match=r"sections\[1\]\.start"):
        nj.path_from_sections(sections, nj.delfimx())
    sections[1] = nj.Section(1.5, math.radians(-3.0), 30.0, start=(72.0, 0.0, 0.0))
    nj.path_from_sections(sections, nj.delfimx())  # a matching start is fine


# ---- waypoint paths ------------------------------------------------------------------------


def test_waypoint_path_right_angle():
    """North 10 m, then east 10 m, R = 2: the fillet starts 2 tan 45° = 2 m before the corner;
    its centre is (8, 2), its midpoint (8 + √2, 2 − √2)."""
    path = nj.waypoint_path([(0.0, 0.0), (10.0, 0.0), (10.0, 10.0)], 2.0, speed=1.2)
    np.testing.assert_allclose(path.lengths, [8.0, math.pi, 8.0], atol=TOL)
    np.testing.assert_allclose(path.curvatures, [0.0, 0.5, 0.0], atol=0)
    assert float(path.length) == pytest.approx(16.0 + math.pi, abs=TOL)
    np.testing.assert_allclose(path.position(8.0 + math.pi / 2),
                               [8.0 + math.sqrt(2), 2.0 - math.sqrt(2)], atol=TOL)  # fmt: skip
    np.testing.assert_allclose(path.position(path.length), [10.0, 10.0], atol=TOL)
    assert float(path.course(path.length)) == pytest.approx(math.pi / 2, abs=TOL)
    assert float(path.speed(3.0)) == 1.2
    proj = nj.nearest_point(path, jnp.asarray([10.0, 0.0]))  # the corner: 2√2 − 2 off
    assert float(proj.distance) == pytest.approx(2 * math.sqrt(2) - 2, abs=TOL)


def test_waypoint_path_zig_zag():
    pts = np.array([(0.0, 0.0), (10.0, 5.0), (20.0, 0.0), (30.0, 5.0)])
    R = 3.0
    path = nj.waypoint_path(pts, R)
    assert path.speeds is None
    legs = np.diff(pts, axis=0)
    chi = np.arctan2(legs[:, 1], legs[:, 0])
    turn = np.diff(chi)
    np.testing.assert_allclose(path.curvatures[1::2], np.sign(turn) / R, atol=0)
    tangent = R * np.tan(np.abs(turn) / 2)
    L = np.linalg.norm(legs, axis=1)
    S = L.sum() - 2 * tangent.sum() + R * np.abs(turn).sum()
    assert float(path.length) == pytest.approx(S, abs=1e-12)
    np.testing.assert_allclose(path.position(path.length), pts[-1], atol=1e-12)
    # tangent continuous: each section starts at the previous one's end course
    ends = np.asarray(path.courses + path.curvatures * path.lengths)[:-1]
    np.testing.assert_allclose(path.courses[1:], ends, atol=1e-12)
    # the fillets stay R tan(Δχ/2) off the legs' corners, on the inside
    for i in (1, 2):
        d = float(nj.cross_track_error(path, jnp.asarray(pts[i])))
        assert d == pytest.approx(R / math.cos(turn[i - 1] / 2) - R, abs=1e-12)


@pytest.mark.parametrize(
    "points, radius, key",
    [
        ([(0.0, 0.0)], 1.0, r"^points: a waypoint path needs at least 2 points"),
        ([(0.0, 0.0), (1.0, math.nan)], 1.0, r"^points\[1\]: must be finite"),
        ([(0.0, 0.0), (5.0, 0.0), (5.0, 0.0), (9.0, 3.0)], 1.0, r"^points\[2\]: must differ"),
        ([(0.0, 0.0), (5.0, 0.0)], 0.0, r"^turn_radius: must be a finite number > 0"),
        ([(0.0, 0.0), (5.0, 0.0)], -2.0, r"^turn_radius"),
        ([(0.0, 0.0), (5.0, 0.0), (2.0, 0.0)], 1.0, r"^points\[1\]: the path reverses"),
        ([(0.0, 0.0), (1.0, 0.0), (1.0, 10.0)], 2.0, r"^points\[1\]: the fillet of radius 2 m"),
        ([(0.0, 0.0), (10.0, 0.0), (10.0, 3.0), (20.0, 3.0)], 2.0,
         r"^points\[1\]: the fillet .* held by the fillet at points\[2\]"),
        ([(0.0, 0.0), (10.0, 0.0), (10.0, 1.0), (20.0, 1.0)], 0.5, None),  # fits: 0.5 + 0.5
    ],
)  # fmt: skip
def test_waypoint_path_refusals(points, radius, key):
    if key is None:
        nj.waypoint_path(points, radius)
        return
    with pytest.raises(ValueError, match=key):
        nj.waypoint_path(points, radius)


def test_line_arc_path_refusals():
    with pytest.raises(ValueError, match=r"^lengths\[1\]: must be a finite number > 0"):
        nj.line_arc_path([1.0, 0.0], [0.0, 0.0])
    with pytest.raises(ValueError, match=r"^curvatures: one per section"):
        nj.line_arc_path([1.0, 2.0], [0.0])
    with pytest.raises(ValueError, match=r"^turns: one finite course jump per join"):
        nj.line_arc_path([1.0, 2.0], [0.0, 0.0], turns=[0.1, 0.2])
    with pytest.raises(ValueError, match=r"^speeds"):
        nj.line_arc_path([1.0], [0.0], speeds=[0.0])
    with pytest.raises(ValueError, match=r"^path\.speeds: this path has no speed assignment"):
        nj.line_arc_path([1.0], [0.0]).speed(0.5)


# ---- jit, vmap, no recompilation -----------------------------------------------------------


def test_jit_vmap_and_no_recompile(paper_path):
    query = jax.jit(lambda path, s: jax.vmap(path.point)(s))
    s = jnp.linspace(-5.0, 350.0, 101)
    got = query(paper_path, s)
    np.testing.assert_allclose(got.position, at(paper_path, s)[0], atol=0)
    other = nj.line_arc_path([10.0, 20.0, 30.0], [0.1, 0.0, -0.05], turns=[0.2, 0.0],
                             speeds=[1.0, 1.0, 1.0])  # fmt: skip
    size = query._cache_size()
    query(other, s + 1.0)  # new path values, same section count: no recompile
    assert query._cache_size() == size
    near = jax.jit(nj.nearest_point)
    near(paper_path, jnp.asarray([10.0, 3.0]))
    size = near._cache_size()
    near(other, jnp.asarray([1.0, 2.0]))
    assert near._cache_size() == size


def test_vmap_over_a_batch_of_paths(paper_path):
    other = nj.line_arc_path([10.0, 20.0, 30.0], [0.1, 0.0, -0.05], turns=[0.2, 0.0],
                             speeds=[1.0, 1.0, 1.0])  # fmt: skip
    both = jax.tree_util.tree_map(lambda a, b: jnp.stack([a, b]), paper_path, other)
    s = jnp.asarray([50.0, 25.0])
    p = jax.vmap(lambda path, si: path.position(si))(both, s)
    np.testing.assert_allclose(p[0], paper_path.position(50.0), atol=0)
    np.testing.assert_allclose(p[1], other.position(25.0), atol=0)
    q = jnp.asarray([[80.0, -3.0], [5.0, 5.0]])
    proj = jax.vmap(nj.nearest_point)(both, q)
    for b, path in enumerate((paper_path, other)):
        one = nj.nearest_point(path, q[b])
        assert float(proj.s[b]) == float(one.s) and float(proj.distance[b]) == float(one.distance)
