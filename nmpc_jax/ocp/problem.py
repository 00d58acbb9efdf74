"""TrackingProblem: everything the horizon cost needs except U, x0 and the reference.

A frozen dataclass registered as a pytree. `horizon` and `integral` change the compiled
program and are static; the vehicle, the sample time, the weights, the bounds, the
predictor's current and the optional `active_horizon` are leaves, so new values never
recompile and can be differentiated (the weights) or vmapped over.

Padded horizons: with `active_horizon` N_a (an integer scalar array, 1 ≤ N_a ≤ N) the arrays
keep the static length N (U: (N, 2), the reference N + 1 stages) but the cost is that of the
problem of length N_a,

    J̄ = Σ_{i<N} w_i L̄_i + Σ_{i≤N} t_i F̄(x_i),   w_i = [i < N_a],  t_i = [i = N_a],

so stages i ≥ N_a contribute nothing and their entries of U get a zero gradient. One
compiled program then serves every N_a ≤ N (a new value, or a batch of them under `vmap`,
does not recompile). `active_horizon=None` (default) is the plain problem of length N, with
exactly the code it had before padding existed.

`TrackingProblem` is a horizon problem (`nmpc_jax.ocp.horizon.HorizonProblem`): its methods
give the rollout, the cost, the adjoint sweep and the Gauss–Newton model their stage rows,
step, Jacobians and costs; `check_problem_structure` and `check_problem_numbers` are the
checks every horizon problem shares.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from nmpc_jax._util.checks import is_concrete, is_real, is_vector, require, shown
from nmpc_jax._util.pytree import frozen_pytree, static
from nmpc_jax.model.craft import Craft, is_craft, validate
from nmpc_jax.model.craft import trim as make_trim
from nmpc_jax.ocp import cost
from nmpc_jax.ocp.cost import Bounds, Weights, check_bounds, check_spd
from nmpc_jax.ocp.error_model import StageReference, check_craft, error_step, error_step_jacobian
from nmpc_jax.ocp.error_model import state_dim as _state_dim
from nmpc_jax.ocp.horizon import check_horizon_shapes

# Bryson-style scales (the largest acceptable excursion of each error; Q_jj = 1/scale²).
# State order: ν_e [u, v, r], η_e [x, y, ψ], x_i [x, y] (integral only), x_n [n_c, n_d].
TERMINALS = ("riccati", "scaled", "riccati_split")
BRYSON_SCALES = dict(nu=(0.5, 0.5, 0.2), eta=(1.0, 1.0, 0.5), integral_scale=(10.0, 10.0),
                      delay=(40.0, 40.0), input_scale=(40.0, 40.0))  # fmt: skip


def bryson_weights(
    integral: bool = True,
    *,
    nu=BRYSON_SCALES["nu"],
    eta=BRYSON_SCALES["eta"],
    integral_scale=BRYSON_SCALES["integral_scale"],
    delay=BRYSON_SCALES["delay"],
    input_scale=BRYSON_SCALES["input_scale"],
    terminal: str = "riccati",
    terminal_factor: float = 10.0,
    vehicle: Craft | None = None,
    sample_time: float = 0.2,
    trim=None,
) -> Weights:
    """Diagonal Q, R by Bryson's rule (Q_jj = 1/x_j,max², R_ll = 1/u_l,max²) and a terminal P.

    terminal="riccati": P solves the discrete algebraic Riccati equation of the error model
    linearised at `trim` (default: the 1 m/s straight line) for this Q and R, so that F̄(x_N)
    approximates the cost-to-go of the infinite-horizon LQR beyond the horizon (needs the
    vehicle). terminal="scaled": P = terminal_factor · Q. terminal="riccati_split" (with
    integral action): P = the Riccati P of the error model *without* the integral state on
    [ν_e, η_e, x_n], Q's own block on x_i, no coupling. The Riccati P of the augmented model
    prices x_i at the linear model's infinite-horizon cost-to-go; at errors of metres the
    predicted x_i (tens of m s after 6 s) then dominates the terminal cost and the NMPC can
    prefer to drift (docs/currents.md, the strong current).
    Raises ValueError naming `weights.<argument>` for a scale that is not finite and > 0 (the
    sizes of BRYSON_SCALES), an unknown terminal or a terminal_factor that is not > 0.
    """
    scale_args = dict(nu=nu, eta=eta, integral_scale=integral_scale, delay=delay,
                      input_scale=input_scale)  # fmt: skip
    if is_concrete(scale_args):
        for key, value in scale_args.items():
            size = len(BRYSON_SCALES[key])
            ok = is_vector(value, size) and bool(np.all(np.asarray(value) > 0))
            require(ok, f"weights.{key}", f"must be {size} finite scales > 0", value)
    allowed = f"unknown option, allowed: {list(TERMINALS)}"
    require(terminal in TERMINALS, "weights.terminal", allowed, terminal)
    if is_concrete(terminal_factor):
        ok = is_real(terminal_factor) and float(terminal_factor) > 0
        require(ok, "weights.terminal_factor", "must be a finite number > 0", terminal_factor)
    scales = [*nu, *eta, *(integral_scale if integral else ()), *delay]
    Q = jnp.diag(1.0 / jnp.asarray(scales, dtype=float) ** 2)
    R = jnp.diag(1.0 / jnp.asarray(input_scale, dtype=float) ** 2)
    if terminal == "scaled":
        return Weights(Q=Q, R=R, P=terminal_factor * Q)
    if vehicle is None:
        raise ValueError("weights.terminal: 'riccati' needs the vehicle (pass vehicle=...)")
    from nmpc_jax.ocp.lqr import trim_gain

    trim = make_trim(vehicle, 1.0, 0.0) if trim is None else trim
    if terminal == "riccati_split" and integral:
        inner = bryson_weights(False, nu=nu, eta=eta, delay=delay, input_scale=input_scale,
                               vehicle=vehicle, sample_time=sample_time, trim=trim)  # fmt: skip
        keep = jnp.asarray([0, 1, 2, 3, 4, 5, 8, 9])
        P = jnp.zeros_like(Q).at[jnp.ix_(keep, keep)].set(inner.P)
        return Weights(Q=Q, R=R, P=P.at[6:8, 6:8].set(Q[6:8, 6:8]))
    prob = TrackingProblem(vehicle=vehicle, horizon=1, sample_time=sample_time,
                           integral=integral, weights=Weights(Q, R, Q))  # fmt: skip
    return Weights(Q=Q, R=R, P=trim_gain(prob, trim).P)


def default_weights(
    integral: bool = True, vehicle: Craft | None = None, sample_time=0.2
) -> Weights:
    """The project's defaults: `bryson_weights` with BRYSON_SCALES and the Riccati terminal
    weight at the 1 m/s straight-line trim (P = 10 Q if no vehicle is given).

    A documented starting point, not the paper's (unpublished) weights; see docs/design.md,
    "Default weights".
    """
    if vehicle is None:
        return bryson_weights(integral, terminal="scaled")
    return bryson_weights(integral, vehicle=vehicle, sample_time=sample_time)


def check_problem_structure(problem) -> None:
    """The fields every horizon problem has and needs before its default weights: horizon (an
    integer ≥ 1) and integral (a bool), normalised to int and bool; vehicle, a craft the error
    model supports (`check_craft`), its numbers checked when concrete; sample_time > 0 when
    concrete (so a bad value is named before the default weights' Riccati solve)."""
    horizon = problem.horizon
    if isinstance(horizon, bool) or not isinstance(horizon, (int, np.integer)):
        raise ValueError(f"horizon: must be an integer ≥ 1, got {horizon!r}")
    if horizon < 1:
        raise ValueError(f"horizon: must be an integer ≥ 1, got {horizon}")
    object.__setattr__(problem, "horizon", int(horizon))
    if not isinstance(problem.integral, (bool, np.bool_)):
        raise ValueError(f"integral: must be True or False, got {problem.integral!r}")
    object.__setattr__(problem, "integral", bool(problem.integral))
    vehicle = problem.vehicle
    if not is_craft(vehicle):
        raise ValueError(
            f"vehicle: expected a craft (nmpc_jax.model.craft.Craft: nmpc_jax.Vehicle, "
            f"nmpc_jax.Otter, …), got {type(vehicle)}"
        )
    check_craft(vehicle)
    if is_concrete(problem.sample_time):
        ts = problem.sample_time
        ok = is_real(ts) and float(ts) > 0.0
        require(ok, "sample_time", "must be a finite number > 0 s", ts)
    if is_concrete(vehicle):
        validate(vehicle)


def check_problem_numbers(problem) -> None:
    """The numbers every horizon problem has, concrete: the weights (Q, P: (n_x, n_x),
    R: (n_u, n_u), symmetric positive definite), the bounds (or None) and active_horizon (or
    None); normalised to arrays."""
    weights, nx, nu = problem.weights, problem.state_dim, problem.input_dim
    if not isinstance(weights, Weights):
        raise ValueError(f"weights: expected nmpc_jax.Weights(Q, R, P), got {weights!r}")
    check_spd("weights.Q", weights.Q, nx)
    check_spd("weights.R", weights.R, nu)
    check_spd("weights.P", weights.P, nx)
    object.__setattr__(problem, "weights", Weights(*(jnp.asarray(w) for w in weights)))
    if problem.bounds is not None:
        if not isinstance(problem.bounds, Bounds):
            raise ValueError(f"bounds: expected nmpc_jax.Bounds or None, got {problem.bounds!r}")
        check_bounds(problem.bounds, nx, nu)
        object.__setattr__(problem, "bounds", Bounds(*(jnp.asarray(b) for b in problem.bounds)))
    if problem.active_horizon is not None:
        active = _check_active(problem.active_horizon, problem.horizon)
        object.__setattr__(problem, "active_horizon", active)


@frozen_pytree
@dataclasses.dataclass(frozen=True)
class TrackingProblem:
    """The finite-horizon tracking problem of paper §III.

    vehicle: the predictor's model, any `nmpc_jax.model.craft.Craft` with 2 inputs; horizon N ≥ 1
    (static); sample_time T_s > 0 [s];
    integral: integral action on the position error (static; state_dim 10, else 8);
    weights: Weights(Q, R, P) (default `default_weights`: Bryson Q, R and a Riccati P);
    bounds: Bounds or None (no F_S);
    current: (3,) the current ν̂_f the predictor is told, zero for the paper's blind predictor;
    active_horizon: None (the whole horizon) or a () integer array N_a, 1 ≤ N_a ≤ horizon: the
    padded problem whose cost is that of the first N_a stages (see the module docstring).
    Stored as an int32 array when concrete; it may be a tracer (e.g. under `vmap`).
    """

    vehicle: Craft
    horizon: int = static(30)
    sample_time: float = 0.2
    integral: bool = static(True)
    weights: Weights | None = None
    bounds: Bounds | None = None
    current: jax.Array | None = None
    active_horizon: jax.Array | None = None

    def __post_init__(self):
        check_problem_structure(self)
        if self.weights is None:
            vehicle = self.vehicle if is_concrete(self.vehicle) else None
            weights = default_weights(self.integral, vehicle, float(self.sample_time))
            object.__setattr__(self, "weights", weights)
        if self.current is None:
            object.__setattr__(self, "current", jnp.zeros(3))
        if not is_concrete(self):
            return
        check_problem_numbers(self)
        ok = is_vector(self.current, 3)
        require(ok, "current", "must be 3 finite numbers [V_fx, V_fy, 0] m/s", shown(self.current))
        object.__setattr__(self, "current", jnp.asarray(self.current))

    @property
    def state_dim(self) -> int:
        return _state_dim(self.integral)

    @property
    def input_dim(self) -> int:
        """The craft's input count (`check_craft`: 2)."""
        return self.vehicle.input_dim

    def replace(self, **changes) -> TrackingProblem:
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)

    # The horizon-problem interface (`nmpc_jax.ocp.horizon.HorizonProblem`); the window is a
    # StageReference of N + 1 stages.
    @property
    def delay_index(self) -> int:
        """x_n = x[n_x − m :], the last m = input_dim entries."""
        return self.state_dim - self.input_dim

    def check_shapes(self, U, x0, ref: StageReference) -> None:
        """Raise ValueError naming the argument whose shape does not fit the problem."""
        check_horizon_shapes(self, U, x0, ref, {"nu": (3,), "n": (2,), "psi": ()}, name="ref")

    def step(self, x, u, ref_i: StageReference, ref_next: StageReference):
        """x_{i+1} = f(x_i, u_i) (`error_model.error_step`)."""
        return error_step(
            self.vehicle, self.sample_time, self.current, self.integral, x, u, ref_i, ref_next
        )

    def stage_rows(self, U, ref: StageReference):
        """(N, 11) rows [u_i, ν_c,i, n_c,i, ψ_c,i, ν_c,i+1]: everything stage i of the rollout
        reads, in one array, so that the scan slices one input per stage instead of seven."""
        return jnp.concatenate(
            [U, ref.nu[:-1], ref.n[:-1], ref.psi[:-1, None], ref.nu[1:]], axis=1, dtype=U.dtype
        )

    def row_step(self, x, row):
        """`step` on one row of `stage_rows`."""
        u = row[0:2]
        r_i = StageReference(nu=row[2:5], n=row[5:7], psi=row[7])
        r_next = StageReference(nu=row[8:11], n=row[5:7], psi=row[7])  # f reads ν_c,i+1 only
        return self.step(x, u, r_i, r_next)

    def state_jacobians(self, X, now: StageReference):
        """A_i: (N, n_x, n_x) at x_i = X[i] and the stage trims `now` (N stages, i < N)
        (`error_model.error_step_jacobian`)."""
        jac = jax.vmap(error_step_jacobian, in_axes=(None, None, None, None, 0, 0))
        return jac(self.vehicle, self.sample_time, self.current, self.integral, X[:-1], now)

    def input_jacobians(self, dtype):
        """B_i = [0; I₂]: (N, n_x, 2), u_i enters the delay state only."""
        n, nx, nu = self.horizon, self.state_dim, self.input_dim
        return jnp.zeros((n, nx, nu), dtype).at[:, nx - nu :, :].set(jnp.eye(nu, dtype=dtype))

    def costate_input(self, lam_next):
        """B_iᵀ λ_{i+1} = λ_{i+1}[x_n]: (N, 2)."""
        return lam_next[:, -2:]

    def stage_costs(self, X, U, ref):
        """(L̄_i: (N,), ∂L̄_i/∂x_i: (N, n_x), ∂L̄_i/∂u_i: (N, 2)) (`cost.stage_cost`)."""
        return jax.vmap(cost.stage_cost, in_axes=(None, None, 0, 0))(
            self.weights, self.bounds, X[:-1], U
        )

    def terminal_cost(self, x, ref):
        """(F̄(x_N), ∂F̄/∂x_N) (`cost.terminal_cost`)."""
        return cost.terminal_cost(self.weights, self.bounds, x)

    def stage_cost_hessians(self, X, U, ref):
        """(∇²_xx L̄_i, ∇²_uu L̄_i) (`cost.stage_cost_hessians`)."""
        return jax.vmap(cost.stage_cost_hessians, in_axes=(None, None, 0, 0))(
            self.weights, self.bounds, X[:-1], U
        )

    def terminal_cost_hessian(self, x, ref):
        """∇²F̄(x_N) (`cost.terminal_cost_hessian`)."""
        return cost.terminal_cost_hessian(self.weights, self.bounds, x)


def _check_active(value, horizon: int) -> jax.Array:
    """Validate a concrete active horizon: an integer scalar in [1, horizon] -> () int32."""
    if isinstance(value, (bool, np.bool_)):
        raise ValueError(f"active_horizon: must be an integer in [1, {horizon}], got {value!r}")
    a = np.asarray(value)
    if a.ndim != 0 or not np.issubdtype(a.dtype, np.integer):
        raise ValueError(
            f"active_horizon: must be an integer scalar in [1, horizon = {horizon}], got "
            f"{value!r} (dtype {a.dtype}, shape {a.shape}); vmap over a batch of them"
        )
    if not 1 <= int(a) <= horizon:
        raise ValueError(f"active_horizon: must be in [1, horizon = {horizon}], got {int(a)}")
    return jnp.asarray(a, dtype=jnp.int32)
