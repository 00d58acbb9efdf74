"""What a controller is: the interface the closed loop, the batched loops, the wall-clock runner
and the metrics rely on, and the pieces every tracking controller of this package shares.

A controller is a pytree (its numbers are leaves, so `vmap` batches them and a new value never
recompiles) with two methods:

    state = controller.init(ref, previous=None)
    state, out = controller.step(state, y, ref, k, active=True)

- `ref`: the sampled `Reference` (trajectory tracking), or for a path-following controller
  the run's `PathTask` (`nmpc_jax.ocp.path_task`: the path and the current it is told);
  `previous`: the command acting during the first sample (default: the trim input of sample
  0, or of the path's start).
- `y`: (6,) the measurement [η, ν_r] at sample k (k: () int); `active`: () bool, False once the
  closed loop's stop rule has stopped the run (a controller with a solve skips it).
- `out`: a `ControlOutput`. The command `out.command` acts during [k+1, k+2) (the computation
  delay of paper §II-C): the closed loop applies the command decided one step earlier.

`NMPC` (nmpc_jax.control.nmpc), `LQRSwitching` (nmpc_jax.control.baseline) and `DifferentiableNMPC`
(nmpc_jax.learning.differentiable) implement it on a reference; `PathNMPC`
(nmpc_jax.control.path_nmpc) and `LOSGuidance` (nmpc_jax.control.los) on a path, and report
the target they chose (`ControlOutput.target`); docs/extending.md adds one.

A controller with a solve can also offer it in phases, for the wall-clock runner
(`nmpc_jax.sim.realtime`), which runs the solve in chunks and checks its clock in between
(`PhasedController`):

    prepared = controller.prepare(state, y, ref, k, active=True)   # error state, warm start
    prepared = controller.iterate(prepared, max_iterations)         # up to that many more
    state, out = controller.finish(state, prepared, abort)          # decide; `Abort` code

`prepared.solver.done` (() bool) says whether the solve has stopped (converged, failed or
spent its iteration budget), and `step` is `finish(state, iterate(prepare(...)))`. `NMPC`,
`PathNMPC` and `RecoverySupervisor` (nmpc_jax.control.supervisor, with an NMPC primary)
implement it.

The error state of the paper's tracking controllers (NMPC and LQR alike) is built by
`measured_error_state` from the measurement and the controller's own integral and delay
states, and the integral state is advanced by `integrate_position_error` (anti-windup rules).
"""

from __future__ import annotations

from typing import Any, NamedTuple, Protocol, runtime_checkable

import jax
import jax.numpy as jnp

from nmpc_jax._util.checks import is_concrete, is_real, require
from nmpc_jax.ocp.error_model import tracking_error
from nmpc_jax.ocp.reference import Reference


class Fallback:
    """Integer codes of `ControlOutput.fallback` / `Trajectory.fallback`: whether the controller
    used its own solution (see nmpc_jax.control.nmpc for when an NMPC falls back)."""

    NONE = 0  #: the controller's own solution is used
    SHIFTED = 1  #: the solve failed: the previous solution shifted one stage (the warm start)
    TRIM = 2  #: no finite solution: the window's trim inputs
    RECOVERY = (
        3  #: a recovery supervisor's feedback law was in charge (nmpc_jax.control.supervisor)
    )


class Abort:
    """Integer codes of how a wall-clock solve ended: the `abort` argument of `NMPC.finish`
    (what the runner asks for) and `ControlOutput.abort` / `Trajectory.abort` (what was
    applied). See nmpc_jax.sim.realtime for the abort policies."""

    NONE = 0  #: not aborted: the solve converged or spent its iteration budget (also False)
    KEEP = 1  #: aborted at the time budget; the previous command n_{k−1} is sent again (True)
    ITERATE = 2  #: aborted at the time budget; the aborted iterate's command is sent


class Target(NamedTuple):
    """The reference a path-following controller chose at one sample (the closed loop records
    it where a tracking run records its reference's samples): eta: (2, 3) the target's pose
    [p(s), ψ_c] at stages 0 and 1 of its window (sample k and k + 1); n: (2, m) the trim
    inputs there; progress: (2,) the target's arc length s [m] there; feasible: () bool, the
    trim of stage 0 flown without projection."""

    eta: jax.Array
    n: jax.Array
    progress: jax.Array
    feasible: jax.Array


class ControlOutput(NamedTuple):
    """What a controller returns at one step. command: (2,) the modes sent to the actuators;
    decided: (2,) the controller's own variable (before the intrinsic saturation); iterations,
    result, evaluations: solver statistics (zero for the LQR); cost: () the horizon cost the
    solver reports (NaN/inf where it failed); fallback: () int32 `Fallback` code; abort: ()
    int32 `Abort` code (NONE unless the wall-clock runner aborted the solve); target: the
    `Target` a path-following controller chose, None for a tracking one (its reference says
    what it tracked)."""

    command: jax.Array
    decided: jax.Array
    iterations: jax.Array
    result: jax.Array
    evaluations: jax.Array
    cost: jax.Array
    fallback: jax.Array
    abort: jax.Array
    target: Target | None = None


@runtime_checkable
class Controller(Protocol):
    """The controller interface (module docstring). `isinstance(c, Controller)` checks that
    both methods exist, not their signatures."""

    def init(self, ref: Reference, previous=None) -> Any: ...

    def step(self, state, y, ref: Reference, k, active=True) -> tuple[Any, ControlOutput]: ...


class PreparedSolve(Protocol):
    """What `PhasedController.prepare` and `iterate` return: any value whose `solver` is the
    solver's state, with `done`: () bool, True once the solve has stopped (converged, failed,
    or spent the solver's iteration budget; a skipped solve starts done)."""

    @property
    def solver(self) -> Any: ...


@runtime_checkable
class PhasedController(Controller, Protocol):
    """A `Controller` whose step is offered in phases (module docstring): `prepare` sets the
    solve up at sample k (with `active` as in `step`), `iterate` runs up to `max_iterations`
    more iterations (None: all that the solver's budget allows), `finish` decides the command
    from the solve as it stands, `abort` the `Abort` code the wall-clock runner asks for
    (NONE where the solve was not aborted). `isinstance(c, PhasedController)` checks that the
    five methods exist, not their signatures."""

    def prepare(self, state, y, ref: Reference, k, active=True) -> PreparedSolve: ...

    def iterate(self, prepared: PreparedSolve, max_iterations=None) -> PreparedSolve: ...

    def finish(
        self, state, prepared: PreparedSolve, abort=Abort.NONE
    ) -> tuple[Any, ControlOutput]: ...


def measured_error_state(integral: bool, state, y, ref: Reference, k):
    """x_k = [ν_r − ν_c,k, J(ψ)ᵀ(η − η_c,k), x_i,k (if `integral`), n_{k−1} − n_c,k]: (n_x,) and
    η_e: (3,), from the measurement y = [η, ν_r]: (6,) at sample k. state: any controller state
    with the integral state `integral`: (2,) and the last decided command `previous`: (2,)."""
    nu_e, eta_e = tracking_error(y[:3], y[3:6], ref.eta[k], ref.nu[k])
    parts = [nu_e, eta_e] + ([state.integral] if integral else [])
    return jnp.concatenate([*parts, state.previous - ref.n[k]]), eta_e


def integrate_position_error(x_i, eta_e, sample_time, limit, gate):
    """x_i + T_s Π η_e while ‖Π η_e‖ < gate (else x_i), clipped to ±limit: (2,)."""
    pos = eta_e[:2]
    active = jnp.linalg.norm(pos) < jnp.asarray(gate, pos.dtype)
    limit = jnp.asarray(limit, pos.dtype)
    return jnp.clip(x_i + jnp.where(active, sample_time * pos, jnp.zeros_like(pos)), -limit, limit)


def check_integral_rules(limit, gate) -> None:
    """The anti-windup rules of `integrate_position_error`, when concrete: limit and gate > 0
    (inf: no clip, always integrate); ValueError naming `controller.integral_limit` or
    `controller.integral_gate`."""
    for name, value in (("integral_limit", limit), ("integral_gate", gate)):
        if is_concrete(value):
            ok = is_real(value, finite=False) and float(value) > 0
            require(ok, f"controller.{name}", "must be a number > 0 (inf: off)", value)
