"""The other peers on our own cost and gradient: scipy.optimize.minimize (BFGS) calling the
jitted J̄ and ∂J̄/∂U (the adjoint sweep) from Python, and optax's L-BFGS (`optax.lbfgs`, its
zoom line search) in a jitted loop on the same J̄, whose gradient is the adjoint sweep (a
`jax.custom_vjp`, so optax's AD of the cost calls the same gradient as our BFGS)."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import optax

from nmpc_jax.ocp.adjoint import adjoint_unchecked


@jax.jit
def value_and_grad(prob, U, x0, window):
    """(J̄, ∂J̄/∂U: (N, 2)) by the adjoint sweep, jitted: scipy calls it from Python."""
    return adjoint_unchecked(prob, U, x0, window)


def scipy_bfgs(prob, U0, x0, window, gtol: float = 1e-5, maxiter: int = 1000):
    """scipy.optimize.minimize(method="BFGS", jac=True) from U0; returns (U*, J̄, nit, nfev)."""
    from scipy.optimize import minimize

    shape = np.shape(U0)
    dtype = jnp.asarray(U0).dtype

    def fun(z):
        f, g = value_and_grad(prob, jnp.asarray(z.reshape(shape), dtype), x0, window)
        return float(f), np.asarray(g, dtype=float).reshape(-1)

    res = minimize(fun, np.asarray(U0, dtype=float).reshape(-1), jac=True, method="BFGS",
                   options={"gtol": gtol, "maxiter": maxiter})  # fmt: skip
    return res.x.reshape(shape), float(res.fun), int(res.nit), int(res.nfev)


@jax.custom_vjp
def cost_unchecked(U, args):
    prob, x0, window = args
    return adjoint_unchecked(prob, U, x0, window)[0]


def _cost_fwd(U, args):
    prob, x0, window = args
    f, g = adjoint_unchecked(prob, U, x0, window)
    return f, (g, args)


def _cost_bwd(res, ct):
    g, args = res
    return ct * g, jax.tree_util.tree_map(jnp.zeros_like, args)


cost_unchecked.defvjp(_cost_fwd, _cost_bwd)


@functools.partial(jax.jit, static_argnames="memory")
def optax_lbfgs(prob, U0, x0, window, gtol, max_iterations, memory: int = 10):
    """optax.lbfgs (zoom line search) from U0 until ‖∂J̄/∂U‖∞ < gtol or max_iterations;
    returns (U*, J̄, iterations). The objective and its gradient are ours (adjoint)."""
    args = (prob, x0, window)
    fn = lambda U: cost_unchecked(U, args)  # noqa: E731
    opt = optax.lbfgs(memory_size=memory)
    vg = optax.value_and_grad_from_state(fn)

    def cond(carry):
        _, _, k, gnorm = carry
        return (k < max_iterations) & (gnorm >= gtol)

    def body(carry):
        U, state, k, _ = carry
        value, grad = vg(U, state=state)
        updates, state = opt.update(grad, state, U, value=value, grad=grad, value_fn=fn)
        U = optax.apply_updates(U, updates)
        g = optax.tree_utils.tree_get(state, "grad")
        return U, state, k + 1, jnp.max(jnp.abs(g))

    state = opt.init(U0)
    g0 = jax.grad(fn)(U0)
    U, state, k, _ = jax.lax.while_loop(cond, body, (U0, state, 0, jnp.max(jnp.abs(g0))))
    return U, fn(U), k
