"""Tests of the strong-Wolfe line search (float64, strict dtype promotion via conftest)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from nmpc_jax.solvers.linesearch import LineSearchStatus, wolfe_line_search

search = jax.jit(wolfe_line_search, static_argnums=0)


def poly1d(x, args):
    """1-D nonconvex quartic; args = (a, b) scales the terms."""
    a, b = args

    def f(x):
        return jnp.sum(a * x**4 - 3.0 * x**2 + b * x)

    return jax.value_and_grad(f)(x)


def rosen(x, args):
    def f(x):
        return jnp.sum(100.0 * (x[1:] - x[:-1] ** 2) ** 2 + (1.0 - x[:-1]) ** 2)

    return jax.value_and_grad(f)(x)


def nan_beyond(x, args):
    """(x - target)^2 summed, but NaN (or inf) once max(x) exceeds the limit."""
    target, limit, bad = args

    def f(x):
        val = jnp.sum((x - target) ** 2)
        return jnp.where(jnp.max(x) > limit, bad, val)

    return jax.value_and_grad(f)(x)


def assert_strong_wolfe(fun, x, d, args, res, c1, c2):
    """Check both strong-Wolfe conditions from their definitions, re-evaluating fun."""
    f0, g0 = fun(x, args)
    dp0 = float(jnp.sum(g0 * d))
    a = float(res.step)
    assert a > 0.0 and np.isfinite(a)
    fa, ga = fun(x + a * d, args)
    fa, dpa = float(fa), float(jnp.sum(ga * d))
    assert np.isfinite(fa) and np.all(np.isfinite(np.asarray(ga)))
    assert fa <= float(f0) + c1 * a * dp0 + 1e-14 * abs(float(f0))
    assert abs(dpa) <= c2 * abs(dp0) * (1.0 + 1e-12)
    np.testing.assert_allclose(res.x, x + a * d, rtol=1e-14, atol=1e-14)
    np.testing.assert_allclose(res.f, fa, rtol=1e-13, atol=1e-14)
    assert bool(res.success) and int(res.result) == LineSearchStatus.SUCCESS


@pytest.mark.parametrize("x0", [-2.0, 0.3, 1.7])
@pytest.mark.parametrize("init_step", [1e-4, 1.0, 50.0])
@pytest.mark.parametrize("c2", [0.1, 0.9])
def test_strong_wolfe_1d(x0, init_step, c2):
    args = (jnp.asarray(0.5), jnp.asarray(1.0))
    x = jnp.array([x0])
    f0, g0 = poly1d(x, args)
    d = -g0
    res = search(poly1d, x, f0, g0, d, args, c1=1e-4, c2=c2, init_step=init_step)
    assert_strong_wolfe(poly1d, x, d, args, res, 1e-4, c2)
    assert int(res.evaluations) <= 20


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("scaled", [False, True])
def test_strong_wolfe_nd(seed, scaled):
    rng = np.random.default_rng(seed)
    x = jnp.asarray(rng.uniform(-1.5, 1.5, size=6))
    f0, g0 = rosen(x, None)
    # Raw steepest descent (huge first step, zoom) or a scaled one (bracketing from short steps).
    d = -g0 / (jnp.linalg.norm(g0) ** 2 if scaled else 1.0)
    res = search(rosen, x, f0, g0, d, None, c1=1e-4, c2=0.9, init_step=1.0)
    assert_strong_wolfe(rosen, x, d, None, res, 1e-4, 0.9)


def test_cubic_interpolation_exact_on_quadratic():
    """For phi(a) = (a - 0.3)^2 the first cubic (here exact) trial hits the minimiser."""
    args = (jnp.array([0.3]), jnp.asarray(10.0), jnp.asarray(0.0))
    x = jnp.zeros(1)
    f0, g0 = nan_beyond(x, args)
    d = jnp.ones(1)
    res = search(nan_beyond, x, f0, g0, d, args, c2=0.1)
    np.testing.assert_allclose(res.step, 0.3, rtol=1e-12, atol=0.0)
    assert int(res.evaluations) == 2 and bool(res.success)


@pytest.mark.parametrize("kind", ["ascent", "zero"])
def test_non_descent_fails_cleanly(kind):
    x = jnp.array([-1.2, 1.0])
    f0, g0 = rosen(x, None)
    d = g0 if kind == "ascent" else jnp.zeros(2)
    res = search(rosen, x, f0, g0, d, None)
    assert not bool(res.success)
    assert int(res.result) == LineSearchStatus.NOT_DESCENT
    assert int(res.evaluations) == 0 and float(res.step) == 0.0
    np.testing.assert_array_equal(res.x, x)
    np.testing.assert_array_equal(res.f, f0)
    np.testing.assert_array_equal(res.g, g0)


@pytest.mark.parametrize("bad", [jnp.nan, jnp.inf])
@pytest.mark.parametrize("target", [2.0, 1.0])
def test_nonfinite_beyond_some_step(bad, target):
    """f is NaN/inf for x > 1.5; the (possibly unreachable) minimiser is at `target`."""
    args = (jnp.array([target]), jnp.asarray(1.5), jnp.asarray(bad))
    x = jnp.zeros(1)
    f0, g0 = nan_beyond(x, args)
    d = -g0
    for init_step in (1.0, 10.0, 1e3):
        res = search(nan_beyond, x, f0, g0, d, args, init_step=init_step)
        assert np.isfinite(float(res.step)) and np.all(np.isfinite(np.asarray(res.x)))
        assert float(jnp.max(res.x)) <= 1.5
        assert_strong_wolfe(nan_beyond, x, d, args, res, 1e-4, 0.9)


def test_all_nonfinite_returns_step_zero():
    args = (jnp.zeros(2), jnp.asarray(-2.5), jnp.asarray(jnp.nan))  # NaN for any step > 0
    x = jnp.array([-3.0, -2.0])
    f0, g0 = jax.value_and_grad(lambda z: jnp.sum(z**2))(x)
    res = search(nan_beyond, x, f0, g0, -g0, args, max_steps=7)
    assert int(res.result) == LineSearchStatus.FAILED and not bool(res.success)
    assert float(res.step) == 0.0 and int(res.evaluations) == 7
    np.testing.assert_array_equal(res.x, x)
    np.testing.assert_array_equal(res.f, f0)


def test_budget_returns_best_sufficient_decrease():
    args = (jnp.array([1.0]), jnp.asarray(10.0), jnp.asarray(0.0))
    x = jnp.zeros(1)
    f0, g0 = nan_beyond(x, args)
    res = search(nan_beyond, x, f0, g0, -g0, args, c2=0.01, init_step=1e-3, max_steps=3)
    assert int(res.result) == LineSearchStatus.SUFFICIENT_DECREASE_ONLY
    assert not bool(res.success)
    np.testing.assert_allclose(res.step, 4e-3, rtol=1e-14, atol=0.0)  # 1e-3, 2e-3, 4e-3
    f_a, _ = nan_beyond(x - 4e-3 * g0, args)
    np.testing.assert_allclose(res.f, f_a, rtol=1e-14, atol=0.0)
    assert float(res.f) < float(f0)


def test_max_step_reached():
    args = (jnp.array([100.0]), jnp.asarray(1e3), jnp.asarray(0.0))
    x = jnp.zeros(1)
    f0, g0 = nan_beyond(x, args)
    d = -g0 / jnp.abs(g0)  # unit direction towards the minimiser at 100
    res = search(nan_beyond, x, f0, g0, d, args, init_step=0.5, max_step=2.0)
    assert int(res.result) == LineSearchStatus.MAX_STEP_REACHED
    np.testing.assert_allclose(res.step, 2.0, rtol=0.0, atol=0.0)
    assert int(res.evaluations) == 3  # 0.5, 1, 2


def test_float32_and_vmap():
    x = jnp.asarray(np.random.default_rng(3).uniform(-1.0, 1.0, size=(4, 3)), jnp.float32)
    f0, g0 = jax.vmap(rosen, in_axes=(0, None))(x, None)

    def one(x, f0, g0):
        return wolfe_line_search(rosen, x, f0, g0, -g0, None, init_step=1e-2)

    res = jax.jit(jax.vmap(one))(x, f0, g0)
    assert res.x.dtype == jnp.float32 and res.step.dtype == jnp.float32
    assert bool(jnp.all(res.success))
    one_jit = jax.jit(one)
    for i in range(x.shape[0]):
        single = one_jit(x[i], f0[i], g0[i])
        np.testing.assert_allclose(res.step[i], single.step, rtol=1e-5, atol=0.0)
        np.testing.assert_allclose(res.x[i], single.x, rtol=1e-5, atol=1e-6)


def test_approximate_wolfe_fallback_at_roundoff_level():
    """f = 1e8 + (x - 1)^2 near x = 1: every f difference is below rounding (ulp(1e8) ~ 1.5e-8)."""

    def offset_quad(x, args):
        return 1e8 + jnp.sum((x - 1.0) ** 2), 2.0 * (x - 1.0)

    x = jnp.array([1.0 - 1e-5])
    f0, g0 = offset_quad(x, None)
    pure = search(offset_quad, x, f0, g0, -g0, None)
    assert int(pure.result) == LineSearchStatus.FAILED and float(pure.step) == 0.0
    res = search(offset_quad, x, f0, g0, -g0, None, approx_tol=100 * np.finfo(np.float64).eps)
    assert int(res.result) in (LineSearchStatus.SUCCESS, LineSearchStatus.APPROX_WOLFE)
    np.testing.assert_allclose(res.x, [1.0], rtol=0.0, atol=1e-12)
    dp0, dpa = float(g0 @ -g0), float(res.g @ -g0)
    assert abs(dpa) <= 0.9 * abs(dp0)  # the curvature condition holds exactly
    assert abs(float(res.f) - float(f0)) <= 100 * np.finfo(np.float64).eps * abs(float(f0))
