"""What a horizon problem is: the interface the rollout, the cost, the adjoint sweep, the
Gauss–Newton stage model and the solvers' objectives rely on, so that one copy of each serves
every problem (the trajectory-tracking `TrackingProblem`, the path-following
`PathFollowingProblem`).

A horizon problem is a pytree (its numbers are leaves: new values never recompile and can be
differentiated or vmapped over) of the finite-horizon optimal control problem

    min_U J̄(U) = F̄(x_N) + Σ_{i<N} L̄_i(x_i, u_i),   x_{i+1} = f(x_i, u_i; w_i, w_{i+1}),

U: (N, n_u), x_0: (n_x,) fixed, and a *window* w: the stage data of the N + 1 stages (a
NamedTuple of arrays with leading axis N + 1: the tracking problem's `StageReference`, the
path-following problem's `PathStages`). Every window has the trims `nu`: (N + 1, 3) and
`n`: (N + 1, 2) (the saturation curvature of the Gauss–Newton model reads them). It provides:

    horizon: int (static), state_dim n_x, input_dim n_u, delay_index (x_n = x[j : j + 2]),
    sample_time, vehicle (its craft), weights, bounds, active_horizon (None or N_a)
    check_shapes(U, x0, window)        ValueError naming the argument whose shape is wrong
    step(x, u, w_i, w_next) -> x'      the stage dynamics f
    stage_rows(U, window) -> (N, m)    everything stage i of the rollout reads, one row each
    row_step(x, row) -> x'             f on one packed row (the rollout's scan body)
    state_jacobians(X, now) -> A       A_i = ∂f/∂x_i: (N, n_x, n_x), hand-derived, at X[i] and
                                       the stage windows now = window[:-1] (i < N)
    input_jacobians(dtype) -> B        B_i = ∂f/∂u_i: (N, n_x, n_u)
    costate_input(lam_next) -> (N, n_u)   B_iᵀ λ_{i+1} for Λ = (λ_1 … λ_N): (N, n_x)
    stage_costs(X, U, window) -> (L̄_i: (N,), ∂L̄_i/∂x_i: (N, n_x), ∂L̄_i/∂u_i: (N, n_u))
    terminal_cost(x_N, window) -> (F̄, ∂F̄/∂x_N: (n_x,))
    stage_cost_hessians(X, U, window) -> (∇²_xx L̄_i, ∇²_uu L̄_i) (broadcastable to (N, …))
    terminal_cost_hessian(x_N, window) -> ∇²F̄: (n_x, n_x)

The costs are those of paper §III (`nmpc_jax.ocp.cost`): quadratic in the error state and the
input plus the F_S bound penalties, convex in (x, u), so their Hessians are the exact ones of
the outer terms. The craft's inputs act through the delay state x_n, whose saturation
curvature `nmpc_jax.ocp.linearisation` adds to the Gauss–Newton model at `delay_index`.
`stage_rows`/`row_step` let a problem pack its stage data so that the scan slices one array
per stage (on a CPU each operation inside a loop body costs about as much as its arithmetic).
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import jax


@runtime_checkable
class HorizonProblem(Protocol):
    """The horizon-problem interface (module docstring). `isinstance(p, HorizonProblem)`
    checks that the methods exist, not their signatures."""

    @property
    def state_dim(self) -> int: ...

    @property
    def input_dim(self) -> int: ...

    @property
    def delay_index(self) -> int: ...

    def check_shapes(self, U, x0, window) -> None: ...

    def step(self, x, u, stage, stage_next) -> jax.Array: ...

    def stage_rows(self, U, window) -> jax.Array: ...

    def row_step(self, x, row) -> jax.Array: ...

    def state_jacobians(self, X, now) -> jax.Array: ...

    def input_jacobians(self, dtype) -> jax.Array: ...

    def costate_input(self, lam_next) -> jax.Array: ...

    def stage_costs(self, X, U, window) -> tuple[Any, Any, Any]: ...

    def terminal_cost(self, x, window) -> tuple[Any, Any]: ...

    def stage_cost_hessians(self, X, U, window) -> tuple[Any, Any]: ...

    def terminal_cost_hessian(self, x, window) -> jax.Array: ...


def check_horizon_shapes(problem, U, x0, window, stages: dict, name: str = "window") -> None:
    """The shapes of `HorizonProblem.check_shapes`, stated once: U: (N, n_u), x0: (n_x,) and
    each field of the window with N + 1 stages, `stages` its trailing shape (e.g. {"nu": (3,),
    "psi": ()}); ValueError naming the argument (`name`.field for the window's)."""
    n, nx, nu = problem.horizon, problem.state_dim, problem.input_dim
    if U.shape != (n, nu):
        raise ValueError(f"U: expected shape (horizon, {nu}) = ({n}, {nu}), got {U.shape}")
    if x0.shape != (nx,):
        raise ValueError(f"x0: expected shape (state_dim,) = ({nx},), got {x0.shape}")
    for field, trailing in stages.items():
        shape, got = (n + 1, *trailing), getattr(window, field).shape
        if got != shape:
            raise ValueError(
                f"{name}.{field}: expected shape {shape} (horizon + 1 stages), got {got}"
            )
