"""The 3-DOF Otter against numbers derived from PythonVehicleSimulator's otter.py (commit
61a8f411a53b5d666a8b8a4b906df3742e5771c8) and an independent 6-DOF numpy evaluation."""

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import nmpc_jax as nj
from nmpc_jax.model.otter.forces import propeller_forces

G = 9.81


def _skew(a):
    """S(a) with S(a) b = a × b."""
    return np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])


def _transform(r):
    """H(r) = [[I, S(r)ᵀ], [0, I]]: the CG → origin transform of Fossen (2021)."""
    h = np.eye(6)
    h[:3, 3:] = _skew(r).T
    return h


class _Reference:
    """otter.py's 6-DOF model, from its raw numbers, in numpy (the module is 3-DOF closed form;
    this builds the 6 × 6 matrices and takes rows/cols surge, sway, yaw = 0, 1, 5)."""

    def __init__(self):
        m0, mp = 55.0, 25.0
        self.m = m0 + mp
        r_p = np.array([0.05, 0.0, -0.35])
        r_g = (m0 * np.array([0.2, 0.0, -0.2]) + mp * r_p) / self.m
        length, beam = 2.0, 1.08
        radii = np.array([0.4 * beam, 0.25 * length, 0.25 * length])
        i_g = m0 * np.diag(radii**2) - m0 * _skew(r_g) @ _skew(r_g) - mp * _skew(r_p) @ _skew(r_p)
        m_cg = np.zeros((6, 6))
        m_cg[:3, :3] = self.m * np.eye(3)
        m_cg[3:, 3:] = i_g
        self.h, self.i_g = _transform(r_g), i_g
        m_rb = self.h.T @ m_cg @ self.h
        self.m_a = -np.diag([-0.1 * m0, -1.5 * m0, -1.0 * m0, -0.2 * i_g[0, 0],
                             -0.8 * i_g[1, 1], -1.7 * i_g[2, 2]])  # fmt: skip
        self.mass = m_rb + self.m_a
        u_max = 6 * 0.5144
        # only the surge, sway and yaw damping matter at w = p = q = 0
        self.d = np.diag([24.4 * G / u_max, self.mass[1, 1], 0, 0, 0, self.mass[5, 5]])
        self.length, self.b_pont = length, 0.25
        self.draft = (self.m / 1025.0) / (2 * 0.4 * self.b_pont * length)
        # Hoerner's table near B/(2T): np.interp on its digitised points
        ratio = self.b_pont / (2 * self.draft)
        self.c_d = np.interp(ratio, [0.4933, 0.5585, 0.6464, 0.8336],
                             [1.2108, 1.0836, 0.9986, 0.8796])  # fmt: skip
        self.k_pos, self.k_neg = 0.02216 / 2, 0.01289 / 2
        self.arm = np.array([-0.395, 0.395])  # l1 (left = port), l2 (right = starboard)

    def full(self, nu_r):
        u, v, r = nu_r
        return np.array([u, v, 0.0, 0.0, 0.0, r])

    def forces6(self, nu_r, n):
        nu = self.full(nu_r)
        w = nu[3:]
        c_cg = np.zeros((6, 6))
        c_cg[:3, :3] = self.m * _skew(w)
        c_cg[3:, 3:] = -_skew(self.i_g @ w)
        c_rb = self.h.T @ c_cg @ self.h
        # m2c with a diagonal (symmetric) M_A
        t1, t2 = self.m_a[:3, :3] @ nu[:3], self.m_a[3:, 3:] @ w
        c_a = np.zeros((6, 6))
        c_a[:3, 3:] = -_skew(t1)
        c_a[3:, :3] = -_skew(t1)
        c_a[3:, 3:] = -_skew(t2)
        thrust = [(self.k_pos if ni > 0 else self.k_neg) * ni * abs(ni) for ni in n]
        tau = np.zeros(6)
        tau[0] = thrust[0] + thrust[1]
        tau[5] = -self.arm[0] * thrust[0] - self.arm[1] * thrust[1]
        damp = -self.d @ nu
        damp[5] -= 10 * self.d[5, 5] * abs(nu[5]) * nu[5]
        cross = np.zeros(6)
        dx, x = self.length / 20, -self.length / 2
        for _ in range(21):  # as gnc.crossFlowDrag: 21 points, each weighted dx
            local = nu[1] + x * nu[5]
            flow = abs(local) * local
            cross[1] -= 0.5 * 1026 * self.draft * self.c_d * flow * dx
            cross[5] -= 0.5 * 1026 * self.draft * self.c_d * x * flow * dx
            x += dx
        return tau + damp + cross - (c_rb + c_a) @ nu

    def forces(self, nu_r, n):
        return self.forces6(nu_r, n)[[0, 1, 5]]

    def acceleration(self, nu_r, n):
        idx = [0, 1, 5]
        return np.linalg.solve(self.mass[np.ix_(idx, idx)], self.forces(nu_r, n))


REF = _Reference()
CASES = [  # (ν_r = [u, v, r], n = [n_port, n_stbd])
    ([1.2, 0.0, 0.0], [70.0, 70.0]),
    ([1.5, 0.2, -0.3], [90.0, 40.0]),
    ([0.8, -0.3, 0.25], [-60.0, 80.0]),
    ([-0.4, 0.1, 0.6], [-90.0, -30.0]),
    ([2.0, 0.05, 0.02], [103.0, 101.0]),
    ([0.0, 0.5, -0.8], [0.0, 20.0]),
]


def test_mass_block_against_otter_py():
    # m = 55 + 25 = 80 kg; x_g = (55·0.2 + 25·0.05)/80 = 0.153125 m (y_g = 0).
    # I_z = I_g[2,2] = 55·0.5² + 55·x_g² + 25·0.05² = 13.75 + 1.289599609375 + 0.0625
    #     = 15.102099609375 (R66 = 0.25 L = 0.5; −S(a)² adds |a|²_xy on the zz entry).
    # M_RB = Hᵀ diag(m I, I_g) H: [sway, yaw] = m x_g = 12.25, [yaw, yaw] = I_z + m x_g²
    #     = 15.102099609375 + 1.87578125 = 16.977880859375.
    # M_A: −X_u̇ = 0.1·55 = 5.5, −Y_v̇ = 1.5·55 = 82.5, −N_ṙ = 1.7 I_z = 25.6735693359375.
    m66 = 16.977880859375 + 25.6735693359375
    hand = np.array([[85.5, 0.0, 0.0], [0.0, 162.5, 12.25], [0.0, 12.25, m66]])
    np.testing.assert_allclose(m66, 42.6514501953125, rtol=0, atol=1e-12)
    mass = np.asarray(nj.otter_mass_matrix(nj.otter()))
    np.testing.assert_allclose(mass, hand, rtol=1e-14, atol=1e-12)
    idx = [0, 1, 5]
    np.testing.assert_allclose(mass, REF.mass[np.ix_(idx, idx)], rtol=1e-14, atol=1e-12)


def test_derived_parameters():
    p = nj.otter()
    # X_u = −24.4 g / (6·0.5144); n_max = √(½·24.4 g / k_pos); n_min = −√(½·13.6 g / k_neg)
    np.testing.assert_allclose(p.X_u, -24.4 * G / 3.0864, rtol=1e-14)
    np.testing.assert_allclose(p.n_max, math.sqrt(12.2 * G / 0.01108), rtol=1e-14)
    np.testing.assert_allclose(p.n_min, -math.sqrt(6.8 * G / 0.006445), rtol=1e-14)
    np.testing.assert_allclose([p.n_max, p.n_min], [103.930864, -101.736666], atol=1e-6)
    # T = (80/1025)/(2·0.4·0.25·2) = 0.19512195…; Hoerner at 0.25/(2T) = 0.640625
    np.testing.assert_allclose(p.draft, REF.draft, rtol=1e-14)
    np.testing.assert_allclose(p.C_d, REF.c_d, rtol=1e-14)
    np.testing.assert_allclose(p.N_rr, 10 * p.N_r, rtol=1e-14)


@pytest.fixture(scope="module")
def jitted():
    return jax.jit(nj.otter_forces), jax.jit(nj.body_acceleration)


@pytest.mark.parametrize("nu_r, n", CASES)
def test_forces_and_acceleration_against_numpy(jitted, nu_r, n):
    forces, acceleration = jitted
    p = nj.otter()
    f = np.asarray(forces(p, jnp.asarray(nu_r), jnp.asarray(n)))
    np.testing.assert_allclose(f, REF.forces(nu_r, n), rtol=1e-12, atol=1e-10)
    a = np.asarray(acceleration(p, jnp.asarray(nu_r), jnp.asarray(n)))
    np.testing.assert_allclose(a, REF.acceleration(nu_r, n), rtol=1e-12, atol=1e-12)


def test_propeller_sign_convention():
    p = nj.otter()
    tau = np.asarray(propeller_forces(p, jnp.array([80.0, 0.0])))
    # port thrust at y = −0.395: yaw moment −y X = +0.395 T > 0 (turns to starboard)
    np.testing.assert_allclose(tau, [p.k_pos * 6400, 0.0, 0.395 * p.k_pos * 6400], rtol=1e-14)
    tau = np.asarray(propeller_forces(p, jnp.array([0.0, -50.0])))
    np.testing.assert_allclose(tau, [-p.k_neg * 2500, 0.0, 0.395 * p.k_neg * 2500], rtol=1e-14)


def test_steady_surge():
    p = nj.otter()
    # u* = 2 k_pos n² / (−X_u) = 2·0.01108 n² · 3.0864 / (24.4·9.81)
    speeds = [50.0, 80.0, p.n_max]
    expected = [2 * 0.01108 * n**2 * 3.0864 / (24.4 * G) for n in speeds]
    np.testing.assert_allclose(expected[:2], [0.714337, 1.828703], atol=1e-6)
    got = [float(nj.otter_trim_surge(p, n)) for n in speeds]
    np.testing.assert_allclose(got, expected, rtol=1e-13)
    np.testing.assert_allclose(got[2], 6 * 0.5144, rtol=1e-13)  # U_max at n_max
    # astern: u* = −2 k_neg n² / (−X_u)
    np.testing.assert_allclose(
        float(nj.otter_trim_surge(p, -50.0)), -2 * 0.006445 * 2500 / (24.4 * G / 3.0864), rtol=1e-13
    )
    for n, u in zip(speeds, got):  # an equilibrium of the reference model
        np.testing.assert_allclose(REF.acceleration([u, 0.0, 0.0], [n, n]), 0.0, atol=1e-12)


def test_jacobian_against_finite_differences(jitted):
    _, acceleration = jitted
    p = nj.otter()
    x0 = np.array([1.3, 0.15, -0.2, 75.0, -40.0])

    def f(x):
        return acceleration(p, x[:3], x[3:])

    jac = np.asarray(jax.jit(jax.jacfwd(f))(jnp.asarray(x0)))
    fd = np.zeros((3, 5))
    for j in range(5):
        h = 1e-6 * max(1.0, abs(x0[j]))
        e = np.zeros(5)
        e[j] = h
        fd[:, j] = (np.asarray(f(jnp.asarray(x0 + e))) - np.asarray(f(jnp.asarray(x0 - e)))) / (
            2 * h
        )
    np.testing.assert_allclose(jac, fd, rtol=1e-6, atol=1e-8)


def test_jit_matches_eager(jitted):
    _, acceleration = jitted
    p = nj.otter()
    nu_r, n = jnp.array([0.8, -0.3, 0.25]), jnp.array([-60.0, 80.0])
    np.testing.assert_allclose(
        acceleration(p, nu_r, n), nj.body_acceleration(p, nu_r, n), rtol=1e-14, atol=1e-15
    )
    # a changed leaf is a new value, not a recompile
    q = dataclasses.replace(p, N_rr=2 * p.N_rr)
    size = acceleration._cache_size()
    acceleration(q, nu_r, n)
    assert acceleration._cache_size() == size


def test_saturation_box():
    p = nj.otter()
    n = jnp.array([-500.0, -101.0, -30.0, 0.0, 50.0, 103.5, 500.0])
    s = np.asarray(nj.saturate(p, n))
    assert np.all(s > p.n_min) and np.all(s < p.n_max) and np.all(np.diff(s) > 0)
    np.testing.assert_allclose(s[2:5], [-30.0, 0.0, 50.0], rtol=0, atol=0)
    two = np.asarray(nj.saturate(p, jnp.array([200.0, -200.0])))
    assert p.n_max - p.eps < two[0] < p.n_max and p.n_min < two[1] < p.n_min + p.eps


def test_propeller_lag():
    p = nj.otter()
    rate = nj.otter_propeller_rate(p, jnp.array([10.0, -5.0]), jnp.array([20.0, 5.0]))
    np.testing.assert_allclose(rate, [100.0, 100.0], rtol=1e-14)


@pytest.mark.parametrize(
    "field, value",
    [
        ("m", 0.0),
        ("I_z", -1.0),
        ("X_udot", 5.0),
        ("N_rr", 1.0),
        ("draft", float("nan")),
        ("k_neg", 0.0),
        ("n_min", 10.0),
        ("eps", 0.0),
        ("y_p", -0.1),
        ("C_d", "big"),
        ("strips", 0),
    ],
)
def test_bad_parameters_raise(field, value):
    with pytest.raises(ValueError, match=rf"^otter\.{field}:"):
        dataclasses.replace(nj.otter(), **{field: value})
