"""Sensors, the current EKF and the online current-aware trims (docs/currents.md).

Float64, small: open-loop filter runs of a few hundred samples, closed loops with the LQR
(no solve) of 30 samples, one short NMPC loop with N = 5.
"""

import importlib
import pathlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

import nmpc_jax as nj
from experiments import builders

TS = 0.2
CURRENT = jnp.asarray([0.3, -0.2, 0.0])
GNSS_NOISE = jnp.asarray([0.1, 0.1, 0.01, 0.02, 0.02, 0.005])
ROOT = pathlib.Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def vehicle():
    return nj.delfimx()


def _open_loop_truth(ekf, key, steps, command, process=True):
    """Truth from the filter's own model (process noise Q when `process`), and measurements
    with its R: (states (steps, 8), measurements (steps, 6))."""
    z0 = jnp.asarray([0.0, 0.0, 0.3, 1.0, 0.0, 0.0, *CURRENT[:2]])
    q = jnp.asarray(ekf.process_noise) if process else jnp.zeros(8)
    r = jnp.asarray(ekf.measurement_noise)

    def body(z, k):
        kw, kv = jax.random.split(jax.random.fold_in(key, k))
        y = ekf.observation(z) + r * jax.random.normal(kv, (6,))
        z_next = ekf.transition(z, command(k)) + q * jax.random.normal(kw, (8,))
        return z_next, (z, y)

    _, (zs, ys) = jax.lax.scan(body, z0, jnp.arange(steps))
    return zs, ys


def _run_filter(ekf, ys, command, initial=None):
    """The filter over ys: posterior means (K, 8), covariances (K, 8, 8), skipped (K,)."""

    def body(prior, k):
        post, skipped = ekf.update(prior, ys[k])
        return ekf.predict(post, command(k)), (post.mean, post.cov, skipped)

    prior = ekf.init(ys[0]) if initial is None else initial
    _, out = jax.lax.scan(body, prior, jnp.arange(ys.shape[0]))
    return out


def _turning(k):
    """Modes n = [n_c, n_d] that weave: the craft turns both ways (the current observable)."""
    return jnp.stack([jnp.asarray(55.0), 8.0 * jnp.sin(0.02 * jnp.asarray(k, float))])


def test_gnss_measurement_model_against_hand_computation():
    z = jnp.asarray([3.0, -2.0, 0.7, 1.2, -0.1, 0.03])
    vf = jnp.asarray([-0.1, 0.2, 0.0])
    y = nj.measurement_model("gnss", z, vf)
    c, s = np.cos(0.7), np.sin(0.7)
    expected = [3.0, -2.0, 0.7, c * 1.2 - s * -0.1 - 0.1, s * 1.2 + c * -0.1 + 0.2, 0.03]
    np.testing.assert_allclose(np.asarray(y), expected, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(np.asarray(nj.measurement_model("paper", z, vf)), z)
    sensors = nj.Sensors(GNSS_NOISE, suite="gnss")
    s8 = jnp.concatenate([z, jnp.asarray([50.0, 50.0])])
    noisy = sensors.measure(s8, vf, jax.random.PRNGKey(3))
    draw = jax.random.normal(jax.random.PRNGKey(3), (6,))
    np.testing.assert_allclose(np.asarray(noisy), np.asarray(y + GNSS_NOISE * draw), atol=1e-14)


@pytest.mark.parametrize("suite", ["paper", "gnss"])
def test_current_estimate_converges_from_a_wrong_guess(vehicle, suite):
    ekf = nj.CurrentEKF(
        vehicle,
        TS,
        measurement_noise=GNSS_NOISE if suite == "gnss" else jnp.full(6, 1e-3),
        initial_current=jnp.asarray([-0.3, 0.3]),
        suite=suite,
    )
    _, ys = _open_loop_truth(ekf, jax.random.PRNGKey(0), 600, _turning, process=False)
    means, covs, skipped = _run_filter(ekf, ys, _turning)
    miss = np.linalg.norm(np.asarray(means[:, 6:8]) - np.asarray(CURRENT[:2]), axis=1)
    assert miss[0] > 0.5  # the guess is wrong by ~0.7 m/s
    tol = 0.02 if suite == "gnss" else 1e-3
    assert np.all(miss[-100:] < tol), miss[-100:].max()
    assert not np.any(np.asarray(skipped))
    # the filter's own uncertainty shrinks and covers the error
    std = np.sqrt(np.asarray(covs[-1])[[6, 7], [6, 7]])
    assert np.all(std < 0.5 * np.asarray(ekf.initial_std)[6:])


def test_the_filter_state_is_read_through_names():
    """`EKFState`'s accessors name the entries of ẑ = [η̂, ν̂_r, V̂_f] (and diag(P)), on one
    state and on a record with a leading axis."""
    z = jnp.arange(1.0, 9.0)
    P = jnp.diag(z) + 0.1
    for state, lead in (
        (nj.EKFState(z, P), ()),
        (nj.EKFState(jnp.stack([z, -z]), jnp.stack([P, 2 * P])), (2,)),
    ):
        mean = np.asarray(state.mean)
        np.testing.assert_array_equal(state.pose, mean[..., :3])
        np.testing.assert_array_equal(state.velocity, mean[..., 3:6])
        np.testing.assert_array_equal(state.current, mean[..., 6:8])
        np.testing.assert_array_equal(state.motion, mean[..., :6])
        np.testing.assert_array_equal(
            state.variance, np.diagonal(np.asarray(state.cov), axis1=-2, axis2=-1)
        )
        assert state.variance.shape == (*lead, 8)
    np.testing.assert_array_equal(nj.EKFState(z, P).variance, z + 0.1)


@pytest.mark.slow
def test_nees_lies_in_its_chi_square_band(vehicle):
    """With the truth drawn from the filter's own model (Q, R), the normalised estimation error
    squared ε_k = eᵀP⁻¹e, averaged over R runs and K samples, has R K ε̄ ~ χ²(8 R K)."""
    ekf = nj.CurrentEKF(
        vehicle,
        TS,
        measurement_noise=GNSS_NOISE,
        process_noise=jnp.asarray([2e-2, 2e-2, 2e-3, 1e-2, 1e-2, 2e-3, 2e-3, 2e-3]),
        initial_current=jnp.asarray([0.0, 0.0]),
        suite="gnss",
    )
    runs, steps, skip = 8, 200, 50

    def one(key):
        zs, ys = _open_loop_truth(ekf, key, steps, _turning)
        # the initial estimate drawn from its own prior, so the whole record is consistent
        std0 = jnp.asarray(ekf.initial_std)
        mean0 = zs[0] + std0 * jax.random.normal(jax.random.fold_in(key, 9999), (8,))
        prior = nj.EKFState(mean0, jnp.diag(std0**2))
        means, covs, _ = _run_filter(ekf, ys, _turning, prior)
        e = zs - means
        e = e.at[:, 2].set(nj.wrap_angle(e[:, 2]))
        return jax.vmap(lambda err, P: err @ jnp.linalg.solve(P, err))(e, covs)

    nees = np.asarray(jax.vmap(one)(jax.random.split(jax.random.PRNGKey(1), runs)))[:, skip:]
    # per sample, the ensemble mean over the runs: runs · ε̄_k ~ χ²(8 runs) (Bar-Shalom's test)
    lo, hi = stats.chi2.ppf([0.025, 0.975], 8 * runs) / runs
    per_step = nees.mean(axis=0)
    inside = np.mean((per_step > lo) & (per_step < hi))
    assert inside >= 0.9, (inside, lo, hi, per_step.min(), per_step.max())
    # and the average over runs and samples, a χ²(8 runs K)/(runs K) up to the time correlation
    assert 7.0 < nees.mean() < 9.0, nees.mean()


def test_nan_measurements_skip_the_update(vehicle):
    ekf = nj.CurrentEKF(vehicle, TS, measurement_noise=GNSS_NOISE, suite="gnss")
    _, ys = _open_loop_truth(ekf, jax.random.PRNGKey(2), 120, _turning, process=False)
    bad = np.zeros(120, bool)
    bad[[10, 11, 40, 90]] = True
    ys = ys.at[10].set(jnp.nan).at[11, 3].set(jnp.inf).at[40, 0].set(jnp.nan)
    ys = ys.at[90, 5].set(-jnp.inf)
    means, covs, skipped = _run_filter(ekf, ys, _turning)
    np.testing.assert_array_equal(np.asarray(skipped), bad)
    assert np.all(np.isfinite(np.asarray(means))) and np.all(np.isfinite(np.asarray(covs)))
    # a skipped update leaves the prior: the covariance grew over the gap instead of shrinking
    assert float(covs[11][6, 6]) > float(covs[9][6, 6]) * 0.999


def test_online_trims_equal_the_offline_current_aware_reference():
    """At the true current, the online rule equals `piecewise_reference(current_aware=True)` on
    the paper's reference, sample for sample (version 1 exercises the projection)."""
    current = [-0.1, 0.2, 0.0]
    for v in (nj.delfimx(), nj.delfimx_v1()):
        ground = nj.piecewise_reference(v, nj.paper_sections(), TS, 30)
        aware = nj.piecewise_reference(
            v, nj.paper_sections(), TS, 30, current=current, current_aware=True
        )
        stages = jax.jit(nj.current_aware_stages)(v, ground.eta, ground.nu, jnp.asarray(current))
        np.testing.assert_allclose(np.asarray(stages.eta), np.asarray(aware.eta), atol=1e-12)
        np.testing.assert_allclose(np.asarray(stages.nu), np.asarray(aware.nu), atol=1e-12)
        np.testing.assert_allclose(np.asarray(stages.n), np.asarray(aware.n), atol=1e-9)
        np.testing.assert_array_equal(np.asarray(stages.feasible), np.asarray(aware.feasible))
    assert (~np.asarray(aware.feasible)).sum() == 289  # version 1: projected samples
    # the window version at a traced k
    v = nj.delfimx()
    ground = nj.piecewise_reference(v, nj.paper_sections(), TS, 30)
    aware = nj.piecewise_reference(
        v, nj.paper_sections(), TS, 30, current=current, current_aware=True
    )
    k = 400
    ref_k, _ = jax.jit(nj.current_aware_reference, static_argnums=3)(
        v, ground, jnp.asarray(k), 30, jnp.asarray(current)
    )
    for field in ("eta", "nu", "n"):
        np.testing.assert_allclose(
            np.asarray(getattr(ref_k, field))[k : k + 31],
            np.asarray(getattr(aware, field))[k : k + 31],
            atol=1e-9,
        )


def _lqr_loop_parts(vehicle):
    ref = nj.piecewise_reference(vehicle, nj.paper_sections(), TS, 5)
    trims = nj.section_trims(vehicle, nj.paper_sections())
    prob = nj.TrackingProblem(vehicle=vehicle, horizon=5, sample_time=TS, integral=True,
                              weights=nj.default_weights(True))  # fmt: skip
    lqr = nj.LQRSwitching.from_trims(prob, trims, integral_limit=10.0, integral_gate=2.0)
    plant = nj.Plant(vehicle, current=jnp.asarray([-0.1, 0.2, 0.0]))
    s0 = nj.plant_initial_state(plant, jnp.asarray([0.0, -1.0, -0.5]), jnp.asarray([0.8, 0, 0]),
                                ref.n[0])  # fmt: skip
    sensors = nj.Sensors(GNSS_NOISE, suite="gnss")
    ekf = nj.CurrentEKF(vehicle, TS, measurement_noise=GNSS_NOISE, suite="gnss")
    return lqr, plant, ref, s0, sensors, ekf, prob


@pytest.mark.slow
def test_closed_loop_with_estimator_vmap_equals_loop(vehicle):
    lqr, plant, ref, s0, sensors, ekf, _ = _lqr_loop_parts(vehicle)
    keys = jax.random.split(jax.random.PRNGKey(5), 3)
    run = lambda key: nj.closed_loop(
        lqr, plant, ref, s0, key, steps=30, sensors=sensors, estimator=ekf
    )
    batched = jax.vmap(run)(keys)
    for i, key in enumerate(keys):
        one = run(key)
        for field in ("state", "estimate", "estimate_var", "command", "eta_ref", "trim_n"):
            np.testing.assert_allclose(
                np.asarray(getattr(batched, field))[i],
                np.asarray(getattr(one, field)),
                rtol=1e-10,
                atol=1e-10,
                err_msg=field,
            )
    assert batched.estimate.shape == (3, 30, 8) and batched.skipped.shape == (3, 30)
    m = nj.tracking_metrics(one, TS, settle_time=2.0, solver=False, current=plant.current)
    assert np.isfinite(m["current_estimate_error_rms_after_30s_mps"])
    assert m["estimate_updates_skipped"] == 0
    # without an estimator the records are empty
    plain = nj.closed_loop(lqr, plant, ref, s0, steps=30)
    assert plain.estimate is None and plain.skipped is None
    assert "current_estimate_error_rms_after_30s_mps" not in nj.tracking_metrics(
        plain, TS, solver=False, current=plant.current
    )


@pytest.mark.slow
def test_batched_closed_loop_with_estimator_equals_closed_loop(vehicle):
    """batched_closed_loop passes the sensors and the estimator to every run: two plants
    (different currents), each run equal to its own closed_loop; a gnss suite without an
    estimator is refused there too."""
    lqr, plant, ref, s0, sensors, ekf, _ = _lqr_loop_parts(vehicle)
    other = nj.Plant(vehicle, current=jnp.asarray([0.2, 0.1, 0.0]))
    plants = nj.stack_pytrees([plant, other])
    keys = jax.random.split(jax.random.PRNGKey(3), 2)
    traj = nj.batched_closed_loop(
        lqr, plants, ref, s0, keys, steps=20, sensors=sensors, estimator=ekf, vectorize=1
    )
    for i, p in enumerate((plant, other)):
        one = nj.closed_loop(lqr, p, ref, s0, keys[i], steps=20, sensors=sensors, estimator=ekf)
        for field in ("state", "estimate", "skipped", "command", "eta_ref"):
            np.testing.assert_allclose(
                np.asarray(getattr(traj, field))[i], np.asarray(getattr(one, field)),
                rtol=1e-10, atol=1e-10, err_msg=field,
            )  # fmt: skip
    with pytest.raises(ValueError, match="sensors.suite"):
        nj.batched_closed_loop(lqr, plants, ref, s0, keys, steps=5, sensors=sensors)


def test_closed_loop_with_nan_measurements_stays_finite(vehicle):
    """A plant whose measurement noise is NaN on one channel: every update is skipped, the
    estimate is the model's prediction and stays finite (and the controller runs)."""
    lqr, plant, ref, s0, _, ekf, _ = _lqr_loop_parts(vehicle)
    sensors = nj.Sensors(GNSS_NOISE, suite="gnss")
    # a broken channel (tree_map rebuilds the pytree without its check)
    sensors = jax.tree_util.tree_map(lambda a: a.at[4].set(jnp.nan), sensors)
    traj = nj.closed_loop(lqr, plant, ref, s0, steps=20, sensors=sensors, estimator=ekf)
    assert np.all(np.asarray(traj.skipped))
    assert np.all(np.isfinite(np.asarray(traj.estimate)))
    assert np.all(np.isfinite(np.asarray(traj.estimate_var)))
    assert np.all(np.isfinite(np.asarray(traj.state)))


def test_nmpc_estimated_loop_runs(vehicle):
    _, plant, ref, s0, _, _, prob = _lqr_loop_parts(vehicle)
    ekf = nj.CurrentEKF(vehicle, TS)
    nmpc = nj.NMPC(prob, nj.BFGSOptions(max_iterations=20), integral_limit=10.0,
                   integral_gate=2.0)  # fmt: skip
    traj = nj.closed_loop(nmpc, plant, ref, s0, steps=15, estimator=ekf)
    miss = np.linalg.norm(np.asarray(traj.estimate)[-1, 6:8] - np.asarray(plant.current[:2]))
    assert miss < 1e-3  # the paper suite, noise-free: the current is read off η̇ − J ν_r
    assert np.all(np.asarray(traj.command)[:, 0] >= np.abs(np.asarray(traj.command)[:, 1]))


def test_sensor_and_estimator_checks(vehicle):
    with pytest.raises(ValueError, match="sensors.suite"):
        nj.Sensors(suite="sonar")
    with pytest.raises(ValueError, match="sensors.noise"):
        nj.Sensors(jnp.asarray([0.1, 0.1, 0.01, 0.02, 0.02, -1.0]), suite="gnss")
    with pytest.raises(ValueError, match="estimator.process_noise"):
        nj.CurrentEKF(vehicle, process_noise=jnp.zeros(8))
    with pytest.raises(ValueError, match="estimator.initial_current"):
        nj.CurrentEKF(vehicle, initial_current=jnp.zeros(3))
    with pytest.raises(ValueError, match="estimator.suite"):
        nj.CurrentEKF(vehicle, suite="sonar")
    for bad in (0.0, float("nan"), float("inf"), "0.2"):
        with pytest.raises(ValueError, match="^estimator.sample_time: must be a finite number"):
            nj.CurrentEKF(vehicle, sample_time=bad)
    lqr, plant, ref, s0, sensors, ekf, _ = _lqr_loop_parts(vehicle)
    with pytest.raises(ValueError, match="sensors.suite"):
        nj.closed_loop(lqr, plant, ref, s0, steps=5, sensors=sensors)
    with pytest.raises(ValueError, match="estimator.suite"):
        nj.closed_loop(lqr, plant, ref, s0, steps=5, estimator=ekf)


@pytest.fixture
def config():
    return importlib.import_module("experiments.config")


def _compose(overrides):
    from hydra import compose, initialize_config_dir

    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base=None):
        return compose(config_name="track", overrides=["controller.horizon=5", *overrides])


@pytest.mark.parametrize(
    "overrides, key",
    [
        (["sensors=gnss"], "sensors.suite"),  # gnss with the blind modes
        (["sensors=gnss", "current=paper", "current.modes=[estimated]", "sensors.noise=[1,2]"],
         "sensors.noise"),
        (["current=paper", "current.modes=[estimated]", "sensors.suite=sonar"], "sensors.suite"),
        (["current=paper", "current.modes=[estimated]",
          "estimator.process_noise=[1,1,1,1,1,1,1,0]"], "estimator.process_noise"),
        (["current=paper", "current.modes=[estimated]", "estimator.initial_current=[0]"],
         "estimator.initial_current"),
        (["current=paper", "current.modes=[estimated]", "estimator.noise_floor=0"],
         "estimator.noise_floor"),
        (["current=paper", "current.modes=[guessed]"], "current.modes"),
    ],
)  # fmt: skip
def test_config_errors_name_their_key(config, overrides, key):
    typed = config.to_object(_compose(overrides))
    with pytest.raises(ValueError, match=f"^{key}:"):
        config.validate(typed)


def test_estimated_config_builds(config):
    typed = config.to_object(
        _compose(["sensors=gnss", "current=paper", "current.modes=[estimated]"])
    )
    config.validate(typed)
    vehicle = builders.build_vehicle(typed.vehicle)
    (case,) = config.cases(typed)
    assert case.name == "current_estimated"
    ekf = builders.build_estimator(typed, vehicle, case)
    assert ekf.suite == "gnss"
    np.testing.assert_allclose(np.asarray(ekf.measurement_noise), np.asarray(GNSS_NOISE))
    sensors = builders.build_sensors(typed)
    assert sensors.suite == "gnss"
    paper = config.to_object(_compose(["current=paper", "current.modes=[estimated]"]))
    assert builders.build_sensors(paper) is None  # the plant's measure, as before
    noisy = config.to_object(_compose(["sensors.noise=[0.1,0.2,0.01,0.02,0.03,0.004]"]))
    config.validate(noisy)
    plant = builders.build_plant(noisy, vehicle, config.cases(noisy)[0])
    np.testing.assert_array_equal(np.asarray(plant.pose_noise), [0.1, 0.2, 0.01])
    np.testing.assert_array_equal(np.asarray(plant.velocity_noise), [0.02, 0.03, 0.004])
    assert builders.build_estimator(paper, vehicle, config.cases(paper)[0]).suite == "paper"


def test_riccati_split_terminal_weight(vehicle):
    """P of `riccati_split`: the no-integral DARE's P on [ν_e, η_e, x_n], Q's block on x_i."""
    split = nj.bryson_weights(True, vehicle=vehicle, terminal="riccati_split")
    inner = nj.bryson_weights(False, vehicle=vehicle)
    keep = np.r_[0:6, 8:10]
    P = np.asarray(split.P)
    np.testing.assert_allclose(P[np.ix_(keep, keep)], np.asarray(inner.P), rtol=1e-12)
    np.testing.assert_allclose(P[6:8, 6:8], np.asarray(split.Q)[6:8, 6:8], rtol=0)
    assert np.all(P[6:8, keep] == 0) and np.all(P[keep, 6:8] == 0)
    nj.TrackingProblem(vehicle=vehicle, horizon=3, weights=split)  # SPD, accepted
    with pytest.raises(ValueError, match="weights.terminal"):
        nj.bryson_weights(True, vehicle=vehicle, terminal="lqr")


@pytest.mark.slow
def test_filter_is_differentiable_and_jitted_once(vehicle):
    """d(final current estimate)/d(initial guess) by AD equals central differences; a second
    call with new leaf values does not recompile."""
    ekf = nj.CurrentEKF(vehicle, TS, measurement_noise=GNSS_NOISE, suite="gnss")
    _, ys = _open_loop_truth(ekf, jax.random.PRNGKey(4), 30, _turning, process=False)

    @jax.jit
    def final(guess, ys):
        f = nj.CurrentEKF(vehicle, TS, measurement_noise=GNSS_NOISE, initial_current=guess,
                          suite="gnss")  # fmt: skip
        means, _, _ = _run_filter(f, ys, _turning)
        return means[-1, 6]

    guess = jnp.asarray([0.1, -0.1])
    grad = jax.grad(final)(guess, ys)
    h = 1e-6
    fd = [(final(guess.at[i].add(h), ys) - final(guess.at[i].add(-h), ys)) / (2 * h)
          for i in range(2)]  # fmt: skip
    np.testing.assert_allclose(np.asarray(grad), np.asarray(fd), rtol=1e-5, atol=1e-9)
    size = final._cache_size()
    final(guess + 0.05, ys + 0.0)
    assert final._cache_size() == size
