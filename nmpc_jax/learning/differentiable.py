"""Differentiable NMPC solves: U*(θ, x0, ref) with derivatives for reverse-mode AD.

The controller's solver (`nmpc_jax.solvers.bfgs`) is a bounded `lax.while_loop` around a line search
that is itself a `lax.while_loop`; JAX has no reverse-mode derivative of either. Two ways to
differentiate the solution U* = argmin_U J̄(U; θ, x0, ref), U: (N, 2), with respect to every
float input (the problem's leaves θ — weights, vehicle, current, … —, the error state x0 and
the reference window):

*Unrolled* (`unrolled_run`): a fixed number of BFGS iterations, each with a line search of a
fixed number of trials, written as nested `lax.scan`s and differentiated by reverse-mode AD.
Iteration j: d = −H g (H reset to the identity if d is not a descent direction); trial steps
a_t = a_0 β^(t − E), t < T (E of them longer than a_0, so that the search can extrapolate as
a Wolfe search does); the accepted step is the one of lowest J̄ among those satisfying
J̄(U + a_t d) ≤ J̄(U) + c1 a_t gᵀd; U⁺ = U + a d, and the inverse BFGS update of
`nmpc_jax.solvers.bfgs` when yᵀs > √ε ‖y‖ ‖s‖. If no trial is accepted (near a minimiser, where J̄
differences drown in rounding) the iterate is frozen from then on, as it is once ‖g‖_∞ < grad_tol.
The accepted trial is a piecewise-constant function of the inputs (held fixed by the derivative).

By default (`differentiate_hessian=False`) the BFGS matrix H and the first trial step are
held fixed too (`lax.stop_gradient`): the derivative is then that of the preconditioned
fixed-point iteration U⁺ = U − a H ∇J̄(U; p), which tends to the implicit derivative as the
iterates converge. Differentiating H as well gives the exact derivative of the computed
iterates (checked against finite differences of the same iterations), but that derivative
grows without bound as the iterations approach a minimiser (1/(yᵀs) with s, y → 0), so it
is useful only for a few iterations. The unrolled derivative costs memory and time in
proportion to the number of iterations, and flows through the warm start across samples.

*Implicit* (`implicit_solution`): at a stationary point ∇_U J̄(U*; p) = 0 for all inputs p,
so by the implicit function theorem

    ∂U*/∂p = −(∇²_UU J̄)⁻¹ ∂²J̄/∂U∂p,   and for a cotangent v of U*:
    p̄ = −(∂²J̄/∂p∂U) w,   ∇²_UU J̄ · w = v,

solved by conjugate gradients on Hessian-vector products (`jax.jvp` of the AD gradient of
`rollout.cost_unchecked`) and one vector-Jacobian product of that gradient. The cost does not
depend on the number of solver iterations; the result is exact only at a stationary point, so
its error shrinks with the solver's tolerance. The warm start U0 gets no cotangent (at a
minimiser U* does not depend on it).
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import lax

from nmpc_jax._util.pytree import frozen_pytree, static
from nmpc_jax.control.nmpc import NMPC, NMPCState
from nmpc_jax.ocp.objective import objective
from nmpc_jax.ocp.reference import Reference
from nmpc_jax.ocp.rollout import cost_unchecked
from nmpc_jax.solvers.bfgs import BFGSOptions, BFGSState, inverse_update
from nmpc_jax.solvers.checks import CheckedOptions, integer, number
from nmpc_jax.solvers.loop import gradient_converged
from nmpc_jax.solvers.solution import Result

MODES = ("unrolled", "implicit")

__all__ = [
    "DifferentiableNMPC",
    "ImplicitOptions",
    "UnrolledOptions",
    "implicit_solution",
    "unrolled_run",
]


class _UnrolledFields(NamedTuple):
    iterations: int = 20
    trials: int = 10
    expand: int = 0
    shrink: float = 0.5
    c1: float = 1e-4
    first_step: float = 1.0
    grad_tol: float = 1e-10
    cost_tol: float = 0.0
    differentiate_hessian: bool = False


class UnrolledOptions(CheckedOptions, _UnrolledFields):
    """Options of the unrolled solver (Python numbers: a hashable, static NamedTuple).

    iterations ≥ 1: BFGS iterations (the outer `lax.scan` length); trials ≥ 1: line-search
    trials per iteration (inner scan length), the steps a_0 β^(t − expand), t < trials (the
    first `expand` ≥ 0 of them longer than a_0); shrink: β in (0, 1), the trial step ratio;
    c1 in (0, 1): the Armijo constant; first_step > 0: ‖a_0 d‖ while H is the unscaled identity
    (as `BFGSOptions.first_step`); grad_tol, cost_tol ≥ 0: an iteration that starts with
    ‖g‖_∞ < grad_tol (or g = 0, the gradient test of `nmpc_jax.solvers.loop`), or after a step
    with |ΔJ̄| < cost_tol, leaves the state unchanged (the iterate is then frozen; 0 disables);
    differentiate_hessian: a bool. Checked at construction, keyed "unrolled.<field>".
    """

    __slots__ = ()

    def _check(self) -> None:
        integer("unrolled.iterations", self.iterations, 1)
        integer("unrolled.trials", self.trials, 1)
        integer("unrolled.expand", self.expand, 0)
        for name, rule, ok in (
            ("shrink", "in (0, 1)", lambda v: 0 < v < 1),
            ("c1", "in (0, 1)", lambda v: 0 < v < 1),
            ("first_step", "> 0", lambda v: v > 0),
            ("grad_tol", "≥ 0 (0: off)", lambda v: v >= 0),
            ("cost_tol", "≥ 0 (0: off)", lambda v: v >= 0),
        ):
            number(f"unrolled.{name}", getattr(self, name), rule, ok)


class _ImplicitFields(NamedTuple):
    tol: float = 1e-10
    maxiter: int | None = None


class ImplicitOptions(CheckedOptions, _ImplicitFields):
    """Conjugate gradients for ∇²_UU J̄ · w = v: relative tolerance `tol` > 0 on the residual
    and at most `maxiter` ≥ 1 iterations (None: 10 · 2N). Checked at construction, keyed
    "implicit.<field>"."""

    __slots__ = ()

    def _check(self) -> None:
        number("implicit.tol", self.tol, "> 0", lambda v: v > 0)
        integer("implicit.maxiter", self.maxiter, 1)


def _safe_norm(v):
    """‖v‖₂ with a finite derivative at v = 0 (the derivative there is taken as 0)."""
    ss = jnp.sum(v * v)
    pos = ss > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, ss, 1.0)), 0.0)


def _unrolled_iteration(fun, value, s: BFGSState, args, o: UnrolledOptions) -> BFGSState:
    """One BFGS iteration with a fixed-trial backtracking line search (all branches by
    `jnp.where`, so that it is reverse-differentiable); a frozen state is returned as is."""
    dtype, shape, n = s.x.dtype, s.x.shape, s.x.size
    xf, gf = s.x.reshape(-1), s.g.reshape(-1)
    eye = jnp.eye(n, dtype=dtype)
    H_in = s.H if o.differentiate_hessian else lax.stop_gradient(s.H)
    gnorm = jnp.max(jnp.abs(gf))
    # not converged (`loop.gradient_converged`), and not NaN: NaN > 0 is false, NaN frozen too
    active = ~s.done & ~gradient_converged(gf, o.grad_tol) & (gnorm > 0)

    d = -(H_in @ gf)
    dp = jnp.dot(d, gf)
    descent = jnp.isfinite(dp) & (dp < 0)
    H = jnp.where(descent, H_in, eye)
    pending = s.scale_pending | ~descent
    d = jnp.where(descent, d, -gf)
    dp = jnp.dot(d, gf)
    dnorm = _safe_norm(d)
    safe = jnp.where(dnorm > 0, dnorm, 1.0)
    a0 = jnp.where(pending, jnp.minimum(1.0, o.first_step / safe), 1.0)
    if not o.differentiate_hessian:
        a0 = lax.stop_gradient(a0)

    # The trial decisions are piecewise constant in the inputs: evaluate them without tangents.
    x_c, d_c, a0_c, f_c, dp_c = lax.stop_gradient((xf, d, a0, s.f, dp))
    args_c = lax.stop_gradient(args)

    def trial(carry, t):
        best_f, index = carry
        a = a0_c * o.shrink ** (t - o.expand)
        f = value(jnp.reshape(x_c + a * d_c, shape), args_c)
        ok = jnp.isfinite(f) & (f <= f_c + o.c1 * a * dp_c) & (f < best_f)
        return (jnp.where(ok, f, best_f), jnp.where(ok, t, index)), None

    start = (jnp.asarray(jnp.inf, dtype), jnp.zeros((), dtype))
    (best_f, index), _ = lax.scan(trial, start, jnp.arange(o.trials, dtype=dtype))
    found = jnp.isfinite(best_f)
    step = jnp.where(found, a0 * o.shrink ** (index - o.expand), 0.0)
    x_new = xf + step * d
    f_new, g_new = fun(x_new.reshape(shape), args)
    f_new = jnp.asarray(f_new, dtype).reshape(())
    g_new = jnp.asarray(g_new, dtype).reshape(-1)

    sv, yv = x_new - xf, g_new - gf
    H, curv_ok, pending = inverse_update(H, sv, yv, found, pending, _safe_norm(yv), _safe_norm(sv))
    # A failed search freezes the iterate. (Retrying along steepest descent, as `bfgs` does,
    # takes steps whose derivative ∏(I − a ∇²J̄) explodes: measured, see the module docstring.)
    failed = ~found

    small = found & (jnp.abs(f_new - s.f) < o.cost_tol)
    converged = gradient_converged(g_new, o.grad_tol) | small
    new = BFGSState(
        x=x_new.reshape(shape),
        f=f_new,
        g=g_new.reshape(shape),
        H=H,
        iteration=s.iteration + 1,
        evaluations=s.evaluations + o.trials + 1,
        linesearch_evaluations=s.linesearch_evaluations + o.trials,
        skipped_updates=s.skipped_updates + (found & ~curv_ok).astype(jnp.int32),
        f_prev=s.f,
        result=jnp.select(
            [converged, failed],
            [Result.CONVERGED, Result.LINE_SEARCH_FAILED],
            Result.MAX_ITERATIONS,
        ).astype(jnp.int32),
        done=small | failed,
        step=step,
        scale_pending=pending,
    )
    return jax.tree_util.tree_map(lambda a, b: jnp.where(active, a, b), new, s)


def unrolled_run(fun, value, state: BFGSState, args, options: UnrolledOptions = UnrolledOptions()):
    """`options.iterations` unrolled BFGS iterations from `state` (see the module docstring):
    a `lax.scan`, reverse-differentiable in `state` and `args`.

    fun(x, args) -> (f, g) and value(x, args) -> f are static callables (e.g. the NMPC's
    objective and `rollout.cost_unchecked`); state: a `BFGSState` from `bfgs_init`. A state that
    reaches ‖g‖_∞ < grad_tol (or g = 0) is frozen; `result` is CONVERGED if it is there at the
    end (`nmpc_jax.solvers.loop.gradient_converged`), else that of the last iteration.
    """

    def body(s, _):
        return _unrolled_iteration(fun, value, s, args, options), None

    state = state._replace(done=jnp.zeros((), bool))
    out, _ = lax.scan(body, state, None, length=options.iterations)
    code = jnp.where(gradient_converged(out.g, options.grad_tol), Result.CONVERGED, out.result)
    return out._replace(result=code.astype(jnp.int32), done=jnp.ones((), bool))


def _grad_u(args, U):
    prob, x0, ref = args
    return jax.grad(cost_unchecked, argnums=1)(prob, U, x0, ref)


def _cg(hvp, v, options: ImplicitOptions):
    maxiter = 10 * v.size if options.maxiter is None else options.maxiter
    w, _ = jax.scipy.sparse.linalg.cg(hvp, v, tol=options.tol, maxiter=maxiter)
    return w


def _identity(args, U_star, options):
    return U_star


_implicit = jax.custom_vjp(_identity, nondiff_argnums=(2,))


def _implicit_fwd(args, U_star, options):
    return U_star, (args, U_star)


def _implicit_bwd(options, res, v):
    args, U = res

    def hvp(z):
        return jax.jvp(lambda u: _grad_u(args, u), (U,), (z,))[1]

    w = _cg(hvp, v, options)
    _, vjp = jax.vjp(lambda a: _grad_u(a, U), args)
    (ct_args,) = vjp(-w)
    return ct_args, jnp.zeros_like(U)


_implicit.defvjp(_implicit_fwd, _implicit_bwd)


def implicit_solution(args, U_star, options: ImplicitOptions = ImplicitOptions()):
    """U_star: (N, 2), a minimiser of J̄(·; args) with args = (prob, x0, ref), returned as is,
    but with the implicit-function-theorem derivative: its cotangent v becomes the cotangent
    −(∂²J̄/∂args∂U) w of every float leaf of args (∇²_UU J̄ · w = v by CG), and none of U_star.

    Compute U_star without tangents (e.g. `bfgs_solve` on `lax.stop_gradient(args)`).
    """
    return _implicit(args, U_star, ImplicitOptions(*options))


def _stop_float(tree):
    """`lax.stop_gradient` on the floating leaves (the integer ones have no tangent)."""

    def stop(a):
        if jnp.issubdtype(jnp.result_type(a), jnp.inexact):
            return lax.stop_gradient(a)
        return a

    return jax.tree_util.tree_map(stop, tree)


@frozen_pytree
@dataclasses.dataclass(frozen=True)
class DifferentiableNMPC:
    """The NMPC (`nmpc_jax.NMPC`, or the path-following `nmpc_jax.PathNMPC`, whose plan and
    window then come from its own `prepare`) with a solve that reverse-mode AD can
    differentiate.

    nmpc: the controller whose problem, warm start, integral rule and `finish` are used;
    mode (static): "implicit" (the NMPC's own solve to its tolerance, any solver — BFGS or
    Gauss–Newton —, differentiated at the solution by `implicit_solution`) or "unrolled"
    (`unrolled_run` from the warm start; BFGS only);
    unrolled, implicit (static): their options. In "implicit" mode the forward computation
    is exactly `nmpc.step`'s. A controller pytree for `closed_loop` / `closed_loop_unchecked`.
    """

    nmpc: NMPC
    mode: str = static("implicit")
    unrolled: UnrolledOptions = static(UnrolledOptions())
    implicit: ImplicitOptions = static(ImplicitOptions())

    def __post_init__(self):
        if self.mode not in MODES:
            raise ValueError(f"mode: unknown option {self.mode!r}; allowed: {list(MODES)}")
        if not isinstance(self.nmpc, NMPC):
            raise ValueError(f"nmpc: expected a nmpc_jax.NMPC, got {type(self.nmpc)}")
        if self.mode == "unrolled" and not isinstance(self.nmpc.options, BFGSOptions):
            raise ValueError(
                f"mode: 'unrolled' unrolls BFGS iterations and needs nmpc.options to be a "
                f"nmpc_jax.BFGSOptions, got {type(self.nmpc.options).__name__}; "
                f"'implicit' works with any solver"
            )
        # the unrolled and implicit options check themselves at construction

    @property
    def problem(self):
        return self.nmpc.problem

    def init(self, ref: Reference, previous=None) -> NMPCState:
        return self.nmpc.init(ref, previous)

    def step(self, state: NMPCState, y, ref: Reference, k, active=True):
        """One control step, as `NMPC.step`: (new state, ControlOutput)."""
        nmpc = self.nmpc
        prepared = nmpc.prepare(state, y, ref, k, active)
        if self.mode == "implicit":
            solved = nmpc.iterate(_stop_float(prepared))
            U = implicit_solution(prepared.args, solved.solver.x, self.implicit)
            # only the solver's iterate comes from the stopped solve: the window (its trims
            # n_c, through which `finish` forms the commands n_c + U*) and η_e keep theirs
            prepared = prepared._replace(solver=solved.solver._replace(x=U))
        else:
            fun = objective(nmpc.gradient)
            solver = unrolled_run(fun, _value, prepared.solver, prepared.args, self.unrolled)
            if active is not True:  # a stopped run keeps its skipped (warm-start) state
                on = jnp.asarray(active, bool)
                solver = jax.tree_util.tree_map(
                    lambda a, b: jnp.where(on, a, b), solver, prepared.solver
                )
            prepared = prepared._replace(solver=solver)
        return nmpc.finish(state, prepared)


def _value(U, args):
    prob, x0, ref = args
    return cost_unchecked(prob, U, x0, ref)
