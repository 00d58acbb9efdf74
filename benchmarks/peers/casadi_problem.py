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
from nmpc_jax.ocp.path_model import ACCELERATION_UNIT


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


def _error_step(craft, ts, current, integral, x, u, ref_nu, ref_nu_next, ref_n, psi,
                target=None):  # fmt: skip
    """`nmpc_jax.ocp.error_model.error_step` in CasADi symbols: craft = (constants, saturate,
    acceleration); ref_nu, ref_nu_next: (3,) the trims of stages i and i + 1, ref_n: (2,), psi
    the reference heading ψ_c (read by the current's term only), current: (3,) ν̂_f, target:
    (3,) the reference pose's velocity in its own frame (None: ref_nu)."""
    v, saturate, acceleration = craft
    nx = x.shape[0]
    nu_e, eta_e, x_n = x[0:3], x[3:6], x[nx - 2 :]
    u_r, v_r, r = nu_e[0] + ref_nu[0], nu_e[1] + ref_nu[1], nu_e[2] + ref_nu[2]
    n_bar = saturate(v, ref_n[0] + x_n[0], ref_n[1] + x_n[1])
    acc = acceleration(v, u_r, v_r, r, *n_bar)
    rot_c = _rotate_transpose(eta_e[2], ref_nu if target is None else target)
    rot_f = _rotate_transpose(eta_e[2] + psi, current)
    skew = (-r * eta_e[1], r * eta_e[0], 0.0)
    nu_r = (u_r, v_r, r)
    parts = [nu_e[j] + ts * acc[j] - (ref_nu_next[j] - ref_nu[j]) for j in range(3)]
    parts += [eta_e[j] + ts * (nu_r[j] - rot_c[j] - skew[j] + rot_f[j]) for j in range(3)]
    if integral:
        parts += [x[6] + ts * eta_e[0], x[7] + ts * eta_e[1]]
    parts += [u[0], u[1]]
    return ca.vertcat(*parts)


def _craft(vehicle):
    """(constants, saturate, acceleration) of the catamaran or the Otter in CasADi symbols."""
    if isinstance(vehicle, nj.Otter):
        names = [f.name for f in dataclasses.fields(vehicle)]
        functions = _otter_saturate, _otter_acceleration
    elif isinstance(vehicle, nj.Vehicle):
        names = vehicle._fields
        functions = _saturate, _body_acceleration
    else:
        raise ValueError(
            f"prob.vehicle: CasADi builds the catamaran and the Otter, got {type(vehicle)}"
        )
    return ({name: _f(getattr(vehicle, name)) for name in names}, *functions)


def _wrap_angle(a):
    """`nmpc_jax.ocp.error_model.wrap_angle`: π − mod(π − a, 2π) (the floored modulo)."""
    rem = ca.fmod(math.pi - a, 2.0 * math.pi)
    return math.pi - ca.if_else(rem < 0, rem + 2.0 * math.pi, rem)


def _path_course(path, s):
    """χ(s) of `nmpc_jax.Path.point`: the section j with s_j ≤ s < s_{j+1} (the first below 0,
    the last beyond S), χ_j + κ_j σ with σ = s − s_j clipped to [0, ℓ_j] (the straight
    extensions beyond the ends keep the end course). The path's numbers are constants."""
    offsets, lengths, courses, curvatures = (
        np.asarray(a, dtype=float) for a in (path.offsets, path.lengths, path.courses,
                                             path.curvatures)
    )  # fmt: skip

    def section(j):
        sigma = s - offsets[j]
        inside = ca.if_else(sigma < 0.0, 0.0, ca.if_else(sigma > lengths[j], lengths[j], sigma))
        return courses[j] + curvatures[j] * inside

    course = section(len(offsets) - 1)
    for j in range(len(offsets) - 2, -1, -1):
        course = ca.if_else(s >= offsets[j + 1], course, section(j))
    return course


class CasadiProblem:
    """J̄(U) of a `nmpc_jax.TrackingProblem` as a CasADi function.

    `cost(U, x0, nu, n, psi)` evaluates it numerically (numpy in, float out): U: (N, 2),
    x0: (n_x,), nu: (N + 1, 3), n: (N + 1, 2), psi: (N + 1,) (a `StageReference` window).
    `function` is the `casadi.Function` J(w, p) with w = vec(Uᵀ) (2N,) and p the parameter
    vector of `parameters`; `gradient(U, x0, *window)` is ∂J̄/∂U: (N, 2) by CasADi's AD.
    """

    input_dim = 2

    def __init__(self, prob):
        self._common(prob)
        n, nx = self.horizon, self.state_dim
        current = np.asarray(prob.current, dtype=float)
        w = ca.SX.sym("U", 2 * n)
        x0 = ca.SX.sym("x0", nx)
        nu_c = ca.SX.sym("nu_c", 3 * (n + 1))  # row-major (N + 1, 3)
        n_c = ca.SX.sym("n_c", 2 * (n + 1))
        psi_c = ca.SX.sym("psi_c", n + 1)
        x = x0
        cost = 0
        for i in range(n):
            u = w[2 * i : 2 * i + 2]
            cost += self._stage(x, u)
            x = self._step(self.craft[0], self.ts, current, x, u, nu_c, n_c, psi_c, i)
        cost += self._terminal(x)
        self._finish(w, ca.vertcat(x0, nu_c, n_c, psi_c), cost)

    def _common(self, prob):
        """The numbers every build bakes in: horizon, state, craft, T_s, weights, bounds."""
        if prob.active_horizon is not None:
            raise ValueError("prob.active_horizon: padded problems are not supported by CasADi")
        self.horizon = prob.horizon
        self.integral = bool(prob.integral)
        self.state_dim = prob.state_dim
        self.craft = _craft(prob.vehicle)
        self._saturate, self._acceleration = self.craft[1:]
        self.ts = _f(prob.sample_time)
        self.Q, self.R, self.P = (np.asarray(m, dtype=float) for m in prob.weights)
        self.bounds = None if prob.bounds is None else [
            np.asarray(b, dtype=float) for b in prob.bounds]  # fmt: skip

    def _finish(self, w, parameters, cost):
        self.parameters = parameters
        self.decision = w
        self.objective = cost
        self.function = ca.Function("J", [w, parameters], [cost])
        self.gradient_function = ca.Function("dJ", [w, parameters], [ca.gradient(cost, w)])

    # ------------------------------------------------------------------- the model

    def _step(self, v, ts, current, x, u, nu_c, n_c, psi_c, i):
        """`nmpc_jax.ocp.error_model.error_step` for stage i → i + 1."""
        ref_nu = [nu_c[3 * i + j] for j in range(3)]
        ref_nu_next = [nu_c[3 * (i + 1) + j] for j in range(3)]
        ref_n = [n_c[2 * i], n_c[2 * i + 1]]
        craft = (v, self._saturate, self._acceleration)
        return _error_step(craft, ts, current, self.integral, x, u, ref_nu, ref_nu_next, ref_n,
                           psi_c[i])  # fmt: skip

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

    def _stage(self, x, u, offset=None):
        """L̄(x, u): the bounds of F_S on z = x + offset (None: z = x)."""
        value = 0.5 * (ca.mtimes([x.T, self.Q, x]) + ca.mtimes([u.T, self.R, u]))
        if self.bounds is None:
            return value
        sl, su, sw, il, iu, iw = self.bounds
        z = x if offset is None else x + offset
        return value + self._penalty(z, sl, su, sw) + self._penalty(u, il, iu, iw)

    def _terminal(self, x, offset=None):
        """F̄(x_N): the bounds of F_S on z = x + offset, the input's at 0."""
        value = 0.5 * ca.mtimes([x.T, self.P, x])
        if self.bounds is None:
            return value
        sl, su, sw, il, iu, iw = self.bounds
        z = x if offset is None else x + offset
        zero = ca.DM.zeros(len(il))
        return value + self._penalty(z, sl, su, sw) + float(self._penalty(zero, il, iu, iw))

    # ---------------------------------------------------------------- evaluation

    def parameter_vector(self, x0, *window) -> np.ndarray:
        """p for x0: (n_x,) and the window's arrays in their order (row-major)."""
        parts = [np.asarray(a, dtype=float).reshape(-1) for a in (x0, *window)]
        return np.concatenate(parts)

    def cost(self, U, x0, *window) -> float:
        """J̄(U) for U: (N, n_u)."""
        wv = np.asarray(U, dtype=float).reshape(-1)
        return float(self.function(wv, self.parameter_vector(x0, *window)))

    def gradient(self, U, x0, *window) -> np.ndarray:
        """∂J̄/∂U: (N, n_u) (CasADi's AD of the graph)."""
        wv = np.asarray(U, dtype=float).reshape(-1)
        g = self.gradient_function(wv, self.parameter_vector(x0, *window))
        return np.asarray(g).reshape(self.horizon, self.input_dim)


class CasadiPathProblem(CasadiProblem):
    """J̄(U) of a `nmpc_jax.PathFollowingProblem` as a CasADi function: the path error model
    of `nmpc_jax.ocp.path_model.path_step` (the craft's error step about the virtual target
    moving at v_s [cos δ, sin δ] with the current V̂_f in {I}, the heading re-referenced by the
    path's turn χ(s') − χ(s) and the crab's change, the path states s_e, v_e with a_s in
    cm/s²) and the cost of `PathFollowingProblem` (F_S on z = x + [0, …, 0, s̄_i, V_i]).

    U: (N, 3) = [n_e, a_s]; the window is a `PathStages`' arrays, parameters of the graph:
    nu: (N + 1, 3), n: (N + 1, 2), progress, speed, crab: (N + 1,), current: (N + 1, 2)
    (`cost(U, x0, *window)`); the path's numbers, as the craft's, are constants.
    """

    input_dim = 3

    def __init__(self, prob):
        if not isinstance(prob, nj.PathFollowingProblem):
            raise ValueError(f"prob: expected a nmpc_jax.PathFollowingProblem, got {type(prob)}")
        self._common(prob)
        n, nx = self.horizon, self.state_dim
        self.path = prob.path
        w = ca.SX.sym("U", 3 * n)
        x0 = ca.SX.sym("x0", nx)
        window = dict(nu=ca.SX.sym("nu_c", 3 * (n + 1)), n=ca.SX.sym("n_c", 2 * (n + 1)),
                      progress=ca.SX.sym("progress", n + 1), speed=ca.SX.sym("speed", n + 1),
                      crab=ca.SX.sym("crab", n + 1),
                      current=ca.SX.sym("current", 2 * (n + 1)))  # fmt: skip
        x = x0
        cost = 0
        for i in range(n):
            u = w[3 * i : 3 * i + 3]
            cost += self._stage(x, u, self._offset(window, i))
            x = self._path_step(x, u, window, i)
        cost += self._terminal(x, self._offset(window, n))
        self._finish(w, ca.vertcat(x0, *window.values()), cost)

    def _offset(self, window, i):
        """z_i − x_i = [0, …, 0, s̄_i, V_i] (None without bounds)."""
        if self.bounds is None:
            return None
        zero = [0.0] * (self.state_dim - 2)
        return ca.vertcat(*zero, window["progress"][i], window["speed"][i])

    def _path_step(self, x, u, w, i):
        """`nmpc_jax.ocp.path_model.path_step` for stage i → i + 1."""
        k = self.state_dim - 2
        ts = self.ts
        s = w["progress"][i] + x[k]
        v_s = w["speed"][i] + x[k + 1]
        here = _path_course(self.path, s)
        there = _path_course(self.path, s + ts * v_s)
        crab, crab_next = w["crab"][i], w["crab"][i + 1]
        target = (v_s * ca.cos(crab), v_s * ca.sin(crab), 0.0)
        current = (w["current"][2 * i], w["current"][2 * i + 1], 0.0)
        ref_nu = [w["nu"][3 * i + j] for j in range(3)]
        ref_nu_next = [w["nu"][3 * (i + 1) + j] for j in range(3)]
        ref_n = [w["n"][2 * i], w["n"][2 * i + 1]]
        craft = _error_step(self.craft, ts, current, self.integral, x[:k], u[:2], ref_nu,
                            ref_nu_next, ref_n, here - crab, target=target)  # fmt: skip
        turn = _wrap_angle(crab_next - crab) - (there - here)
        parts = [craft[j] for j in range(k)]
        parts[5] = parts[5] + turn
        s_e = x[k] + ts * v_s - (w["progress"][i + 1] - w["progress"][i])
        v_e = x[k + 1] + ts * (ACCELERATION_UNIT * u[2]) - (w["speed"][i + 1] - w["speed"][i])
        return ca.vertcat(*parts, s_e, v_e)


class IpoptSolver:
    """IPOPT (through CasADi's nlpsol) on the unconstrained single-shooting NLP min_U J̄(U),
    exact Hessian (CasADi's AD of the SX graph), for a `TrackingProblem` (`CasadiProblem`) or
    a `PathFollowingProblem` (`CasadiPathProblem`). `solve(U0, x0, *window)` (the window's
    arrays: nu, n, psi; or a `PathStages`' six) returns (U*: (N, n_u), J̄(U*), IPOPT
    iterations, return status)."""

    def __init__(self, prob, tol: float = 1e-8, max_iter: int = 3000):
        path = isinstance(prob, nj.PathFollowingProblem)
        self.problem = CasadiPathProblem(prob) if path else CasadiProblem(prob)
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
        name = "ipopt_path" if path else "ipopt_tracking"
        self.solver = ca.nlpsol(name, "ipopt", nlp, options)

    def solve(self, U0, x0, *window):
        p = self.problem.parameter_vector(x0, *window)
        res = self.solver(x0=np.asarray(U0, dtype=float).reshape(-1), p=p)
        stats = self.solver.stats()
        U = np.asarray(res["x"]).reshape(self.problem.horizon, self.problem.input_dim)
        return U, float(res["f"]), int(stats.get("iter_count", -1)), str(stats["return_status"])
