"""The tracking problem of `nmpc_jax` written in CasADi symbols, and IPOPT on it.

The same horizon cost J̄(U) as `nmpc_jax.horizon_cost` (spec §7): the error model of
`nmpc_jax.ocp.error_model.error_step` (forward Euler, the smooth intrinsic saturation n̄(n) with
the moving differential bound of `nmpc_jax.model.catamaran.saturation`, the one-step delay state
x_n, the optional integral state x_i, the predictor's current ν̂_f), the quadratic stage and terminal
costs and the bound penalty F_S of `nmpc_jax.ocp.cost`:

    x_{i+1} = f(x_i, u_i; ref_i, ref_{i+1}),   J̄(U) = F̄(x_N) + Σ_{i<N} L̄(x_i, u_i).

Single shooting: the decision variables are U: (N, 2) alone, as for our BFGS; the states are
expressions of U (CasADi SX graph). The parameters of one solve are x0: (n_x,) and the horizon
window (ν_c: (N + 1, 3), n_c: (N + 1, 2), ψ_c: (N + 1,)); every other number (vehicle,
sample time, weights, bounds, current) is baked into the graph as a constant, from the
`TrackingProblem` given. A padded problem (`active_horizon`) is not supported. Two crafts:
the catamaran (`nmpc_jax.Vehicle`) and the Otter (`nmpc_jax.Otter`: its box saturation and
its 3-DOF model, cross-flow strips included, written again in CasADi from its equations).

It lives in benchmarks/ (not in the library) because it exists only to compare solvers: the
library must not grow an optional dependency that it never uses itself. tests/test_peers.py
imports it (`benchmarks.peers.casadi_problem`), and is skipped when casadi is missing
(`pip install -e '.[bench]'`).
"""

from __future__ import annotations

import dataclasses
import math

import casadi as ca
import numpy as np

import nmpc_jax as nj


def _f(value) -> float:
    return float(np.asarray(value))


def _smooth_saturation(a, lower, upper, eps):
    """`nmpc_jax.model.saturation.smooth_saturation` in CasADi symbols."""
    hi = upper - eps
    lo = lower + eps
    p = ca.fmax(a - hi, 0.0)
    q = ca.fmin(a - lo, 0.0)
    return ca.fmin(ca.fmax(a, lo), hi) + p / (1.0 + p / eps) + q / (1.0 - q / eps)


def _saturate(v: dict, n_c, n_d):
    """n̄(n) of `nmpc_jax.Vehicle.saturate`: (n̄_c, n̄_d)."""
    nc_bar = _smooth_saturation(n_c, v["n_c_min"], v["n_c_max"], v["eps"])
    d = ca.fmin(nc_bar, v["n_max"] - nc_bar)
    tiny = 1e-9 * v["n_max"]
    eps_d = ca.fmax(ca.fmin(v["eps"], d), tiny)
    return nc_bar, _smooth_saturation(n_d, -d, d, eps_d)


def _body_acceleration(v: dict, u, vv, r, n_c, n_d):
    """`nmpc_jax.Vehicle.acceleration` for ν_r = (u, v, r) and modes (n_c, n_d)."""
    n_p, n_s = n_c + n_d, n_c - n_d
    t_p = v["k_T"] * ca.fabs(n_p) * n_p
    t_s = v["k_T"] * ca.fabs(n_s) * n_s
    m11, m22, m33 = v["m"] - v["X_udot"], v["m"] - v["Y_vdot"], v["I_z"] - v["N_rdot"]
    du = (m22 * vv * r + v["X_u"] * u + v["X_uu"] * ca.fabs(u) * u + t_p + t_s) / m11
    dv = (-m11 * u * r + v["Y_v"] * vv + v["Y_vv"] * ca.fabs(vv) * vv) / m22
    dr = (
        (m11 - m22) * u * vv + v["N_r"] * r + v["N_rr"] * ca.fabs(r) * r + v["l"] * (t_p - t_s)
    ) / m33
    return du, dv, dr


def _otter_saturate(v: dict, n_port, n_stbd):
    """`nmpc_jax.Otter.saturate`: each propeller smoothly into [n_min, n_max]."""
    return tuple(_smooth_saturation(a, v["n_min"], v["n_max"], v["eps"]) for a in (n_port, n_stbd))


def _otter_acceleration(v: dict, u, vv, r, n_port, n_stbd):
    """`nmpc_jax.Otter.acceleration` for ν_r = (u, v, r) and propeller speeds (n_port, n_stbd):
    M ν̇_r = τ(n) − C_RB ν_r − C_A ν_r + D ν_r + N_rr |r| r e₃ + τ_cf(ν_r), written again from
    the model's equations (nmpc_jax/otter.py's docstring)."""
    m = v["m"]

    def thrust(a):
        return ca.if_else(a > 0, v["k_pos"], v["k_neg"]) * a * ca.fabs(a)

    t_p, t_s = thrust(n_port), thrust(n_stbd)
    strips = int(v["strips"])
    dx = v["L"] / strips
    y_cf, n_cf = 0, 0
    for i in range(strips + 1):
        x_i = -0.5 * v["L"] + dx * i
        local = vv + x_i * r
        drag = -0.5 * v["rho"] * v["draft"] * v["C_d"] * ca.fabs(local) * local * dx
        y_cf += drag
        n_cf += x_i * drag
    f_u = t_p + t_s + m * (vv * r + v["x_g"] * r**2) - v["Y_vdot"] * vv * r + v["X_u"] * u
    f_v = -m * u * r + v["X_udot"] * u * r + v["Y_v"] * vv + y_cf
    f_r = (
        v["y_p"] * (t_p - t_s)
        - m * v["x_g"] * u * r
        - (v["X_udot"] - v["Y_vdot"]) * u * vv
        + v["N_r"] * r
        + v["N_rr"] * ca.fabs(r) * r
        + n_cf
    )
    m11 = m - v["X_udot"]
    m22, m26 = m - v["Y_vdot"], m * v["x_g"]
    m66 = v["I_z"] + m * v["x_g"] ** 2 - v["N_rdot"]
    det = m22 * m66 - m26**2
    return f_u / m11, (m66 * f_v - m26 * f_r) / det, (m22 * f_r - m26 * f_v) / det


def _rotate_transpose(psi, w):
    c, s = ca.cos(psi), ca.sin(psi)
    return c * w[0] + s * w[1], -s * w[0] + c * w[1], w[2]


class CasadiProblem:
    """J̄(U) of a `nmpc_jax.TrackingProblem` as a CasADi function.

    `cost(U, x0, nu, n, psi)` evaluates it numerically (numpy in, float out): U: (N, 2),
    x0: (n_x,), nu: (N + 1, 3), n: (N + 1, 2), psi: (N + 1,) (a `StageReference` window).
    `function` is the `casadi.Function` J(w, p) with w = vec(Uᵀ) (2N,) and p the parameter
    vector of `parameters`.
    """

    def __init__(self, prob):
        if prob.active_horizon is not None:
            raise ValueError("prob.active_horizon: padded problems are not supported by CasADi")
        self.horizon = n = prob.horizon
        self.integral = bool(prob.integral)
        self.state_dim = nx = prob.state_dim
        vehicle = prob.vehicle
        if isinstance(vehicle, nj.Otter):
            names = [f.name for f in dataclasses.fields(vehicle)]
            self._saturate, self._acceleration = _otter_saturate, _otter_acceleration
        elif isinstance(vehicle, nj.Vehicle):
            names = vehicle._fields
            self._saturate, self._acceleration = _saturate, _body_acceleration
        else:
            raise ValueError(
                f"prob.vehicle: CasADi builds the catamaran and the Otter, got {type(vehicle)}"
            )
        v = {name: _f(getattr(vehicle, name)) for name in names}
        ts = _f(prob.sample_time)
        current = np.asarray(prob.current, dtype=float)
        Q, R, P = (np.asarray(m, dtype=float) for m in prob.weights)
        w = ca.SX.sym("U", 2 * n)
        x0 = ca.SX.sym("x0", nx)
        nu_c = ca.SX.sym("nu_c", 3 * (n + 1))  # row-major (N + 1, 3)
        n_c = ca.SX.sym("n_c", 2 * (n + 1))
        psi_c = ca.SX.sym("psi_c", n + 1)
        x = x0
        cost = 0
        for i in range(n):
            u = w[2 * i : 2 * i + 2]
            cost += self._stage(x, u, Q, R, prob.bounds)
            x = self._step(v, ts, current, x, u, nu_c, n_c, psi_c, i)
        cost += self._terminal(x, P, prob.bounds)
        self.parameters = ca.vertcat(x0, nu_c, n_c, psi_c)
        self.decision = w
        self.objective = cost
        self.function = ca.Function("J", [w, self.parameters], [cost])

    # ------------------------------------------------------------------- the model

    def _step(self, v, ts, current, x, u, nu_c, n_c, psi_c, i):
        """`nmpc_jax.ocp.error_model.error_step` for stage i → i + 1."""
        ref_nu = [nu_c[3 * i + j] for j in range(3)]
        ref_nu_next = [nu_c[3 * (i + 1) + j] for j in range(3)]
        ref_n = [n_c[2 * i], n_c[2 * i + 1]]
        nu_e, eta_e, x_n = x[0:3], x[3:6], x[self.state_dim - 2 :]
        u_r, v_r, r = nu_e[0] + ref_nu[0], nu_e[1] + ref_nu[1], nu_e[2] + ref_nu[2]
        n_bar = self._saturate(v, ref_n[0] + x_n[0], ref_n[1] + x_n[1])
        acc = self._acceleration(v, u_r, v_r, r, *n_bar)
        rot_c = _rotate_transpose(eta_e[2], ref_nu)
        rot_f = _rotate_transpose(eta_e[2] + psi_c[i], current)
        skew = (-r * eta_e[1], r * eta_e[0], 0.0)
        nu_r = (u_r, v_r, r)
        parts = [nu_e[j] + ts * acc[j] - (ref_nu_next[j] - ref_nu[j]) for j in range(3)]
        parts += [eta_e[j] + ts * (nu_r[j] - rot_c[j] - skew[j] + rot_f[j]) for j in range(3)]
        if self.integral:
            parts += [x[6] + ts * eta_e[0], x[7] + ts * eta_e[1]]
        parts += [u[0], u[1]]
        return ca.vertcat(*parts)

    @staticmethod
    def _penalty(a, lower, upper, weight):
        """F_S's Σ ½ w_j (max(a_j − upper_j, 0) − max(lower_j − a_j, 0))² over the components
        with a nonzero weight and a finite bound (the others are identically zero)."""
        total = 0
        for j in range(len(weight)):
            if weight[j] == 0 or (math.isinf(upper[j]) and math.isinf(lower[j])):
                continue
            excess = 0
            if math.isfinite(upper[j]):
                excess += ca.fmax(a[j] - upper[j], 0.0)
            if math.isfinite(lower[j]):
                excess -= ca.fmax(lower[j] - a[j], 0.0)
            total += 0.5 * weight[j] * excess**2
        return total

    def _bounds(self, bounds):
        return [np.asarray(b, dtype=float) for b in bounds]

    def _stage(self, x, u, Q, R, bounds):
        value = 0.5 * (ca.mtimes([x.T, Q, x]) + ca.mtimes([u.T, R, u]))
        if bounds is None:
            return value
        sl, su, sw, il, iu, iw = self._bounds(bounds)
        return value + self._penalty(x, sl, su, sw) + self._penalty(u, il, iu, iw)

    def _terminal(self, x, P, bounds):
        value = 0.5 * ca.mtimes([x.T, P, x])
        if bounds is None:
            return value
        sl, su, sw, il, iu, iw = self._bounds(bounds)
        zero = ca.DM.zeros(2)
        return value + self._penalty(x, sl, su, sw) + float(self._penalty(zero, il, iu, iw))

    # ---------------------------------------------------------------- evaluation

    def parameter_vector(self, x0, nu, n, psi) -> np.ndarray:
        """p for x0: (n_x,) and the window nu: (N + 1, 3), n: (N + 1, 2), psi: (N + 1,)."""
        parts = [np.asarray(a, dtype=float).reshape(-1) for a in (x0, nu, n, psi)]
        return np.concatenate(parts)

    def cost(self, U, x0, nu, n, psi) -> float:
        """J̄(U) for U: (N, 2)."""
        wv = np.asarray(U, dtype=float).reshape(-1)
        return float(self.function(wv, self.parameter_vector(x0, nu, n, psi)))


class IpoptSolver:
    """IPOPT (through CasADi's nlpsol) on the unconstrained single-shooting NLP min_U J̄(U),
    exact Hessian (CasADi's AD of the SX graph). `solve(U0, x0, nu, n, psi)` returns
    (U*: (N, 2), J̄(U*), IPOPT iterations, return status)."""

    def __init__(self, prob, tol: float = 1e-8, max_iter: int = 3000):
        self.problem = CasadiProblem(prob)
        nlp = {"x": self.problem.decision, "p": self.problem.parameters,
               "f": self.problem.objective}  # fmt: skip
        options = {
            "print_time": False,
            "ipopt": {
                "print_level": 0,
                "sb": "yes",
                "tol": tol,
                "max_iter": max_iter,
                "hessian_approximation": "exact",
            },
        }
        self.solver = ca.nlpsol("ipopt_tracking", "ipopt", nlp, options)

    def solve(self, U0, x0, nu, n, psi):
        p = self.problem.parameter_vector(x0, nu, n, psi)
        res = self.solver(x0=np.asarray(U0, dtype=float).reshape(-1), p=p)
        stats = self.solver.stats()
        U = np.asarray(res["x"]).reshape(self.problem.horizon, 2)
        return U, float(res["f"]), int(stats.get("iter_count", -1)), str(stats["return_status"])
