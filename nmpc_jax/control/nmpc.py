"""The NMPC controller of paper §III as init/step (warm start, delay, integral state, budget).

At sample k the controller measures y_k = [η, ν_r], forms the error state

    x_k = [ν_r − ν_c,k, J(ψ)ᵀ(η − η_c,k), x_i,k, n_{k−1} − n_c,k]

(x_n is the command decided at k − 1, which acts during [k, k+1): the one-step delay of §II-C),
minimises J̄(U) over the horizon window of the reference with `bfgs_solve`, and decides
n_k = n_c,k+1 + û_0, which acts during [k+1, k+2). It sends n̄(n_k), the intrinsically saturated
command (spec §4), so its commands are always valid (|n̄_d| ≤ n̄_c, propellers in [0, n_max]).

Warm start (paper Algorithm 1, step 7): Û⁽⁰⁾ = {û_1, …, û_{N−1}, û_{N−1}}, shifted in absolute
terms (n_c + u) and re-referenced to the new window's trims, so a change of trim inside the
horizon does not corrupt it. The last entry repeats the last absolute command (`tail="repeat"`)
or is the trim input (`tail="trim"`). Optionally the BFGS inverse Hessian is kept, shifted by
one stage with an identity block for the new stage (`keep_hessian=True`).
With a padded problem (`problem.active_horizon` = N_a < N) the shift works on the padded
(N, 2) arrays but treats stage N_a − 1 as the last: the warm start, and the shifted inverse
Hessian, equal those of the unpadded problem of length N_a on the first N_a stages.

Integral state: x_i,k+1 = x_i,k + T_s Π η_e,k (the predictor's Euler rule), with two
anti-windup rules: it is clipped to ±`integral_limit` [m s], and it integrates only while the
position error ‖Π η_e‖ is below `integral_gate` [m] (conditional integration; inf: always), so
that a large transient (the paper's initial 45° heading error, a section the craft cannot
fly) does not wind it up.

Budget: inside jit, `options.max_iterations` / `max_evaluations` bound each solve (deterministic);
a solve that hits them still uses its last iterate (counted as a budget hit). The wall-clock
runner in `nmpc_jax.sim.realtime` instead aborts the solve at its time budget and tells `finish`
what to send (an `Abort` code, chosen by the runner's abort policy): KEEP, the previous
command n_{k−1} once more (the paper's rule), or ITERATE, the aborted iterate's command
n_c,k+1 + û_0 (what `finish` without abort gives on the same solver state). Either way the
aborted iterate is stored, so the next sample's warm start resumes from it, and the step's
result is MAX_ITERATIONS. KEEP is never applied with a non-finite previous command: it then
falls back to ITERATE (`ControlOutput.abort` records the code applied).

Fallbacks (`Fallback`, the `fallback` code of every step). The solution is rejected when the
solve *failed*: its result is NONFINITE (the cost or gradient at the warm start, or the error
state x_k, is NaN/inf, e.g. a NaN measurement or a predictor that is NaN in part of its
domain), or its cost J̄(U*) is not finite, or a command n_c + U* is not finite. The
controller then uses the previous solution shifted one stage (Û⁽⁰⁾, the warm start above, in
absolute commands; code SHIFTED), and if that is not finite either, the trim inputs of the
window (code TRIM). Not failures: a budget hit (MAX_ITERATIONS / MAX_EVALUATIONS; the last
iterate is used, and with a zero budget that iterate *is* the shifted solution) and
LINE_SEARCH_FAILED (the solver's iterate is the last accepted one, finite and, by the line
search's sufficient-decrease rule, never costlier than the warm start). Whatever the
solver does, the stored commands, the decided command, the inverse Hessian (reset to I when
not finite) and the integral state stay finite, so one bad step never poisons the next.
"""

from __future__ import annotations

import dataclasses
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from nmpc_jax._util.pytree import frozen_pytree, static
from nmpc_jax.control.controller import (
    Abort,
    ControlOutput,
    Fallback,
    check_integral_rules,
    integrate_position_error,
    measured_error_state,
)
from nmpc_jax.model.craft import saturate
from nmpc_jax.ocp.objective import objective
from nmpc_jax.ocp.problem import TrackingProblem
from nmpc_jax.ocp.reference import Reference, horizon_window
from nmpc_jax.ocp.rollout import stage_masks
from nmpc_jax.solvers.bfgs import BFGSOptions
from nmpc_jax.solvers.protocol import Solver
from nmpc_jax.solvers.solution import Result

TAILS = ("repeat", "trim")


class NMPCState(NamedTuple):
    """commands: (N, 2) absolute commands n_c + û of the last solution, stage by stage;
    H: (2N, 2N) inverse Hessian to warm start with; integral: (2,) x_i; previous: (2,) the
    command decided at the last step (unsaturated)."""

    commands: jax.Array
    H: jax.Array
    integral: jax.Array
    previous: jax.Array


class Prepared(NamedTuple):
    """A solve set up at one step, before the iterations run (the `PreparedSolve` of
    `nmpc_jax.control.controller`, read by `nmpc_jax.sim.realtime`): the solver's state
    (`nmpc_jax.solvers.protocol`; `solver.done` once it has stopped), its objective's args
    (problem, x0, window), and η_e."""

    solver: Any
    args: tuple
    eta_e: jax.Array


@frozen_pytree
@dataclasses.dataclass(frozen=True)
class NMPC:
    """The controller (the `nmpc_jax.control.controller.PhasedController` interface: a
    `Controller` whose step is prepare/iterate/finish). problem: the
    predictor; options: the solver, any `nmpc_jax.solvers.protocol.Solver` (default: BFGS with the
    paper's stop rule and budget, `BFGSOptions`); integral_limit: anti-windup clip of x_i
    [m s]; integral_gate: the position error [m] below which x_i integrates; gradient (the
    objective, `nmpc_jax.ocp.objective`), tail, keep_hessian, frozen (the paper's frozen current
    trim instead of the preview) are static choices."""

    problem: TrackingProblem
    options: Solver = BFGSOptions()
    integral_limit: float = float("inf")
    integral_gate: float = float("inf")
    gradient: str = static("adjoint")
    tail: str = static("repeat")
    keep_hessian: bool = static(False)
    frozen: bool = static(False)

    def __post_init__(self):
        objective(self.gradient, "controller.gradient")
        if self.tail not in TAILS:
            raise ValueError(
                f"controller.tail: unknown option {self.tail!r}; allowed: {list(TAILS)}"
            )
        budget = getattr(self.options, "max_iterations", None)
        if isinstance(budget, int) and budget < 1:
            raise ValueError(
                f"solver.max_iterations: the budget must allow at least one iteration, got {budget}"
            )
        check_integral_rules(self.integral_limit, self.integral_gate)

    def init(self, ref: Reference, previous=None) -> NMPCState:
        """Start with every stage at its trim input; `previous` (default: the trim at k = 0) is
        the command acting during the first sample."""
        n = self.problem.horizon
        window = horizon_window(ref, 0, n, self.problem.sample_time, self.frozen)
        previous = window.n[0] if previous is None else jnp.asarray(previous)
        dtype = window.n.dtype
        return NMPCState(window.n[1:], jnp.eye(2 * n, dtype=dtype), jnp.zeros(2, dtype), previous)

    def prepare(self, state: NMPCState, y, ref: Reference, k, active=True) -> Prepared:
        """Error state, horizon window, warm start, and the solver's initial state.

        active: () bool, False where the closed loop has stopped the run (`stop_error`): the
        solver state starts done with code SKIPPED, so no iteration runs (under vmap the
        lane is masked out of the batched solver loop) and the step decides the warm start.
        """
        prob = self.problem
        x0, eta_e = measured_error_state(prob.integral, state, y, ref, k)
        window = horizon_window(ref, k, prob.horizon, prob.sample_time, self.frozen)
        if prob.active_horizon is None:
            U0, H0 = self._warm_start(state, window)
        else:
            U0, H0 = self._padded_warm_start(state, window)
        args = (prob, x0, window)
        return Prepared(self._start_solver(U0, H0, args, active), args, eta_e)

    def _start_solver(self, U0, H0, args, active):
        """The solver's initial state on (problem, x0, window) from U0 (and H0), marked done
        with code SKIPPED where `active` is False (`prepare`)."""
        solver = self.options.init(objective(self.gradient), U0, args, H0)
        if active is not True:  # the default keeps the ungated program as it is
            skip = ~jnp.asarray(active, bool)
            solver = solver._replace(
                done=solver.done | skip,
                result=jnp.where(skip, Result.SKIPPED, solver.result).astype(jnp.int32),
            )
        return solver

    def _input_trims(self, window):
        """The absolute inputs of zero input error at stages 1 … N: (N, n_u), the window's
        trims n_c,i (the commands are stored absolute, n_c + û, and re-referenced by these)."""
        return window.n[1:]

    def _warm_start(self, state: NMPCState, window):
        """Û⁽⁰⁾ = {û_1 … û_{N−1}, tail} in absolute commands, re-referenced to `window`."""
        trims = self._input_trims(window)
        last = state.commands[-1:] if self.tail == "repeat" else trims[-1:]
        U0 = jnp.concatenate([state.commands[1:], last]) - trims
        H0 = _shift_inverse_hessian(state.H, trims.shape[1]) if self.keep_hessian else None
        return U0, H0

    def _padded_warm_start(self, state: NMPCState, window):
        """The shift of a padded problem (N_a = active_horizon): the same as the unpadded
        problem of length N_a on its first N_a stages, Û⁽⁰⁾ = {û_1 … û_{N_a−1}, tail}; every
        padded stage i ≥ N_a − 1 gets the tail (absolute command n_{N_a−1}, or the trim)."""
        _, w, active = stage_masks(self.problem)
        trims = self._input_trims(window)
        index = jnp.arange(self.problem.horizon, dtype=active.dtype)
        keep = (index + 1 < active)[:, None]  # stages i < N_a − 1 take the next command
        shifted = jnp.concatenate([state.commands[1:], state.commands[-1:]])
        if self.tail == "repeat":
            last = jax.lax.dynamic_index_in_dim(state.commands, active - 1, keepdims=True)
        else:
            last = trims
        U0 = jnp.where(keep, shifted, last) - trims
        H0 = (
            _shift_padded_inverse_hessian(state.H, w, trims.shape[1]) if self.keep_hessian else None
        )
        return U0, H0

    def iterate(self, prepared: Prepared, max_iterations=None) -> Prepared:
        """Run up to max_iterations more iterations (all that the budget allows if None)."""
        solver = self.options.run(
            objective(self.gradient), prepared.solver, prepared.args, max_iterations
        )
        return prepared._replace(solver=solver)

    def finish(self, state: NMPCState, prepared: Prepared, abort=Abort.NONE):
        """Decide the command from the (possibly unfinished) solve.

        abort: () int `Abort` code (a bool works: False is NONE, True is KEEP). NONE: the
        decided command is n_k = n_c,k+1 + û_0 of the iterate U. An abort by the wall clock
        (any other code) marks the result MAX_ITERATIONS and still stores U for the next
        warm start; KEEP decides n_k = n_{k−1} (`state.previous`) where that is finite, else
        (and for ITERATE) n_c,k+1 + û_0 as without abort. `ControlOutput.abort` is the code
        applied (NONE, KEEP, or ITERATE where KEEP found no finite previous command).

        A failed solve falls back to the shifted previous solution, then to the trims (the
        module docstring gives the rule); the code is returned in `ControlOutput.fallback`.
        """
        prob = self.problem
        sol = self.options.solution(prepared.solver)
        _, _, window = prepared.args
        trims = self._input_trims(window)
        solved = sol.x + trims
        failed = (
            (sol.result == Result.NONFINITE)
            | ~jnp.isfinite(sol.cost)
            | ~jnp.all(jnp.isfinite(solved))
        )
        shifted = self._shifted_commands(state, window)
        fallback = jnp.where(
            failed,
            jnp.where(jnp.all(jnp.isfinite(shifted)), Fallback.SHIFTED, Fallback.TRIM),
            Fallback.NONE,
        ).astype(jnp.int32)
        commands = jnp.select(
            [fallback == Fallback.NONE, fallback == Fallback.SHIFTED], [solved, shifted], trims
        )
        code = jnp.asarray(abort).astype(jnp.int32)
        aborted = code != Abort.NONE
        keep = (code == Abort.KEEP) & jnp.all(jnp.isfinite(state.previous))
        decided = jnp.where(keep, state.previous, commands[0, : state.previous.shape[0]])
        applied = jnp.where(aborted, jnp.where(keep, Abort.KEEP, Abort.ITERATE), Abort.NONE)
        integral = integrate_position_error(
            state.integral,
            prepared.eta_e,
            prob.sample_time,
            self.integral_limit,
            self.integral_gate,
        )
        integral = jnp.where(jnp.all(jnp.isfinite(integral)), integral, state.integral)
        H = sol.inverse_hessian
        H = jnp.where(~failed & jnp.all(jnp.isfinite(H)), H, jnp.eye(H.shape[0], dtype=H.dtype))
        new = self._next_state(state, prepared, commands, H, integral, decided)
        out = ControlOutput(
            command=saturate(prob.vehicle, decided),
            decided=decided,
            iterations=sol.iterations,
            result=jnp.where(aborted, Result.MAX_ITERATIONS, sol.result),
            evaluations=sol.stats.evaluations,
            cost=sol.cost,
            fallback=fallback,
            abort=applied.astype(jnp.int32),
            target=self._target(prepared),
        )
        return new, out

    def _next_state(self, state: NMPCState, prepared: Prepared, commands, H, integral, decided):
        """The state after `finish`: the stored commands (N, n_u), the inverse Hessian, x_i and
        the decided command."""
        del state, prepared
        return NMPCState(commands, H, integral, decided)

    def _target(self, prepared: Prepared):
        """What `ControlOutput.target` reports (None: the closed loop reads the reference)."""
        del prepared
        return None

    def _shifted_commands(self, state: NMPCState, window):
        """The previous solution shifted one stage, Û⁽⁰⁾ + n_c: (N, n_u) absolute commands."""
        if self.problem.active_horizon is None:
            U0, _ = self._warm_start(state, window)
        else:
            U0, _ = self._padded_warm_start(state, window)
        return U0 + self._input_trims(window)

    def step(self, state: NMPCState, y, ref: Reference, k, active=True):
        """One control step: (new state, ControlOutput); active=False skips the solve (see
        `prepare`)."""
        return self.finish(state, self.iterate(self.prepare(state, y, ref, k, active)))


def _shift_inverse_hessian(H, m: int = 2):
    """Drop the first stage's block (m inputs a stage), move the rest up, identity (scaled to
    the mean diagonal) for the new last stage."""
    n = H.shape[0]
    scale = jnp.mean(jnp.diag(H))
    shifted = jnp.zeros_like(H).at[: n - m, : n - m].set(H[m:, m:])
    return shifted.at[n - m :, n - m :].set(scale * jnp.eye(m, dtype=H.dtype))


def _shift_padded_inverse_hessian(H, w, m: int = 2):
    """`_shift_inverse_hessian` of the leading (m N_a, m N_a) block, w: (N,) the stage mask
    [i < N_a]: drop stage 0, move the rest up, the new last active stage N_a − 1 gets the
    identity scaled to the mean diagonal of the active block; padded stages get that scaled
    identity too and no coupling (H stays block-diagonal, so padded entries never move)."""
    n = H.shape[0]
    entry = jnp.repeat(w, m)  # (mN,) entry j belongs to an active stage
    diag = jnp.diag(H)
    count = jnp.sum(jnp.where(entry, jnp.ones_like(diag), jnp.zeros_like(diag)))
    scale = jnp.sum(jnp.where(entry, diag, jnp.zeros_like(diag))) / count
    shifted = jnp.zeros_like(H).at[: n - m, : n - m].set(H[m:, m:])
    kept = entry[m:]  # entries of stages 1 … N_a − 1, now stages 0 … N_a − 2
    kept = jnp.concatenate([kept, jnp.zeros(m, dtype=bool)])
    both = kept[:, None] & kept[None, :]
    eye = jnp.eye(n, dtype=H.dtype)
    return jnp.where(both, shifted, scale * eye)
