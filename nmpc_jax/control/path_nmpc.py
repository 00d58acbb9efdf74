"""The path-following NMPC: the paper's controller on `PathFollowingProblem`, with a virtual
target whose timing law it chooses (docs/design.md, "Path following").

The controller carries a *plan*: the target's arc lengths s_i and path speeds v_s,i over the
horizon, i = 0 … N, from its last solution. At sample k, on the run's `PathTask` (its current
V̂_f: zero for a blind controller, the estimate where an estimator runs):

1. The plan shifted one stage, s̄_i = s_{i+1}, v̄_i = v_{i+1} (the last extended at its speed,
   s̄_N = s_N + T_s v_N), is the target's plan at k; at the first sample, the target starts at
   the progress rule's start (spec §11: the nearest point of the first 20 m to the measured
   position) at the speed assignment, s̄_i = s_0 + i T_s V(s_0).
2. The window (`nmpc_jax.path_window`) holds the trims through the water at the plan (its
   speeds clipped at 0) under V̂_f, the crab, the speed assignment V_i and V̂_f.
3. The error state at its own progress s_0 = s̄_0 (the target), v_0 = v̄_0, from the
   measurement y = [η, ν_r]:

       x_k = [ν_r − ν_c,0, J(ψ)ᵀ(p − p(s_0)), ψ − ψ_c(s_0), x_i,k, n_{k−1} − n_c,0, 0, v_0 − V_0]

   (`nmpc_jax.path_error`; s_e = 0: the target is where the plan put it).
4. The solve of J̄(U), U = [n_e, a_s]: (N, 3), with any solver, from the warm start: the last
   solution shifted one stage in absolute terms [n_c + n_e, a_s], re-referenced to the new
   window's trims (`NMPC`'s rule, the tail repeated or the trim with a_s = 0; with
   `keep_hessian`, the inverse Hessian shifted by one stage of 3 inputs).
5. The decision n_k = n_c,1 + n̂_e,0 (the craft's inputs of the first stage), sent as n̄(n_k)
   (valid by construction), the fallbacks, the budget and the wall-clock aborts exactly as
   `NMPC.finish` (nmpc_jax.control.nmpc: a failed solve takes the shifted previous solution,
   then the trims with a_s = 0), and x_i,k+1 by `integrate_position_error` on the error to
   the target (the same anti-windup rules).
6. The new plan from x_k's (s_0, v_0) and the chosen a_s column: v_{i+1} = v_i + 0.01 T_s a_s,i,
   s_{i+1} = s_i + T_s v_i (the path states' dynamics, exactly: `path_model`). A skipped step
   (active=False: the run stopped or the path completed) keeps the state as it was, plan
   included, and takes its window at the stored plan unshifted, so that a held run's target
   stays that of its last active sample.

`ControlOutput.target` reports the target at stages 0 and 1 (pose [p(s), χ(s) − δ], trim, s,
and whether stage 0's trim was flown without projection), which the closed loop records as the
run's reference. `PathNMPC` is an `NMPC` whose error state, window and plan are the path's; it
shares the rest of its code (warm start, fallbacks, decision, integral rule, the phased step
of the wall-clock runner).
"""

from __future__ import annotations

import dataclasses
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from nmpc_jax._util.checks import require
from nmpc_jax._util.pytree import frozen_pytree
from nmpc_jax.control.controller import Target
from nmpc_jax.control.nmpc import NMPC
from nmpc_jax.ocp.path import progress_step
from nmpc_jax.ocp.path_model import ACCELERATION_UNIT, path_error
from nmpc_jax.ocp.path_problem import PathFollowingProblem
from nmpc_jax.ocp.path_task import PathTask
from nmpc_jax.ocp.path_window import assigned_speed, path_window


class PathNMPCState(NamedTuple):
    """commands: (N, 3) the last solution in absolute terms [n_c + n_e, a_s]; H: (3N, 3N) the
    inverse Hessian to warm start with; integral: (2,) x_i; previous: (2,) the command decided
    at the last step (unsaturated); progress, speed: (N + 1,) the plan of the last solution,
    the target's s_i [m] and v_s,i [m/s]; anchored: () bool, False until the first step has
    placed the target."""

    commands: jax.Array
    H: jax.Array
    integral: jax.Array
    previous: jax.Array
    progress: jax.Array
    speed: jax.Array
    anchored: jax.Array


class PathPrepared(NamedTuple):
    """A path-following solve set up at one step (`NMPC`'s `Prepared` and the target's):
    solver, args = (problem, x0, window), eta_e: (3,) the error to the target; speed: () the
    target's v_0 at this sample; feasible: () bool, stage 0's trim flown without projection;
    active: () bool, False where the step is skipped (a stopped or completed run: `finish`
    then keeps the state, plan included, so that a held run's target stays where it was)."""

    solver: Any
    args: tuple
    eta_e: jax.Array
    speed: jax.Array
    feasible: jax.Array
    active: jax.Array


@frozen_pytree
@dataclasses.dataclass(frozen=True)
class PathNMPC(NMPC):
    """The path-following NMPC (module docstring): `NMPC`'s fields on a `PathFollowingProblem`
    (problem; options: any solver; integral_limit, integral_gate; gradient, tail,
    keep_hessian; `frozen` must stay False: the window is the plan's)."""

    problem: PathFollowingProblem

    def __post_init__(self):
        require(isinstance(self.problem, PathFollowingProblem), "problem",
                "expected a nmpc_jax.PathFollowingProblem", type(self.problem))  # fmt: skip
        require(not self.frozen, "controller.frozen", "a path-following NMPC has no frozen "
                "trim (its window is its plan's)", self.frozen)  # fmt: skip
        super().__post_init__()

    def init(self, task: PathTask, previous=None) -> PathNMPCState:
        """The target at s = 0 on schedule (replaced at the first step by the progress rule's
        start), every stage at its trim with a_s = 0; `previous` (default: the task's start
        input) is the command acting during the first sample."""
        prob = self.problem
        n = prob.horizon
        dtype = prob.path.offsets.dtype
        speed = jnp.broadcast_to(assigned_speed(prob, jnp.zeros(1, dtype)), (n + 1,))
        progress = prob.sample_time * speed * jnp.arange(n + 1, dtype=dtype)
        window, _ = path_window(prob, progress, speed, task.current)
        previous = task.start_input if previous is None else jnp.asarray(previous)
        commands = self._input_trims(window)
        return PathNMPCState(commands, jnp.eye(3 * n, dtype=dtype), jnp.zeros(2, dtype),
                             previous, progress, speed, jnp.zeros((), bool))  # fmt: skip

    def _plan(self, state: PathNMPCState, y):
        """(s̄: (N + 1,), v̄: (N + 1,)) the target's plan at this sample (module docstring, 1)."""
        prob = self.problem
        ts = prob.sample_time
        shifted_s = jnp.concatenate(
            [state.progress[1:], state.progress[-1:] + ts * state.speed[-1:]]
        )
        shifted_v = jnp.concatenate([state.speed[1:], state.speed[-1:]])
        start = progress_step(prob.path, jnp.zeros_like(state.progress[0]), y[:2])
        v0 = assigned_speed(prob, start[None])
        steps = jnp.arange(prob.horizon + 1, dtype=state.progress.dtype)
        fresh_s, fresh_v = start + ts * v0 * steps, jnp.broadcast_to(v0, steps.shape)
        pick = lambda a, b: jnp.where(state.anchored, a, b)  # noqa: E731
        return pick(shifted_s, fresh_s), pick(shifted_v, fresh_v)

    def prepare(self, state: PathNMPCState, y, task: PathTask, k, active=True) -> PathPrepared:
        """The plan, the window, the error state at the target, the warm start and the
        solver's initial state (active=False: skipped, as `NMPC.prepare`)."""
        del k
        prob = self.problem
        progress, speed = self._plan(state, y)
        held = ~jnp.asarray(active, bool) & state.anchored  # a held run keeps its target
        progress = jnp.where(held, state.progress, progress)
        speed = jnp.where(held, state.speed, speed)
        window, feasible = path_window(prob, progress, speed, task.current)
        stage = jax.tree_util.tree_map(lambda a: a[0], window)
        nu_e, eta_e = path_error(prob.path, progress[0], y[:3], y[3:6], stage)
        parts = [nu_e, eta_e] + ([state.integral] if prob.integral else [])
        path_states = jnp.stack([jnp.zeros_like(speed[0]), speed[0] - window.speed[0]])
        x0 = jnp.concatenate([*parts, state.previous - window.n[0], path_states])
        if prob.active_horizon is None:
            U0, H0 = self._warm_start(state, window)
        else:
            U0, H0 = self._padded_warm_start(state, window)
        args = (prob, x0, window)
        solver = self._start_solver(U0, H0, args, active)
        return PathPrepared(solver, args, eta_e, speed[0], feasible[0], jnp.asarray(active, bool))

    def _input_trims(self, window):
        """[n_c,i, 0]: (N, 3), stages 1 … N (a_s has no trim)."""
        trims = window.n[1:]
        return jnp.concatenate([trims, jnp.zeros_like(trims[:, :1])], axis=1)

    def _next_state(self, state, prepared: PathPrepared, commands, H, integral, decided):
        """The stored solution and its plan (module docstring, 6)."""
        _, _, window = prepared.args
        ts = self.problem.sample_time
        zero = jnp.zeros_like(commands[:1, 2])
        v = prepared.speed + ACCELERATION_UNIT * ts * jnp.concatenate(
            [zero, jnp.cumsum(commands[:, 2])]
        )
        s = window.progress[0] + ts * jnp.concatenate([zero, jnp.cumsum(v[:-1])])
        new = PathNMPCState(commands, H, integral, decided, s, v, jnp.ones((), bool))
        return jax.tree_util.tree_map(lambda a, b: jnp.where(prepared.active, a, b), new, state)

    def _target(self, prepared: PathPrepared) -> Target:
        """The target at stages 0 and 1 of the window (`ControlOutput.target`)."""
        _, _, window = prepared.args
        path = self.problem.path
        points = jax.vmap(path.point)(window.progress[:2])
        psi = points.course - window.crab[:2]
        eta = jnp.concatenate([points.position, psi[:, None]], axis=1)
        return Target(eta, window.n[:2], window.progress[:2], prepared.feasible)
