"""A solver bound to one problem, or a controller to its reference, compiled once for calls
from Python with NumPy arrays.

`bfgs_solve(prob, U0, x0, window, options)` called from Python pays, at every call, for what
the jitted function is handed and what it hands back: the problem's and the options' leaves
are checked and passed one by one (a few tens), every argument is a transfer, and every
output fetched on its own is a synchronisation and a transfer. For a warm step of a few
hundred microseconds that is a large share (measured in docs/solvers.md, "Host calls": the
peers table's "host" rows against the same solvers called with the problem as an argument).

`HostSolver(prob, solver)` does what a code-generated solver does (acados's
`AcadosOcpSolver`, CasADi's `nlpsol`): the problem and the solver's options are compiled into
the executable as constants, and a call hands over only the data of one sample,

    U0: (N, 2)    the warm start û (deviations from the window's trims)
    x0: (n_x,)    the error state
    window        the `StageReference` of the horizon: nu (N + 1, 3), n (N + 1, 2), psi (N + 1,)

packed on the host into one array (one transfer in); it gets back one array, unpacked into
a `HostSolution` of NumPy values. The solve is `solver.init`/`run`/`solution` on the
objective (`nmpc_jax.ocp.objective`), the same to rounding (the compiler may fold the constants
in another order; tests/test_host.py). New numbers in the problem or the options mean a new
`HostSolver` (a new compile); for sweeps, batches and gradients use the
jitted functions, which take the problem as an argument.

`HostController(controller, ref)` does the same for a whole controller step (error state,
window, warm start, solve, fallbacks): the controller and the reference are compiled in, the
controller's state stays on the device between calls, and a call hands over y (6,) and the
sample index k and gets a `HostOutput` back.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from nmpc_jax.control.controller import Controller
from nmpc_jax.ocp.error_model import StageReference
from nmpc_jax.ocp.objective import objective
from nmpc_jax.ocp.problem import TrackingProblem
from nmpc_jax.ocp.reference import Reference
from nmpc_jax.sim.closed_loop import last_sample
from nmpc_jax.solvers.bfgs import BFGSOptions
from nmpc_jax.solvers.protocol import Solver

__all__ = ["HostController", "HostOutput", "HostSolution", "HostSolver"]


def _row(values, dtype):
    """Arrays and scalars (any dtype) flattened end to end into one (n,) array of `dtype`:
    the one array a host call gets back."""
    return jnp.concatenate([jnp.ravel(jnp.asarray(v)).astype(dtype) for v in values])


class HostSolution(NamedTuple):
    """The result of one `HostSolver` call, on the host.

    U: (N, 2) NumPy array, the minimiser û*; cost: J̄(U*); grad_norm: ‖∂J̄/∂U‖∞ at the last
    linearisation point; iterations, evaluations: the solver's counts; result: its
    `nmpc_jax.Result` code (int)."""

    U: np.ndarray
    cost: float
    grad_norm: float
    iterations: int
    evaluations: int
    result: int


class HostSolver:
    """`solver` on `prob`, compiled once for host calls (module docstring).

    prob: a `TrackingProblem`; solver: any `nmpc_jax.Solver` (default: BFGS with the paper's
    stop rule); gradient: the objective's gradient, "adjoint" or "ad" (solvers that build
    their own model, Gauss–Newton and the real-time iteration, do not use it).

    `solver(U0, x0, window)` returns a `HostSolution`; `compile()` compiles ahead of the first
    call (the first call compiles otherwise)."""

    def __init__(self, prob: TrackingProblem, solver: Solver = BFGSOptions(), gradient="adjoint"):
        if not isinstance(prob, TrackingProblem):
            raise ValueError(f"prob: expected nmpc_jax.TrackingProblem, got {type(prob).__name__}")
        if not isinstance(solver, Solver):
            kind = type(solver).__name__
            raise ValueError(f"solver: expected an nmpc_jax.Solver (init/run/solution), got {kind}")
        fun = objective(gradient, "gradient")
        self.problem, self.solver, self.gradient = prob, solver, gradient
        n, nx = prob.horizon, prob.state_dim
        self._shapes = {"U0": (n, 2), "x0": (nx,), "window.nu": (n + 1, 3),
                        "window.n": (n + 1, 2), "window.psi": (n + 1,)}  # fmt: skip
        self._dtype = np.asarray(jnp.zeros(())).dtype  # float64 with x64, else float32
        sizes = [int(np.prod(shape)) for shape in self._shapes.values()]
        cuts, shapes = np.cumsum(sizes)[:-1].tolist(), tuple(self._shapes.values())

        def solve(z):
            # one input array (one transfer): U0, x0 and the window, flattened end to end
            parts = jnp.split(z, cuts)
            U0, x0, nu, n_trim, psi = (part.reshape(shape) for part, shape in zip(parts, shapes))
            args = (prob, x0, StageReference(nu, n_trim, psi))
            sol = solver.solution(solver.run(fun, solver.init(fun, U0, args), args))
            scalars = [sol.cost, jnp.max(jnp.abs(sol.grad)), sol.iterations,
                       sol.stats.evaluations, sol.result]  # fmt: skip
            return _row([sol.x, *scalars], z.dtype)

        self._solve = jax.jit(solve)
        self._size = sum(sizes)
        self._compiled = None

    def _pack(self, U0, x0, window) -> np.ndarray:
        arrays = {"U0": U0, "x0": x0, "window.nu": window.nu, "window.n": window.n,
                  "window.psi": window.psi}  # fmt: skip
        parts = []
        for name, value in arrays.items():
            a = np.asarray(value, dtype=self._dtype)
            if a.shape != self._shapes[name]:
                raise ValueError(f"{name}: expected shape {self._shapes[name]}, got {a.shape}")
            parts.append(a.reshape(-1))
        return np.concatenate(parts)

    def compile(self) -> HostSolver:
        """Compile now (ahead of the first call); returns self."""
        if self._compiled is None:
            spec = jax.ShapeDtypeStruct((self._size,), self._dtype)
            self._compiled = self._solve.lower(spec).compile()
        return self

    def __call__(self, U0, x0, window: StageReference) -> HostSolution:
        """Solve from the warm start U0: (N, 2) at the error state x0: (n_x,) over `window`."""
        self.compile()
        out = np.asarray(self._compiled(self._pack(U0, x0, window)))
        n = self.problem.horizon
        cost, gnorm, iterations, evaluations, result = out[2 * n :].tolist()
        return HostSolution(out[: 2 * n].reshape(n, 2), cost, gnorm, int(iterations),
                            int(evaluations), int(result))  # fmt: skip


class HostOutput(NamedTuple):
    """One `HostController` step on the host: command, decided: (2,) NumPy arrays (the modes
    sent, and the controller's own variable); iterations, evaluations, result, fallback,
    abort: ints (`nmpc_jax.ControlOutput`'s codes); cost: float."""

    command: np.ndarray
    decided: np.ndarray
    iterations: int
    evaluations: int
    result: int
    fallback: int
    abort: int
    cost: float


class HostController:
    """A controller and its reference compiled once for a control loop in a Python process.

    `controller.step(state, y, ref, k)` with the controller and `ref` compiled in as
    constants and the controller's state kept on the device between calls: a call hands
    over the measurement y: (6,) and the sample k (one packed array) and gets one array back
    (`HostOutput`). `reset(previous=None)` starts again from `controller.init(ref,
    previous)`; `state` is the controller's state (a device pytree). Any
    `nmpc_jax.Controller` (an NMPC with any solver, the LQR, a supervisor).

    k: 0 ≤ k ≤ S − 1 − N (S samples of `ref`; N the horizon of the controller's problem, 0
    without one, the closed loop's rule): an NMPC at k reads samples k … k + N. A command
    returned at k acts during [k + 1, k + 2) (the computation delay of paper §II-C), as in
    the closed loop."""

    def __init__(self, controller: Controller, ref: Reference, previous=None):
        if not isinstance(controller, Controller):
            kind = type(controller).__name__
            raise ValueError(f"controller: expected an nmpc_jax.Controller (init/step), got {kind}")
        if not isinstance(ref, Reference):
            raise ValueError(f"ref: expected nmpc_jax.Reference, got {type(ref).__name__}")
        self.controller, self.reference = controller, ref
        self._last_k = int(last_sample(controller, ref))
        self._dtype = np.asarray(jnp.zeros(())).dtype

        def step(state, packed):
            y, k = packed[:6], packed[6].astype(jnp.int32)
            state, o = controller.step(state, y, ref, k)
            values = [o.command, o.decided, o.iterations, o.evaluations, o.result, o.fallback,
                      o.abort, o.cost]  # fmt: skip
            return state, _row(values, packed.dtype)

        self._step = jax.jit(step)
        self._init = jax.jit(lambda previous: controller.init(ref, previous))
        self._init_default = jax.jit(lambda: controller.init(ref, None))
        self.reset(previous)

    def reset(self, previous=None) -> HostController:
        """The controller's initial state again (`controller.init(ref, previous)`)."""
        if previous is None:
            self.state = self._init_default()
        else:
            previous = np.asarray(previous, dtype=self._dtype)
            if previous.shape != (2,):
                raise ValueError(f"previous: expected shape (2,), got {previous.shape}")
            self.state = self._init(previous)
        return self

    def __call__(self, y, k) -> HostOutput:
        """One control step at sample k with the measurement y: (6,) = [η, ν_r]."""
        y = np.asarray(y, dtype=self._dtype)
        if y.shape != (6,):
            raise ValueError(f"y: expected shape (6,) = [x, y, psi, u, v, r], got {y.shape}")
        if isinstance(k, (bool, np.bool_)) or not isinstance(k, (int, np.integer)):
            raise ValueError(f"k: expected an integer sample index, got {k!r}")
        if not 0 <= k <= self._last_k:
            raise ValueError(f"k: must be in [0, {self._last_k}] for this reference, got {k}")
        packed = np.concatenate([y, np.asarray([k], dtype=self._dtype)])
        self.state, out = self._step(self.state, packed)
        out = np.asarray(out)
        iterations, evaluations, result, fallback, abort, cost = out[4:].tolist()
        return HostOutput(out[:2].copy(), out[2:4].copy(), int(iterations), int(evaluations),
                          int(result), int(fallback), int(abort), cost)  # fmt: skip
