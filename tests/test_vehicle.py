import jax
import jax.numpy as jnp
import numpy as np
import pytest

import nmpc_jax as nj
from nmpc_jax.model.craft import acceleration_jacobians
from nmpc_jax.model.integrators import rk4


def test_delfimx_derived_masses():
    v = nj.delfimx()
    assert (v.m11, v.m22, v.m33) == (447.0, 560.0, 489.0)


@pytest.mark.parametrize("name", ["delfimx", "delfimx_v1"])
def test_named_builtins(name):
    values = nj.load_vehicle(name)._asdict()
    assert nj.vehicle_from_mapping(values) == nj.load_vehicle(name) == getattr(nj, name)()


def test_version_2_changes_only_the_arm_and_the_yaw_damping():
    v2, v1 = nj.delfimx()._asdict(), nj.delfimx_v1()._asdict()
    changed = {k: (v1[k], v2[k]) for k in v2 if v1[k] != v2[k]}
    assert changed == {"N_r": (-420.0, -350.0), "l": (0.75, 1.0)}


def test_top_speed_about_2_38():
    v = nj.delfimx()
    # surge balance at n_c = n_max, n_d = 0: X_u u + X_uu u² + 2 k_T n_max² = 0
    u = np.roots([-v.X_uu, -v.X_u, -2 * v.k_T * v.n_max**2]).max()
    assert u == pytest.approx(2.38, abs=0.01)
    acc = nj.body_acceleration(v, jnp.array([u, 0.0, 0.0]), jnp.array([v.n_max, 0.0]))
    np.testing.assert_allclose(acc, 0.0, atol=1e-10)


def test_bad_vehicle_fields_are_named():
    good = nj.delfimx()._asdict()
    with pytest.raises(ValueError, match="unknown field.*'mass'"):
        nj.vehicle_from_mapping({**good, "mass": 1.0})
    with pytest.raises(ValueError, match=r"vehicle\.m: must be > 0"):
        nj.vehicle_from_mapping({**good, "m": -1.0})
    with pytest.raises(ValueError, match=r"vehicle\.k_T"):
        nj.vehicle_from_mapping({**good, "k_T": "fast"})
    with pytest.raises(ValueError, match=r"vehicle\.Y_v: must be ≤ 0"):
        nj.vehicle_from_mapping({**good, "Y_v": 5.0})
    with pytest.raises(ValueError, match="missing"):
        nj.vehicle_from_mapping({k: x for k, x in good.items() if k != "l"})
    span = good["n_c_max"] - good["n_c_min"]  # ε fits twice in the common range, no more
    with pytest.raises(ValueError, match=r"vehicle\.eps: must be in \(0, \(n_c_max − n_c_min\)/2"):
        nj.vehicle_from_mapping({**good, "eps": 0.51 * span})
    assert nj.vehicle_from_mapping({**good, "eps": 0.5 * span}).eps == 0.5 * span
    with pytest.raises(ValueError, match="unknown vehicle 'delfim_x'"):
        nj.load_vehicle("delfim_x")
    assert nj.load_vehicle("delfimx") == nj.delfimx()


def test_hand_jacobians_match_autodiff():
    v = nj.delfimx()
    keys = jax.random.split(jax.random.PRNGKey(3), 5)
    for key in keys:
        k1, k2 = jax.random.split(key)
        nu = jax.random.normal(k1, (3,)) * jnp.array([1.0, 0.3, 0.2])
        n = jnp.array([60.0, 0.0]) + 20 * jax.random.normal(k2, (2,))
        a_nu, a_n = acceleration_jacobians(v, nu, n)
        np.testing.assert_allclose(a_nu, jax.jacfwd(nj.body_acceleration, 1)(v, nu, n), atol=1e-14)
        np.testing.assert_allclose(a_n, jax.jacfwd(nj.body_acceleration, 2)(v, nu, n), atol=1e-14)


def test_plant_holds_each_trim_for_60_s():
    v = nj.delfimx()
    for speed, rate_deg in [(1.0, 0.0), (1.5, -3.0), (1.0, 1.6)]:
        t = nj.trim(v, speed, np.deg2rad(rate_deg))
        step = rk4(lambda s, n: nj.plant_vector_field(v, s, n, jnp.zeros(3)), 0.2, substeps=4)
        state = jnp.concatenate([jnp.zeros(3), t.nu])
        final = jax.lax.fori_loop(0, 300, lambda _, s: step(s, t.n), state)
        np.testing.assert_allclose(final[3:], t.nu, atol=1e-9)
        # a circle of radius V/r (or a straight line) at the trim speed
        assert float(final[2]) == pytest.approx(float(t.nu[2]) * 60.0, abs=1e-9)


def test_current_adds_to_inertial_velocity():
    v = nj.delfimx()
    state = jnp.array([0.0, 0.0, 0.5, 1.0, 0.1, 0.0])
    current = jnp.array([-0.1, 0.2, 0.0])
    d = nj.plant_vector_field(v, state, jnp.array([50.0, 0.0]), current)
    np.testing.assert_allclose(d[:3], nj.rotation(0.5) @ state[3:] + current, atol=1e-15)


def test_rk4_is_fourth_order():
    # ẋ = −x: error ratio when halving the step → 2⁴
    f = lambda x, u: -x
    errs = []
    for sub in (10, 20):
        step = rk4(f, 1.0, substeps=sub)
        errs.append(abs(float(step(jnp.array(1.0), None)) - np.exp(-1.0)))
    assert errs[0] / errs[1] == pytest.approx(16.0, rel=0.05)
