"""The vehicle interface (`nmpc_jax.model.craft`) with its second implementation, the Otter:
dispatch, the AD Jacobians it falls back on, the Otter's trims, AD against the adjoint sweep, the
plant's lag and clip, the Gauss–Newton solver against BFGS, the config's validation, and the
craft-generic model mismatch."""

import dataclasses
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import STATE_SCALE, active_bounds
from test_otter import REF

import nmpc_jax as nj
from nmpc_jax.model.craft import acceleration_jacobians
from nmpc_jax.model.mismatch import model_coefficients, scale_coefficients

OTTER = nj.otter()


def test_both_crafts_implement_the_interface():
    assert nj.is_craft(nj.delfimx()) and nj.is_craft(OTTER) and not nj.is_craft(object())
    with pytest.raises(ValueError, match="vehicle: expected a craft"):
        nj.TrackingProblem(vehicle=object(), horizon=2)
    with pytest.raises(ValueError, match="plant.vehicle: expected a craft"):
        nj.Plant(object())


def test_the_problem_refuses_a_craft_the_error_model_does_not_support():
    class Wide(nj.Vehicle):
        input_dim = 3

    with pytest.raises(ValueError, match=r"vehicle\.input_dim: must be 2, .*Wide\), got 3"):
        nj.TrackingProblem(vehicle=Wide(*nj.delfimx()), horizon=2)


def test_public_functions_dispatch_to_the_otter():
    nu, n = jnp.array([1.1, -0.1, 0.05]), jnp.array([70.0, -30.0])
    np.testing.assert_array_equal(nj.body_acceleration(OTTER, nu, n), OTTER.acceleration(nu, n))
    wide = jnp.array([150.0, -150.0])
    np.testing.assert_array_equal(nj.saturate(OTTER, wide), OTTER.saturate(wide))
    np.testing.assert_allclose(
        nj.actuator_command(OTTER, wide), [OTTER.n_max, OTTER.n_min], rtol=0, atol=0
    )


def test_ad_jacobians_against_central_differences():
    """The Jacobians the error model takes for a craft without hand-derived ones (forward AD)
    against central differences, with both propellers in their soft zones."""
    nu, n = jnp.array([1.2, 0.15, -0.2]), jnp.array([103.5, -101.2])
    a_nu, a_n = acceleration_jacobians(OTTER, nu, n)
    sat, dsat = nj.saturate_with_jacobian(OTTER, n)
    np.testing.assert_array_equal(sat, nj.saturate(OTTER, n))
    h = 1e-6
    for j in range(3):
        e = jnp.zeros(3).at[j].set(h)
        fd = nj.body_acceleration(OTTER, nu + e, n) - nj.body_acceleration(OTTER, nu - e, n)
        np.testing.assert_allclose(a_nu[:, j], fd / (2 * h), rtol=1e-7, atol=1e-9)
    for j in range(2):
        e = jnp.zeros(2).at[j].set(h)
        fd = nj.body_acceleration(OTTER, nu, n + e) - nj.body_acceleration(OTTER, nu, n - e)
        np.testing.assert_allclose(a_n[:, j], fd / (2 * h), rtol=1e-7, atol=1e-11)
        fd = nj.saturate(OTTER, n + e) - nj.saturate(OTTER, n - e)
        np.testing.assert_allclose(dsat[:, j], fd / (2 * h), rtol=1e-7, atol=1e-11)
    assert 0 < float(dsat[0, 0]) < 0.9 and float(dsat[0, 1]) == 0.0  # in the soft zone


@pytest.mark.parametrize(
    "speed, yaw_deg", [(1.0, 0.0), (1.0, 4.0), (1.2, -6.0), (0.6, 12.0), (2.0, 3.0)]
)
def test_otter_trims_are_equilibria_of_the_independent_model(speed, yaw_deg):
    """The trim (ν, n) makes the numpy 6-DOF evaluation of otter.py's matrices (test_otter's
    REF) vanish in surge, sway and yaw, at the requested speed and yaw rate."""
    t = nj.trim(OTTER, speed, math.radians(yaw_deg))
    nu, n = np.asarray(t.nu), np.asarray(t.n)
    assert math.hypot(nu[0], nu[1]) == pytest.approx(speed, rel=1e-12)
    assert nu[2] == pytest.approx(math.radians(yaw_deg), rel=1e-12)
    force = REF.forces(nu, n)
    assert np.max(np.abs(force)) < 1e-9 * (1 + np.max(np.abs(REF.forces(nu, np.zeros(2)))))
    if yaw_deg == 0.0:  # closed form: 2 k_pos n² = −X_u V
        n_star = math.sqrt(-OTTER.X_u * speed / (2 * OTTER.k_pos))
        np.testing.assert_allclose(n, [n_star, n_star], rtol=1e-12)
        assert nu[1] == 0.0
    elif speed < 1.5:  # turning to starboard needs the port propeller faster, and the reverse
        assert np.sign(n[0] - n[1]) == np.sign(yaw_deg)
    else:  # at 2 m/s the Munk moment turns the craft more than needed: counter-thrust
        assert np.sign(n[0] - n[1]) == -np.sign(yaw_deg)


def test_otter_trims_vectorise_and_name_the_limit():
    speeds, rates = jnp.array([1.0, 1.2, 0.6]), jnp.deg2rad(jnp.array([4.0, -6.0, 12.0]))
    batch, _ = jax.vmap(lambda V, r: nj.trim_unchecked(OTTER, V, r))(speeds, rates)
    for i in range(3):
        one = nj.trim(OTTER, float(speeds[i]), float(rates[i]))
        np.testing.assert_allclose(batch.n[i], one.n, rtol=1e-13)
    with pytest.raises(nj.InfeasibleTrimError, match="port propeller .* n_max − eps"):
        nj.trim(OTTER, 3.2, 0.0)  # beyond U_max = 3.09 m/s
    with pytest.raises(nj.InfeasibleTrimError, match="port propeller at 180.69 rad/s"):
        nj.trim(OTTER, 0.5, math.radians(40.0))  # a spin: the outer propeller beyond n_max
    with pytest.raises(nj.InfeasibleTrimError, match="speed must be a finite number > 0"):
        nj.trim(OTTER, 0.0, 0.0)


def _otter_case(seed, horizon, integral, bounds=None):
    """An Otter problem with a change of trim mid-horizon, random U: (N, 2) and x0."""
    prob = nj.TrackingProblem(vehicle=OTTER, horizon=horizon, integral=integral,
                              bounds=bounds, current=jnp.array([-0.1, 0.2, 0.0]))  # fmt: skip
    t1, t2 = nj.trim(OTTER, 1.0, 0.0), nj.trim(OTTER, 1.2, math.radians(-6.0))
    r1, r2 = nj.constant_reference(prob, t1), nj.constant_reference(prob, t2)
    cut = (horizon + 1) // 2
    ref = jax.tree_util.tree_map(lambda a, b: jnp.concatenate([a[:cut], b[cut:]]), r1, r2)
    k1, k2 = jax.random.split(jax.random.PRNGKey(seed))
    U = 25.0 * jax.random.normal(k1, (horizon, 2))  # the propellers reach their soft zones
    x0 = jax.random.normal(k2, (prob.state_dim,)) * jnp.asarray(STATE_SCALE[integral])
    return prob, U, x0.at[-2].set(45.0), ref


def test_ad_and_adjoint_agree_on_the_otter(integral=True):
    """One case, integral action and active F_S penalties (the AD Jacobians of every stage)."""
    nx = nj.state_dim(integral)
    bounds = active_bounds(nx, lateral=0.2)
    prob, U, x0, ref = _otter_case(1 + integral, 10, integral, bounds)
    J_ad, g_ad = nj.ad_value_and_gradient(prob, U, x0, ref)
    J_adj, g_adj = nj.adjoint_value_and_gradient(prob, U, x0, ref)
    assert float(J_adj) == pytest.approx(float(J_ad), rel=1e-14)
    assert float(jnp.linalg.norm(g_ad - g_adj) / jnp.linalg.norm(g_ad)) < 1e-10
    n_bar = jax.vmap(lambda u, n: nj.saturate(OTTER, u + n))(U, ref.n[:-1])
    assert float(jnp.max(jnp.abs(n_bar))) > OTTER.n_max - OTTER.eps  # saturation reached


@pytest.mark.slow
def test_gauss_newton_and_bfgs_reach_the_same_otter_optimum():
    prob, _, x0, ref = _otter_case(3, 8, True)
    U0 = jnp.zeros((8, 2))
    gn = nj.gauss_newton_solve(
        prob, U0, x0, ref, nj.GaussNewtonOptions(cost_tol=0.0, grad_tol=1e-9, max_iterations=100)
    )
    bfgs = nj.bfgs_solve(
        prob, U0, x0, ref, nj.BFGSOptions(cost_tol=0.0, grad_tol=1e-9, max_iterations=500)
    )
    assert int(gn.result) == nj.Result.CONVERGED, nj.result_name(gn.result)
    assert float(gn.cost) == pytest.approx(float(bfgs.cost), rel=1e-9)
    assert float(gn.cost) < 0.5 * float(nj.horizon_cost(prob, U0, x0, ref))


def test_otter_plant_lags_and_clips_its_propellers():
    """The plant's default lag is the Otter's T_n; a command beyond the box is clipped."""
    plant = nj.Plant(OTTER)
    assert plant.motor_time_constant == OTTER.T_n
    t = nj.trim(OTTER, 1.0, 0.0)
    s0 = nj.plant_initial_state(plant, jnp.zeros(3), t.nu, t.n)
    step = nj.plant_step(plant, s0, jnp.array([200.0, -200.0]), 0.2)
    target = np.array([OTTER.n_max, OTTER.n_min])
    # ȧ = (a_cmd − a)/T_n, exact solution after 0.2 s = 2 T_n (RK4, 4 sub-steps: ~1e-3)
    want = target + (np.asarray(t.n) - target) * math.exp(-0.2 / OTTER.T_n)
    np.testing.assert_allclose(step.state[6:], want, rtol=2e-3)
    assert bool(OTTER.invalid_commands(jnp.array([[200.0, 0.0]]))[0])


def test_otter_config_names_the_bad_field():
    from test_experiments import typed_config as typed

    config = pytest.importorskip("experiments.config")
    builders = pytest.importorskip("experiments.builders")
    cfg = typed("track", ["vehicle=otter", "scenario=otter"])
    assert isinstance(builders.build_vehicle(cfg.vehicle), nj.Otter)
    assert builders.build_vehicle(cfg.vehicle) == OTTER
    with pytest.raises(ValueError, match=r"vehicle\.n_max: must be > 0"):
        builders.build_vehicle(typed("track", ["vehicle=otter", "vehicle.n_max=-1"]).vehicle)
    with pytest.raises(ValueError, match=r"vehicle\.k_T: not a parameter of craft otter"):
        builders.build_vehicle(typed("track", ["vehicle=otter", "vehicle.k_T=0.1"]).vehicle)
    with pytest.raises(ValueError, match=r"scenario.sections\[1\]: infeasible"):
        config.validate(typed("track", ["scenario=otter"]))  # the catamaran cannot fly it


# ------------------------------------------------------------------------ model mismatch


@pytest.mark.parametrize("craft", [nj.delfimx(), OTTER], ids=["catamaran", "otter"])
def test_perturb_vehicle_scales_exactly_the_model_coefficients(craft):
    """Each of the craft's model coefficients × (1 ± m), the pessimistic sign by default (its
    thrust coefficients −1, the rest +1); every other field bit-for-bit the nominal one."""
    names = model_coefficients(craft)
    thrust = {"k_T"} if isinstance(craft, nj.Vehicle) else {"k_pos", "k_neg"}
    assert thrust <= set(names) and len(names) == 10
    true = nj.perturb_vehicle(craft, 0.2)
    flipped = nj.perturb_vehicle(craft, 0.2, {names[0]: -1.0})
    if isinstance(craft, nj.Vehicle):
        fields = craft._fields
    else:
        fields = [f.name for f in dataclasses.fields(nj.Otter)]
    for name in fields:
        nominal = getattr(craft, name)
        sign = -1.0 if name in thrust else 1.0
        want = nominal * (1.0 + sign * 0.2) if name in names else nominal
        assert getattr(true, name) == want, name
        if name == names[0]:
            assert getattr(flipped, name) == nominal * 0.8
    # heavier, more damped, weaker: less surge acceleration at the same propeller speeds
    n, nu = craft.actuator_inputs(jnp.array([60.0, 60.0])), jnp.array([1.0, 0.0, 0.0])
    assert nj.body_acceleration(true, nu, n)[0] < nj.body_acceleration(craft, nu, n)[0]


def test_perturb_vehicle_names_a_mismatch_out_of_range():
    for bad in (-0.1, 1.0, float("nan"), "0.1"):
        with pytest.raises(ValueError, match=r"^mismatch: must be a finite number in \[0, 1\)"):
            nj.perturb_vehicle(OTTER, bad)


def test_perturb_vehicle_names_bad_signs_and_a_craft_without_coefficients():
    with pytest.raises(ValueError, match=r"signs: unknown field\(s\) \['k_T'\]; allowed"):
        nj.perturb_vehicle(OTTER, 0.1, {"k_T": 1.0})
    with pytest.raises(ValueError, match="signs: each sign must be"):
        nj.perturb_vehicle(OTTER, 0.1, {"C_d": 0.5})
    with pytest.raises(ValueError, match=r"factors: unknown field\(s\) \['m'\]"):
        scale_coefficients(OTTER, {"m": 2.0})

    class Bare(NamedTuple):
        k: float

    with pytest.raises(ValueError, match="declares no `model_coefficients`"):
        nj.perturb_vehicle(Bare(1.0), 0.1)


def test_otter_mismatch_reaches_the_plant_from_the_config():
    """scenario.plant.mismatch builds the Otter's perturbed plant (it was refused before)."""
    from test_experiments import typed_config as typed

    config = pytest.importorskip("experiments.config")
    builders = pytest.importorskip("experiments.builders")
    cfg = typed("track", ["vehicle=otter", "scenario=otter", "scenario.plant.mismatch=0.1"])
    config.validate(cfg)
    vehicle = builders.build_vehicle(cfg.vehicle)
    plant = builders.build_plant(cfg, vehicle, config.cases(cfg)[0])
    assert plant.vehicle == nj.perturb_vehicle(OTTER, 0.1) != OTTER
    assert plant.vehicle.C_d == OTTER.C_d * 1.1 and plant.vehicle.k_pos == OTTER.k_pos * 0.9
