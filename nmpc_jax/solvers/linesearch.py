"""Strong-Wolfe line search, fully jittable (Nocedal & Wright, Algorithms 3.5 and 3.6).

The search works on the one-dimensional restriction of the objective along a direction ``d``,

    phi(a) = f(x + a d),        phi'(a) = g(x + a d) . d,

and looks for a step ``a > 0`` that satisfies the *strong Wolfe conditions*

    phi(a)     <= phi(0) + c1 a phi'(0)        (sufficient decrease, "Armijo"),
    |phi'(a)|  <= c2 |phi'(0)|                  (curvature),

with ``0 < c1 < c2 < 1``.  ``d`` must be a descent direction, ``phi'(0) < 0``.

The objective is a static Python callable ``fun(x, args) -> (f, g)`` returning the scalar value and
the gradient (same shape as ``x``); ``args`` is an arbitrary pytree passed through unchanged, so new
numbers in ``args`` never trigger recompilation.  Everything runs inside one
``jax.lax.while_loop`` (one function evaluation per loop trip), so the search can be jitted,
vmapped and nested in other loops.  It is not jitted itself; jit the caller with ``fun`` static.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
from jax import lax

Array = jax.Array
ObjectiveFn = Callable[[Array, Any], tuple[Array, Array]]

__all__ = ["LineSearchResult", "LineSearchStatus", "wolfe_line_search"]


class LineSearchStatus:
    """Integer codes in :attr:`LineSearchResult.result`."""

    SUCCESS = 0  #: the returned step satisfies both strong-Wolfe conditions
    SUFFICIENT_DECREASE_ONLY = 1  #: budget spent / bracket collapsed; best Armijo point returned
    MAX_STEP_REACHED = 2  #: phi still decreasing at ``max_step``; that (Armijo) point returned
    FAILED = 3  #: no trial point satisfied sufficient decrease; step 0 (x unchanged) returned
    NOT_DESCENT = 4  #: phi'(0) >= 0 or non-finite; nothing evaluated, step 0 returned
    APPROX_WOLFE = 5  #: approximate-Wolfe point accepted (only when ``approx_tol > 0``)


class LineSearchResult(NamedTuple):
    """Outcome of :func:`wolfe_line_search` (all leaves are arrays; shapes for one problem).

    step: ``()`` accepted step ``a`` (0 when nothing was accepted).
    x: same shape as the input ``x``: ``x + a d`` (computed once, at the trial).
    f: ``()`` objective at ``x``.  g: gradient at ``x``, same shape as ``x``.
    evaluations: ``()`` int32, number of calls of ``fun``.
    success: ``()`` bool, both strong-Wolfe conditions hold at ``step``.
    result: ``()`` int32, a :class:`LineSearchStatus` code.
    """

    step: Array
    x: Array
    f: Array
    g: Array
    evaluations: Array
    success: Array
    result: Array


class _Carry(NamedTuple):
    it: Array  # evaluations so far
    done: Array
    bracketed: Array  # False while still in the bracketing phase (a_hi is "+infinity")
    code: Array
    a_trial: Array  # next step to evaluate
    a_lo: Array  # best Armijo point so far (or 0); it is also the point returned
    x_lo: Array
    f_lo: Array
    g_lo: Array
    dp_lo: Array
    a_hi: Array  # other end of the bracket (only meaningful once bracketed)
    f_hi: Array
    dp_hi: Array


def _cubic_step(a_lo, f_lo, dp_lo, a_hi, f_hi, dp_hi):
    """Minimiser of the cubic interpolating phi, phi' at a_lo and a_hi (N&W eq. 3.59).

    With ``a_{i-1} = a_lo`` and ``a_i = a_hi``::

        d1 = phi'(a_{i-1}) + phi'(a_i) - 3 (phi(a_{i-1}) - phi(a_i)) / (a_{i-1} - a_i)
        d2 = sign(a_i - a_{i-1}) sqrt(d1^2 - phi'(a_{i-1}) phi'(a_i))
        a  = a_i - (a_i - a_{i-1}) (phi'(a_i) + d2 - d1) / (phi'(a_i) - phi'(a_{i-1}) + 2 d2)

    Safeguard: bisection when any input or the result is non-finite, the cubic has no minimiser
    (negative discriminant) or the result lies within 10% of the interval width of either end.
    """
    left = jnp.minimum(a_lo, a_hi)
    right = jnp.maximum(a_lo, a_hi)
    width = right - left
    mid = 0.5 * (a_lo + a_hi)
    ok = jnp.isfinite(f_hi) & jnp.isfinite(dp_hi) & (width > 0)
    # Replace unusable inputs by harmless numbers so that no NaN is ever produced.
    f_h = jnp.where(ok, f_hi, f_lo)
    dp_h = jnp.where(ok, dp_hi, dp_lo)
    a_h = jnp.where(ok, a_hi, a_lo + 1.0)
    d1 = dp_lo + dp_h - 3.0 * (f_lo - f_h) / (a_lo - a_h)
    disc = d1 * d1 - dp_lo * dp_h
    ok = ok & (disc >= 0)
    d2 = jnp.sign(a_h - a_lo) * jnp.sqrt(jnp.where(ok, disc, 0.0))
    den = dp_h - dp_lo + 2.0 * d2
    ok = ok & (den != 0)
    a_c = a_h - (a_h - a_lo) * (dp_h + d2 - d1) / jnp.where(ok, den, 1.0)
    margin = 0.1 * width
    ok = ok & jnp.isfinite(a_c) & (a_c >= left + margin) & (a_c <= right - margin)
    return jnp.where(ok, a_c, mid)


def wolfe_line_search(
    fun: ObjectiveFn,
    x: Array,
    f0: Array,
    g0: Array,
    direction: Array,
    args: Any,
    *,
    c1: float = 1e-4,
    c2: float = 0.9,
    init_step: float = 1.0,
    max_step: float = float("inf"),
    max_steps: int = 20,
    approx_tol: float = 0.0,
) -> LineSearchResult:
    """Find a step along ``direction`` satisfying the strong Wolfe conditions.

    Args:
      fun: static callable ``fun(x, args) -> (f, g)``; ``f`` scalar, ``g`` of ``x``'s shape.
      x: current point, any shape, floating dtype (the dtype of all computations).
      f0, g0: ``fun(x, args)`` (not re-evaluated).
      direction: ``d``, same shape as ``x``; must satisfy ``g0 . d < 0``.
      args: pytree passed unchanged to ``fun``.
      c1, c2: Wolfe constants, ``0 < c1 < c2 < 1``.
      init_step: first trial step ``a_1 > 0`` (clipped to ``max_step``).
      max_step: largest step considered (``a_max`` of N&W).
      max_steps: evaluation budget (number of calls of ``fun``).
      approx_tol: relative roundoff allowance ``eps_f = approx_tol |phi(0)|`` of the
        approximate-Wolfe fallback below; 0 (default) gives the pure strong-Wolfe search.
    All keyword arguments may be Python numbers or traced scalars (no recompilation).

    Algorithm (N&W 3.5, bracketing): with ``a_0 = 0``, evaluate ``phi(a_i)``; if the sufficient
    decrease fails or ``phi(a_i) >= phi(a_{i-1})`` the interval ``[a_{i-1}, a_i]`` contains a
    strong-Wolfe step -> zoom(a_{i-1}, a_i); if the curvature condition holds, accept ``a_i``;
    if ``phi'(a_i) >= 0`` -> zoom(a_i, a_{i-1}); else ``a_{i+1} = min(2 a_i, max_step)``.
    Zoom (N&W 3.6) keeps ``a_lo`` (lowest phi among the Armijo points so far) and ``a_hi`` with
    ``phi'(a_lo) (a_hi - a_lo) < 0``; trial ``a_j`` = safeguarded cubic interpolation of
    (phi, phi') at ``a_lo`` and ``a_hi``; if ``a_j`` fails sufficient decrease or
    ``phi(a_j) >= phi(a_lo)`` then ``a_hi = a_j``; else accept it if the curvature condition holds,
    otherwise (``a_hi = a_lo`` if ``phi'(a_j)(a_hi - a_lo) >= 0``) and ``a_lo = a_j``.
    Bracketing is the same update with ``a_hi = +infinity``, which is how it is implemented.

    A trial point whose ``x``, ``f`` or ``g`` is non-finite counts as failing sufficient decrease:
    it becomes ``a_hi`` and the step shrinks; such a point is never returned.  When the budget
    is spent (or the bracket collapses to rounding level) the best Armijo point found is
    returned with ``success=False``; if there is none, step 0 and ``x``, ``f0``, ``g0``.

    Roundoff fallback (Hager & Zhang 2005, "approximate Wolfe"): close to a minimiser the
    differences of ``phi`` drown in rounding error and the sufficient-decrease test fails for
    every step although the gradient is still informative.  With ``approx_tol > 0`` a trial that
    the algorithm above would reject is accepted anyway if

        |phi(a) - phi(0)| <= approx_tol |phi(0)|,   phi'(a) <= (2 c1 - 1) phi'(0),
        |phi'(a)| <= c2 |phi'(0)|,

    i.e. phi(a) equals phi(0) up to rounding, the curvature condition holds exactly and sufficient
    decrease holds for the quadratic model ``phi(a) - phi(0) ~ a (phi'(0) + phi'(a)) / 2``.  Its
    code is ``APPROX_WOLFE`` (``success=False``) unless both strong-Wolfe conditions hold there
    as computed, in which case it is ``SUCCESS``.
    """
    x = jnp.asarray(x)
    dtype = x.dtype
    d = jnp.asarray(direction, dtype).reshape(x.shape)
    f0 = jnp.asarray(f0, dtype).reshape(())
    g0 = jnp.asarray(g0, dtype).reshape(x.shape)
    c1 = jnp.asarray(c1, dtype)
    c2 = jnp.asarray(c2, dtype)
    max_step = jnp.asarray(max_step, dtype)
    max_steps = jnp.asarray(max_steps, jnp.int32)
    approx_tol = jnp.asarray(approx_tol, dtype)
    eps = jnp.finfo(dtype).eps

    dp0 = jnp.sum(g0 * d)
    descent = jnp.isfinite(dp0) & (dp0 < 0) & jnp.isfinite(f0)
    zero = jnp.zeros((), dtype)
    code0 = jnp.where(descent, LineSearchStatus.FAILED, LineSearchStatus.NOT_DESCENT)
    init = _Carry(
        it=jnp.zeros((), jnp.int32),
        done=~descent | (max_steps <= 0),
        bracketed=jnp.zeros((), bool),
        code=code0.astype(jnp.int32),
        a_trial=jnp.minimum(jnp.asarray(init_step, dtype), max_step),
        a_lo=zero,
        x_lo=x,
        f_lo=f0,
        g_lo=g0,
        dp_lo=dp0,
        a_hi=zero,
        f_hi=zero,
        dp_hi=zero,
    )

    def body(c: _Carry) -> _Carry:
        a = c.a_trial
        xa = x + a * d
        fa, ga = fun(xa, args)
        fa = jnp.asarray(fa, dtype).reshape(())
        ga = jnp.asarray(ga, dtype).reshape(x.shape)
        dpa = jnp.sum(ga * d)
        finite = (
            jnp.isfinite(fa)
            & jnp.isfinite(dpa)
            & jnp.all(jnp.isfinite(ga))
            & jnp.all(jnp.isfinite(xa))
        )
        armijo = finite & (fa <= f0 + c1 * a * dp0)
        too_far = ~armijo | (fa >= c.f_lo)
        curvature = jnp.abs(dpa) <= -c2 * dp0
        wolfe = ~too_far & curvature
        approx = (
            (approx_tol > 0)
            & too_far
            & finite
            & curvature
            & (jnp.abs(fa - f0) <= approx_tol * jnp.abs(f0))
            & (dpa <= (2.0 * c1 - 1.0) * dp0)
        )
        too_far = too_far & ~approx  # an approximate-Wolfe point is accepted as a_lo
        # Success iff both strong-Wolfe conditions hold at the accepted point.
        wolfe = wolfe | (approx & armijo)
        approx = approx & ~wolfe
        # phi'(a_j) (a_hi - a_lo) >= 0, with a_hi = +inf while bracketing.
        wrong_side = jnp.where(c.bracketed, dpa * (c.a_hi - c.a_lo), dpa) >= 0
        hi_from_lo = ~too_far & ~wolfe & wrong_side
        a_hi = jnp.where(too_far, a, jnp.where(hi_from_lo, c.a_lo, c.a_hi))
        f_hi = jnp.where(too_far, fa, jnp.where(hi_from_lo, c.f_lo, c.f_hi))
        dp_hi = jnp.where(too_far, dpa, jnp.where(hi_from_lo, c.dp_lo, c.dp_hi))
        bracketed = c.bracketed | too_far | hi_from_lo
        # Every accepted point (Armijo and lower than phi(a_lo), or approximate Wolfe) becomes
        # a_lo; a_lo is the point returned.
        a_lo = jnp.where(too_far, c.a_lo, a)
        x_lo = jnp.where(too_far, c.x_lo, xa)
        f_lo = jnp.where(too_far, c.f_lo, fa)
        g_lo = jnp.where(too_far, c.g_lo, ga)
        dp_lo = jnp.where(too_far, c.dp_lo, dpa)

        it = c.it + 1
        at_max = ~bracketed & ~wolfe & (a >= max_step)
        collapsed = bracketed & (jnp.abs(a_hi - a_lo) <= eps * jnp.maximum(a_lo, a_hi))
        done = wolfe | approx | at_max | collapsed | (it >= max_steps)
        fallback = jnp.where(
            a_lo > 0, LineSearchStatus.SUFFICIENT_DECREASE_ONLY, LineSearchStatus.FAILED
        )
        code = jnp.select(
            [wolfe, approx, at_max],
            [
                LineSearchStatus.SUCCESS,
                LineSearchStatus.APPROX_WOLFE,
                LineSearchStatus.MAX_STEP_REACHED,
            ],
            fallback,
        ).astype(jnp.int32)
        a_next = jnp.where(
            bracketed,
            _cubic_step(a_lo, f_lo, dp_lo, a_hi, f_hi, dp_hi),
            jnp.minimum(2.0 * a, max_step),
        )
        return _Carry(
            it, done, bracketed, code, a_next, a_lo, x_lo, f_lo, g_lo, dp_lo, a_hi, f_hi, dp_hi
        )

    c = lax.while_loop(lambda c: ~c.done, body, init)
    return LineSearchResult(
        step=c.a_lo,
        x=c.x_lo,
        f=c.f_lo,
        g=c.g_lo,
        evaluations=c.it,
        success=c.code == LineSearchStatus.SUCCESS,
        result=c.code,
    )
