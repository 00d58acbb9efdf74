"""The plant in a seaway and wave filtering (spec §10, docs/waves.md): the drift force in the LF
dynamics, the total motion in the sensors, the filter's wave model against the matrix
exponential and Van Loan's integral, the channel-wise update and the gate against an
independent EKF update and scipy's χ², a closed loop whose LF estimate beats the WF motion, the
metrics in waves and the `waves` config group.

Small: 4 wave components, one short LQR loop (no solve) of 60 s.
"""

from __future__ import annotations

import importlib
import math
import pathlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg
from scipy import stats

import nmpc_jax as nj
from experiments import builders
from nmpc_jax.estimation import innovation_gate as gate
from nmpc_jax.estimation import wave_model as wm
from nmpc_jax.estimation.estimator import WAVE_POSE
from nmpc_jax.sim import plant as plant_module
from nmpc_jax.sim.sample import observe

TS = 0.2
plant_step = jax.jit(plant_module.plant_step)  # one compile per plant structure
GNSS_NOISE = jnp.asarray([0.1, 0.1, 0.01, 0.02, 0.02, 0.005])
ROOT = pathlib.Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def vehicle():
    return nj.delfimx()


def _waves(name="rough", components=4, direction=math.pi / 4, seed=0):
    sea = nj.sea_state(name, direction=direction, components=components)
    return nj.wave_components(sea, jax.random.PRNGKey(seed))


def test_the_drift_force_enters_the_lf_dynamics(vehicle):
    """From rest with no thrust, over one sample, the plant in waves gains on the plant without
    them the ν of ν̇ = A ν + M⁻¹τ_d(t), ν(t_0) = 0 (A the craft's damping Jacobian at rest; the
    speeds stay below 2 cm/s, so the quadratic terms do not show), integrated here by RK4 on a
    fine grid with `wave_drift` at the start pose (the craft moves millimetres)."""
    comp = _waves()
    calm, sea = nj.Plant(vehicle), nj.Plant(vehicle, waves=comp)
    s0 = jnp.asarray([1.0, -2.0, 0.3, 0.0, 0.0, 0.0, 0.0, 0.0])
    n, t0 = jnp.zeros(2), 7.0
    gain = plant_step(sea, s0, n, TS, t0).state - plant_step(calm, s0, n, TS, t0).state
    A = np.asarray(jax.jacfwd(lambda nu: vehicle.acceleration(nu, n))(jnp.zeros(3)))
    mass = np.asarray([vehicle.m11, vehicle.m22, vehicle.m33])

    def field(t, nu):
        return A @ nu + np.asarray(nj.wave_drift(comp, t, s0[:3], vehicle)) / mass

    nu, h = np.zeros(3), TS / 40
    for i in range(40):
        t = t0 + i * h
        k1 = field(t, nu)
        k2 = field(t + h / 2, nu + h / 2 * k1)
        k3 = field(t + h / 2, nu + h / 2 * k2)
        nu = nu + h / 6 * (k1 + 2 * k2 + 2 * k3 + field(t + h, nu + h * k3))
    assert np.linalg.norm(nu[:2]) > 1e-3  # a push worth measuring
    np.testing.assert_allclose(np.asarray(gain[3:6]), nu, rtol=2e-3, atol=2e-6)  # r: the Munk u v
    with pytest.raises(ValueError, match="^time: a plant in waves needs"):
        plant_step(sea, s0, n, TS)


def test_the_sensors_see_the_total_motion(vehicle):
    """gnss without noise: y = [p + p_w, ψ + ψ_w, R(ψ)[u, v] + V_f + ṗ_w, r + ψ̇_w], η_w and
    η̇_w from `wave_motion` at the LF pose and its rate over ground, computed here by hand."""
    comp, current = _waves(), jnp.asarray([-0.1, 0.2, 0.0])
    plant = nj.Plant(vehicle, current=current, waves=comp)
    sensors = nj.Sensors(jnp.zeros(6), suite="gnss")
    s = jnp.asarray([3.0, 1.0, 0.4, 1.2, 0.1, 0.02, 60.0, 0.0])
    t = 12.4
    obs = observe(plant, sensors, None, None, None, s, jax.random.PRNGKey(0), 62, None, t)
    c, sn = math.cos(0.4), math.sin(0.4)
    ground = np.asarray([c * 1.2 - sn * 0.1 - 0.1, sn * 1.2 + c * 0.1 + 0.2, 0.02])
    eta_w, eta_w_dot = nj.wave_motion(comp, t, s[:3], jnp.asarray(ground), vehicle)
    expected = np.concatenate([np.asarray(s[:3]) + eta_w, ground + eta_w_dot])
    np.testing.assert_allclose(np.asarray(obs.measured), expected, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(np.asarray(obs.wave), np.asarray(eta_w), rtol=1e-12)
    assert float(jnp.linalg.norm(eta_w[:2])) > 0.01


def test_a_craft_without_a_length_is_refused_in_waves():
    class Bare:  # the catamaran's interface less `length`: a craft that cannot sit in waves
        pass

    with pytest.raises(ValueError, match="^plant.vehicle: a craft in waves needs"):
        nj.model.craft.hull_length(Bare())


@pytest.mark.parametrize("damping", [0.1, 0.3])
def test_the_wave_model_against_the_matrix_exponential(damping):
    """Φ = expm(A_w T_s); Q_w = ∫₀^T e^{As} E Eᵀ e^{Aᵀs} ds (Van Loan's block exponential) for
    E = [0, K], K² = 4λω_0σ² (the σ the stationary covariance gives)."""
    w0, sigma = 1.5708, 0.12
    A = np.asarray([[0.0, 1.0], [-(w0**2), -2 * damping * w0]])
    phi = scipy.linalg.expm(A * TS)
    np.testing.assert_allclose(np.asarray(wm.transition_matrix(w0, damping, TS)), phi,
                               rtol=1e-12, atol=1e-14)  # fmt: skip
    G = np.outer([0.0, 1.0], [0.0, 1.0]) * 4 * damping * w0 * sigma**2
    block = scipy.linalg.expm(np.block([[-A, G], [np.zeros((2, 2)), A.T]]) * TS)
    q_van_loan = block[2:, 2:].T @ block[:2, 2:]
    q = wm.wave_process_noise(w0, damping, jnp.full(3, sigma), TS)
    np.testing.assert_allclose(np.asarray(q[0]), q_van_loan, rtol=1e-9, atol=1e-15)
    # P_∞ solves the continuous Lyapunov equation A P + P Aᵀ + G = 0
    p = scipy.linalg.solve_continuous_lyapunov(A, -G)
    np.testing.assert_allclose(np.asarray(wm.stationary_covariance(w0, sigma)), p, rtol=1e-12,
                               atol=1e-15)  # fmt: skip


def test_chi2_quantiles_against_scipy():
    for dof in (1, 2, 3, 4):
        for p in (0.9, 0.99, 0.999):
            assert gate.chi2_quantile(p, dof) == pytest.approx(stats.chi2.ppf(p, dof), rel=1e-9)


def _reduced_update(z, P, H, innovation, R, rows):
    """The textbook EKF update with the rows `rows` of H, the innovation and R alone."""
    H, v, R = H[rows], innovation[rows], R[np.ix_(rows, rows)]
    S = H @ P @ H.T + R
    K = P @ H.T @ np.linalg.inv(S)
    return z + K @ v, (np.eye(z.size) - K @ H) @ P


def test_the_masked_update_is_the_update_with_the_present_channels():
    rng = np.random.default_rng(3)
    n = 14
    L = rng.normal(size=(n, n))
    P, H = L @ L.T / n + 0.1 * np.eye(n), rng.normal(size=(6, n))
    z, v = rng.normal(size=n), rng.normal(size=6)
    R = np.diag(np.asarray(GNSS_NOISE) ** 2)
    for use in (np.ones(6, bool), np.asarray([0, 0, 1, 0, 0, 1], bool)):
        args = (jnp.asarray(a) for a in (z, P, H, v, R, use))
        mean, cov = gate.masked_update(*args)
        ref_mean, ref_cov = _reduced_update(z, P, H, v, R, np.flatnonzero(use))
        np.testing.assert_allclose(np.asarray(mean), ref_mean, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(np.asarray(cov), ref_cov, rtol=1e-8, atol=1e-12)


def test_the_gate_rejects_a_30_m_outlier_and_passes_a_normal_fix():
    S = jnp.diag(jnp.asarray([0.04, 0.04, 1e-4, 1e-3, 1e-3, 1e-4]))
    present = jnp.ones(6, bool)
    normal = jnp.asarray([0.1, -0.15, 0.0, 0.02, 0.01, 0.0])
    rejected, d2 = gate.gate_test(normal, S, present, 0.999)
    assert not bool(rejected)
    assert float(d2) == pytest.approx(0.01 / 0.04 + 0.0225 / 0.04 + 0.4 + 0.1, rel=1e-12)
    rejected, _ = gate.gate_test(normal.at[0].add(30.0), S, present, 0.999)
    assert bool(rejected)
    none = jnp.zeros(6, bool).at[2].set(True)  # no fix channel present: nothing to reject
    assert not bool(gate.gate_test(normal, S, none, 0.999)[0])


@pytest.fixture(scope="module")
def loops(vehicle):
    """An LQR loop (no solve) of 60 s in the moderate sea, gnss, under the paper current: the
    filter without and with wave filtering, the same noise and the same sea."""
    ref = nj.piecewise_reference(vehicle, nj.paper_sections(), TS, 5)
    trims = nj.section_trims(vehicle, nj.paper_sections())
    prob = nj.TrackingProblem(vehicle=vehicle, horizon=5, sample_time=TS, integral=True,
                              weights=nj.default_weights(True))  # fmt: skip
    lqr = nj.LQRSwitching.from_trims(prob, trims, integral_limit=10.0, integral_gate=2.0)
    comp = _waves("moderate", components=8)
    plant = nj.Plant(vehicle, current=jnp.asarray([-0.1, 0.2, 0.0]), waves=comp)
    s0 = nj.plant_initial_state(plant, jnp.asarray([0.0, -1.0, -0.5]), jnp.asarray([0.8, 0, 0]),
                                ref.n[0])  # fmt: skip
    sensors = nj.Sensors(GNSS_NOISE, suite="gnss")
    out = {}
    for name, waves in (("off", None), ("on", nj.WaveModel(2 * math.pi / 4.0))):
        ekf = nj.CurrentEKF(vehicle, TS, measurement_noise=GNSS_NOISE, suite="gnss", waves=waves)
        out[name] = nj.closed_loop(lqr, plant, ref, s0, jax.random.PRNGKey(4), steps=300,
                                   sensors=sensors, estimator=ekf)  # fmt: skip
    return out


def test_the_lf_estimate_beats_the_wf_motion(loops):
    """With wave filtering, the LF position estimate's error (after 20 s) is below the WF
    motion's σ and below the error of the filter that sees the total motion; the WF estimate
    follows the WF motion."""
    settle = 100
    errors = {}
    for name, traj in loops.items():
        assert np.all(np.isfinite(np.asarray(traj.state)))
        miss = np.asarray(traj.estimate)[settle:, :2] - np.asarray(traj.state)[settle:-1, :2]
        errors[name] = float(np.sqrt(np.mean(np.sum(miss**2, axis=1))))
    traj = loops["on"]
    wave = np.asarray(traj.wave_motion)[settle:-1]
    sigma = float(np.sqrt(np.mean(np.sum(wave[:, :2] ** 2, axis=1))))
    assert errors["on"] < 0.5 * sigma, (errors, sigma)
    assert errors["on"] < 0.75 * errors["off"], errors
    wf = np.asarray(traj.estimate)[settle:, WAVE_POSE]
    assert np.sqrt(np.mean((wf[:, 0] - wave[:, 0]) ** 2)) < 0.75 * np.std(wave[:, 0])
    assert traj.wave_motion.shape == (301, 3)


def test_metrics_in_waves(loops):
    """The three figures of spec §10 against their definitions computed here."""
    traj = loops["on"]
    m = nj.tracking_metrics(traj, TS, solver=False)
    k = 150
    d = np.asarray(traj.state)[:, :2] - np.asarray(traj.eta_ref)[:, :2]
    total = d + np.asarray(traj.wave_motion)[:, :2]
    assert m["position_error_lf_mean_after_30s_m"] == m["position_error_mean_after_30s_m"]
    assert m["position_error_lf_mean_after_30s_m"] == pytest.approx(
        np.mean(np.hypot(d[k:, 0], d[k:, 1])), rel=1e-12
    )
    assert m["position_error_total_mean_after_30s_m"] == pytest.approx(
        np.mean(np.hypot(total[k:, 0], total[k:, 1])), rel=1e-12
    )
    applied = np.asarray(traj.applied)
    steps = [applied[j] - applied[j - 1] for j in range(k, applied.shape[0])]
    assert m["actuator_activity_rms_after_30s"] == pytest.approx(
        math.sqrt(sum(float(s @ s) for s in steps) / len(steps)), rel=1e-12
    )
    calm = loops["off"]._replace(wave_motion=None)
    mc = nj.tracking_metrics(calm, TS, solver=False)
    assert mc["position_error_total_mean_after_30s_m"] == mc["position_error_mean_after_30s_m"]


@pytest.fixture(scope="module")
def config():
    return importlib.import_module("experiments.config")


def _compose(overrides):
    from hydra import compose, initialize_config_dir

    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base=None):
        return compose(config_name="track", overrides=["controller.horizon=5", *overrides])


ESTIMATED = ["sensors=gnss", "current=paper", "current.modes=[estimated]"]


def test_the_waves_group_builds_the_plant_and_the_filter(config, vehicle):
    typed = config.to_object(_compose([*ESTIMATED, "waves=moderate", "estimator.waves=true"]))
    config.validate(typed)
    (case,) = config.cases(typed)
    plant = builders.build_plant(typed, vehicle, case)
    assert plant.waves.frequencies.shape == (64,)
    assert float(plant.waves.mean_direction) == pytest.approx(math.pi / 4)
    sea = nj.sea_state("moderate", direction=math.pi / 4)
    expected = nj.wave_components(sea, jax.random.PRNGKey(0))
    np.testing.assert_array_equal(np.asarray(plant.waves.amplitudes), expected.amplitudes)
    ekf = builders.build_estimator(typed, vehicle, case)
    assert ekf.waves.frequency == pytest.approx(2 * math.pi / 4.0)
    calm = config.to_object(_compose(ESTIMATED))
    assert builders.build_plant(calm, vehicle, case).waves is None
    assert builders.build_estimator(calm, vehicle, case).waves is None


@pytest.mark.parametrize(
    "overrides, key",
    [
        (["waves=moderate", "waves.Hs=-1"], "waves.Hs"),
        (["waves=moderate", "waves.direction_deg=nan"], "waves.direction_deg"),
        (["waves=moderate", "waves.components=0"], "waves.components"),
        (["waves=moderate", "waves.spreading=cos3"], "waves.spreading"),
        (["waves.Hs=1.0"], "waves.Hs"),  # waves=none is calm water
        (["waves=moderate", "waves.Tp=0"], "waves.Tp"),
        (["estimator.wave_drift=wind"], "estimator.wave_drift"),
        (["estimator.wave_damping=1.5"], "estimator.wave_damping"),
        (["estimator.wave_std=[0.1,0.1]"], "estimator.wave_std"),
    ],
)
def test_wave_config_errors_name_their_key(config, overrides, key):
    typed = config.to_object(_compose([*ESTIMATED, *overrides]))
    with pytest.raises(ValueError, match=f"^{key}:"):
        config.validate(typed)


def test_sensor_faults_outage_and_outliers():
    """An outage removes the fix channels (x, y, ẋ, ẏ) inside [start, start + duration) only;
    an outlier at rate 1 moves the position by exactly its size, at rate 0 never."""
    y = jnp.arange(1.0, 7.0)
    key = jax.random.PRNGKey(0)
    faults = nj.SensorFaults(jnp.asarray([10.0, 5.0]))
    inside = np.asarray(faults.apply(y, 12.0, key))
    assert np.all(np.isnan(inside[[0, 1, 3, 4]])) and np.all(inside[[2, 5]] == [3.0, 6.0])
    for t in (9.8, 15.0):
        np.testing.assert_array_equal(np.asarray(faults.apply(y, t, key)), np.asarray(y))
    hit = np.asarray(nj.SensorFaults(outlier_rate=1.0, outlier_size=30.0).apply(y, 1.0, key))
    assert np.hypot(hit[0] - 1.0, hit[1] - 2.0) == pytest.approx(30.0, rel=1e-12)
    np.testing.assert_array_equal(hit[2:], np.asarray(y[2:]))
    never = nj.SensorFaults(outlier_rate=0.0).apply(y, 1.0, key)
    np.testing.assert_array_equal(np.asarray(never), np.asarray(y))
    with pytest.raises(ValueError, match="^sensors.outage:"):
        nj.SensorFaults(jnp.asarray([10.0, -1.0]))


def test_the_fault_keys_build_the_sensors_and_the_gate(config, vehicle):
    over = [*ESTIMATED, "sensors.outage=[100,10]", "sensors.outliers=[0.01,30]",
            "estimator.gate=0.999"]  # fmt: skip
    typed = config.to_object(_compose(over))
    config.validate(typed)
    faults = builders.build_sensors(typed).faults
    np.testing.assert_array_equal(np.asarray(faults.outage), [100.0, 10.0])
    assert (faults.outlier_rate, faults.outlier_size) == (0.01, 30.0)
    (case,) = config.cases(typed)
    assert builders.build_estimator(typed, vehicle, case).gate == 0.999
    assert builders.build_sensors(config.to_object(_compose(ESTIMATED))).faults is None
    for bad, key in ((["sensors.outliers=[2,30]"], "sensors.outliers"),
                     (["sensors.outage=[1,-1]"], "sensors.outage"),
                     (["estimator.gate=1.5"], "estimator.gate")):  # fmt: skip
        with pytest.raises(ValueError, match=f"^{key}:"):
            config.validate(config.to_object(_compose([*ESTIMATED, *bad])))


def _wave_truth(ekf, key, steps, command):
    """Truth from the wave filter's own model: z_{k+1} = F(z_k, n_k) + w_k, w_k ~ N(0, Q) with
    Q = diag(process_noise²) ⊕ the wave model's Q_w per degree of freedom (built here from
    `wave_process_noise`), y_k = h(z_k) + R noise; z_0 drawn from the filter's prior at the
    noise-free first measurement. (states (K, 14), measurements (K, 6), the prior)."""
    w = ekf.waves
    q_w = wm.wave_process_noise(jnp.asarray(w.frequency), w.damping, jnp.asarray(w.std), TS)
    Q = jax.scipy.linalg.block_diag(jnp.diag(jnp.asarray(ekf.process_noise) ** 2), *q_w)
    LQ = jnp.linalg.cholesky(Q)
    r = jnp.asarray(ekf.measurement_noise)
    centre = jnp.asarray([0.0, 0.0, 0.3, 1.0, 0.0, 0.0, -0.1, 0.2, *([0.0] * 6)])
    prior = ekf.init(ekf.observation(centre))
    z0 = prior.mean + jnp.linalg.cholesky(prior.cov) @ jax.random.normal(
        jax.random.fold_in(key, 9999), (14,)
    )

    def body(z, k):
        kw, kv = jax.random.split(jax.random.fold_in(key, k))
        y = ekf.observation(z) + r * jax.random.normal(kv, (6,))
        return ekf.transition(z, command(k)) + LQ @ jax.random.normal(kw, (14,)), (z, y)

    _, (zs, ys) = jax.lax.scan(body, z0, jnp.arange(steps))
    return zs, ys, prior


def test_the_wave_filter_nees_lies_in_its_chi_square_band(vehicle):
    """With the truth drawn from the wave filter's own model, R · ε̄_k ~ χ²(14 R) per sample
    over R runs (Bar-Shalom's test) at ≥ 90 % of the samples, and the mean ε̄ near 14."""
    ekf = nj.CurrentEKF(
        vehicle, TS, measurement_noise=GNSS_NOISE, suite="gnss",
        process_noise=jnp.asarray([2e-2, 2e-2, 2e-3, 1e-2, 1e-2, 2e-3, 2e-3, 2e-3]),
        waves=nj.WaveModel(2 * math.pi / 5.0),
    )  # fmt: skip

    def command(k):
        return jnp.stack([jnp.asarray(55.0), 8.0 * jnp.sin(0.02 * jnp.asarray(k, float))])

    runs, steps, skip = 8, 200, 50

    def one(key):
        zs, ys, prior = _wave_truth(ekf, key, steps, command)

        def body(p, k):
            post, _ = ekf.update(p, ys[k])
            return ekf.predict(post, command(k)), (post.mean, post.cov)

        _, (means, covs) = jax.lax.scan(body, prior, jnp.arange(steps))
        e = zs - means
        e = e.at[:, 2].set(nj.wrap_angle(e[:, 2]))
        return jax.vmap(lambda err, P: err @ jnp.linalg.solve(P, err))(e, covs)

    nees = np.asarray(jax.vmap(one)(jax.random.split(jax.random.PRNGKey(3), runs)))[:, skip:]
    lo, hi = stats.chi2.ppf([0.025, 0.975], 14 * runs) / runs
    inside = np.mean((nees.mean(axis=0) > lo) & (nees.mean(axis=0) < hi))
    assert inside >= 0.9, (inside, lo, hi)
    assert 12.5 < nees.mean() < 15.5, nees.mean()


@pytest.mark.slow
def test_a_wave_closed_loop_vmapped_over_sea_realisations_equals_a_loop(vehicle):
    """Runs that draw their own sea (components from the run's key) and their own noise,
    vmapped, equal the same runs one at a time (the LQR, 20 samples, 4 components)."""
    ref = nj.piecewise_reference(vehicle, nj.paper_sections(), TS, 5)
    trims = nj.section_trims(vehicle, nj.paper_sections())
    prob = nj.TrackingProblem(vehicle=vehicle, horizon=5, sample_time=TS, integral=True,
                              weights=nj.default_weights(True))  # fmt: skip
    lqr = nj.LQRSwitching.from_trims(prob, trims, integral_limit=10.0, integral_gate=2.0)
    sea = nj.sea_state("moderate", direction=math.pi / 4, components=4)
    sensors = nj.Sensors(GNSS_NOISE, suite="gnss")
    ekf = nj.CurrentEKF(vehicle, TS, measurement_noise=GNSS_NOISE, suite="gnss",
                        waves=nj.WaveModel(2 * math.pi / sea.Tp))  # fmt: skip

    def run(key):
        plant = nj.Plant(vehicle, current=jnp.asarray([-0.1, 0.2, 0.0]),
                         waves=nj.wave_components(sea, jax.random.fold_in(key, 1)))  # fmt: skip
        s0 = nj.plant_initial_state(plant, jnp.asarray([0.0, -1.0, -0.5]),
                                    jnp.asarray([0.8, 0.0, 0.0]), ref.n[0])  # fmt: skip
        return nj.closed_loop(lqr, plant, ref, s0, key, steps=20, sensors=sensors, estimator=ekf)

    keys = jax.random.split(jax.random.PRNGKey(8), 2)
    batched = jax.vmap(run)(keys)
    assert not np.allclose(np.asarray(batched.wave_motion)[0], np.asarray(batched.wave_motion)[1])
    for i, key in enumerate(keys):
        one = run(key)
        for field in ("state", "estimate", "command", "wave_motion"):
            np.testing.assert_allclose(np.asarray(getattr(batched, field))[i],
                                       np.asarray(getattr(one, field)), rtol=1e-10, atol=1e-10,
                                       err_msg=field)  # fmt: skip
