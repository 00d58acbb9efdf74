"""The sampled reference: paper sections, closed-form pieces, errors, current-aware trims and
the horizon window (float64, strict dtype promotion via conftest)."""

import math

import jax.numpy as jnp
import numpy as np
import pytest

import nmpc_jax as nj

TS = 0.2
N = 8
K = math.ceil(327.0 / TS)  # 72 s + 30 s + 225 s
LINE_END = 360  # t = 72 s, the first sample of the quarter circle
QUARTER_END = 510  # t = 102 s, the first sample of the full circle
PAPER_CURRENT = (-0.1, 0.2, 0.0)


@pytest.fixture(scope="module")
def vehicle():
    return nj.delfimx()


@pytest.fixture(scope="module")
def ref(vehicle):
    return nj.piecewise_reference(vehicle, nj.paper_sections(), TS, N)


@pytest.fixture(scope="module")
def trims(vehicle):
    return nj.section_trims(vehicle, nj.paper_sections())


def rot2(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s], [s, c]])


def test_shapes_and_time_grid(ref):
    S = K + N + 1
    assert ref.eta.shape == (S, 3) and ref.nu.shape == (S, 3) and ref.n.shape == (S, 2)
    assert ref.section.shape == (S,) and ref.time.shape == (S,) and ref.feasible.shape == (S,)
    np.testing.assert_allclose(ref.time, TS * np.arange(S), rtol=0, atol=1e-12)
    assert ref.feasible.dtype == jnp.bool_ and bool(jnp.all(ref.feasible))
    sec = np.asarray(ref.section)
    assert sec[0] == 0 and sec[LINE_END - 1] == 0 and sec[LINE_END] == 1
    assert sec[QUARTER_END - 1] == 1 and sec[QUARTER_END] == 2 and sec[-1] == 2  # preview
    assert np.all(np.diff(sec) >= 0)


def test_paper_landmarks(ref):
    eta = np.asarray(ref.eta)
    np.testing.assert_allclose(eta[LINE_END], [72.0, 0.0, 0.0], rtol=0, atol=1e-9)
    # The quarter circle turns to port at −3 deg/s for 30 s: it ends heading −π/2.
    np.testing.assert_allclose(eta[QUARTER_END, 2], -np.pi / 2, rtol=0, atol=1e-9)
    # The full circle (+1.6 deg/s for 225 s) returns to where it started, one turn later.
    np.testing.assert_allclose(eta[K, :2], eta[QUARTER_END, :2], rtol=0, atol=1e-9)
    np.testing.assert_allclose(eta[K, 2], eta[QUARTER_END, 2] + 2 * np.pi, rtol=0, atol=1e-9)


def test_pose_is_continuous_and_trims_jump_at_the_joins(ref, trims):
    eta, sec = np.asarray(ref.eta), np.asarray(ref.section)
    speeds = np.array([float(t.speed) for t in trims])
    rates = np.array([abs(float(t.yaw_rate)) for t in trims])
    step = np.hypot(*np.diff(eta[:, :2], axis=0).T)
    bound = np.maximum(speeds[sec[:-1]], speeds[sec[1:]]) * TS
    assert np.all(step <= bound + 1e-12)
    assert np.all(step >= 0.5 * bound)  # it moves every sample (no stall at a join)
    heading_step = np.abs(np.diff(eta[:, 2]))
    assert np.all(heading_step <= np.maximum(rates[sec[:-1]], rates[sec[1:]]) * TS + 1e-12)
    n, nu = np.asarray(ref.n), np.asarray(ref.nu)
    for join, (a, b) in ((LINE_END, (0, 1)), (QUARTER_END, (1, 2))):
        np.testing.assert_array_equal(n[join - 1], np.asarray(trims[a].n))
        np.testing.assert_array_equal(n[join], np.asarray(trims[b].n))
        np.testing.assert_array_equal(nu[join], np.asarray(trims[b].nu))
        assert np.max(np.abs(n[join] - n[join - 1])) > 10.0  # rad/s: a real jump
    # Each sample carries its own section's trim.
    np.testing.assert_array_equal(n, np.stack([np.asarray(trims[s].n) for s in sec]))


def test_line_matches_closed_form(ref):
    eta, t = np.asarray(ref.eta), np.asarray(ref.time)
    line = slice(0, LINE_END + 1)
    expected = np.stack([t[line], np.zeros_like(t[line]), np.zeros_like(t[line])], axis=1)
    np.testing.assert_allclose(eta[line], expected, rtol=0, atol=1e-12)


@pytest.mark.parametrize("section, start, stop", [(1, LINE_END, QUARTER_END), (2, QUARTER_END, K)])
def test_circles_match_closed_form(ref, trims, section, start, stop):
    """ψ = ψ0 + r (t − t0); the position turns about the centre c = p0 + R(ψ0) [−v, u] / r on
    a circle of radius √(u² + v²)/|r| (the trim's speed over its yaw rate)."""
    tr = trims[section]
    u, v, r = (float(a) for a in np.asarray(tr.nu))
    eta, t = np.asarray(ref.eta), np.asarray(ref.time)
    p0, psi0, t0 = eta[start, :2], eta[start, 2], t[start]
    centre = p0 + rot2(psi0) @ np.array([-v, u]) / r
    idx = np.arange(start, stop + 1)
    dt = t[idx] - t0
    np.testing.assert_allclose(eta[idx, 2], psi0 + r * dt, rtol=0, atol=1e-9)
    radius = np.hypot(*(eta[idx, :2] - centre).T)
    np.testing.assert_allclose(radius, float(tr.speed) / abs(r), rtol=1e-12)
    np.testing.assert_allclose(math.hypot(u, v), float(tr.speed), rtol=1e-12)
    expected = centre + np.einsum("kij,j->ki", rot2(r * dt).transpose(2, 0, 1), p0 - centre)
    np.testing.assert_allclose(eta[idx, :2], expected, rtol=0, atol=1e-9)


def test_single_section_without_start_and_other_sample_time(vehicle):
    tr = nj.trim(vehicle, 1.2, 0.0)
    ref = nj.piecewise_reference(vehicle, [nj.Section(1.2, 0.0, 5.0)], 0.5, 3)
    assert ref.time.shape == (10 + 3 + 1,)
    t = np.asarray(ref.time)
    np.testing.assert_allclose(ref.eta[:, 0], 1.2 * t, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(ref.eta[:, 1:], 0.0, atol=1e-12)
    np.testing.assert_array_equal(ref.n, np.broadcast_to(np.asarray(tr.n), (14, 2)))


def test_matching_start_is_accepted(vehicle):
    sections = [
        nj.Section(1.0, 0.0, 10.0, start=(1.0, 2.0, 0.0)),
        nj.Section(1.0, 0.0, 5.0, start=(11.0, 2.0, 0.0)),
    ]
    ref = nj.piecewise_reference(vehicle, sections, TS, 2)
    np.testing.assert_allclose(ref.eta[0], [1.0, 2.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(ref.eta[75], [16.0, 2.0, 0.0], atol=1e-9)


@pytest.mark.parametrize(
    "sections, match",
    [
        ([], r"^sections: "),
        ([nj.Section(1.0, 0.0, 10.0), nj.Section(1.0, 0.0, 0.0)], r"^sections\[1\]\.duration"),
        ([nj.Section(1.0, 0.0, -1.0)], r"^sections\[0\]\.duration"),
        ([nj.Section(1.0, 0.0, float("inf"))], r"^sections\[0\]\.duration"),
        (
            [
                nj.Section(1.0, 0.0, 10.0, start=(0.0, 0.0, 0.0)),
                nj.Section(1.0, 0.0, 5.0, start=(5.0, 0.0, 0.0)),
            ],
            r"^sections\[1\]\.start",
        ),
        ([(1.0, 0.0, 10.0)], r"^sections\[0\]: expected a Section"),
        ([nj.Section(1.0, 0.0, 10.0), nj.Section(0.0, 0.0, 1.0)], r"^sections\[1\]\.speed: "),
        ([nj.Section(float("nan"), 0.0, 1.0)], r"^sections\[0\]\.speed: "),
        ([nj.Section(True, 0.0, 1.0)], r"^sections\[0\]\.speed: "),
        ([nj.Section(1.0, float("inf"), 1.0)], r"^sections\[0\]\.yaw_rate: "),
        ([nj.Section(1.0, 0.0, 1.0, start=(0.0, 0.0))], r"^sections\[0\]\.start: "),
        ([nj.Section(1.0, 0.0, 1.0, start=(0.0, float("nan"), 0.0))], r"^sections\[0\]\.start: "),
    ],
)
def test_malformed_sections_raise_naming_the_field(vehicle, sections, match):
    with pytest.raises(ValueError, match=match):
        nj.piecewise_reference(vehicle, sections, TS, N)


def test_infeasible_trim_names_the_section(vehicle):
    sections = [nj.Section(1.0, np.deg2rad(30), 10.0)]
    with pytest.raises(nj.InfeasibleTrimError, match=r"^sections\[0\]: .*reversed"):
        nj.piecewise_reference(vehicle, sections, TS, N)
    with pytest.raises(nj.InfeasibleTrimError, match=r"^sections\[1\]: "):
        nj.section_trims(vehicle, [nj.Section(1.0, 0.0, 1.0), *sections])


@pytest.mark.parametrize("sample_time", [0.0, -0.2, float("nan"), float("inf")])
def test_bad_sample_time_raises(vehicle, sample_time):
    with pytest.raises(ValueError, match=r"^sample_time: "):
        nj.piecewise_reference(vehicle, nj.paper_sections(), sample_time, N)


def test_current_aware_needs_the_current(vehicle):
    with pytest.raises(ValueError, match=r"^current: "):
        nj.piecewise_reference(vehicle, nj.paper_sections(), TS, N, current_aware=True)


def test_current_aware_crabs_on_the_line(vehicle, ref):
    aware = nj.piecewise_reference(
        vehicle, nj.paper_sections(), TS, N, current=jnp.asarray(PAPER_CURRENT), current_aware=True
    )
    line = slice(0, LINE_END)
    crab = math.atan2(-0.2, 1.1)
    assert math.degrees(crab) == pytest.approx(-10.3048, abs=1e-4)
    np.testing.assert_allclose(aware.eta[line, 2], crab, rtol=0, atol=1e-12)
    speed = math.hypot(1.1, -0.2)
    np.testing.assert_allclose(
        aware.nu[line], np.broadcast_to([speed, 0, 0], (LINE_END, 3)), rtol=0, atol=1e-12
    )
    np.testing.assert_allclose(
        aware.n[line],
        np.broadcast_to(np.asarray(nj.trim(vehicle, speed, 0.0).n), (LINE_END, 2)),
        rtol=1e-10,
    )
    # Same inertial path, and J(ψ_c) ν_c + ν_f is the path's velocity [1, 0].
    np.testing.assert_allclose(aware.eta[:, :2], ref.eta[:, :2], rtol=0, atol=1e-12)
    psi, nu = float(aware.eta[0, 2]), np.asarray(aware.nu[0])
    ground = rot2(psi) @ nu[:2] + np.asarray(PAPER_CURRENT[:2])
    np.testing.assert_allclose(ground, [1.0, 0.0], rtol=0, atol=1e-12)
    assert aware.feasible.dtype == jnp.bool_ and aware.feasible.shape == ref.time.shape
    assert bool(jnp.all(aware.feasible[line]))
    np.testing.assert_array_equal(aware.time, ref.time)
    np.testing.assert_array_equal(aware.section, ref.section)


@pytest.mark.parametrize(
    "make, infeasible, max_ratio", [(nj.delfimx, 0, 0.611), (nj.delfimx_v1, 289, None)]
)
def test_paper_current_aware_reference_is_flyable_on_version_2_only(make, infeasible, max_ratio):
    """Spec version note: under the paper's current, version 2 flies the whole current-aware
    reference with max |n_d|/d(n_c) = 0.611; version 1 needs a reversed propeller on 289
    samples."""
    vehicle = make()
    aware = nj.piecewise_reference(
        vehicle, nj.paper_sections(), TS, 30, current=jnp.asarray(PAPER_CURRENT), current_aware=True
    )
    assert aware.time.shape == (1666,)  # the reference of the paper's runs, N = 30
    assert int(jnp.sum(~aware.feasible)) == infeasible
    if max_ratio is not None:
        n_c, n_d = np.asarray(aware.n[:, 0]), np.asarray(aware.n[:, 1])
        d = np.minimum(n_c, vehicle.n_max - n_c)
        assert np.max(np.abs(n_d) / d) == pytest.approx(max_ratio, abs=1e-3)


def test_current_aware_with_zero_current_is_the_plain_reference(vehicle, ref):
    aware = nj.piecewise_reference(
        vehicle, nj.paper_sections(), TS, N, current=jnp.zeros(3), current_aware=True
    )
    for field in ("eta", "nu", "n", "time"):
        np.testing.assert_allclose(
            getattr(aware, field), getattr(ref, field), rtol=1e-12, atol=1e-12, err_msg=field
        )
    np.testing.assert_array_equal(aware.section, ref.section)
    np.testing.assert_array_equal(aware.feasible, ref.feasible)


@pytest.mark.parametrize("k", [0, LINE_END - 3, 700])
def test_horizon_window_preview_is_samples_k_to_k_plus_n(ref, k):
    w = nj.horizon_window(ref, k, N, TS)
    np.testing.assert_array_equal(w.nu, ref.nu[k : k + N + 1])
    np.testing.assert_array_equal(w.n, ref.n[k : k + N + 1])
    np.testing.assert_array_equal(w.psi, ref.eta[k : k + N + 1, 2])
    assert w.nu.shape == (N + 1, 3) and w.n.shape == (N + 1, 2) and w.psi.shape == (N + 1,)


@pytest.mark.parametrize("k", [LINE_END - 3, 400])
def test_horizon_window_frozen_holds_the_trim_of_k(ref, k):
    w = nj.horizon_window(ref, k, N, TS, frozen=True)
    np.testing.assert_array_equal(w.nu, np.broadcast_to(ref.nu[k], (N + 1, 3)))
    np.testing.assert_array_equal(w.n, np.broadcast_to(ref.n[k], (N + 1, 2)))
    r_c = float(ref.nu[k, 2])
    np.testing.assert_allclose(
        w.psi, float(ref.eta[k, 2]) + r_c * TS * np.arange(N + 1), rtol=0, atol=1e-12
    )
    if k == 400:  # inside the quarter circle the frozen heading is the reference's
        assert r_c != 0.0
        np.testing.assert_allclose(w.psi, ref.eta[k : k + N + 1, 2], rtol=0, atol=1e-12)
