"""A recovery supervisor: the NMPC tracks, a feedback law takes over while the craft is far off.

Why (docs/currents.md, "the low-thrust corner"): the NMPC's error-space
cost is a local model. Where the current makes the reference unflyable and the craft falls tens
of metres behind, the horizon problem's optimum is to park at the corner of the input set
(n̄_c at its minimum, n̄_d at the validity edge) and drift: over a 6 s (or 16 s) horizon the
catamaran cannot even turn round, so a plan that turns back and closes the gap never pays
inside the horizon, and no terminal weight that is quadratic in the body-frame errors can tell
"pointing at the reference" from "pointing away" (both give the same ½ eᵀPe). The LQR law
u = −K x, applied far outside its linear region, saturates into a full-thrust turn back and
keeps the craft (it loses 0.1 % of the Monte Carlo runs against the NMPC's 1.6 %).

The supervisor sends the primary's command in mode TRACK and the recovery law's in mode
RECOVER, with hysteresis on the
measured position error e = ‖Π η_e‖ = ‖p − p_c,k‖:

    TRACK → RECOVER when e > enter,      RECOVER → TRACK when e < leave   (leave < enter).

The mode is chosen from the measurement before any solve, so in RECOVER the primary's solve is
skipped (its `active=False`: no iteration runs, result SKIPPED) and the sample costs one
matrix-vector product (the recovery law runs at every sample, so its state stays current).
In RECOVER the command sent is the recovery law's as the actuators deliver it (each actuator
clipped into its limits, the plant's own rule — the catamaran's propellers into [0, n_max]: the
same thrust, and a valid command). Both
controllers see it: after each step the primary's `previous` (its delay state n_{k−1}) is the
command that acts, the recovery law's its own decided command (as when it runs alone), and
both integral states are the one in charge's (both integrate the same error by the same
rules). While recovering, the primary's stored plan is the acting command held over the
horizon, so the hand-back warm starts from what the craft is doing.

The supervisor is a `PhasedController` (init/step and, with an `NMPC` primary, the
prepare/iterate/finish split of the wall-clock runner, `nmpc_jax.sim.realtime`): the recovery
law's command is computed in `prepare`, so its time counts against the budget.
"""

from __future__ import annotations

import dataclasses
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from nmpc_jax._util.pytree import frozen_pytree
from nmpc_jax.control.controller import Abort, ControlOutput, Fallback
from nmpc_jax.model.craft import delivered_input
from nmpc_jax.ocp.reference import Reference


class Mode:
    """Integer codes of `SupervisorState.mode` (a run's record marks the RECOVER steps with
    `Trajectory.fallback == Fallback.RECOVERY`)."""

    TRACK = 0  #: the primary controller (the NMPC) is in charge
    RECOVER = 1  #: the recovery law (the LQR) is in charge


class SupervisorState(NamedTuple):
    """primary, recovery: the two controllers' states; mode: () int32 `Mode` code of the last
    step (the mode that decided the command now acting)."""

    primary: Any
    recovery: Any
    mode: jax.Array


class SupervisorPrepared(NamedTuple):
    """The primary's prepared solve, with the recovery law's step already taken and the mode
    of this step (() int32 `Mode` code, chosen from the measured position error)."""

    primary: Any
    recovery_state: Any
    recovery_out: ControlOutput
    mode: jax.Array

    @property
    def solver(self):
        """The primary's solver state (the runner reads its `done`)."""
        return self.primary.solver


@frozen_pytree
@dataclasses.dataclass(frozen=True)
class RecoverySupervisor:
    """primary: the tracking controller (an `NMPC`); recovery: the law that takes over far off
    (an `LQRSwitching` on the same error model); enter, leave: the position errors [m] of the
    hysteresis (0 < leave < enter; module docstring)."""

    primary: Any
    recovery: Any
    enter: float = 3.0
    leave: float = 1.0

    def __post_init__(self):
        for name in ("enter", "leave"):
            value = getattr(self, name)
            if isinstance(value, (int, float)) and not value > 0:
                raise ValueError(f"controller.recovery.{name}: must be > 0 m, got {value}")
        if isinstance(self.enter, (int, float)) and isinstance(self.leave, (int, float)):
            if not self.leave < self.enter:
                raise ValueError(
                    f"controller.recovery.leave: must be < enter = {self.enter} m, got {self.leave}"
                )

    @property
    def problem(self):
        """The primary's problem (the closed loop reads its horizon and sample time)."""
        return self.primary.problem

    def init(self, ref: Reference, previous=None) -> SupervisorState:
        return SupervisorState(
            self.primary.init(ref, previous),
            self.recovery.init(ref, previous),
            jnp.asarray(Mode.TRACK, jnp.int32),
        )

    def _mode(self, state: SupervisorState, error):
        enter = jnp.asarray(self.enter, error.dtype)
        leave = jnp.asarray(self.leave, error.dtype)
        recovering = state.mode == Mode.RECOVER
        # a non-finite error (a NaN measurement) keeps the mode
        stay = jnp.where(recovering, ~(error < leave), error > enter)
        flip = jnp.isfinite(error)
        now = jnp.where(flip, stay, recovering)
        return jnp.where(now, Mode.RECOVER, Mode.TRACK).astype(jnp.int32)

    def _combine(self, primary_state, primary_out, prepared):
        mode = prepared.mode
        recover = mode == Mode.RECOVER
        rec_state, rec_out = prepared.recovery_state, prepared.recovery_out
        pick = lambda a, b: jnp.where(recover, a, b)  # noqa: E731
        # what the actuators make of the recovery law's command (each propeller clipped into
        # its range): the same thrust, and a command inside the input set
        clipped = delivered_input(self.primary.problem.vehicle, rec_out.command)
        out = ControlOutput(
            command=pick(clipped, primary_out.command),
            decided=pick(rec_out.decided, primary_out.decided),
            iterations=primary_out.iterations,
            result=primary_out.result,
            evaluations=primary_out.evaluations,
            cost=primary_out.cost,
            fallback=jnp.where(recover, Fallback.RECOVERY, primary_out.fallback).astype(jnp.int32),
            abort=jnp.where(recover, Abort.NONE, primary_out.abort).astype(jnp.int32),
        )
        integral = pick(rec_state.integral, primary_state.integral)
        # the primary predicts from the command that acts (the clipped one); the recovery law
        # keeps its own decided command, as when it runs alone
        acting = pick(clipped, primary_out.decided)
        held = jnp.broadcast_to(acting, primary_state.commands.shape)
        primary_state = primary_state._replace(
            commands=jnp.where(recover, held, primary_state.commands),
            previous=acting,
            integral=integral,
        )
        rec_state = rec_state._replace(previous=out.decided, integral=integral)
        return SupervisorState(primary_state, rec_state, mode), out

    def step(self, state: SupervisorState, y, ref: Reference, k, active=True):
        """The mode's choice, the recovery law's step and (in TRACK) the primary's solve:
        (new state, ControlOutput)."""
        return self.finish(state, self.iterate(self.prepare(state, y, ref, k, active)))

    # the wall-clock runner's split (an NMPC primary)
    def prepare(self, state: SupervisorState, y, ref: Reference, k, active=True):
        """The recovery law's step, the mode, and the primary's solve set up (skipped in
        RECOVER)."""
        rec_state, rec_out = self.recovery.step(state.recovery, y, ref, k)
        mode = self._mode(state, jnp.linalg.norm(y[:2] - ref.eta[k, :2]))
        tracking = mode == Mode.TRACK
        live = tracking if active is True else tracking & jnp.asarray(active, bool)
        primary = self.primary.prepare(state.primary, y, ref, k, live)
        return SupervisorPrepared(primary, rec_state, rec_out, mode)

    def iterate(self, prepared: SupervisorPrepared, max_iterations=None):
        return prepared._replace(primary=self.primary.iterate(prepared.primary, max_iterations))

    def finish(self, state: SupervisorState, prepared: SupervisorPrepared, abort=Abort.NONE):
        primary_state, primary_out = self.primary.finish(state.primary, prepared.primary, abort)
        return self._combine(primary_state, primary_out, prepared)
