"""PathFollowingProblem: the horizon problem of path following (`nmpc_jax.ocp.path_model`).

The state x = [ν_e, η_e, (x_i), x_n, s_e, v_e] and the input u = [n_e, a_s] of
`path_model`; the window is a `PathStages` of N + 1 stages (`path_window.path_window`). The
cost is the paper's (§III, spec §7) in this error space,

    L̄_i = ½ (x_iᵀ Q x_i + u_iᵀ R u_i) + F_S(z_i, u_i),   F̄ = ½ x_Nᵀ P x_N + F_S(z_N, 0),

with the bounds of F_S on z_i = x_i + [0, …, 0, s̄_i, V_i] = [ν_e, η_e, x_i, x_n, s, v_s]: the
craft's entries bound its errors, as in tracking, and the path entries the absolute progress s
[m] and path speed v_s [m/s] (e.g. v_s ≥ 0, a speed ceiling, s ≤ S). Q's v_e entry is the soft
speed assignment ½ q_v (v_s − V_i)², R's a_s entry prices the path acceleration, Q's s_e entry
(small by default) the departure from the planned progress. Leaving the path costs
½ q_η ‖Π η_e‖² a stage and grows with the distance, being late ½ q_v (v_s − V)² a stage at
most: where the current makes V unflyable the optimum slows the target down and stays on the
path (docs/design.md, "Path following").

A frozen dataclass registered as a pytree, as `TrackingProblem` (its checks and its padded
horizon `active_horizon` too): `horizon` and `integral` are static, the rest are leaves (the
path's numbers included: a new path with the same number of sections does not recompile).
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

from nmpc_jax._util.checks import is_concrete, is_int, is_number, require
from nmpc_jax._util.pytree import frozen_pytree, static
from nmpc_jax.model.craft import Craft
from nmpc_jax.model.craft import trim as make_trim
from nmpc_jax.ocp import cost
from nmpc_jax.ocp.cost import Bounds, Weights
from nmpc_jax.ocp.horizon import check_horizon_shapes
from nmpc_jax.ocp.lqr import check_gain, lqr_gain
from nmpc_jax.ocp.path import Path, line_arc_path
from nmpc_jax.ocp.path_model import (
    ACCELERATION_UNIT,
    INPUT_DIM,
    PathStages,
    path_input_jacobian,
    path_state_dim,
    path_step,
    path_step_jacobian,
)
from nmpc_jax.ocp.problem import (
    BRYSON_SCALES,
    bryson_weights,
    check_problem_numbers,
    check_problem_structure,
)

# Bryson-style scales of the path terms (Q_jj = 1/scale², R_ll = 1/scale²): s_e [m] (the
# departure from the planned progress), v_e [m/s] (the speed assignment: at most `speed`,
# and `lag` [m] over the horizon's time, `path_speed_scale`), a_s [cm/s²].
PATH_SCALES = dict(progress=50.0, speed=0.25, lag=1.8, acceleration=50.0)
PATH_TERMINALS = ("riccati", "scaled")
_UNITS = dict(progress="m", speed="m/s", acceleration="cm/s²")


def path_speed_scale(horizon: int = 30, sample_time: float = 0.2) -> float:
    """The default scale of the speed assignment's error v_e [m/s]:

        min(PATH_SCALES["speed"], PATH_SCALES["lag"] / (N T_s)) = min(0.25, 1.8 m / (N T_s)),

    the speed error that, held over the horizon's N T_s seconds, leaves the target 1.8 m
    behind its assignment, capped at 0.25 m/s (N T_s ≤ 7.2 s: N ≤ 36 at T_s = 0.2 s). A
    weaker assignment lets the optimiser stop the target instead of turning the craft, the
    more so the longer the horizon; a much stronger one, in a strong current, holds the craft
    at the floor of its common input (docs/design.md, path following: the measured windows).
    """
    require(is_int(horizon) and horizon >= 1, "horizon", "must be an integer ≥ 1", horizon)
    require(is_number(sample_time) and sample_time > 0, "sample_time",
            "must be a finite number > 0 s", sample_time)  # fmt: skip
    return min(PATH_SCALES["speed"], PATH_SCALES["lag"] / (horizon * sample_time))


def path_weights(
    integral: bool = True,
    *,
    progress=PATH_SCALES["progress"],
    speed=None,
    acceleration=PATH_SCALES["acceleration"],
    terminal: str = "riccati",
    terminal_factor: float = 10.0,
    vehicle: Craft | None = None,
    sample_time: float = 0.2,
    horizon: int = 30,
    trim=None,
    **craft_scales,
) -> Weights:
    """Diagonal Q: (n_x, n_x), R: (3, 3) by Bryson's rule, and a terminal P.

    The craft's block is `bryson_weights(integral, **craft_scales)`'s (nu, eta,
    integral_scale, delay, input_scale, BRYSON_SCALES by default); progress, speed,
    acceleration: the scales of s_e [m], v_e [m/s] and a_s [cm/s²] (finite, > 0; speed None:
    `path_speed_scale(horizon, sample_time)`, so the weights are meant for that horizon N).
    terminal="riccati": P solves the discrete algebraic Riccati equation of the path error
    model linearised about `trim` (default: the 1 m/s straight line) on the path of that
    trim's curvature, on schedule, without current (needs the vehicle); "scaled": P =
    terminal_factor · Q.
    """
    if speed is None:
        speed = path_speed_scale(horizon, sample_time)
    scales = dict(progress=progress, speed=speed, acceleration=acceleration)
    for key, value in scales.items():
        require(is_number(value) and value > 0, key,
                f"must be a finite scale > 0 {_UNITS[key]}", value)  # fmt: skip
    unknown = sorted(set(craft_scales) - set(BRYSON_SCALES))
    require(not unknown, "weights", f"unknown scale(s) {unknown}; allowed: "
            f"{[*BRYSON_SCALES, *PATH_SCALES]}", unknown)  # fmt: skip
    craft = bryson_weights(integral, terminal="scaled", **craft_scales)
    Q = jax.scipy.linalg.block_diag(craft.Q, jnp.diag(1.0 / jnp.asarray([progress, speed]) ** 2))
    R = jax.scipy.linalg.block_diag(craft.R, jnp.asarray([[1.0 / acceleration**2]]))
    if terminal == "scaled":
        return Weights(Q=Q, R=R, P=terminal_factor * Q)
    require(terminal in PATH_TERMINALS, "weights.terminal",
            f"unknown option; allowed: {list(PATH_TERMINALS)}", terminal)  # fmt: skip
    if vehicle is None:
        raise ValueError("weights.terminal: 'riccati' needs the vehicle (pass vehicle=...)")
    trim = make_trim(vehicle, 1.0, 0.0) if trim is None else trim
    A, B = _linearised(vehicle, sample_time, integral, trim)
    gain = lqr_gain(A, B, Q.astype(A.dtype), R.astype(A.dtype))
    where = (f"path_weights(trim speed={float(trim.speed):g} m/s, "
             f"yaw_rate={math.degrees(float(trim.yaw_rate)):g} deg/s)")  # fmt: skip
    check_gain(A, B, gain, where)
    return Weights(Q=Q, R=R, P=gain.P)


def _linearised(vehicle, sample_time, integral, trim):
    """(A, B) of the path error model at x = 0 about `trim`, on the path of its curvature with
    the target on schedule (v_s = V, δ = β) and no current: an equilibrium."""
    nu = jnp.asarray(trim.nu)
    speed = jnp.asarray(trim.speed, nu.dtype)
    path = line_arc_path([1000.0], [float(trim.yaw_rate) / float(trim.speed)])
    stage = PathStages(nu=nu, n=jnp.asarray(trim.n, nu.dtype), progress=jnp.zeros((), nu.dtype),
                       speed=speed, crab=jnp.arctan2(nu[1], nu[0]),
                       current=jnp.zeros(2, nu.dtype))  # fmt: skip
    nx = path_state_dim(integral)
    A = path_step_jacobian(vehicle, path, sample_time, integral, jnp.zeros(nx, nu.dtype), stage)
    return A, path_input_jacobian(sample_time, nx, nu.dtype)


def default_path_weights(
    integral: bool = True, vehicle=None, sample_time=0.2, horizon: int = 30
) -> Weights:
    """`path_weights` with the default scales for the horizon N = `horizon` and the Riccati
    terminal weight at the 1 m/s straight line (P = 10 Q if no vehicle is given)."""
    if vehicle is None:
        return path_weights(integral, terminal="scaled", sample_time=sample_time,
                            horizon=horizon)  # fmt: skip
    return path_weights(integral, vehicle=vehicle, sample_time=sample_time, horizon=horizon)


@frozen_pytree
@dataclasses.dataclass(frozen=True)
class PathFollowingProblem:
    """The finite-horizon path-following problem (module docstring).

    vehicle: the predictor's craft (2 inputs); path: a `nmpc_jax.Path`; horizon N ≥ 1
    (static); sample_time T_s > 0 [s]; integral: integral action (static; state_dim 12, else
    10); weights: Weights(Q: (n_x, n_x), R: (3, 3), P) (default `default_path_weights`);
    bounds: Bounds (state (n_x,) on [ν_e, η_e, x_i, x_n, s, v_s], input (3,)) or None;
    assigned_speed: the speed assignment V [m/s] > 0 for the whole path, or None for the
    sections' speeds (`Path.speed`, the path must have them); active_horizon: None or N_a,
    as `TrackingProblem`'s.
    """

    vehicle: Craft
    path: Path
    horizon: int = static(30)
    sample_time: float = 0.2
    integral: bool = static(True)
    weights: Weights | None = None
    bounds: Bounds | None = None
    assigned_speed: float | None = None
    active_horizon: jax.Array | None = None

    def __post_init__(self):
        check_problem_structure(self)
        require(isinstance(self.path, Path), "path", "expected a nmpc_jax.Path (line_arc_path, "
                "path_from_sections, waypoint_path)", type(self.path))  # fmt: skip
        if self.weights is None:
            vehicle = self.vehicle if is_concrete(self.vehicle) else None
            weights = default_path_weights(self.integral, vehicle, float(self.sample_time),
                                           self.horizon)  # fmt: skip
            object.__setattr__(self, "weights", weights)
        if not is_concrete(self):
            return
        check_problem_numbers(self)
        numbers = jax.tree_util.tree_leaves(self.path)
        require(all(np.all(np.isfinite(np.asarray(a))) for a in numbers), "path",
                "its numbers must be finite", self.path)  # fmt: skip
        speed = self.assigned_speed
        if speed is None:
            require(self.path.speeds is not None, "assigned_speed", "the path has no speed "
                    "assignment (path.speeds is None): give one speed > 0 m/s", None)  # fmt: skip
        else:
            value = np.asarray(speed)
            require(value.shape == () and np.isfinite(value) and value > 0, "assigned_speed",
                    "must be a finite number > 0 m/s", speed)  # fmt: skip

    @property
    def state_dim(self) -> int:
        return path_state_dim(self.integral)

    @property
    def input_dim(self) -> int:
        return INPUT_DIM

    @property
    def delay_index(self) -> int:
        """x_n = x[n_x − 4 : n_x − 2]; s_e = x[n_x − 2], v_e = x[n_x − 1]."""
        return self.state_dim - 4

    def replace(self, **changes) -> PathFollowingProblem:
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)

    # The horizon-problem interface (`nmpc_jax.ocp.horizon.HorizonProblem`); the window is a
    # PathStages of N + 1 stages.
    def check_shapes(self, U, x0, window: PathStages) -> None:
        """Raise ValueError naming the argument whose shape does not fit the problem."""
        if not isinstance(window, PathStages):
            raise ValueError(f"window: expected nmpc_jax.PathStages, got {type(window)}")
        stages = dict(nu=(3,), n=(2,), progress=(), speed=(), crab=(), current=(2,))
        check_horizon_shapes(self, U, x0, window, stages)

    def step(self, x, u, stage: PathStages, stage_next: PathStages):
        """x_{i+1} = f(x_i, u_i) (`path_model.path_step`)."""
        return path_step(
            self.vehicle, self.path, self.sample_time, self.integral, x, u, stage, stage_next
        )

    def stage_rows(self, U, window: PathStages):
        """(N, 19) rows [u_i, ν_c,i, n_c,i, s̄_i, V_i, δ_i, V̂_f,i, ν_c,i+1, s̄_i+1, V_i+1,
        δ_i+1]: everything stage i of the rollout reads."""
        w = window
        now = [w.nu[:-1], w.n[:-1], w.progress[:-1, None], w.speed[:-1, None], w.crab[:-1, None],
               w.current[:-1]]  # fmt: skip
        nxt = [w.nu[1:], w.progress[1:, None], w.speed[1:, None], w.crab[1:, None]]
        return jnp.concatenate([U, *now, *nxt], axis=1, dtype=U.dtype)

    def row_step(self, x, row):
        """`step` on one row of `stage_rows` (f reads n_c and V̂_f of stage i only)."""
        stage = PathStages(nu=row[3:6], n=row[6:8], progress=row[8], speed=row[9],
                           crab=row[10], current=row[11:13])  # fmt: skip
        nxt = stage._replace(nu=row[13:16], progress=row[16], speed=row[17], crab=row[18])
        return self.step(x, row[0:3], stage, nxt)

    def state_jacobians(self, X, now: PathStages):
        """A_i: (N, n_x, n_x) at x_i = X[i] and the stage windows `now` (N stages, i < N)
        (`path_model.path_step_jacobian`)."""
        jac = jax.vmap(path_step_jacobian, in_axes=(None, None, None, None, 0, 0))
        return jac(self.vehicle, self.path, self.sample_time, self.integral, X[:-1], now)

    def input_jacobians(self, dtype):
        """B_i: (N, n_x, 3) (`path_model.path_input_jacobian`), the same at every stage."""
        B = path_input_jacobian(self.sample_time, self.state_dim, dtype)
        return jnp.broadcast_to(B, (self.horizon, *B.shape))

    def costate_input(self, lam_next):
        """B_iᵀ λ_{i+1} = [λ_{i+1}[x_n], 0.01 T_s λ_{i+1}[v_e]]: (N, 3)."""
        j = self.delay_index
        ts = jnp.asarray(self.sample_time * ACCELERATION_UNIT, lam_next.dtype)
        return jnp.concatenate([lam_next[:, j : j + 2], ts * lam_next[:, -1:]], axis=1)

    def _offsets(self, window: PathStages):
        """z − x = [0, …, 0, s̄_i, V_i]: (N + 1, n_x), or None without bounds."""
        if self.bounds is None:
            return None
        zero = jnp.zeros((window.progress.shape[0], self.state_dim - 2), window.progress.dtype)
        return jnp.concatenate([zero, window.progress[:, None], window.speed[:, None]], axis=1)

    def _terminal_offset(self, window: PathStages):
        """z_N − x_N: that of stage N, or of stage N_a for a padded problem (whose x_N is
        x_{N_a}, relative to stage N_a's plan and assignment); None without bounds."""
        offsets = self._offsets(window)
        if offsets is None or self.active_horizon is None:
            return None if offsets is None else offsets[-1]
        return jax.lax.dynamic_index_in_dim(offsets, self.active_horizon, keepdims=False)

    def stage_costs(self, X, U, window: PathStages):
        """(L̄_i: (N,), ∂L̄_i/∂x_i: (N, n_x), ∂L̄_i/∂u_i: (N, 3)) (`cost.stage_cost`, the
        bounds on z_i)."""
        offsets = self._offsets(window)
        if offsets is None:
            return jax.vmap(cost.stage_cost, in_axes=(None, None, 0, 0))(
                self.weights, None, X[:-1], U
            )
        return jax.vmap(cost.stage_cost, in_axes=(None, None, 0, 0, 0))(
            self.weights, self.bounds, X[:-1], U, offsets[:-1]
        )

    def terminal_cost(self, x, window: PathStages):
        """(F̄(x_N), ∂F̄/∂x_N) (`cost.terminal_cost`, the bounds on z_N)."""
        return cost.terminal_cost(self.weights, self.bounds, x, self._terminal_offset(window))

    def stage_cost_hessians(self, X, U, window: PathStages):
        """(∇²_xx L̄_i, ∇²_uu L̄_i) (`cost.stage_cost_hessians`)."""
        offsets = self._offsets(window)
        if offsets is None:
            return self.weights.Q, self.weights.R
        return jax.vmap(cost.stage_cost_hessians, in_axes=(None, None, 0, 0, 0))(
            self.weights, self.bounds, X[:-1], U, offsets[:-1]
        )

    def terminal_cost_hessian(self, x, window: PathStages):
        """∇²F̄(x_N) (`cost.terminal_cost_hessian`)."""
        offset = self._terminal_offset(window)
        return cost.terminal_cost_hessian(self.weights, self.bounds, x, offset)
