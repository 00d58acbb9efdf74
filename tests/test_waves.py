"""Waves (spec §10): the spectrum against its closed form and the table's m_0, the realisation
(bins, heights, keys, spreading law), the WF motion's derivative and encounter frequency, the
drift force, jit/vmap, no waves, and the sea state's checks. The long checks against the table
(two-hour records, both crafts) are benchmarks/waves.py."""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import nmpc_jax as nj


class StandIn(NamedTuple):
    """A craft as the waves see it: its length [m] (a pytree, so jit takes it as an argument)."""

    length: float


CATAMARAN, OTTER = StandIn(3.5), StandIn(2.0)
POINT = StandIn(0.0)  # c_k = 1: the water's own orbital motion

# Compiled once per module and reused (eager dispatch compiles every small op on its own).
spectrum = jax.jit(nj.jonswap)
components = jax.jit(nj.wave_components)
batch_components = jax.jit(jax.vmap(nj.wave_components, in_axes=(None, 0)))
motion = jax.jit(nj.wave_motion)
drift = jax.jit(nj.wave_drift)
elevation = jax.jit(nj.wave_elevation)
drift_record = jax.jit(jax.vmap(nj.wave_drift, in_axes=(None, 0, None, None)))
elevation_record = jax.jit(jax.vmap(nj.wave_elevation, in_axes=(None, 0, None)))

# Spec §10's table: m_0 over [0.5 ω_0, 3 ω_0] [m²].
M0 = {"calm": 0.003876, "moderate": 0.015505, "rough": 0.062022}


def _jonswap_reference(w, hs, tp, gamma):
    """S(ω) of spec §10 written out for one ω > 0, in plain Python."""
    w0 = 2 * math.pi / tp
    sigma = 0.07 if w <= w0 else 0.09
    r = math.exp(-((w - w0) ** 2) / (2 * sigma**2 * w0**2))
    return (
        (1 - 0.287 * math.log(gamma)) * 5 / 16 * hs**2 * w0**4 * w**-5
        * math.exp(-1.25 * (w0 / w) ** 4) * gamma**r
    )  # fmt: skip


def _band(sea):
    w0 = 2 * math.pi / sea.Tp
    return 0.5 * w0, 3.0 * w0


def _realised_hs(components):
    return 4 * float(jnp.sqrt(jnp.sum(components.amplitudes**2) / 2))


@pytest.mark.parametrize("gamma", [1.0, 3.3, 7.0])
def test_spectrum_equals_closed_form(gamma):
    sea = nj.SeaState(0.7, 4.5, 0.0, gamma=gamma)
    w = np.array([0.3, 0.9, 1.3, 2 * math.pi / 4.5, 1.5, 2.2, 4.0, 9.0])
    got = np.asarray(spectrum(jnp.asarray(w), sea))
    want = [_jonswap_reference(wi, 0.7, 4.5, gamma) for wi in w]
    np.testing.assert_allclose(got, want, rtol=1e-12)
    assert got.shape == w.shape
    np.testing.assert_array_equal(np.asarray(spectrum(jnp.array([0.0, -1.0]), sea)), 0.0)


@pytest.mark.parametrize("gamma", [1.0, 3.3])
def test_spectrum_peaks_at_peak_frequency(gamma):
    sea = nj.SeaState(1.0, 5.0, 0.0, gamma=gamma)
    w0 = 2 * math.pi / 5.0
    w = jnp.linspace(0.5 * w0, 3 * w0, 25001)
    step = float(w[1] - w[0])
    assert abs(float(w[jnp.argmax(spectrum(w, sea))]) - w0) <= step


@pytest.mark.parametrize("name", list(M0))
def test_m0_of_the_table(name):
    sea = nj.sea_state(name)
    w = jnp.linspace(*_band(sea), 40001)
    m0 = float(jnp.trapezoid(spectrum(w, sea), w))
    np.testing.assert_allclose(m0, M0[name], rtol=2e-4)
    np.testing.assert_allclose(4 * math.sqrt(m0), {"calm": 0.249, "moderate": 0.498,
                               "rough": 0.996}[name], atol=5e-4)  # fmt: skip


def test_named_sea_states():
    sea = nj.sea_state("moderate", direction=0.3, spreading="cos2", components=16)
    assert (sea.Hs, sea.Tp, sea.gamma, sea.direction) == (0.5, 4.0, 3.3, 0.3)
    assert (sea.spreading, sea.components) == ("cos2", 16)
    np.testing.assert_allclose(sea.peak_frequency, 1.5708, atol=1e-4)
    with pytest.raises(ValueError, match=r"^waves\.sea_state: must be one of .*'stormy'"):
        nj.sea_state("stormy")


@pytest.mark.parametrize("name", list(M0))
def test_realised_height_for_64_components(name):
    """Within 3 % for each of 8 keys (one realisation's spread is about 1 % with K = 64)."""
    sea = nj.sea_state(name)
    keys = jax.random.split(jax.random.key(7), 8)
    for key in keys:
        hs = _realised_hs(components(sea, key))
        np.testing.assert_allclose(hs, 4 * math.sqrt(M0[name]), rtol=0.03)


def test_frequencies_in_their_bins_and_the_rest_of_the_realisation():
    sea = nj.SeaState(0.5, 4.0, 0.4, components=32)
    comp = components(sea, jax.random.key(3))
    lo, hi = _band(sea)
    width = (hi - lo) / 32
    np.testing.assert_allclose(sea.bin_width, width, rtol=1e-14)
    edges = lo + width * np.arange(33)
    w = np.asarray(comp.frequencies)
    assert np.all(w >= edges[:-1]) and np.all(w < edges[1:])
    np.testing.assert_allclose(comp.amplitudes, jnp.sqrt(2 * spectrum(w, sea) * width),
                               rtol=1e-12)  # fmt: skip
    np.testing.assert_allclose(comp.wave_numbers, w**2 / 9.81, rtol=1e-14)
    assert np.all((comp.phases >= 0) & (comp.phases < 2 * math.pi))
    np.testing.assert_array_equal(comp.directions, 0.4)  # long-crested
    assert float(comp.mean_direction) == 0.4
    assert all(np.shape(a) == (32,) for a in comp[:5])


def test_same_key_same_realisation_other_key_independent():
    sea = nj.sea_state("calm")
    a = components(sea, jax.random.key(11))
    b = components(sea, jax.random.key(11))
    c = components(sea, jax.random.key(12))
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)
    assert np.all(np.asarray(a.phases) != np.asarray(c.phases))
    assert abs(np.corrcoef(a.phases, c.phases)[0, 1]) < 0.4  # 64 pairs: |r| < 0.4 by far
    assert np.all(np.asarray(a.frequencies) != np.asarray(c.frequencies))


def test_spreading_draws_follow_the_cos2_law():
    beta = 0.3
    sea = nj.SeaState(0.5, 4.0, beta, spreading="cos2", components=64)
    keys = jax.random.split(jax.random.key(5), 256)
    comp = batch_components(sea, keys)
    mu = np.sort(np.asarray(comp.directions - beta).ravel())
    n = mu.size
    assert np.all(np.abs(mu) <= math.pi / 2)
    # moments of M(μ) = (2/π) cos²μ: E μ = 0, E μ² = π²/12 − 1/2, E cos 2μ = 1/2
    assert abs(mu.mean()) < 4 * math.sqrt(math.pi**2 / 12 - 0.5) / math.sqrt(n)
    np.testing.assert_allclose(np.mean(mu**2), math.pi**2 / 12 - 0.5, atol=0.01)
    np.testing.assert_allclose(np.mean(np.cos(2 * mu)), 0.5, atol=0.02)
    # Kolmogorov–Smirnov against F(μ) = 1/2 + (2μ + sin 2μ)/(2π), at the 1 % level
    cdf = 0.5 + (2 * mu + np.sin(2 * mu)) / (2 * math.pi)
    ks = max(np.max(np.arange(1, n + 1) / n - cdf), np.max(cdf - np.arange(n) / n))
    assert ks < 1.63 / math.sqrt(n)
    # the spreading leaves the frequencies and phases of the same key alone
    long_crested = components(nj.SeaState(0.5, 4.0, beta), keys[0])
    np.testing.assert_array_equal(long_crested.frequencies, comp.frequencies[0])
    np.testing.assert_array_equal(long_crested.phases, comp.phases[0])


def _lf_path(t):
    """A moving, turning LF pose η(t) and its rate η̇(t) over ground."""
    eta = jnp.stack([3.0 + 1.2 * t, -2.0 + 0.4 * t + 0.05 * t**2, 0.3 + 0.2 * t])
    eta_dot = jnp.stack([1.2 + 0.0 * t, 0.4 + 0.1 * t, 0.2 + 0.0 * t])
    return eta, eta_dot


@pytest.mark.parametrize("spreading", [None, "cos2"])
def test_wave_velocity_is_the_time_derivative_along_the_lf_motion(spreading):
    sea = nj.SeaState(0.5, 4.0, 0.7, spreading=spreading, components=16)
    comp = components(sea, jax.random.key(2))

    along = jax.jit(lambda t: motion(comp, t, *_lf_path(t), CATAMARAN))
    h = 1e-5
    for t in (0.0, 3.7, 12.25):
        fd = (along(t + h)[0] - along(t - h)[0]) / (2 * h)
        np.testing.assert_allclose(along(t)[1], fd, rtol=1e-7, atol=1e-9)
    # and the same through forward-mode AD
    t = 5.0
    _, tangent = jax.jvp(lambda s: along(s)[0], (t,), (1.0,))
    np.testing.assert_allclose(along(t)[1], tangent, rtol=1e-10, atol=1e-12)


@jax.jit
def _encounter_phase(comp, ts, u, heading):
    """θ(t): (T,) of a one-component sea seen by a point craft at η = [u t, ψ], from its WF
    surge along the waves and the elevation: x_w = A sin θ cos β_w, ζ = A cos θ."""

    def phase(t):
        eta = jnp.concatenate([u * t, heading[None]])
        eta_dot = jnp.concatenate([u, jnp.zeros(1)])
        eta_w, _ = nj.wave_motion(comp, t, eta, eta_dot, POINT)
        beta = comp.mean_direction
        along = eta_w[0] * jnp.cos(beta) + eta_w[1] * jnp.sin(beta)
        return jnp.arctan2(along, nj.wave_elevation(comp, t, eta))

    return jax.vmap(phase)(ts)


@pytest.mark.parametrize("direction", [0.0, 1.1])
@pytest.mark.parametrize("speed", [0.0, 1.0, -0.8])  # into the waves, at rest, following
def test_encounter_frequency(direction, speed):
    """A craft heading into the waves at speed U sees θ̇_k = ω_k + k_k U (one component, a
    point craft: x_w = A sin θ cos β_w, ζ = A cos θ, so θ = atan2(x_w / cos β_w, ζ))."""
    sea = nj.SeaState(0.5, 4.0, direction, components=1)
    comp = components(sea, jax.random.key(4))
    heading = direction + math.pi
    u = speed * jnp.array([math.cos(heading), math.sin(heading)])
    ts = jnp.linspace(0.0, 20.0, 2001)
    theta = np.unwrap(np.asarray(_encounter_phase(comp, ts, u, jnp.asarray(heading))))
    slope = np.polyfit(np.asarray(ts), theta, 1)[0]
    expected = float(comp.frequencies[0] + comp.wave_numbers[0] * speed)
    np.testing.assert_allclose(slope, expected, rtol=1e-9)


def test_wave_motion_shape_and_heading_law():
    sea = nj.SeaState(1.0, 5.0, 0.0, components=16)
    comp = components(sea, jax.random.key(8))
    eta_dot = jnp.zeros(3)
    t = 2.3
    at = {psi: motion(comp, t, jnp.array([1.0, 2.0, psi]), eta_dot, OTTER)[0]
          for psi in (0.0, -math.pi / 4, -math.pi / 2)}  # fmt: skip
    # waves towards north: no sway motion; yaw ∝ sin(2(β_w − ψ)): zero head-on and abeam
    for eta_w in at.values():
        assert eta_w.shape == (3,) and abs(float(eta_w[1])) < 1e-15
    assert abs(float(at[0.0][2])) < 1e-15 and abs(float(at[-math.pi / 2][2])) < 1e-15
    assert abs(float(at[-math.pi / 4][2])) > 1e-4
    # the longer craft averages more of the orbital motion away
    long_craft = motion(comp, t, jnp.array([1.0, 2.0, 0.0]), eta_dot, CATAMARAN)[0]
    point = motion(comp, t, jnp.array([1.0, 2.0, 0.0]), eta_dot, POINT)[0]
    np.testing.assert_allclose(point[0], float(jnp.sum(
        comp.amplitudes * jnp.sin(comp.frequencies * t - comp.wave_numbers * 1.0 + comp.phases))),
        rtol=1e-12)  # fmt: skip
    assert abs(float(long_craft[0])) != abs(float(point[0]))


BETA = 0.5


@pytest.mark.parametrize("heading", [0.0, 2.0, BETA + math.pi, -1.0])
def test_drift_force_direction_and_mean(heading):
    beta = BETA
    sea = nj.SeaState(0.5, 4.0, beta, components=16)
    comp = components(sea, jax.random.key(9))
    eta = jnp.array([0.0, 0.0, heading])
    ts = jnp.arange(0.0, 900.0, 0.1)
    tau = drift_record(comp, ts, eta, CATAMARAN)
    force = jnp.hypot(tau[:, 0], tau[:, 1])
    assert np.all(np.asarray(tau[:, 2]) == 0)
    angle = np.angle(np.exp(1j * (np.arctan2(tau[:, 1], tau[:, 0]) - (beta - heading))))
    np.testing.assert_allclose(angle, 0.0, atol=1e-9)
    # mean over the record: C_w ρ g L Σ A_k²/2 (the slowly varying part averages out)
    mean = 0.006 * 1025 * 9.81 * 3.5 * jnp.sum(comp.amplitudes**2) / 2
    np.testing.assert_allclose(float(jnp.mean(force)), float(mean), rtol=0.03)
    # heading into the waves: pushed astern
    if heading == beta + math.pi:
        assert float(jnp.min(-tau[:, 0])) >= 0 and abs(float(jnp.max(jnp.abs(tau[:, 1])))) < 1e-9


def test_elevation_variance_is_m0_of_the_realisation():
    comp = components(nj.sea_state("rough", components=16), jax.random.key(1))
    ts = jnp.arange(0.0, 1200.0, 0.1)
    zeta = elevation_record(comp, ts, jnp.array([5.0, -3.0]))
    np.testing.assert_allclose(float(jnp.mean(zeta**2)), float(jnp.sum(comp.amplitudes**2) / 2),
                               rtol=0.03)  # fmt: skip


def test_no_waves_gives_zero_motion_and_force():
    comp = components(nj.SeaState(0.0, 4.0, 0.2, spreading="cos2"), jax.random.key(0))
    eta, eta_dot = _lf_path(3.0)
    eta_w, eta_w_dot = motion(comp, 3.0, eta, eta_dot, CATAMARAN)
    np.testing.assert_array_equal(eta_w, 0.0)
    np.testing.assert_array_equal(eta_w_dot, 0.0)
    np.testing.assert_array_equal(drift(comp, 3.0, eta, CATAMARAN), 0.0)
    assert float(elevation(comp, 3.0, eta)) == 0.0
    # and the height is a differentiable leaf there: dA_k/dH_s = A_k(H_s = 1)
    grad = jax.jit(jax.grad(lambda hs: jnp.sum(components(
        nj.SeaState(hs, 4.0, 0.2), jax.random.key(0)).amplitudes)))(0.0)  # fmt: skip
    unit = components(nj.SeaState(1.0, 4.0, 0.2), jax.random.key(0)).amplitudes
    np.testing.assert_allclose(float(grad), float(jnp.sum(unit)), rtol=1e-12)


def test_jit_vmap_over_keys_equals_a_loop_without_recompiling():
    traces = []

    def run(sea, key, t):
        traces.append(None)
        comp = nj.wave_components(sea, key)
        eta, eta_dot = _lf_path(t)
        eta_w, eta_w_dot = nj.wave_motion(comp, t, eta, eta_dot, CATAMARAN)
        return eta_w, eta_w_dot, nj.wave_drift(comp, t, eta, CATAMARAN), comp.directions

    single = jax.jit(run)
    batched = jax.jit(jax.vmap(run, in_axes=(None, 0, None)))
    keys = jax.random.split(jax.random.key(21), 4)
    sea = nj.SeaState(0.5, 4.0, 0.3, spreading="cos2", components=16)
    out = batched(sea, keys, 7.5)
    for i, key in enumerate(keys):
        for got, want in zip(out, single(sea, key, 7.5)):
            np.testing.assert_allclose(got[i], want, rtol=1e-12, atol=1e-14)
    n = len(traces)
    batched(nj.SeaState(1.0, 5.0, -0.4, gamma=2.0, spreading="cos2", components=16), keys, 1.0)
    assert len(traces) == n  # the sea state's numbers are leaves: no recompile


def test_float32():
    f32 = jnp.float32
    sea = nj.SeaState(f32(0.5), f32(4.0), f32(0.3), gamma=f32(3.3))
    comp = components(sea, jax.random.key(0))
    assert all(a.dtype == jnp.float32 for a in comp)
    eta, eta_dot = jnp.array([1.0, 2.0, 0.1], f32), jnp.array([1.0, 0.0, 0.0], f32)
    eta_w, eta_w_dot = motion(comp, f32(3.0), eta, eta_dot, CATAMARAN)
    tau = drift(comp, f32(3.0), eta, CATAMARAN)
    assert {eta_w.dtype, eta_w_dot.dtype, tau.dtype} == {jnp.dtype(jnp.float32)}
    assert spectrum(jnp.ones(3, f32), sea).dtype == jnp.float32
    # the same components and pose in float64 (a float32 phase carries ~1e-6 rad of rounding)
    comp64 = nj.WaveComponents(*(a.astype(jnp.float64) for a in comp))
    want = motion(comp64, 3.0, eta.astype(jnp.float64), eta_dot.astype(jnp.float64),
                          CATAMARAN)  # fmt: skip
    np.testing.assert_allclose(eta_w, want[0], rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(eta_w_dot, want[1], rtol=1e-4, atol=1e-6)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"Hs": -0.1}, r"^waves\.Hs: must be ≥ 0 m, got -0\.1$"),
        ({"Hs": "big"}, r"^waves\.Hs: must be ≥ 0 m, got 'big'$"),
        ({"Hs": True}, r"^waves\.Hs: must be ≥ 0 m, got True$"),
        ({"Tp": 0.0}, r"^waves\.Tp: must be > 0 s, got 0\.0$"),
        ({"Tp": float("inf")}, r"^waves\.Tp: must be > 0 s, got inf$"),
        ({"direction": float("nan")}, r"^waves\.direction: must be a finite angle"),
        ({"gamma": 0.9}, r"^waves\.gamma: must be ≥ 1, got 0\.9$"),
        ({"spreading": "cos4"}, r"^waves\.spreading: must be one of \(None, 'cos2'\), got"),
        ({"components": 0}, r"^waves\.components: must be an integer ≥ 1, got 0$"),
        ({"components": 8.0}, r"^waves\.components: must be an integer ≥ 1, got 8\.0$"),
        ({"Hs": np.array([0.5, -1.0])}, r"^waves\.Hs: must be ≥ 0 m, got \[0\.5, -1\.0\]$"),
    ],
)
def test_bad_sea_state_refused_naming_the_key(kwargs, message):
    args = {"Hs": 0.5, "Tp": 4.0, "direction": 0.0, **kwargs}
    with pytest.raises(ValueError, match=message):
        nj.SeaState(**args)


def test_sea_state_is_a_pytree_of_its_numbers():
    sea = nj.SeaState(0.5, 4, 0.2, spreading="cos2", components=8)
    assert jax.tree_util.tree_leaves(sea) == [0.5, 4.0, 0.2, 3.3]
    assert isinstance(sea.Tp, float)
    rebuilt = jax.tree_util.tree_map(lambda v: 2 * v, sea)
    assert (rebuilt.Hs, rebuilt.spreading, rebuilt.components) == (1.0, "cos2", 8)
