import jax
import jax.numpy as jnp
import numpy as np
import pytest

import nmpc_jax as nj

V = nj.delfimx()


def sat_c(a):
    return nj.smooth_saturation(a, V.n_c_min, V.n_c_max, V.eps)


def test_identity_inside_and_bounded_outside():
    a = jnp.linspace(V.n_c_min + V.eps, V.n_c_max - V.eps, 101)
    np.testing.assert_array_equal(sat_c(a), a)
    wild = jnp.concatenate([jnp.linspace(-1e6, 1e6, 2001), jnp.array([-1e300, 1e300])])
    s = sat_c(wild)
    assert bool(jnp.all((s >= V.n_c_min) & (s <= V.n_c_max)))
    assert float(sat_c(jnp.array(1e9))) == pytest.approx(V.n_c_max, abs=1e-6)
    assert float(sat_c(jnp.array(-1e9))) == pytest.approx(V.n_c_min, abs=1e-6)


def test_c1_at_thresholds_and_monotone():
    grad = jax.vmap(jax.grad(sat_c))
    for threshold in (V.n_c_min + V.eps, V.n_c_max - V.eps):
        for h in (1e-6, 1e-8):
            left, right = sat_c(jnp.array(threshold - h)), sat_c(jnp.array(threshold + h))
            assert abs(float(right - left)) <= 2 * h * (1 + 1e-6)
            g = grad(jnp.array([threshold - h, threshold + h]))
            np.testing.assert_allclose(g, 1.0, atol=1e-5)
    a = jnp.linspace(-200.0, 300.0, 5001)
    assert bool(jnp.all(jnp.diff(sat_c(a)) > 0))
    assert bool(jnp.all(grad(a) > 0))


def test_modes_keep_propellers_valid_for_any_input():
    n = jax.random.uniform(jax.random.PRNGKey(0), (20000, 2), minval=-1e4, maxval=1e4)
    n = jnp.concatenate([n, 300 * jax.random.normal(jax.random.PRNGKey(1), (20000, 2))])
    n_bar = jax.vmap(lambda x: nj.saturate(V, x))(n)
    assert bool(jnp.all(jnp.isfinite(n_bar)))
    assert bool(jnp.all(jnp.abs(n_bar[:, 1]) <= n_bar[:, 0]))
    props = nj.propeller_speeds(n_bar)
    assert bool(jnp.all((props >= 0.0) & (props <= V.n_max)))
    assert bool(jnp.all((n_bar[:, 0] >= V.n_c_min) & (n_bar[:, 0] <= V.n_c_max)))


def test_differential_mode_identity_inside_its_range():
    n = jnp.array([60.0, 25.0])
    np.testing.assert_array_equal(nj.saturate(V, n), n)


def test_hand_jacobian_matches_autodiff():
    pts = jnp.array(
        [[119.0, 0.5], [119.5, 3.0], [118.0, -1.2], [5.0, -20.0], [61.0, 70.0], [200.0, -3.0],
         [50.0, 10.0], [30.0, -40.0], [11.0, 10.5], [-50.0, 4.0]]
    )  # fmt: skip
    for n in pts:
        s, J = nj.saturate_with_jacobian(V, n)
        np.testing.assert_allclose(s, nj.saturate(V, n), rtol=0, atol=1e-13)
        np.testing.assert_allclose(J, jax.jacfwd(lambda x: nj.saturate(V, x))(n), atol=1e-12)
